"""WarmStartShift: the previous MPC solution advanced by one control period, against a direct
evaluation of the point-mass trajectory and ``np.interp`` of the multipliers, and against
``BatchSolution.shifted`` when the period is one knot."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from maples_drake.solver import al_ilqr
from maples_drake.solver.examples import example_problem
from maples_drake.solver.warm_start import WarmStartShift


def random_solution(rng, B, N, S, dt):
    """Random controls, the states they give from a random x0, non-negative multipliers."""
    u = rng.normal(scale=0.3, size=(B, N, 3))
    x0 = rng.normal(size=(B, 1, 3))
    x = np.concatenate([x0, x0 + np.cumsum(u * dt, axis=1)], axis=1)
    lam_s = np.abs(rng.normal(size=(B, N + 1, S)))
    lam_s[:, 0] = 0.0
    lam_u = np.abs(rng.normal(size=(B, N, 6)))
    return x, u, lam_s, lam_u


def as_solution(x, u, lam_s, lam_u, K=0):
    B = len(x)
    zeros = np.zeros(B)
    return al_ilqr.BatchSolution(
        x=x,
        u=u,
        value_gradient=np.zeros_like(x),
        state_multipliers=lam_s,
        speed_multipliers=lam_u,
        penalty=zeros,
        cost=zeros,
        max_violation=zeros,
        status=np.array(["converged"] * B),
        outer_iterations=zeros.astype(int),
        inner_iterations=zeros.astype(int),
        solve_ms=0.0,
        num_planes=K,
        value_hessian=np.zeros((*x.shape, 3)),
    )


def trajectory_at(x, u, dt, s):
    """Independent: the point mass of the solution at time s (scalar) after its knot 0, walking
    the intervals one by one (past the horizon: the last control held)."""
    N = u.shape[0]
    position, t = x[0].copy(), 0.0
    for k in range(N):
        step = min(dt, s - t) if k < N - 1 else s - t
        if step <= 0.0:
            break
        position = position + step * u[k]
        t += step
    return position


@given(
    N=st.integers(1, 25),
    dt=st.floats(0.005, 0.1),
    ratio=st.floats(0.01, 3.0),
    S=st.integers(0, 3),
    seed=st.integers(0, 2**32 - 1),
)
def test_the_warm_start_is_the_previous_plan_one_period_later(N, dt, ratio, S, seed):
    """States: the previous point-mass trajectory at τ + i δt (extrapolated at the last control
    past the horizon); multipliers: linear interpolation between knots (intervals), the last held
    (numpy's interp, which holds the ends)."""
    rng = np.random.default_rng(seed)
    period = ratio * dt
    x, u, lam_s, lam_u = random_solution(rng, 2, N, S, dt)
    dut = WarmStartShift(horizon=N, dt=dt, period=period)
    warm = dut(as_solution(x, u, lam_s, lam_u))
    times = period + dt * np.arange(1, N + 1)  # new knots 1..N
    starts = period + dt * np.arange(N)  # new intervals 0..N-1
    for b in range(2):
        expected = np.array([trajectory_at(x[b], u[b], dt, s) for s in times])
        np.testing.assert_allclose(warm.x[b], expected, rtol=1e-12, atol=1e-12)
        for c in range(S):
            knots = np.interp(times / dt, np.arange(N + 1), lam_s[b, :, c])
            np.testing.assert_allclose(warm.state_multipliers[b, :, c], knots, atol=1e-12)
        for c in range(6):
            intervals = np.interp(starts / dt, np.arange(N), lam_u[b, :, c])
            np.testing.assert_allclose(warm.speed_multipliers[b, :, c], intervals, atol=1e-12)
    assert warm.penalty is None  # the penalty restarts at penalty_initial


def test_one_knot_is_the_solvers_own_shift_bit_for_bit():
    """At 50 Hz (period = δt) the MPC's warm start is BatchSolution.shifted itself, so 50 Hz
    results do not change; an interpolating shift a hair longer than δt lands on it to rounding."""
    problem = example_problem("plane", 20, True)
    solution = al_ilqr.solve_batch(al_ilqr.ProblemBatch.from_problems([problem]))
    expected = solution.shifted(problem.dt)
    same = WarmStartShift(horizon=20, dt=problem.dt, period=problem.dt)(solution)
    assert same.x.tobytes() == expected.x.tobytes()
    assert same.state_multipliers.tobytes() == expected.state_multipliers.tobytes()
    assert same.speed_multipliers.tobytes() == expected.speed_multipliers.tobytes()
    near = WarmStartShift(horizon=20, dt=problem.dt, period=problem.dt * (1 + 1e-12))(solution)
    np.testing.assert_allclose(near.x, expected.x, atol=1e-12)
    np.testing.assert_allclose(near.state_multipliers, expected.state_multipliers, atol=1e-9)
    np.testing.assert_allclose(near.speed_multipliers, expected.speed_multipliers, atol=1e-9)


def test_a_tenth_of_a_knot_warm_start_is_closer_to_the_next_solution():
    """The point of shifting by the period: at 500 Hz the problem 2 ms later is solved from a
    guess nearer its answer than the one-knot shift (which is 18 ms too far ahead)."""
    dt, period = 0.02, 0.002
    problem = example_problem("plane", 50, True)
    first = al_ilqr.solve_batch(al_ilqr.ProblemBatch.from_problems([problem]))
    # The same operator 2 ms later: the robot has moved along the plan, the reference too.
    later = WarmStartShift(horizon=50, dt=dt, period=period)(first)
    one_knot = first.shifted(dt)
    x_ref = np.array(problem.x_ref)
    times = period + dt * np.arange(51)
    moved_ref = np.stack([np.interp(times / dt, np.arange(51), x_ref[:, k]) for k in range(3)], 1)
    moved = dataclasses.replace(
        problem,
        x0=first.x[0, 0] + period * first.u[0, 0],
        x_ref=moved_ref,
        u_ref=np.diff(moved_ref, axis=0) / dt,
    )
    answer = al_ilqr.solve_batch(al_ilqr.ProblemBatch.from_problems([moved]))
    assert answer.status[0] == "converged"
    error = np.abs(later.x - answer.x[:, 1:]).max()
    error_one_knot = np.abs(one_knot.x - answer.x[:, 1:]).max()
    assert error < 0.2 * error_one_knot, (error, error_one_knot)


def test_bad_arguments():
    for kwargs in (
        dict(horizon=0, dt=0.02, period=0.002),
        dict(horizon=5, dt=0.0, period=0.002),
        dict(horizon=5, dt=0.02, period=-1.0),
        dict(horizon=5, dt=0.02, period=float("nan")),
    ):
        with pytest.raises(ValueError):
            WarmStartShift(**kwargs)
