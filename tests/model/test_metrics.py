"""Episode metrics on hand-made trajectories whose answers are known by construction, the yaw
metrics (against the nearest grasp yaw of the intended goal) included."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model import metrics
from maples_drake.model.episode import (
    EpisodeLog,
)
from tests.support import SPEC_METRIC_KEYS, YAW_LOG_GOALS, yaw_log

DT = 0.01  # s
NUM_STEPS = 301  # t = 0.00, 0.01, ..., 3.00 s
GOALS = np.array([[0.5, 0.0, 0.2], [0.3, 0.2, 0.2], [0.3, -0.2, 0.2]])  # (3, 3) m
AWAY = np.array([0.05, 0.0, 0.0])  # 5 cm off a goal: outside the 1 cm success radius


def make_log(
    robot: np.ndarray,
    *,
    operator: np.ndarray | None = None,
    command: np.ndarray | None = None,
    reference_velocity: np.ndarray | None = None,
    weight: np.ndarray | None = None,
    controller_ms: np.ndarray | None = None,
    constraint_violation: np.ndarray | None = None,
    t0: float = 0.0,
) -> EpisodeLog:
    num_steps = len(robot)
    operator = robot if operator is None else operator
    return EpisodeLog(
        t=t0 + DT * np.arange(num_steps),
        operator=operator,
        reference=operator,
        robot=robot,
        command=np.zeros((num_steps, 3)) if command is None else command,
        reference_velocity=reference_velocity,
        weight=np.ones(num_steps) if weight is None else weight,
        goals=GOALS,
        dt=DT,
        controller="mpc",
        controller_ms=controller_ms,
        constraint_violation=constraint_violation,
    )


def goal_1_from(step: int) -> np.ndarray:
    """(T, 3) a robot 5 cm from goal 1 before ``step`` and exactly on it from ``step`` on."""
    robot = np.tile(GOALS[1] + AWAY, (NUM_STEPS, 1))
    robot[step:] = GOALS[1]
    return robot


def operator_at_goal_1() -> np.ndarray:
    """(T, 3) an operator ending 4 mm from goal 1 (so goal 1 is intended)."""
    return np.tile(GOALS[1] + [0.0, 0.004, 0.0], (NUM_STEPS, 1))


# ---------------------------------------------------------------------------------------------
# Goals, success and time to goal
# ---------------------------------------------------------------------------------------------


def test_robot_reaching_goal_1_at_two_seconds_and_staying():
    log = make_log(goal_1_from(200), operator=operator_at_goal_1())  # step 200 is t = 2.00 s
    assert metrics.intended_goal(log) == 1
    assert metrics.reached_goal(log) == 1
    assert metrics.success(log) is True
    assert metrics.final_goal_error_m(log) == pytest.approx(0.0, abs=1e-15)
    assert metrics.time_to_goal_s(log) == pytest.approx(2.0, abs=1e-12)


def test_time_to_goal_counts_from_the_episode_start():
    log = make_log(goal_1_from(200), operator=operator_at_goal_1(), t0=5.0)
    assert metrics.time_to_goal_s(log) == pytest.approx(2.0, abs=1e-9)


def test_robot_inside_from_the_start_takes_no_time():
    log = make_log(goal_1_from(0), operator=operator_at_goal_1())
    assert metrics.time_to_goal_s(log) == 0.0


def test_robot_ending_two_centimetres_off():
    robot = goal_1_from(200)
    robot[-1] = GOALS[1] + [0.0, 0.0, 0.02]
    log = make_log(robot, operator=operator_at_goal_1())
    assert metrics.intended_goal(log) == 1
    assert metrics.reached_goal(log) is None
    assert metrics.success(log) is False
    assert metrics.final_goal_error_m(log) == pytest.approx(0.02, rel=1e-12)
    assert metrics.time_to_goal_s(log) is None


def test_robot_entering_leaving_and_reentering_counts_the_last_entry():
    robot = np.tile(GOALS[1] + AWAY, (NUM_STEPS, 1))
    robot[100:150] = GOALS[1] + [0.003, 0.0, 0.0]  # inside during 1.00–1.49 s
    robot[250:] = GOALS[1] + [0.0, 0.005, 0.0]  # inside again from 2.50 s to the end
    log = make_log(robot, operator=operator_at_goal_1())
    assert metrics.time_to_goal_s(log) == pytest.approx(2.5, abs=1e-12)
    assert metrics.success(log) is True
    assert metrics.final_goal_error_m(log) == pytest.approx(0.005, rel=1e-9)


def test_robot_at_the_wrong_goal_is_a_failure():
    robot = np.tile(GOALS[2], (NUM_STEPS, 1))
    log = make_log(robot, operator=operator_at_goal_1())
    assert metrics.intended_goal(log) == 1
    assert metrics.reached_goal(log) == 2
    assert metrics.success(log) is False
    assert metrics.final_goal_error_m(log) == pytest.approx(0.4, rel=1e-12)  # |g1 − g2|
    assert metrics.time_to_goal_s(log) is None


def test_success_radius_is_a_parameter():
    robot = goal_1_from(0)
    robot[:] = GOALS[1] + [0.015, 0.0, 0.0]  # 15 mm off
    log = make_log(robot, operator=operator_at_goal_1())
    assert metrics.reached_goal(log) is None
    assert metrics.reached_goal(log, success_radius=0.02) == 1
    assert metrics.time_to_goal_s(log, success_radius=0.02) == 0.0


# ---------------------------------------------------------------------------------------------
# Tracking, agreement, effort, constraints, timing
# ---------------------------------------------------------------------------------------------


def test_tracking_rmse_of_a_constant_three_millimetre_offset():
    operator = np.linspace([0.3, 0.0, 0.3], [0.5, 0.1, 0.2], NUM_STEPS)  # (T, 3)
    robot = operator + [0.001, 0.002, 0.002]  # ‖offset‖ = 3 mm
    weight = np.ones(NUM_STEPS)
    weight[250:] = 0.5  # goal-seeking: a large offset there must be ignored
    robot[250:] += 0.1
    log = make_log(robot, operator=operator, weight=weight)
    assert metrics.tracking_rmse_m(log) == pytest.approx(0.003, rel=1e-9)


def test_tracking_rmse_of_two_offsets_is_their_quadratic_mean():
    operator = np.zeros((4, 3))
    robot = np.array([[0.003, 0, 0], [0.004, 0, 0], [0, 0.003, 0], [0, 0, 0.004]])
    log = make_log(robot, operator=operator)
    assert metrics.tracking_rmse_m(log) == pytest.approx(math.sqrt(12.5e-6), rel=1e-12)


def test_tracking_rmse_without_tracking_steps_is_none():
    log = make_log(goal_1_from(0), weight=np.full(NUM_STEPS, 0.9))  # not above 0.9
    assert metrics.tracking_rmse_m(log) is None


def operator_velocity() -> np.ndarray:
    """(T, 3) an operator moving at 0.1 m/s in a slowly turning direction."""
    angle = np.linspace(0.0, 1.0, NUM_STEPS)
    return 0.1 * np.column_stack([np.cos(angle), np.sin(angle), 0.2 * np.ones(NUM_STEPS)])


@pytest.mark.parametrize("scale, expected", [(2.0, 1.0), (0.5, 1.0), (-1.0, -1.0)])
def test_agreement_of_a_scaled_command(scale, expected):
    u_d = operator_velocity()
    log = make_log(goal_1_from(0), command=scale * u_d, reference_velocity=u_d)
    assert metrics.operator_agreement(log) == pytest.approx(expected, abs=1e-12)


def test_agreement_of_an_orthogonal_command_is_zero():
    u_d = np.tile([0.1, 0.0, 0.0], (NUM_STEPS, 1))
    command = np.tile([0.0, 0.0, 0.3], (NUM_STEPS, 1))
    log = make_log(goal_1_from(0), command=command, reference_velocity=u_d)
    assert metrics.operator_agreement(log) == pytest.approx(0.0, abs=1e-12)


def test_agreement_ignores_steps_where_the_operator_stands_still():
    u_d = operator_velocity()
    u_d[150:] = [0.01, 0.0, 0.0]  # 1 cm/s: below the 2 cm/s threshold
    command = u_d.copy()
    command[150:] = [-1.0, 0.0, 0.0]  # opposite, but the operator counts as still there
    log = make_log(goal_1_from(0), command=command, reference_velocity=u_d)
    assert metrics.operator_agreement(log) == pytest.approx(1.0, abs=1e-12)
    assert metrics.operator_agreement(log, speed_threshold=0.005) == pytest.approx(
        (150 - 151) / 301, abs=1e-12
    )


def test_agreement_of_a_standing_robot_is_zero():
    log = make_log(
        goal_1_from(0), command=np.zeros((NUM_STEPS, 3)), reference_velocity=operator_velocity()
    )
    assert metrics.operator_agreement(log) == 0.0


def test_agreement_following_counts_only_the_steps_the_robot_follows():
    """A robot that follows the operator (w > 0.9) and then, taken over, holds at the goal while
    the operator still moves: the plain agreement counts the holding steps as 0, the following
    variant only the first 100."""
    u_d = operator_velocity()
    command = u_d.copy()
    command[100:] = 0.0  # holds at the goal
    weight = np.ones(NUM_STEPS)
    weight[100:] = 0.2  # taken over near the goal
    log = make_log(goal_1_from(0), command=command, reference_velocity=u_d, weight=weight)
    assert metrics.operator_agreement(log) == pytest.approx(100 / NUM_STEPS, abs=1e-12)
    assert metrics.operator_agreement_following(log) == pytest.approx(1.0, abs=1e-12)
    command[:100] *= -1.0  # going against the operator while meant to follow
    log = make_log(goal_1_from(0), command=command, reference_velocity=u_d, weight=weight)
    assert metrics.operator_agreement_following(log) == pytest.approx(-1.0, abs=1e-12)
    log = make_log(goal_1_from(0), command=command, reference_velocity=u_d, weight=0.5 * weight)
    assert metrics.operator_agreement_following(log) is None  # never meant to follow


def test_agreement_is_none_without_operator_motion():
    log = make_log(goal_1_from(0), reference_velocity=np.zeros((NUM_STEPS, 3)))
    assert metrics.operator_agreement(log) is None
    assert metrics.operator_agreement(make_log(goal_1_from(0))) is None  # u_d not recorded


def test_effort_of_a_constant_speed():
    command = np.tile([0.06, 0.08, 0.0], (NUM_STEPS - 1, 1))  # 0.1 m/s for 300 steps = 3 s
    log = make_log(goal_1_from(0)[:-1], command=command)
    assert metrics.control_effort(log) == pytest.approx(0.1**2 * 3.0, rel=1e-12)


def test_max_constraint_violation():
    violation = np.zeros(NUM_STEPS)
    violation[[10, 20, 30]] = [0.001, 0.003, 0.002]
    log = make_log(goal_1_from(0), constraint_violation=violation)
    assert metrics.max_constraint_violation(log) == 0.003
    assert metrics.max_constraint_violation(make_log(goal_1_from(0))) is None
    feasible = make_log(goal_1_from(0), constraint_violation=np.zeros(NUM_STEPS))
    assert metrics.max_constraint_violation(feasible) == 0.0


def test_controller_ms_median_and_p99():
    times = np.random.default_rng(3).permutation(np.arange(1.0, 101.0))  # 1..100 ms, shuffled
    log = make_log(goal_1_from(0)[:100], controller_ms=times)
    timing = metrics.controller_ms(log)
    assert timing["median"] == pytest.approx(50.5)
    # Linear interpolation at rank 0.99 · 99 = 98.01 between the 99th (99 ms) and 100th (100 ms).
    assert timing["p99"] == pytest.approx(99.01)
    assert metrics.controller_ms(make_log(goal_1_from(0))) == {"median": None, "p99": None}


# ---------------------------------------------------------------------------------------------
# episode_metrics and metrics.json
# ---------------------------------------------------------------------------------------------


def full_log() -> EpisodeLog:
    u_d = operator_velocity()
    return make_log(
        goal_1_from(200),
        operator=operator_at_goal_1(),
        command=u_d,
        reference_velocity=u_d,
        controller_ms=np.full(NUM_STEPS, 2.0),
        constraint_violation=np.zeros(NUM_STEPS),
    )


def test_episode_metrics_is_json_ready_with_the_spec_keys():
    result = metrics.episode_metrics(full_log())
    assert set(SPEC_METRIC_KEYS) <= result.keys()
    assert result["success"] is True and result["reached_goal"] == 1
    assert result["time_to_goal_s"] == pytest.approx(2.0)
    assert result["controller_ms"] == {"median": 2.0, "p99": 2.0}
    assert type(result["intended_goal"]) is int
    assert type(result["final_goal_error_m"]) is float
    assert json.loads(json.dumps(result, allow_nan=False)) == result


def test_episode_metrics_rejects_a_bad_radius():
    with pytest.raises(InputError, match="success_radius"):
        metrics.episode_metrics(full_log(), success_radius=0.0)


def test_metrics_json_round_trip(tmp_path):
    result = metrics.episode_metrics(full_log())
    path = metrics.write_metrics_json(tmp_path / "metrics.json", result)
    assert json.loads(path.read_text()) == result
    assert metrics.read_metrics_json(path) == result
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_metrics_json_refuses_nan_and_keeps_the_old_file(tmp_path):
    path = tmp_path / "metrics.json"
    path.write_text('{"old": true}\n')
    with pytest.raises(ValueError):
        metrics.write_metrics_json(path, {"tracking_rmse_m": float("nan")})
    assert path.read_text() == '{"old": true}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_read_metrics_json_names_the_file(tmp_path):
    path = tmp_path / "metrics.json"
    path.write_text("{not json")
    with pytest.raises(InputError, match="metrics.json"):
        metrics.read_metrics_json(path)


# ---------------------------------------------------------------------------------------------
# aggregate
# ---------------------------------------------------------------------------------------------


def test_wilson_interval_known_values():
    # 8 of 10: the textbook Wilson 95 % interval is (0.4902, 0.9433).
    low, high = metrics.wilson_interval(8, 10)
    assert low == pytest.approx(0.4902, abs=1e-4)
    assert high == pytest.approx(0.9433, abs=1e-4)
    # 0 of n: exactly (0, z² / (n + z²)).
    z = 1.959963984540054
    assert metrics.wilson_interval(0, 10) == pytest.approx((0.0, z**2 / (10 + z**2)))
    assert metrics.wilson_interval(10, 10) == pytest.approx((10 / (10 + z**2), 1.0))


def test_bootstrap_interval_matches_normal_theory():
    values = np.random.default_rng(7).normal(1.0, 2.0, size=400)
    low, high = metrics.bootstrap_interval(values)
    half_width = 1.96 * values.std(ddof=1) / math.sqrt(len(values))  # ≈ 0.196
    assert (high - low) / 2 == pytest.approx(half_width, rel=0.08)
    assert (low + high) / 2 == pytest.approx(values.mean(), abs=0.02)


def episode(success: bool, error: float, time: float | None) -> dict:
    return {
        "success": success,
        "final_goal_error_m": error,
        "time_to_goal_s": time,
        "controller_ms": {"median": 1.0, "p99": 3.0},
    }


def test_aggregate_rates_means_and_intervals():
    episodes = [episode(True, 0.002, 2.0), episode(True, 0.004, 3.0), episode(False, 0.03, None)]
    episodes += [episode(True, 0.006, 4.0)]
    result = metrics.aggregate(episodes)
    assert result["num_episodes"] == 4

    rate = result["success"]
    assert rate["method"] == "wilson" and rate["n"] == 4
    assert rate["mean"] == 0.75
    assert (rate["low"], rate["high"]) == pytest.approx(metrics.wilson_interval(3, 4))

    error = result["final_goal_error_m"]
    assert error["method"] == "bootstrap" and error["n"] == 4
    assert error["mean"] == pytest.approx(0.0105)
    assert 0.002 <= error["low"] <= error["mean"] <= error["high"] <= 0.03

    time = result["time_to_goal_s"]  # the failed episode has no time and is left out
    assert time["n"] == 3 and time["mean"] == pytest.approx(3.0)
    assert 2.0 <= time["low"] <= 3.0 <= time["high"] <= 4.0

    assert result["controller_ms"]["p99"]["mean"] == 3.0
    assert (result["controller_ms"]["p99"]["low"], result["controller_ms"]["p99"]["high"]) == (
        3.0,
        3.0,
    )
    assert result["tracking_rmse_m"] == {
        "mean": None,
        "low": None,
        "high": None,
        "n": 0,
        "method": "bootstrap",
    }
    json.dumps(result, allow_nan=False)


def test_aggregate_of_constant_values_has_a_point_interval():
    result = metrics.aggregate([episode(True, 0.1, 1.0)] * 5)
    summary = result["final_goal_error_m"]
    assert summary["low"] == summary["mean"] == summary["high"] == pytest.approx(0.1)


def test_aggregate_interval_contains_the_mean_and_is_reproducible():
    rng = np.random.default_rng(11)
    episodes = [
        episode(bool(s), float(e), None)
        for s, e in zip(rng.random(12) < 0.5, rng.exponential(0.01, 12), strict=True)
    ]
    first = metrics.aggregate(episodes)
    assert first == metrics.aggregate(episodes)
    for name in ("success", "final_goal_error_m"):
        summary = first[name]
        assert summary["low"] <= summary["mean"] <= summary["high"]


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw metrics
# ---------------------------------------------------------------------------------------------


def test_yaw_metrics_use_the_nearest_grasp_yaw_of_the_intended_goal():
    # Goal 0 (4-fold, 30°): ending at −58° is 2° from its grasp yaw −60°.
    log = yaw_log(np.concatenate([np.zeros(30), np.full(20, math.radians(-58.0))]))
    result = metrics.episode_metrics(log, align_tolerance_deg=5.0)
    assert result["intended_goal"] == 0 and result["success"]
    assert result["final_yaw_error_deg"] == pytest.approx(2.0, abs=1e-9)
    assert result["grasp_success"] is True
    inside = np.flatnonzero(np.linalg.norm(log.robot - YAW_LOG_GOALS[0], axis=1) <= 0.01)[0]
    assert result["time_to_grasp_s"] == pytest.approx(log.t[max(30, inside)] - log.t[0])
    strict = metrics.episode_metrics(log, align_tolerance_deg=1.5)
    assert strict["grasp_success"] is False and strict["time_to_grasp_s"] is None
    assert strict["parameters"]["align_tolerance_deg"] == 1.5
    # The position metrics are the position-only log's.
    plain = EpisodeLog(
        t=log.t, operator=log.operator, reference=log.reference, robot=log.robot,
        command=log.command, weight=log.weight, goals=YAW_LOG_GOALS, dt=log.dt, controller="teleop",
    )  # fmt: skip
    expected = metrics.episode_metrics(plain)
    assert "grasp_success" not in expected
    assert {k: v for k, v in result.items() if k in expected and k != "parameters"} == {
        k: v for k, v in expected.items() if k != "parameters"
    }
