"""The gripper model: the shipped 2F-85's frames and figures, its mount on an arm, and bad models or
settings."""

import dataclasses

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.base.errors import InputError
from maples_drake.model.gripper import FULL_FORCE_TRAVEL, load_gripper
from maples_drake.model.robot import load_arm, with_tool_point


def test_the_shipped_gripper_has_its_published_figures():
    gripper = load_gripper()
    assert gripper.finger_joints == ("left_finger_joint", "right_finger_joint")
    np.testing.assert_allclose(gripper.X_AC.translation(), [0, 0, 0.145], atol=1e-15)
    assert gripper.max_width == 0.085  # the 2F-85's stroke
    # The pads (0.038 m tall, centred on the TCP) reach 0.019 m past it.
    assert gripper.fingertip_reach == pytest.approx(0.019, abs=1e-12)
    assert gripper.stiffness == pytest.approx(gripper.max_force / FULL_FORCE_TRAVEL)


def test_the_tool_point_of_an_arm_with_a_gripper_is_the_tcp():
    arm = load_arm()
    gripper = load_gripper()
    tool = with_tool_point(arm, gripper.X_AC)
    # Pointing down: the TCP is 0.145 m below the flange, straight down.
    np.testing.assert_allclose(tool.p_WT_home, arm.p_WT_home - [0, 0, 0.145], atol=1e-12)
    np.testing.assert_allclose(tool.R_WT_home.matrix(), arm.R_WT_home.matrix(), atol=1e-12)
    q = tool.solve_ik(np.array([0.4, -0.2, 0.025]))
    np.testing.assert_allclose(tool.tool_pose(q).translation(), [0.4, -0.2, 0.025], atol=1e-9)
    assert with_tool_point(arm, gripper.X_AC) is tool  # cached


GRIPPER_WITHOUT_FINGERS = """<?xml version="1.0"?>
<sdf version="1.9"><model name="paddle">
  <link name="base"><collision name="c"><geometry><box><size>0.1 0.1 0.1</size></box></geometry></collision></link>
  <frame name="tip" attached_to="base"><pose>0 0 0.1 0 0 0</pose></frame>
</model></sdf>
"""


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"tcp_frame": "fingertips"}, "gripper.tcp_frame"),
        ({"attach_frame": "flange"}, "gripper.attach_frame"),
        ({"model": "/no/such/gripper.sdf"}, "gripper.model"),
        ({"max_width": 0.2}, "gripper.max_width"),
        ({"max_force": 0.0}, "gripper.max_force"),
        ({"speed": float("nan")}, "gripper.speed"),
    ],
)
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(InputError) as raised:
        load_gripper(**kwargs)
    assert raised.value.field == field
    assert "\n" not in str(raised.value)


def test_a_model_without_the_named_frames_or_two_fingers_is_refused(tmp_path):
    path = tmp_path / "paddle.sdf"
    path.write_text(GRIPPER_WITHOUT_FINGERS)
    with pytest.raises(InputError, match="no frame 'tcp'") as raised:
        load_gripper(str(path), attach_frame="base", tcp_frame="tcp")
    assert raised.value.field == "gripper.tcp_frame"
    with pytest.raises(InputError, match="two prismatic finger joints") as raised:
        load_gripper(str(path), attach_frame="base", tcp_frame="tip")
    assert raised.value.field == "gripper.model"
    with pytest.raises(InputError, match="name the frame") as raised:
        load_gripper(str(path))
    assert raised.value.field == "gripper.attach_frame"


def test_the_gripper_is_mounted_as_franka_mounts_its_hand_on_the_panda():
    """On the UR5 the fingers already close along W y at home: no turn, bit for bit. On the
    Panda (flange x at -45° at home) the mount is a -45° turn about the flange's z, as
    franka_description welds the Franka Hand to panda_link8 (rpy 0 0 -π/4)."""
    from maples_drake.model.gripper import tool_mount
    from tests.support import PANDA_PICK

    gripper = load_gripper()
    assert np.array_equal(tool_mount(load_arm(), gripper).GetAsMatrix4(), np.eye(4))
    robot = yaml.safe_load(PANDA_PICK.read_text())["robot"]
    panda = load_arm(
        robot["model"],
        base_frame=robot["base_frame"],
        tool_frame=robot["tool_frame"],
        home_positions=robot["home_positions"],
    )
    c, s = np.cos(-np.pi / 4), np.sin(-np.pi / 4)
    franka = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    X_TA = tool_mount(panda, gripper)
    np.testing.assert_allclose(X_TA.rotation().matrix(), franka, atol=1e-12)
    np.testing.assert_array_equal(X_TA.translation(), np.zeros(3))


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-np.pi, np.pi),
    st.booleans(),
    st.floats(-np.pi, np.pi),
    st.floats(0.0, np.radians(9.0)),
)
def test_the_mount_turns_the_closing_axis_square_to_w_by_at_most_45_degrees(
    yaw, down, axis_angle, tilt
):
    """For any home orientation whose z is within 9° of the vertical and any closing axis
    perpendicular to the attach frame's z: the mount is a turn about T's z of at most 45°,
    after which the closing axis's horizontal part lies along W x or W y (to the tilt's error)."""
    from pydrake.math import RollPitchYaw, RotationMatrix

    from maples_drake.model.gripper import tool_mount

    arm, gripper = load_arm(), load_gripper()
    R_WT = RotationMatrix(RollPitchYaw(np.pi if down else 0.0, tilt, yaw))
    turned = dataclasses.replace(arm, R_WT_home=R_WT)
    axis = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0])
    X_TA = tool_mount(turned, dataclasses.replace(gripper, closing_axis_A=axis))
    R_TA = X_TA.rotation().matrix()
    np.testing.assert_allclose(R_TA[:, 2], [0, 0, 1], atol=1e-12)  # about T's z only
    assert np.arccos(np.clip(R_TA[0, 0], -1, 1)) <= np.pi / 4 + 1e-9
    a_W = R_WT.matrix() @ R_TA @ axis
    off = abs(np.remainder(np.arctan2(a_W[1], a_W[0]) + np.pi / 4, np.pi / 2) - np.pi / 4)
    assert off <= 2 * tilt + 1e-9  # 0 for a vertical tool
