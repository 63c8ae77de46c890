"""The shipped Panda in the whole diagram: every controller on ``diagrams/panda_pick.yaml`` through
``maples-drake simulate``, and the evaluation's experiments on its robot (``--scenario``).

Success is judged from the log against the goal the synthetic operator was built to reach; turned
start poses against Franka's published DH table (``support.panda_dh_pose``).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import intended_goal_index, make_operator_trajectory
from maples_drake.assembly.scenario import load_scenario
from maples_drake.evaluation import experiments
from tests.support import PANDA_PICK, panda_dh_pose


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(PANDA_PICK)


@pytest.mark.parametrize("controller", ["mpc", "policy", "blend", "teleop"])
def test_every_controller_reaches_the_goal_with_the_panda(scenario, controller, tmp_path, capsys):
    """docs/robots.md's example for each controller: the assisting ones end within the success radius
    of the operator's goal; direct teleop ends where the operator stopped (1-4 cm short)."""
    out = tmp_path / controller
    assert main(["simulate", str(PANDA_PICK), "--controller", controller, "--out", str(out)]) == 0
    assert "panda_pick" in capsys.readouterr().out
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    goal = arguments.goal_positions(scenario)[intended_goal_index(scenario)]
    robot, operator = rows[-1, 7:10], rows[-1, 1:4]
    if controller == "teleop":
        np.testing.assert_allclose(robot, operator, atol=3e-3)
    else:
        assert np.linalg.norm(robot - goal) < scenario.success_radius
        assert json.loads((out / "metrics.json").read_text())["success"] is True
    assert np.min(rows[:, 9]) >= -1e-6  # above the table throughout


def test_the_synthetic_operator_starts_at_the_pandas_home_tool_position(scenario):
    start = make_operator_trajectory(scenario).positions[0]
    np.testing.assert_allclose(
        start, panda_dh_pose(scenario.robot.home_positions)[:3, 3], atol=1e-12
    )


@pytest.mark.parametrize("angle", [90.0, -45.0, -180.0])
def test_rotated_start_turns_the_home_pose_about_the_base_axis(scenario, angle):
    """The Panda's joint 1 turns by the angle and joint 7 back, within the limits; its base
    cannot turn by 180° (±166°), so that angle has no start."""
    q = experiments.rotated_home(angle, scenario)
    if abs(angle) > 166.0:
        assert q is None
        return
    X = panda_dh_pose(np.array(q))
    c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    home = panda_dh_pose(scenario.robot.home_positions)
    np.testing.assert_allclose(X[:3, 3], np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ home[:3, 3])
    np.testing.assert_allclose(X[:3, :3], home[:3, :3], atol=1e-12)  # orientation kept


def test_evaluation_plan_runs_on_the_scenarios_robot(scenario):
    pick, packed = experiments.default_scenarios(PANDA_PICK)
    assert pick.robot == scenario.robot and packed.robot == scenario.robot
    assert packed.name == "packed_goals"
    planned = experiments.plan(
        ("mpc",), sizes=experiments.QUICK, scenario=pick, packed_scenario=packed
    )
    angles = {spec.rotation_deg for spec in planned["rotated"]}
    assert angles == {0.0, 90.0}  # QUICK's -180° is beyond the Panda's base joint
    for spec in planned["rotated"]:
        assert len(spec.robot_positions) == 7
    assert all(
        spec.scenario.robot == scenario.robot for specs in planned.values() for spec in specs
    )
