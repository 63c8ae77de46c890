"""ROS bags through every command that takes an operator recording: ``simulate --operator-bag``,
``train --demos BAG --topic``, ``evaluate`` (a scenario's ``operator.bag``) and ``send-poses
--operator-bag``. Each bag is written by rosbags' own writer from a known reach, and each command
must see the same positions as it does from the CSV of that reach."""

import csv
import math
import socket

import numpy as np
import pytest
import yaml

from maples_drake.apps.cli import main
from maples_drake.assembly.diagram import make_operator_trajectory
from maples_drake.assembly.scenario import load_scenario
from maples_drake.learning.demonstrations import load_recordings
from maples_drake.model.operators import OperatorTrajectory, minimum_jerk, write_operator_csv
from maples_drake.model.pose_stream import decode
from tests.support import PICK, VR_TOPIC, write_pose_bag

GOAL_1 = np.array([0.55, -0.08, 0.05])  # the pick scene's goal 1
START = np.array([0.45, 0.0, 0.3])  # the home tool position
# The recording frame: the VR system's origin 1 m behind the robot base, turned by 90° about z.
T_WF = np.array([-1.0, 0.0, 0.0])
R_WF = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def reach(seconds: float = 0.6, rate: float = 50.0) -> OperatorTrajectory:
    """A minimum-jerk reach from home to 2 cm above goal 1 (the goal it is for)."""
    t = np.arange(round(seconds * rate) + 1) / rate
    s = minimum_jerk(t / seconds)
    return OperatorTrajectory(t=t, positions=START + s[:, None] * (GOAL_1 + [0, 0, 0.02] - START))


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The reach as a CSV (in W) and as bags of each kind (in the VR frame F), and a scenario
    that maps F to W."""
    folder = tmp_path_factory.mktemp("recorded")
    known = reach()
    write_operator_csv(folder / "reach.csv", known)
    p_F = (known.positions - T_WF) @ R_WF  # rows: R_WFᵀ (p_W − t_WF)
    bags = {
        "ros1": write_pose_bag(folder / "reach.bag", known.t, p_F, kind="ros1"),
        "sqlite3": write_pose_bag(folder / "reach_sqlite3", known.t, p_F, kind="sqlite3"),
        "mcap": write_pose_bag(folder / "reach_mcap", known.t, p_F, kind="mcap"),
    }
    data = yaml.safe_load(PICK.read_text())
    data["operator"] = {
        "frame": {"frame_id": "vr_world", "translation": T_WF.tolist(), "rpy_deg": [0, 0, 90]}
    }
    scenario = folder / "vr.yaml"
    scenario.write_text(yaml.safe_dump(data))
    return folder, known, bags, scenario


def operator_columns(path) -> np.ndarray:
    with open(path) as file:
        rows = list(csv.DictReader(file))
    return np.array([[float(row[k]) for k in ("op_x", "op_y", "op_z")] for row in rows])


def test_simulate_replays_a_bag_as_its_csv(recorded, tmp_path):
    folder, _, bags, scenario = recorded
    args = ["simulate", str(scenario), "--controller", "teleop"]
    assert (
        main([*args, "--operator-csv", str(folder / "reach.csv"), "--out", str(tmp_path / "c")])
        == 0
    )
    expected = operator_columns(tmp_path / "c" / "trajectory.csv")
    for kind in ("ros1", "mcap"):
        out = tmp_path / kind
        bag = ["--operator-bag", str(bags[kind]), "--topic", VR_TOPIC]
        assert main([*args, *bag, "--out", str(out)]) == 0
        np.testing.assert_allclose(operator_columns(out / "trajectory.csv"), expected, atol=1e-12)


def test_simulate_bad_bag_input_exits_2_and_writes_nothing(recorded, tmp_path, capsys):
    folder, _, bags, scenario = recorded
    out = tmp_path / "out"
    base = ["simulate", str(scenario), "--out", str(out), "--operator-bag"]
    assert main([*base, str(bags["ros1"]), "--topic", "/vr/left_controller/pose"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1
    assert "reach.bag: the bag has no topic '/vr/left_controller/pose'" in error
    assert f"{VR_TOPIC} (geometry_msgs/msg/PoseStamped)" in error
    assert main([*base, str(folder / "reach.csv"), "--topic", VR_TOPIC]) == 2
    assert "not a ROS bag" in capsys.readouterr().err
    assert main([*base, str(bags["mcap"])]) == 2  # no topic
    assert "needs the topic" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_train_reads_a_bag_as_its_csv(recorded, kind):
    folder, known, bags, scenario = recorded
    pick = load_scenario(scenario)
    (from_csv,) = load_recordings([folder / "reach.csv"], pick)
    (from_bag,) = load_recordings([bags[kind]], pick, topic=VR_TOPIC)
    np.testing.assert_allclose(
        from_bag.trajectory.positions, from_csv.trajectory.positions, atol=1e-12
    )
    np.testing.assert_allclose(from_bag.trajectory.t, from_csv.trajectory.t, atol=1e-9)
    assert from_bag.goal_index == from_csv.goal_index == 1
    assert from_bag.describe(pick.control_period)["topic"] == VR_TOPIC


def test_train_takes_a_folder_of_csvs_and_bags(recorded):
    folder, _, bags, scenario = recorded
    loaded = load_recordings([folder], load_scenario(scenario), topic=VR_TOPIC)
    assert [r.path.name for r in loaded] == [
        "reach.bag",
        "reach.csv",
        "reach_mcap",
        "reach_sqlite3",
    ]


def test_train_command_checks_bags_before_training(recorded, tmp_path, capsys):
    _, _, bags, scenario = recorded
    out = tmp_path / "run"
    args = ["train", str(scenario), "--out", str(out), "--demos", str(bags["ros1"])]
    assert main([*args, "--topic", "/vr/headset/pose"]) == 2
    assert "no topic '/vr/headset/pose'" in capsys.readouterr().err
    assert not out.exists()


def test_evaluate_uses_a_scenarios_bag(recorded, tmp_path):
    """evaluate's operator is the scenario's (``evaluate --scenario``): a bag there is read as
    its CSV."""
    folder, _, bags, scenario = recorded
    data = yaml.safe_load(scenario.read_text())
    data["operator"].update(bag=str(bags["sqlite3"]), topic=VR_TOPIC)
    with_bag = tmp_path / "with_bag.yaml"
    with_bag.write_text(yaml.safe_dump(data))
    data["operator"] = {"csv": str(folder / "reach.csv")}
    with_csv = tmp_path / "with_csv.yaml"
    with_csv.write_text(yaml.safe_dump(data))
    from maples_drake.evaluation.experiments import tracking

    got = tracking(load_scenario(with_bag), ("mpc",), 1, 0)[0].operator
    expected = tracking(load_scenario(with_csv), ("mpc",), 1, 0)[0].operator
    np.testing.assert_allclose(got.positions, expected.positions, atol=1e-12)
    np.testing.assert_allclose(got.t, expected.t, atol=1e-9)
    direct = make_operator_trajectory(load_scenario(with_bag))
    np.testing.assert_allclose(direct.positions, expected.positions, atol=1e-12)


def test_scenario_bag_fields_are_checked(recorded, tmp_path):
    folder, _, bags, scenario = recorded
    data = yaml.safe_load(scenario.read_text())
    cases = [
        ({"bag": str(bags["ros1"])}, "operator.topic"),
        ({"bag": str(bags["ros1"]), "topic": VR_TOPIC, "csv": "reach.csv"}, "operator.bag"),
        ({"frame": {"quaternion_xyzw": [0, 0, 0, 0]}}, "operator.frame.quaternion_xyzw"),
        ({"frame": {"quaternion_xyzw": [0, 0, 0, 1], "rpy_deg": [0, 0, 5]}}, "operator.frame"),
    ]
    for operator, field in cases:
        data["operator"] = operator
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump(data))
        with pytest.raises(Exception, match=f"field '{field}'"):
            load_scenario(path)


def test_send_poses_sends_a_bag_as_its_csv(recorded):
    folder, _, bags, scenario = recorded
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", 0))
        rx.settimeout(2.0)
        port = str(rx.getsockname()[1])
        common = ["--port", port, "--speed", "100", "--rate", "50"]
        assert main(["send-poses", str(folder / "reach.csv"), *common]) == 0
        expected = [decode(rx.recv(65536)) for _ in range(31)]
        bag = [
            "--operator-bag",
            str(bags["mcap"]),
            "--topic",
            VR_TOPIC,
            "--scenario",
            str(scenario),
        ]
        assert main(["send-poses", *bag, *common]) == 0
        got = [decode(rx.recv(65536)) for _ in range(31)]
    for (t0, p0), (t1, p1) in zip(expected, got, strict=True):
        assert math.isclose(t0, t1, abs_tol=1e-9)
        np.testing.assert_allclose(p1, p0, atol=1e-12)
    assert main(["send-poses", "--operator-bag", str(bags["mcap"])]) == 2  # no topic
