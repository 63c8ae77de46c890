"""Operator recordings from ROS bags (maples_drake.model.bags): bags written by rosbags' own
writers (ROS 1, ROS 2 sqlite3 and MCAP) from known trajectories read back to those trajectories,
the recording frame's transform to W, the yaw, and every kind of bad input."""

import math

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model.bags import (
    FrameTransform,
    RecordingTimeWarning,
    is_bag,
    quaternion_matrix,
    read_operator_bag,
    rpy_matrix,
)
from maples_drake.model.operators import (
    OperatorTrajectory,
    minimum_jerk,
    read_operator_csv,
    write_operator_csv,
)
from tests.support import BAG_KINDS, VR_TOPIC, write_pose_bag

START = np.array([0.45, 0.10, 0.30])
END = np.array([0.55, -0.12, 0.12])


def known_reach(rate: float = 90.0, seconds: float = 1.0) -> OperatorTrajectory:
    """A minimum-jerk straight reach from START to END, sampled at ``rate`` Hz from t = 0."""
    t = np.arange(round(seconds * rate) + 1) / rate
    s = minimum_jerk(t / seconds)
    return OperatorTrajectory(t=t, positions=START + s[:, None] * (END - START))


def bag_name(tmp_path, kind):
    return tmp_path / ("rec.bag" if kind == "ros1" else f"rec_{kind}")


# Rotations about W z by 90°: R_WF e_x = e_y.
R_Z90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
T_WF = np.array([0.2, -0.3, 0.05])


@pytest.mark.parametrize("kind", BAG_KINDS)
@pytest.mark.parametrize(
    "msgtype",
    [
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/TransformStamped",
        "tf2_msgs/msg/TFMessage",
        "nav_msgs/msg/Odometry",
    ],
)
def test_a_bag_reads_back_as_the_csv_of_the_same_trajectory(tmp_path, kind, msgtype):
    reach = known_reach()
    write_operator_csv(tmp_path / "rec.csv", reach)
    from_csv = read_operator_csv(tmp_path / "rec.csv")
    bag = write_pose_bag(
        bag_name(tmp_path, kind), reach.t, reach.positions, kind=kind, msgtype=msgtype
    )
    from_bag = read_operator_bag(bag, VR_TOPIC, child_frame="right_controller")
    np.testing.assert_allclose(from_bag.t, from_csv.t, rtol=0, atol=1e-9)  # stamps in whole ns
    np.testing.assert_array_equal(from_bag.positions, from_csv.positions)
    assert from_bag.yaw is None


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_a_ros2_storage_file_reads_as_its_folder(tmp_path, kind):
    reach = known_reach()
    folder = write_pose_bag(bag_name(tmp_path, kind), reach.t, reach.positions, kind=kind)
    (storage,) = [p for p in folder.iterdir() if p.suffix in (".db3", ".mcap")]
    assert is_bag(folder) and is_bag(storage)
    np.testing.assert_array_equal(read_operator_bag(storage, VR_TOPIC).positions, reach.positions)


def test_the_frame_transform_maps_the_recording_to_w(tmp_path):
    """Positions recorded in a VR frame F turned 90° about z and offset from W: p_F = R_WFᵀ
    (p_W − t_WF). Read with X_WF (as roll-pitch-yaw and as a quaternion) they are p_W again."""
    reach = known_reach()
    p_F = (reach.positions - T_WF) @ R_Z90  # rows: R_WFᵀ (p − t)
    bag = write_pose_bag(tmp_path / "rec.bag", reach.t, p_F, kind="ros1")
    by_rpy = FrameTransform.from_rpy(T_WF, [0.0, 0.0, math.pi / 2], frame_id="vr_world")
    h = math.sqrt(0.5)
    by_quaternion = FrameTransform.from_quaternion(T_WF, [0.0, 0.0, h, h], frame_id="vr_world")
    for frame in (by_rpy, by_quaternion):
        got = read_operator_bag(bag, VR_TOPIC, frame=frame)
        np.testing.assert_allclose(got.positions, reach.positions, rtol=0, atol=1e-12)


def test_rotation_conventions():
    """Roll-pitch-yaw is R_z(y) R_y(p) R_x(r); a quaternion (x, y, z, w) of a half turn about x."""
    r, p, y = 0.3, -0.4, 1.1
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    np.testing.assert_allclose(rpy_matrix([r, p, y]), Rz @ Ry @ Rx, atol=1e-15)
    np.testing.assert_allclose(quaternion_matrix([[2.0, 0, 0, 0]])[0], np.diag([1, -1, -1]))


def test_yaw_is_the_twist_about_w_z(tmp_path):
    """The controller turns about its vertical from 0 to 170°; in F turned 90° about z the yaw
    in W is 90° more (wrapped), and a fixed 20° tilt about the controller's x does not change it."""
    reach = known_reach()
    psi = np.radians(170.0) * minimum_jerk(reach.t / reach.duration)
    tilt = math.radians(20.0)
    # q = q_z(ψ) ⊗ q_x(tilt): (x, y, z, w) of the product of the two half-angle quaternions.
    c, s, ct, st = np.cos(psi / 2), np.sin(psi / 2), math.cos(tilt / 2), math.sin(tilt / 2)
    q = np.column_stack([c * st, s * st, s * ct, c * ct])
    p_F = (reach.positions - T_WF) @ R_Z90
    bag = write_pose_bag(tmp_path / "rec_mcap", reach.t, p_F, quaternions=q, kind="mcap")
    frame = FrameTransform.from_rpy(T_WF, [0.0, 0.0, math.pi / 2])
    got = read_operator_bag(bag, VR_TOPIC, frame=frame, yaw=True)
    expected = np.angle(np.exp(1j * (psi + math.pi / 2)))  # wrapped to (−π, π]
    np.testing.assert_allclose(got.yaw, expected, rtol=0, atol=1e-12)
    assert got.has_yaw and not read_operator_bag(bag, VR_TOPIC, frame=frame).has_yaw


def test_missing_stamps_fall_back_to_receive_time_with_a_warning(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(tmp_path / "rec.bag", reach.t, reach.positions, kind="ros1", stamped=False)
    with pytest.warns(RecordingTimeWarning, match="receive time"):
        got = read_operator_bag(bag, VR_TOPIC)
    np.testing.assert_allclose(got.t, reach.t, rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# Bad input: one line naming the file, the topic and what was expected
# ---------------------------------------------------------------------------------------------


def test_a_file_that_is_not_a_bag(tmp_path):
    for name in ("rec.bag", "rec.mcap", "rec.db3", "rec.txt"):
        path = tmp_path / name
        path.write_text("t,x,y,z\n0,0,0,0\n1,0,0,0\n")
        with pytest.raises(InputError, match=rf"{name}: not a ROS bag") as error:
            read_operator_bag(path, VR_TOPIC)
        assert "\n" not in str(error.value)
    with pytest.raises(InputError, match="no such file"):
        read_operator_bag(tmp_path / "missing.bag", VR_TOPIC)


def test_an_unknown_topic_lists_the_bags_topics(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(
        tmp_path / "rec_sqlite3",
        reach.t,
        reach.positions,
        kind="sqlite3",
        extra_topics=[("/chatter", "std_msgs/msg/String")],
    )
    with pytest.raises(InputError) as error:
        read_operator_bag(bag, "/vr/left_controller/pose")
    message = str(error.value)
    assert "no topic '/vr/left_controller/pose'" in message
    assert f"{VR_TOPIC} (geometry_msgs/msg/PoseStamped)" in message
    assert "/chatter (std_msgs/msg/String)" in message


def test_a_message_type_not_in_the_list(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(
        tmp_path / "rec.bag", reach.t, reach.positions, kind="ros1", msgtype="std_msgs/msg/String"
    )
    with pytest.raises(
        InputError, match=rf"rec.bag, topic {VR_TOPIC}: message type std_msgs/String"
    ):
        read_operator_bag(bag, VR_TOPIC)


def test_a_topic_with_no_messages(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(tmp_path / "rec_mcap", reach.t[:0], reach.positions[:0], kind="mcap")
    with pytest.raises(
        InputError, match=r"topic has no messages \(expected geometry_msgs/PoseStamped"
    ):
        read_operator_bag(bag, VR_TOPIC)


def test_a_frame_with_no_transform_to_w(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(
        tmp_path / "rec.bag", reach.t, reach.positions, kind="ros1", frame_id="odom"
    )
    frame = FrameTransform.from_rpy([0, 0, 0], [0, 0, 0], frame_id="vr_world")
    with pytest.raises(InputError, match="frame 'odom' has no transform to W"):
        read_operator_bag(bag, VR_TOPIC, frame=frame)


def test_tf_needs_the_child_frame_and_names_the_ones_it_has(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(
        tmp_path / "rec.bag",
        reach.t,
        reach.positions,
        kind="ros1",
        msgtype="tf2_msgs/msg/TFMessage",
    )
    with pytest.raises(InputError, match="name the operator's child frame"):
        read_operator_bag(bag, VR_TOPIC)
    with pytest.raises(
        InputError, match="no transform of child frame 'left_hand'.*head, right_controller"
    ):
        read_operator_bag(bag, VR_TOPIC, child_frame="left_hand")


def test_millimetres_and_times_that_do_not_increase(tmp_path):
    reach = known_reach()
    bag = write_pose_bag(tmp_path / "mm.bag", reach.t, 1000.0 * reach.positions, kind="ros1")
    with pytest.raises(InputError, match=rf"mm.bag, topic {VR_TOPIC}: field 'x'.*millimetres"):
        read_operator_bag(bag, VR_TOPIC)
    t = reach.t.copy()
    t[5] = t[4]  # two samples with one stamp
    bag = write_pose_bag(tmp_path / "twice.bag", t, reach.positions, kind="ros1")
    with pytest.raises(InputError, match="field 't': sample 5.*strictly increasing"):
        read_operator_bag(bag, VR_TOPIC)
    bag = write_pose_bag(tmp_path / "one.bag", t[:1], reach.positions[:1], kind="ros1")
    with pytest.raises(InputError, match="at least 2 samples"):
        read_operator_bag(bag, VR_TOPIC)


def test_a_quaternion_that_is_not_a_rotation_with_yaw(tmp_path):
    reach = known_reach()
    q = np.tile([0.0, 0.0, 0.0, 1.0], (len(reach.t), 1))
    q[3] = 0.0
    bag = write_pose_bag(tmp_path / "rec.bag", reach.t, reach.positions, quaternions=q, kind="ros1")
    read_operator_bag(bag, VR_TOPIC)  # without yaw the rotation is not used
    with pytest.raises(InputError, match="field 'orientation': sample 3"):
        read_operator_bag(bag, VR_TOPIC, yaw=True)
