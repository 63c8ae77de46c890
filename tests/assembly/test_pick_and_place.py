"""Pick and place through the whole diagram: a scripted operator reaches a free block, closes the
gripper, carries it over the drop box and opens; the goal set follows the phase that the
gripper's own width measurement shows, and the files and metrics record the task."""

from __future__ import annotations

import json

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import build_diagram, episode_pick_and_place, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.operators import write_operator_csv
from maples_drake.model.pick_and_place import read_objects_csv
from maples_drake.systems.task_phase import HOLD, REACH
from tests.support import CLOSE, OPEN, REPO, scripted_pick

SCENARIO = REPO / "diagrams" / "pick_gripper.yaml"


@pytest.fixture(scope="module")
def run():
    scenario = load_scenario(SCENARIO)
    scenario.duration = 10.0
    operator = scripted_pick(scenario)
    result = simulate(build_diagram(scenario, controller="mpc", operator=operator))
    return scenario, operator, result


def test_the_block_is_picked_carried_and_placed_with_the_mpc(run):
    scenario, _, result = run
    metrics = episode_pick_and_place(result.log, scenario)
    first = metrics["objects"][0]
    assert first["picked"] and first["placed"] and first["dropped"] == 0
    assert CLOSE < first["time_to_pick"] < OPEN < first["time_to_place"]
    others = result.log.objects[:, 1:]  # the blocks nobody touched did not move
    assert np.abs(others - others[0]).max() < 1e-4
    assert metrics["phase_counts"] == {
        "grasps": 1,
        "releases": 1,
        "drops": 0,
        "empty_closes": 0,
        "placed": 1,
    }


def test_the_goal_set_is_the_blocks_then_the_box_then_the_blocks_left(run):
    scenario, _, result = run
    log = result.log
    B = len(log.object_names)
    phase = log.phase[:, 0]
    holding = np.flatnonzero(phase == HOLD)
    assert len(holding) and log.t[holding[0]] > CLOSE  # from the width, after the fingers settled
    assert log.t[holding[-1]] < OPEN + 2 * scenario.control_period
    # Before the grasp: the blocks; while held: the place goal only; at the end: blocks 2-4.
    before = log.goal_valid[holding[0] - 1]
    during = log.goal_valid[holding[len(holding) // 2]]
    after = log.goal_valid[-1]
    assert before.tolist() == [True] * B + [False]
    assert during.tolist() == [False] * B + [True]
    assert after.tolist() == [False] + [True] * (B - 1) + [False]
    assert phase[-1] == REACH
    # While held the nearest goal the controller is given is the place goal.
    np.testing.assert_allclose(log.goal_path[holding[5], B], arguments.place_goals(scenario)[0])
    # The gripper's measured width stopped at the block's size while holding (not closed).
    assert np.all(log.gripper_width[holding] > 0.04)


def test_simulate_writes_grip_columns_objects_csv_and_the_pick_and_place_metrics(
    run, tmp_path, capsys
):
    scenario, operator, result = run
    csv = tmp_path / "operator.csv"
    write_operator_csv(csv, operator)
    out = tmp_path / "out"
    assert main(["simulate", str(SCENARIO), "--operator-csv", str(csv), "--out", str(out)]) == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[-2:] == ["grip", "gripper_width"]
    objects = read_objects_csv(out / "objects.csv")
    assert objects.names == tuple(result.log.object_names)
    assert len(objects.t) == len((out / "trajectory.csv").read_text().splitlines()) - 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["pick_and_place"]["picked"] == 1
    # The terminal summary gives the task's outcome, not the reach's.
    first = capsys.readouterr().out.splitlines()[0]
    placed = metrics["pick_and_place"]["placed"]
    assert first.endswith(f": {placed} of 4 blocks placed, 1 picked, 0 dropped"), first


@pytest.mark.parametrize(
    ("place", "message"),
    [
        ("[[0.1, -0.45]]", "expected 3 numbers"),
        ("[[0.1, -0.45, -0.02]]", "inside the table"),
        ("[[2.0, 0.0, 0.3]]", "out of the arm's reach"),
    ],
)
def test_a_bad_place_goal_is_one_line_naming_the_field_and_nothing_is_written(
    tmp_path, capsys, place, message
):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(SCENARIO.read_text() + f"place_goals: {place}\n")
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "place_goals[0]" in err and message in err
    assert str(scenario) in err and not out.exists()


def test_a_close_on_nothing_closes_the_gripper_fully_and_is_reported_not_held():
    scenario = load_scenario(SCENARIO)
    scenario.duration = 3.0
    reach = scripted_pick(scenario)
    grip = np.where((reach.t >= 0.5) & (reach.t < 2.5), 1.0, 0.0)  # closes in the air
    operator = reach.with_grip(grip)
    log = simulate(build_diagram(scenario, controller="teleop", operator=operator)).log
    assert log.gripper_width[np.searchsorted(log.t, 2.4)] < 1e-3  # fully closed, on nothing
    assert np.all(log.phase[:, 0] == REACH)
    metrics = episode_pick_and_place(log, scenario)
    assert metrics["phase_counts"]["empty_closes"] == 1
    assert metrics["phase_counts"]["grasps"] == 0 and metrics["picked"] == 0
