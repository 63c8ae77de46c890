"""The evaluation's yaw experiment (issue 14 item 6): its scenario and its operators' yaw inputs,
against what the experiment promises (off 10–30° past or short of the grasp yaw at the stop, or
no yaw input), and one episode per controller."""

from __future__ import annotations

import math

import numpy as np
import pytest

from maples_drake.assembly import arguments
from maples_drake.base.yaw import grasp_yaw_error, nearest_grasp_yaw
from maples_drake.evaluation import experiments


@pytest.fixture(scope="module")
def planned():
    scenario = experiments.default_yaw_scenario()
    return scenario, experiments.yaw(scenario, ("mpc",), 12, seed=0)


def test_the_rotated_blocks_are_turned_four_fold_blocks() -> None:
    scenario = experiments.default_yaw_scenario()
    assert scenario.yaw.enabled and scenario.name == "pick_rotated_blocks"
    yaws = np.degrees(arguments.goal_yaws(scenario))
    assert np.all(arguments.goal_symmetries(scenario) == 4)
    assert np.all(np.abs(np.remainder(yaws, 90.0)) > 1.0)  # none at a multiple of 90°


def test_yaw_operators_stop_10_to_30_degrees_off_or_give_no_yaw_input(planned) -> None:
    scenario, specs = planned
    kinds = set()
    for spec in specs:
        kinds.add(spec.group)
        if spec.group == "no yaw input":
            assert not spec.operator.has_yaw
            continue
        j = spec.target_goal
        grasp = float(
            nearest_grasp_yaw(
                0.0, arguments.goal_yaws(scenario)[j], arguments.goal_symmetries(scenario)[j]
            )
        )
        final = float(spec.operator.yaw[-1])
        off = math.degrees(final - grasp)
        low, high = experiments.YAW_OFFSET_DEG
        assert low - 1e-9 <= abs(off) <= high + 1e-9
        past = math.copysign(1.0, off) == math.copysign(1.0, grasp)
        assert past == (spec.group == "over")
        assert spec.operator.yaw[0] == 0.0  # starts at the robot's home yaw
        off_grasp = abs(grasp_yaw_error(final, arguments.goal_yaws(scenario)[j], 4.0))
        assert math.degrees(off_grasp) == pytest.approx(abs(off))  # still nearest that grasp yaw
    assert kinds == set(experiments.YAW_INPUTS)


def test_a_yaw_episode_reports_grasp_success_and_yaw_errors(planned) -> None:
    _, specs = planned
    result = experiments.run_episode(specs[1])  # an "over" operator, the 4-D MPC
    m = result.metrics
    assert m["grasp_success"] and m["final_yaw_error_deg"] < 5.0
    assert m["time_to_grasp_s"] is not None and m["intended_goal"] == specs[1].target_goal
    assert all(result.safety[k] for k in ("constraint_ok", "command_speed_ok", "tool_speed_ok"))
