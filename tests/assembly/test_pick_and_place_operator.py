"""The scenario's synthetic pick-and-place operator (``operator.synthetic.task``), the shipped
pick-and-place scenarios and the checks of the operator's new fields."""

from __future__ import annotations

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import make_operator_trajectory
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.robot import block_centres, drop_box_inside
from tests.support import REPO

ALL = REPO / "diagrams" / "pick_and_place_all.yaml"
ONE = REPO / "diagrams" / "pick_and_place.yaml"


def edges(trajectory):
    closed = trajectory.grip >= 0.5
    return np.flatnonzero(closed[1:] & ~closed[:-1]) + 1, np.flatnonzero(
        ~closed[1:] & closed[:-1]
    ) + 1


def test_the_all_blocks_operator_picks_each_block_in_turn_and_opens_over_its_place():
    scenario = load_scenario(ALL)
    operator = make_operator_trajectory(scenario)
    closes, opens = edges(operator)
    assert len(closes) == len(opens) == 4
    places = np.array(scenario.place_goals)
    for k, (close, open_) in enumerate(zip(closes, opens, strict=True)):
        nearest = np.argmin(np.linalg.norm(block_centres() - operator.positions[close], axis=1))
        assert nearest == k  # block k + 1, in the order of operator.synthetic.blocks
        assert np.linalg.norm(operator.positions[close] - block_centres()[k]) <= 0.04 + 0.01
        assert np.linalg.norm(operator.positions[open_] - places[k]) <= 0.04 + 0.01
    # Every place goal is over the drop box: a block released there counts if it is in the box.
    lower, upper = arguments.place_region(scenario)
    np.testing.assert_array_equal(lower, drop_box_inside()[0])
    np.testing.assert_array_equal(upper, drop_box_inside()[1])


def test_the_one_block_operator_picks_its_seeds_block_into_the_box():
    scenario = load_scenario(ONE)
    seen = set()
    for seed in range(6):
        scenario.seed = seed
        operator = make_operator_trajectory(scenario)
        closes, opens = edges(operator)
        assert len(closes) == len(opens) == 1
        distances = np.linalg.norm(block_centres() - operator.positions[closes[0]], axis=1)
        seen.add(int(np.argmin(distances)))
        assert distances.min() <= 0.05
        place = arguments.place_goals(scenario)[0]
        assert np.linalg.norm(operator.positions[opens[0]] - place) <= 0.05
    assert len(seen) > 1  # the block is drawn from the seed


@pytest.mark.parametrize(
    "text, field",
    [
        ("gripper: {}\noperator:\n  synthetic:\n    task: juggle\n", "operator.synthetic.task"),
        ("operator:\n  synthetic:\n    task: pick_and_place\n", "operator.synthetic.task"),
        (
            "gripper: {}\noperator:\n  synthetic:\n    task: pick_and_place\n    blocks: [0, 4]\n",
            "operator.synthetic.blocks[1]",
        ),
        (
            "gripper: {}\noperator:\n  synthetic:\n    task: pick_and_place\n    grip_ramp: -0.1\n",
            "operator.synthetic.grip_ramp",
        ),
    ],
)
def test_a_bad_synthetic_task_is_one_line_exit_2_nothing_written(tmp_path, capsys, text, field):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("controller: teleop\nduration: 0.5\n" + text)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and str(scenario) in lines[0] and f"'{field}'" in lines[0], lines
    assert not out.exists()


def test_the_rotated_scene_turns_the_free_blocks_and_gives_the_phase_their_grasp_yaws():
    from maples_drake.assembly.diagram import build_diagram, goal_grasps

    scenario = load_scenario(REPO / "diagrams" / "pick_and_place_rotated.yaml")
    turned = np.radians([25.0, -35.0, 40.0, -20.0])  # the file's yaw_deg
    np.testing.assert_allclose(arguments.free_block_yaws(scenario), turned)
    yaws, symmetries = goal_grasps(scenario, 4 + 1)  # the blocks, then the one place goal
    np.testing.assert_allclose(yaws, [*turned, 0.0])
    assert symmetries.tolist() == [4, 4, 4, 4, 4]
    maples = build_diagram(scenario, controller="teleop")
    plant = maples.robot.plant
    context = plant.CreateDefaultContext()
    for block, yaw, centre in zip(maples.robot.blocks, turned, block_centres(), strict=True):
        X_WB = block.EvalPoseInWorld(context)
        R = X_WB.rotation().matrix()
        assert np.arctan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-9)
        np.testing.assert_allclose(X_WB.translation(), centre, atol=1e-12)
    # Out of yaw mode the same file's blocks stand as the scene file has them.
    scenario.yaw.enabled = False
    assert arguments.free_block_yaws(scenario) is None


def test_a_block_turned_after_the_build_is_a_goal_at_its_new_grasp_yaw():
    """The rotated scene with block 2 turned by a further 30° (a knock) before the first step:
    the phase's goal yaws and the goal weight's input carry 25°, −5°, 40°, −20° (the file's yaws,
    block 2's turned), the place goal 0."""
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.systems.analysis import Simulator

    from maples_drake.assembly.diagram import build_diagram

    scenario = load_scenario(REPO / "diagrams" / "pick_and_place_rotated.yaml")
    scenario.duration = 0.1
    maples = build_diagram(scenario, controller="teleop")
    simulator = Simulator(maples.diagram)
    root = simulator.get_mutable_context()
    plant = maples.robot.plant
    plant_context = plant.GetMyMutableContextFromRoot(root)
    block = maples.robot.blocks[1]
    X_WB = block.EvalPoseInWorld(plant_context)
    knocked = RigidTransform(RollPitchYaw(0.0, 0.0, np.radians(-35.0 + 30.0)), X_WB.translation())
    plant.SetFreeBodyPose(plant_context, block, knocked)
    simulator.Initialize()
    simulator.AdvanceTo(2 * scenario.control_period)
    phase = maples.diagram.GetSubsystemByName("goals")
    weight = maples.diagram.GetSubsystemByName("goal_weight")
    expected = np.radians([25.0, -5.0, 40.0, -20.0, 0.0])
    seen = phase.GetOutputPort("goal_yaws").Eval(phase.GetMyContextFromRoot(root))
    np.testing.assert_allclose(seen, expected, atol=np.radians(0.5))  # contact settles it
    given = weight.GetInputPort("goal_yaws").Eval(weight.GetMyContextFromRoot(root))
    np.testing.assert_array_equal(given, seen)
