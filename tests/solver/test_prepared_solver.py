"""The prepared solver (issue 20, item 1): one :class:`~maples_drake.solver.al_ilqr.PreparedSolver`
reused step after step gives the answers of a fresh :func:`~maples_drake.solver.al_ilqr.solve`
bit for bit, whatever it solved before (nothing of an earlier solve leaks into the next), warm or
cold, is Clarabel's answer on generated problems with linear constraints, and keeps the time
budget's guarantee (every solve gets its own budget, and runs out of it feasibly).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.solver import al_ilqr
from maples_drake.solver.al_ilqr import PreparedSolver, ProblemBatch, SolverOptions, SolverStatus
from maples_drake.solver.drake_ocp import solve_with
from maples_drake.solver.examples import example_problem
from maples_drake.solver.ocp import Problem, state_constraints
from maples_drake.solver.warm_start import WarmStartShift

from .test_al_ilqr_linear import assert_kkt_point, linear_problems
from .test_al_ilqr_properties import PROPERTY, as_warm_start, problems, with_new_reference

FIELDS = ("x", "u", "value_gradient", "value_hessian", "state_multipliers", "speed_multipliers")
FIELDS += ("cost", "max_violation", "status", "outer_iterations", "inner_iterations", "penalty")


def prepared_for(problem: Problem, options: SolverOptions | None = None) -> PreparedSolver:
    return PreparedSolver(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        constraints=problem.constraints,
        options=options,
    )


def assert_same(a: al_ilqr.BatchSolution, b: al_ilqr.BatchSolution) -> None:
    """Every reported field equal bit for bit (NaN where NaN)."""
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@settings(PROPERTY, max_examples=100)
@given(st.data())
def test_a_reused_prepared_solver_answers_as_a_fresh_solve_bit_for_bit(data) -> None:
    """The solver first solves another problem of the shape (another reference, warm), then the
    drawn one cold and warm-started from that earlier answer: each equal to ``solve_batch``."""
    problem = data.draw(problems())
    other = with_new_reference(problem, data.draw(st.integers(0, 2**31)))
    solver = prepared_for(problem)
    solver.set_problems(ProblemBatch.from_problems([other]))
    solver.set_cold()
    earlier = solver.solve()
    solver.set_warm_start(earlier.as_warm_start())
    solver.solve()  # arrays used by a warm solve of another problem

    batch = ProblemBatch.from_problems([problem])
    solver.set_problems(batch)
    solver.set_cold()
    assert_same(solver.solve(), al_ilqr.solve_batch(batch))

    warm = as_warm_start(earlier[0], problem.dt, penalty=1e5)
    warm = dataclasses.replace(
        warm,
        x=warm.x[None],
        state_multipliers=warm.state_multipliers[None],
        speed_multipliers=warm.speed_multipliers[None],
        penalty=np.atleast_1d(warm.penalty),
    )
    solver.set_warm_start(warm)
    assert_same(solver.solve(), al_ilqr.solve_batch(batch, warm_start=warm))


@settings(PROPERTY, max_examples=60)
@given(linear_problems(max_horizon=15), st.data())
def test_a_reused_prepared_solver_gives_clarabels_answer(problem, data) -> None:
    """Linear constraints (a strictly convex QP): the reused solver's converged answer is
    Clarabel's, to the tolerance of ``test_al_ilqr_linear``'s comparison."""
    solver = prepared_for(problem)
    other = with_new_reference(problem, data.draw(st.integers(0, 2**31)))
    solver.set_problems(ProblemBatch.from_problems([other]))
    solver.set_cold()
    solver.solve()
    solver.set_problems(ProblemBatch.from_problems([problem]))
    solver.set_cold()
    solution = solver.solve()[0]
    assert_kkt_point(problem, solution)  # the residuals computed from the problem data
    expected = solve_with(problem, "clarabel")
    # Clarabel stops short on some of these QPs (InsufficientProgress; u of several m/s without
    # a box); the KKT point above is the unique minimiser, so Clarabel's answer can only cost
    # as much or more, and where Clarabel converges it is the same answer.
    if expected.success:
        assert solution.cost <= expected.cost + 1e-7 * (1.0 + abs(expected.cost))
        scale = 1.0 + np.abs(expected.u).max()
        np.testing.assert_allclose(solution.u, expected.u, rtol=0, atol=1e-5 * scale)
        np.testing.assert_allclose(solution.x, expected.x, rtol=0, atol=1e-7)


def test_every_solve_gets_its_own_time_budget_and_ends_feasible() -> None:
    """A budget far below one solve ends ``deadline`` with the planes and the box met; the next
    solve of the same solver, given a budget it can meet, converges (the clock restarts per
    solve), and equals a fresh solve without budget."""
    problem = example_problem("plane", 50)
    problem = dataclasses.replace(
        problem, constraints=dataclasses.replace(problem.constraints, u_max=0.25)
    )
    tight = prepared_for(problem, SolverOptions(time_budget_ms=1e-4))
    tight.set_problems(ProblemBatch.from_problems([problem]))
    tight.set_cold()
    for _ in range(3):
        solution = tight.solve()[0]
        assert solution.status == SolverStatus.DEADLINE
        c = problem.constraints
        assert state_constraints(c, solution.x[1:]).max() <= 1e-9
        assert np.abs(solution.u).max() <= c.u_max + 1e-12
    generous = prepared_for(problem, SolverOptions(time_budget_ms=1e4))
    generous.set_problems(ProblemBatch.from_problems([problem]))
    generous.set_cold()
    for _ in range(3):
        solution = generous.solve()
        assert solution.status[0] == SolverStatus.CONVERGED
        fresh = al_ilqr.solve_batch(ProblemBatch.from_problems([problem]))
        for name in ("x", "u", "value_gradient", "value_hessian", "state_multipliers"):
            np.testing.assert_array_equal(getattr(solution, name), getattr(fresh, name))


def test_the_shift_into_the_solver_is_the_warm_start_bit_for_bit() -> None:
    """``WarmStartShift.into`` writes what ``set_warm_start(shift(solution))`` writes, one knot
    (period = dt) and interpolated (period = dt / 10), with and without a speed box."""
    for u_max in (None, 0.25):
        problem = example_problem("ellipsoid")
        problem = dataclasses.replace(
            problem, constraints=dataclasses.replace(problem.constraints, u_max=u_max)
        )
        solution = al_ilqr.solve_batch(ProblemBatch.from_problems([problem]))
        for period in (problem.dt, problem.dt / 10):
            shift = WarmStartShift(horizon=problem.horizon, dt=problem.dt, period=period)
            a, b = prepared_for(problem), prepared_for(problem)
            a.set_warm_start(shift(solution))
            shift.into(solution, b)
            for name in ("z", "lam_s", "lam_u", "penalty"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
