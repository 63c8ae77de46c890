"""The solver's time budget (issue 15 item 3): with a budget too small to converge the answer is
``deadline`` and feasible for the planes and the speed box (checked here from the problem data),
with a generous budget it is the unbudgeted answer bit for bit, and the MPC block sends the
deadline's command, counts and logs the steps; a scenario's ``mpc.time_budget_ms``."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import build_diagram, simulate
from maples_drake.assembly.scenario import validate_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.solver import al_ilqr
from maples_drake.solver.al_ilqr import ProblemBatch, SolverOptions, SolverStatus, solve_batch
from maples_drake.solver.examples import example_problem
from maples_drake.systems.controllers.mpc import AlIlqrMpc
from tests.solver.test_al_ilqr_properties import problems

TINY = SolverOptions(time_budget_ms=1e-6)  # spent before the first iteration
GENEROUS = SolverOptions(time_budget_ms=1e6)
FIELDS = (
    "x",
    "u",
    "value_gradient",
    "value_hessian",
    "state_multipliers",
    "speed_multipliers",
    "cost",
    "max_violation",
    "status",
    "outer_iterations",
    "inner_iterations",
    "penalty",
)
TOLERANCE = 1e-12  # rounding of the rollout x_{j+1} = x_j + dt u_j


def feasible(problem, x: np.ndarray, u: np.ndarray) -> None:
    """The planes at knots 1..N, the speed box on every control and the dynamics, from the
    problem's own data."""
    c = problem.constraints
    np.testing.assert_allclose(x[0], problem.x0, rtol=0, atol=0)
    np.testing.assert_allclose(x[1:] - x[:-1], problem.dt * u, atol=TOLERANCE)
    if c.has_speed_box:
        assert np.abs(u).max() <= c.u_max + TOLERANCE
    if c.num_planes:
        clearance = x[1:] @ c.plane_normals.T - c.plane_offsets  # (N, K), ≥ 0 when feasible
        assert clearance.min() >= -TOLERANCE, clearance.min()


def solve(problem, options, warm=None):
    return solve_batch(ProblemBatch.from_problems([problem]), options, warm)


@settings(max_examples=150, deadline=None)
@given(problem=problems())
def test_a_budget_too_small_to_converge_gives_a_feasible_deadline_answer(problem):
    answer = solve(problem, TINY)
    assert answer.status[0] == SolverStatus.DEADLINE
    feasible(problem, answer.x[0], answer.u[0])
    assert np.all(np.isfinite(answer.value_gradient)) and np.all(answer.state_multipliers >= 0)


@settings(max_examples=150, deadline=None)
@given(problem=problems(), seed=st.integers(0, 2**31 - 1), reach=st.floats(0.0, 0.3))
def test_a_deadline_makes_any_iterate_feasible(problem, seed, reach):
    """The iterate the budget ends on can be anything: a warm start of states scattered up to
    ``reach`` (m) about ``x0``, through planes and beyond the box, is what a budget spent before
    the first iteration returns, made feasible (the alternating projections, and where they
    end short in a corner of planes and the box, the controls shortened)."""
    rng = np.random.default_rng(seed)
    N, S = len(problem.u_ref), problem.constraints.num_planes + problem.constraints.num_ellipsoids
    guess = al_ilqr.WarmStart(
        x=(problem.x0 + rng.uniform(-reach, reach, (N, 3)))[None],
        state_multipliers=np.zeros((1, N, S)),
        speed_multipliers=np.zeros((1, N, 6)),
    )
    answer = solve(problem, TINY, guess)
    assert answer.status[0] == SolverStatus.DEADLINE
    feasible(problem, answer.x[0], answer.u[0])


@settings(max_examples=100, deadline=None)
@given(problem=problems(), budget=st.floats(1e-4, 0.3))
def test_a_budget_gives_a_feasible_deadline_answer_or_the_unbudgeted_one(problem, budget):
    """Whatever the budget: either it ran out (then the answer is feasible for the planes and
    the box) or it did not, and the answer is the one without a budget, bit for bit."""
    answer = solve(problem, SolverOptions(time_budget_ms=budget))
    if answer.status[0] == SolverStatus.DEADLINE:
        feasible(problem, answer.x[0], answer.u[0])
        return
    unbudgeted = solve(problem, SolverOptions())
    for name in FIELDS:
        assert np.array_equal(getattr(answer, name), getattr(unbudgeted, name)), name


@settings(max_examples=100, deadline=None)
@given(problem=problems())
def test_a_generous_budget_changes_nothing_bit_for_bit(problem):
    cold = solve(problem, SolverOptions())
    budgeted = solve(problem, GENEROUS)
    warm = solve(problem, GENEROUS, cold.shifted(problem.dt))
    warm_unbudgeted = solve(problem, SolverOptions(), cold.shifted(problem.dt))
    for name in FIELDS:
        assert np.array_equal(getattr(budgeted, name), getattr(cold, name)), name
        assert np.array_equal(getattr(warm, name), getattr(warm_unbudgeted, name)), name


@pytest.mark.parametrize("name", ["plane", "speed_box", "ellipsoid", "unconstrained"])
def test_the_examples_under_both_budgets(name):
    problem = example_problem(name)
    assert al_ilqr.solve(problem, GENEROUS).status == SolverStatus.CONVERGED
    tight = al_ilqr.solve(problem, TINY)
    assert tight.status == SolverStatus.DEADLINE and tight.outer_iterations == 0
    feasible(problem, tight.x, tight.u)


def test_the_budget_must_be_positive():
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="time_budget_ms"):
            SolverOptions(time_budget_ms=bad)


# ---------------------------------------------------------------------------------------------
# The MPC block and the scenario
# ---------------------------------------------------------------------------------------------


def test_the_mpc_sends_the_deadline_command_counts_and_logs_it(caplog):
    """A tight budget: the command is the deadline answer's u_0 (not a hold), feasible (the box,
    and the table at the next state); solver_status[6] counts the steps, the failures stay 0."""
    plane = example_problem("plane")  # the reference dips below the table; and a speed box
    problem = dataclasses.replace(
        plane, constraints=dataclasses.replace(plane.constraints, u_max=0.05)
    )
    dut = AlIlqrMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        options=TINY,
        period=problem.dt,
    )
    context = dut.CreateDefaultContext()
    terms = problem.stage_terms()
    for name, value in {
        "tool_position": problem.x0,
        "reference_positions": problem.x_ref,
        "reference_velocities": problem.u_ref,
        "weight": terms.weight,
        "nearest_goal": terms.goal,
        "nearest_goal_rotation": problem.goal_rotations[terms.goal_index],
    }.items():
        dut.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float).ravel())
    simulator = Simulator(dut, context)
    with caplog.at_level(logging.WARNING, logger="maples_drake.controllers"):
        for k in range(3):
            simulator.AdvanceTo((k + 0.5) * problem.dt)
            code, *_, failures, invalid, deadlines = dut.GetOutputPort("solver_status").Eval(
                context
            )
            assert (code, failures, invalid, deadlines) == (6, 0, 0, k + 1)
            u = dut.GetOutputPort("tool_velocity_command").Eval(context)
            assert np.abs(u).max() <= problem.constraints.u_max + TOLERANCE
            x1 = problem.x0 + problem.dt * u
            assert np.all(
                x1 @ problem.constraints.plane_normals.T
                >= problem.constraints.plane_offsets - TOLERANCE
            )
            assert np.abs(u).max() > 0.0  # not a hold
    assert sum("time budget" in r.getMessage() for r in caplog.records) == 1  # once, at the start


def test_a_scenario_budget_in_closed_loop_keeps_the_table_and_the_box():
    """The pick task with a budget no solve meets: every step is a deadline step, and the robot
    still never goes below the table nor the command beyond the box (the safety stage counts no
    correction of either), and the log shows the deadline count."""
    scenario = dataclasses.replace(Scenario(), duration=1.0)
    scenario.mpc.time_budget_ms = 1e-6
    validate_scenario(scenario)
    result = simulate(build_diagram(scenario, controller="mpc"))
    status = result.controller_logs["solver_status"]
    steps = len(result.log.t) - 1
    assert status[-1, 6] == steps and status[-1, 4] == 0  # every update, none a failure
    assert np.abs(result.log.command).max() <= scenario.constraints.u_max + TOLERANCE
    assert result.log.constraint_violation.max() <= 1e-6
    counts = result.safety_summary()
    assert counts["speed_limited"] == 0 and counts["plane_limited"] == 0


def test_the_scenario_field_is_checked():
    scenario = Scenario()
    scenario.mpc.time_budget_ms = 0.0
    with pytest.raises(InputError, match=r"mpc\.time_budget_ms.*positive or null"):
        validate_scenario(scenario)
    scenario.mpc.time_budget_ms = None
    validate_scenario(scenario)
    scenario.mpc.time_budget_ms = 0.5
    assert arguments.solver_options(scenario).time_budget_ms == 0.5
