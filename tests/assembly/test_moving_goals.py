"""Moving goals end to end: the metrics against the goal where it is at each step, the operator
who follows a moving block, and the conveyor scenario in closed loop (the metrics checked
against the closed-form goal path g(t) = g(0) + t·v, not against the code's own goal log)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.systems.framework import LeafSystem

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import (
    build_diagram,
    intended_goal_index,
    make_operator_trajectory,
    simulate,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.episode import EpisodeLog
from maples_drake.model.goals import goals_vector
from maples_drake.model.metrics import episode_metrics
from maples_drake.model.operators import carry_with_goal, synthetic_reach
from tests.support import position_in_scene

REPO = Path(__file__).resolve().parents[2]
CONVEYOR = REPO / "diagrams" / "conveyor.yaml"


@pytest.fixture(scope="module")
def conveyor():
    return load_scenario(CONVEYOR)


def closed_form_goals(scenario, t: np.ndarray) -> np.ndarray:
    """(T, G, 3) the conveyor's goals at times t, from the scenario's numbers."""
    p0 = np.array([g.position for g in scenario.goals])
    v = np.array([g.velocity for g in scenario.goals])
    return p0[None] + t[:, None, None] * v[None]


# ---------------------------------------------------------------------------------------------
# Metrics with a goal path
# ---------------------------------------------------------------------------------------------


def log_of(t, operator, robot, goals, **extra) -> EpisodeLog:
    steps = len(t)
    return EpisodeLog(
        t=t,
        operator=operator,
        reference=operator,
        robot=robot,
        command=np.gradient(robot, t, axis=0),
        weight=np.linspace(1.0, 0.0, steps),
        reference_velocity=np.gradient(operator, t, axis=0),
        goals=goals,
        dt=float(t[1] - t[0]),
        **extra,
    )


@settings(max_examples=30, deadline=None)
@given(
    goals=arrays(np.float64, (3, 3), elements=st.floats(-0.5, 0.5)),
    operator=arrays(np.float64, (40, 3), elements=st.floats(-0.5, 0.5)),
    robot=arrays(np.float64, (40, 3), elements=st.floats(-0.5, 0.5)),
)
def test_static_goals_as_a_goal_path_give_the_same_metrics(goals, operator, robot):
    t = 0.02 * np.arange(40)
    static = episode_metrics(log_of(t, operator, robot, goals))
    path = np.broadcast_to(goals, (40, 3, 3))
    valid = np.ones((40, 3), dtype=bool)
    as_path = episode_metrics(log_of(t, operator, robot, goals, goal_path=path, goal_valid=valid))
    assert as_path == static


def test_metrics_follow_the_moving_goal():
    dt, v = 0.02, np.array([0.0, 0.05, 0.0])
    t = dt * np.arange(200)  # 4 s
    p0 = np.array([[0.6, -0.3, 0.05], [0.6, -0.15, 0.05], [0.6, 0.0, 0.05]])
    path = p0[None] + t[:, None, None] * v  # (T, 3, 3)
    # The robot closes in on goal 1 as 0.05 m · e^(−t); the operator stays 2 cm above it.
    robot = path[:, 1] + 0.05 * np.exp(-t)[:, None] * np.array([1.0, 0.0, 0.0])
    operator = path[:, 1] + [0.0, 0.0, 0.02]
    metrics = episode_metrics(log_of(t, operator, robot, path[-1], goal_path=path))
    assert metrics["intended_goal"] == 1 and metrics["reached_goal"] == 1 and metrics["success"]
    assert metrics["final_goal_error_m"] == pytest.approx(0.05 * math.exp(-t[-1]), rel=1e-9)
    first = t[np.argmax(t >= math.log(5.0))]  # 0.05 e^(−t) ≤ 0.01 from t = ln 5 on
    assert metrics["time_to_goal_s"] == pytest.approx(first, abs=1e-12)
    # Judged against where the goal was at t = 0 it would have failed: the goal moved 0.2 m.
    assert episode_metrics(log_of(t, operator, robot, p0))["success"] is False


def test_masked_goals_are_neither_intended_nor_reached():
    t = 0.02 * np.arange(20)
    goals = np.array([[0.5, 0.0, 0.05], [0.5, 0.1, 0.05]])
    path = np.broadcast_to(goals, (20, 2, 3))
    valid = np.ones((20, 2), dtype=bool)
    valid[:, 0] = False  # goal 0 is not there ...
    at_goal_0 = np.tile(goals[0], (20, 1))  # ... where both operator and robot end
    metrics = episode_metrics(
        log_of(t, at_goal_0, at_goal_0, goals, goal_path=path, goal_valid=valid)
    )
    assert metrics["intended_goal"] == 1
    assert metrics["reached_goal"] is None and metrics["success"] is False
    assert metrics["final_goal_error_m"] == pytest.approx(0.1)


# ---------------------------------------------------------------------------------------------
# The operator who follows a moving block
# ---------------------------------------------------------------------------------------------


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_a_goal_at_rest_leaves_the_synthetic_reach_unchanged(seed):
    goal = np.array([0.5, 0.1, 0.05])
    reach = synthetic_reach([0.45, 0.0, 0.3], goal, seed=seed, lead_time=0.3, hold_time=1.0)
    carried = carry_with_goal(
        reach, lambda t: np.tile(goal, (len(t), 1)), lead_time=0.3, hold_time=1.0
    )
    np.testing.assert_array_equal(carried.positions, reach.positions)


def test_the_conveyor_operator_reaches_for_the_block_and_follows_it(conveyor):
    operator = make_operator_trajectory(conveyor)
    s = conveyor.operator.synthetic
    goal = closed_form_goals(conveyor, operator.t)[:, s.goal]  # (T, 3)
    resting = operator.t <= s.lead_time
    at_rest = operator.positions[resting] - operator.positions[0]  # the start plus tremor
    assert np.abs(at_rest).max() <= 0.005
    holding = operator.t >= operator.end_time - s.hold_time
    offset = operator.positions[holding] - goal[holding]  # stop offset plus ~1 mm tremor
    assert np.linalg.norm(offset, axis=1).max() <= s.stop_distance[1] + 0.005
    assert np.abs(offset - offset.mean(axis=0)).max() <= 0.005  # it moves with the block


# ---------------------------------------------------------------------------------------------
# The conveyor in closed loop
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["mpc", "policy"])
def test_conveyor_robot_reaches_and_stays_at_the_moving_block(conveyor, controller):
    log = simulate(build_diagram(conveyor, controller=controller)).log
    goals = closed_form_goals(conveyor, log.t)  # (T, G, 3), independent of the goal log
    np.testing.assert_allclose(log.goal_path, goals, atol=1e-12)
    intended = int(np.argmin(np.linalg.norm(goals[-1] - log.operator[-1], axis=1)))
    assert intended == conveyor.operator.synthetic.goal
    error = np.linalg.norm(log.robot - goals[:, intended], axis=1)  # (T,)
    last = log.t >= log.t[-1] - 2.0
    assert error[last].max() <= conveyor.success_radius, 1e3 * error[last].max()
    metrics = episode_metrics(log, success_radius=conveyor.success_radius)
    assert metrics["intended_goal"] == intended and metrics["success"] is True
    assert metrics["final_goal_error_m"] == pytest.approx(error[-1], rel=1e-12)
    inside = error <= conveyor.success_radius
    first = int(np.flatnonzero(~inside)[-1]) + 1
    assert metrics["time_to_goal_s"] == pytest.approx(log.t[first] - log.t[0], abs=1e-12)
    # The logged goal weight is eq. 2 of the logged reference and the goals at that step.
    distances = np.linalg.norm(log.reference[:, None] - goals, axis=2).min(axis=1)
    weights = conveyor.weights
    expected = 1.0 / (1.0 + np.exp(weights.beta - weights.alpha * distances))
    np.testing.assert_allclose(log.weight, expected, rtol=1e-10)


def test_meshcat_goal_spheres_move_with_the_goals(conveyor):
    from pydrake.geometry import Meshcat

    meshcat = Meshcat()
    scenario = dataclasses.replace(conveyor, duration=0.5)
    log = simulate(build_diagram(scenario, controller="teleop", meshcat=meshcat)).log
    goals = closed_form_goals(conveyor, log.t[-1:])[0]
    for j, goal in enumerate(goals):
        np.testing.assert_allclose(position_in_scene(meshcat, f"/maples/goals/{j}"), goal)


# ---------------------------------------------------------------------------------------------
# A goal source of the user's own (a perception system) on the goals port
# ---------------------------------------------------------------------------------------------


class AppearingGoal(LeafSystem):
    """Two goal slots, as a perception system might report them: slot 0 is seen only from
    ``appear`` seconds on, slot 1 (far away) all the time."""

    def __init__(self, slot0, slot1, appear):
        super().__init__()
        self._slots, self._appear = np.array([slot0, slot1], dtype=float), appear
        self.DeclareVectorOutputPort("goals", 14, self._calc, {self.time_ticket()})

    def _calc(self, context, output):
        seen = [context.get_time() >= self._appear, True]
        output.set_value(goals_vector(self._slots, valid=seen))


def test_a_users_goal_source_feeds_the_goal_weight():
    scenario = load_scenario(REPO / "diagrams" / "pick_four_blocks.yaml")
    target = arguments.goal_positions(scenario)[
        intended_goal_index(scenario)
    ]  # where the operator goes
    far = np.array([0.3, 0.4, 0.3])
    source = AppearingGoal(target, far, appear=1.0)
    log = simulate(build_diagram(scenario, controller="mpc", goal_source=source)).log
    np.testing.assert_array_equal(log.goal_valid[:, 0], log.t >= 1.0)
    assert log.goal_valid[:, 1].all()
    # Before the target is seen the weight is eq. 2 against the far goal alone.
    before = log.t < 1.0
    distance = np.linalg.norm(log.reference[before] - far, axis=1)
    w = scenario.weights
    expected = 1.0 / (1.0 + np.exp(w.beta - w.alpha * distance))
    np.testing.assert_allclose(log.weight[before], expected, rtol=1e-10)
    assert np.linalg.norm(log.robot[-1] - target) <= scenario.success_radius
    assert episode_metrics(log)["intended_goal"] == 0
