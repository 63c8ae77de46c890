"""The 4-D solve (issue 14 item 2): the yaw half of the problem (:mod:`maples_drake.solver.ocp_yaw`) and
its solver (:mod:`maples_drake.solver.yaw_lq`) against independent answers.

- The joint 4-D problem, written as *one* Drake program in 4-D variables
  (:mod:`maples_drake.solver.drake_ocp_yaw`) and solved by Clarabel, equals the pair (AL-iLQR's position
  solution, the yaw solver's solution): states, controls, cost, costate and multipliers. That is
  the proof, problem by problem over generated problems, that solving the yaw apart is solving
  the joint problem.
- The yaw solver against the position solver (an independent algorithm: block-tridiagonal Newton
  in the states, augmented Lagrangian, projection) on three copies of the yaw problem, which is a
  3-D problem of the position's form: the same ψ*, ω*, V_ψ, V_ψψ (its reporting-penalty
  convention included) and multipliers.
- Costate and V_ψψ by finite differences of Clarabel's optimal cost; ``argmin H = (u*_0, ω*_0)``
  for the 4-D Hamiltonian with the solver's and with Clarabel's costate.
- Branch fixing: the reference moves by whole turns, γ is the grasp yaw nearest the current yaw
  (against a brute-force search), and ``(ψ − γ)² = (ψ ⊖ ψ_g)²`` within half a sector.
- Warm starts, invalid input, the iteration bound, and position solves bit for bit unchanged.
"""

from __future__ import annotations

import functools
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from maples_drake.base.yaw import grasp_yaw_error
from maples_drake.solver import al_ilqr, ocp
from maples_drake.solver.drake_ocp_yaw import PoseReferenceSolution, solve_pose_with
from maples_drake.solver.examples import example_problem
from maples_drake.solver.ocp import Constraints, Problem
from maples_drake.solver.ocp_yaw import (
    YawProblem,
    YawWeights,
    fix_branches,
    yaw_hamiltonian,
    yaw_problem,
)
from maples_drake.solver.yaw_lq import (
    YawBatch,
    YawWarmStart,
    max_iterations,
    solve_pose,
    solve_yaw,
    solve_yaw_batch,
)

PROPERTY = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
HOME = np.array([0.45, 0.0, 0.2])
seeds = st.integers(0, 2**32 - 1)

# ---------------------------------------------------------------------------------------------
# Problems
# ---------------------------------------------------------------------------------------------


def position_problem(rng: np.random.Generator, N: int, dt: float, table: bool, u_max) -> Problem:
    """A random position problem: a constant-acceleration reference near the home pose, 1-3 goals
    near it (random goal frames), diagonal weights, maybe the table plane and a speed box."""
    x0 = HOME + rng.uniform(-0.05, 0.05, 3)
    t = dt * np.arange(N + 1)[:, None]
    v, a = rng.uniform(-0.4, 0.4, 3), rng.uniform(-1.0, 1.0, 3)
    x_ref = x0 + rng.uniform(-0.03, 0.03, 3) + v * t + 0.5 * a * t**2
    G = int(rng.integers(1, 4))
    goals = x_ref[rng.integers(0, N + 1, G)] + rng.uniform(-0.06, 0.06, (G, 3))
    angles = rng.uniform(-math.pi, math.pi, G)
    rotations = np.array(
        [[[math.cos(c), math.sin(c), 0], [-math.sin(c), math.cos(c), 0], [0, 0, 1]] for c in angles]
    )
    constraints = Constraints(u_max=u_max)
    if table:
        offset = min(float(x_ref[:, 2].mean()), float(x0[2]) - 1e-3)
        constraints = replace(
            constraints, plane_normals=np.array([[0.0, 0.0, 1.0]]), plane_offsets=np.array([offset])
        )
    return Problem(
        dt=dt,
        x0=x0,
        x_ref=x_ref,
        u_ref=v + a * t[:-1],
        goal_positions=goals,
        goal_rotations=rotations,
        Q=np.diag(rng.uniform(50.0, 150.0, 3)),
        R=np.diag(rng.uniform(0.5, 2.0, 3)),
        P=np.diag(rng.uniform(100.0, 300.0, 3)),
        constraints=constraints,
    )


def yaw_half(rng: np.random.Generator, problem: Problem, omega_max) -> YawProblem:
    """A random yaw half for ``problem``: the measured yaw anywhere in (−π, π], an operator
    reference several turns away (unwrapped) turning at up to 4 rad/s, per knot a grasp yaw and
    symmetry (1-6) as the nearest goal would give them, random weights."""
    N, dt = problem.horizon, problem.dt
    terms = problem.stage_terms()
    t = dt * np.arange(N + 1)
    rate, turn = rng.uniform(-4.0, 4.0), rng.uniform(-8.0, 8.0)
    psi_ref = rng.uniform(-math.pi, math.pi) + 2 * math.pi * rng.integers(-3, 4) + rate * t
    psi_ref = psi_ref + 0.5 * turn * t**2
    goal_yaws = rng.uniform(-math.pi, math.pi, len(problem.goal_positions))
    symmetries = rng.integers(1, 7, len(problem.goal_positions)).astype(float)
    return yaw_problem(
        dt=dt,
        psi0=rng.uniform(-math.pi, math.pi),
        psi_ref=psi_ref,
        omega_ref=rate + turn * t[:-1],
        weight=terms.weight,
        grasp_yaw=goal_yaws[terms.goal_index],
        symmetry=symmetries[terms.goal_index],
        weights=YawWeights(
            q=rng.uniform(0.2, 3.0),
            p=rng.uniform(0.5, 5.0),
            r=rng.uniform(0.003, 0.05),
            omega_max=omega_max,
        ),
    )


@st.composite
def pose_problems(draw, horizon: int | None = None) -> tuple[Problem, YawProblem]:
    N = horizon or draw(st.integers(1, 30))
    dt = draw(st.sampled_from([0.01, 0.02, 0.05]))
    table = draw(st.booleans())
    u_max = draw(st.one_of(st.none(), st.floats(0.15, 1.0)))
    omega_max = draw(st.one_of(st.none(), st.floats(0.3, 3.0)))
    return pose_case(N, dt, table, u_max, omega_max, draw(seeds))


def pose_case(N, dt, table, u_max, omega_max, seed) -> tuple[Problem, YawProblem]:
    """The pair :func:`pose_problems` draws, from its drawn structure and seed."""
    rng = np.random.default_rng(seed)
    problem = position_problem(rng, N, dt, table, u_max)
    return problem, yaw_half(rng, problem, omega_max)


@functools.cache
def fixed_pose_problem(omega_max: float | None = 1.0, N: int = 20, seed: int = 7):
    """One 4-D problem whose yaw-rate box binds on part of the horizon (for ω_max = 1)."""
    rng = np.random.default_rng(seed)
    problem = position_problem(rng, N, 0.02, True, 0.5)
    yaw = yaw_half(rng, problem, omega_max)
    yaw = replace(yaw, psi0=yaw.psi_ref[0] - 0.6, omega_ref=np.full(N, 1.5))
    return problem, yaw


def joint_cost(problem: Problem, yaw: YawProblem, X0: np.ndarray) -> float:
    """Clarabel's optimal cost of the joint 4-D program from the start ``X0 = (x0, ψ0)`` (the
    branches and the weights held)."""
    moved = problem.with_x0(X0[:3])
    result = solve_pose_with(moved, yaw.with_psi0(X0[3]), "clarabel", tight=True)
    assert result.success
    return result.cost


def pose_hamiltonian(problem: Problem, yaw: YawProblem, costate, speed, rate):
    """``(u, ω) ↦ H(x_0, ψ_0, u, ω)``: the position's Hamiltonian plus the yaw's."""
    terms = problem.stage_terms()
    w = yaw.weights

    def H(control: np.ndarray) -> float:
        position = ocp.hamiltonian(
            control[:3],
            x=problem.x0,
            x_ref=problem.x_ref[0],
            u_ref=problem.u_ref[0],
            weight=terms.weight[0],
            goal=terms.goal[0],
            goal_metric=terms.goal_metric[0],
            value_gradient_next=costate[1, :3],
            speed_multipliers=speed[0],
            state_constraint_term=0.0,
            Q=problem.Q,
            R=problem.R,
            dt=problem.dt,
            u_max=problem.constraints.u_max,
        )
        turning = yaw_hamiltonian(
            control[3],
            psi=yaw.psi0,
            psi_ref=yaw.psi_ref[0],
            omega_ref=yaw.omega_ref[0],
            weight=yaw.weight[0],
            goal=yaw.goal[0],
            value_gradient_next=costate[1, 3],
            rate_multipliers=rate[0],
            q=w.q,
            p=w.p,
            r=w.r,
            dt=yaw.dt,
            omega_max=w.omega_max,
        )
        return float(position + turning)

    return H


def newton_minimiser(H, start: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """One Newton step with central-difference gradient and Hessian: exact for a quadratic."""
    eye = h * np.eye(len(start))
    gradient = np.array([(H(start + e) - H(start - e)) / (2 * h) for e in eye])
    hessian = np.array(
        [
            [(H(start + a + b) - H(start + a - b) - H(start - a + b) + H(start - a - b)) / (4 * h * h)
             for b in eye]
            for a in eye
        ]
    )  # fmt: skip
    return start - np.linalg.solve(hessian, gradient)


# ---------------------------------------------------------------------------------------------
# 1. The branch fixing
# ---------------------------------------------------------------------------------------------


@PROPERTY
@given(
    psi0=st.floats(-math.pi, math.pi),
    psi_ref0=st.floats(-40.0, 40.0),
    grasp=st.floats(-10.0, 10.0),
    n=st.integers(1, 8),
)
def test_branches_are_whole_turns_and_the_nearest_grasp_yaw(psi0, psi_ref0, grasp, n) -> None:
    psi_ref = psi_ref0 + np.array([0.0, 0.3, -2.0])
    shifted, goal = fix_branches(psi0, psi_ref, np.full(3, grasp), np.full(3, float(n)))
    turns = (shifted - psi_ref) / (2 * math.pi)
    assert np.allclose(turns, np.round(turns[0]), rtol=0, atol=1e-9)  # one whole number of turns
    assert abs(shifted[0] - psi0) <= math.pi + 1e-9
    candidates = grasp + 2 * math.pi * np.arange(-20 * n, 20 * n + 1) / n  # brute force
    nearest = candidates[np.argmin(np.abs(candidates - psi0))]
    assert np.allclose(goal, nearest, rtol=0, atol=1e-9) or math.isclose(
        abs(nearest - psi0), math.pi / n, abs_tol=1e-9
    )  # (a tie halfway between two grasp yaws may go either way)
    assert np.all(np.abs(goal - psi0) <= math.pi / n + 1e-9)


@PROPERTY
@given(
    psi0=st.floats(-math.pi, math.pi),
    grasp=st.floats(-4.0, 4.0),
    n=st.integers(1, 8),
    fraction=st.floats(-0.999, 0.999),
)
def test_the_fixed_branch_is_the_wrapped_term_within_half_a_sector(
    psi0, grasp, n, fraction
) -> None:
    # Anywhere within π/n of γ, (ψ − γ)² equals (ψ ⊖ ψ_g)² of the n-fold wrapped difference.
    _, goal = fix_branches(psi0, np.zeros(1), np.full(1, grasp), np.full(1, float(n)))
    psi = goal[0] + fraction * math.pi / n
    assert math.isclose(
        (psi - goal[0]) ** 2, grasp_yaw_error(psi, grasp, n) ** 2, rel_tol=1e-9, abs_tol=1e-12
    )


# ---------------------------------------------------------------------------------------------
# 2. The 4-D solve is the joint problem's solution
# ---------------------------------------------------------------------------------------------


def assert_matches_joint_program(dut, expected: PoseReferenceSolution) -> None:
    assert expected.success, expected.solution_result
    assert dut.converged, dut.status
    scale = 1.0 + np.abs(expected.value_gradient).max()
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-7)
    np.testing.assert_allclose(dut.u, expected.u, rtol=0, atol=1e-5)
    np.testing.assert_allclose(dut.cost, expected.cost, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(dut.value_gradient, expected.value_gradient, atol=1e-5 * scale)
    np.testing.assert_allclose(dut.yaw.rate_multipliers, expected.rate_multipliers, atol=1e-5)
    np.testing.assert_allclose(
        dut.position.speed_multipliers, expected.speed_multipliers, atol=1e-5
    )


@PROPERTY
@given(pose_problems())
def test_the_4d_solve_equals_the_joint_program_in_clarabel(case) -> None:
    problem, yaw = case
    dut = solve_pose(problem, yaw)
    assert_matches_joint_program(dut, solve_pose_with(problem, yaw, "clarabel", tight=True))


@pytest.mark.parametrize("horizon", [20, 50])
def test_the_4d_solve_with_the_rate_box_active_equals_clarabel(horizon: int) -> None:
    problem, yaw = fixed_pose_problem(1.0, horizon)
    dut = solve_pose(problem, yaw)
    assert np.count_nonzero(dut.yaw.rate_multipliers) >= 3  # the box binds
    assert_matches_joint_program(dut, solve_pose_with(problem, yaw, "clarabel", tight=True))


def three_copies(yaw: YawProblem) -> Problem:
    """The yaw problem as a 3-D problem of the position's form: each axis a copy of it (``Q = qI``,
    ``P = pI``, ``R = rI``, the goal ``γ (1, 1, 1)`` per knot through eq. 2's weight)."""
    ones = np.ones(3)
    w = yaw.weights
    return Problem(
        dt=yaw.dt,
        x0=yaw.psi0 * ones,
        x_ref=yaw.psi_ref[:, None] * ones,
        u_ref=yaw.omega_ref[:, None] * ones,
        goal_positions=np.zeros((1, 3)),
        goal_rotations=np.eye(3)[None],
        Q=w.q * np.eye(3),
        R=w.r * np.eye(3),
        P=w.p * np.eye(3),
        constraints=Constraints(u_max=w.omega_max),
    )


def three_copies_batch(yaw: YawProblem) -> al_ilqr.ProblemBatch:
    """:func:`three_copies` as a batch of one for :func:`maples_drake.solver.al_ilqr.solve_batch`, with
    eq. 2's weight and the goal per knot of the yaw problem."""
    copies = three_copies(yaw)
    return al_ilqr.ProblemBatch(
        dt=copies.dt,
        x0=copies.x0[None],
        x_ref=copies.x_ref[None],
        u_ref=copies.u_ref[None],
        weight=yaw.weight[None],
        goal=(yaw.goal[:, None] * np.ones(3))[None],
        goal_metric=(yaw.weights.p * np.eye(3))[None, None].repeat(yaw.horizon + 1, 1),
        Q=copies.Q,
        R=copies.R,
        constraints=copies.constraints,
    )


@PROPERTY
@given(pose_problems())
# R ≈ 0.0037, the box binding on 15 of 18 stages: the augmented Lagrangian alone ended
# not_feasible here; the active-set fallback finds the yaw solver's (and Clarabel's) answer.
@example(pose_case(18, 0.05, False, None, 1.0, 21))
def test_the_yaw_solver_equals_the_position_solver_on_three_copies(case) -> None:
    _, yaw = case
    batch = three_copies_batch(yaw)
    expected = al_ilqr.solve_batch(batch)[0]
    assert expected.converged, expected.status
    dut = solve_yaw(yaw)
    assert dut.converged, dut.status
    for axis in range(3):
        np.testing.assert_allclose(dut.psi, expected.x[:, axis], rtol=0, atol=1e-9)
        np.testing.assert_allclose(dut.omega, expected.u[:, axis], rtol=0, atol=1e-7)
        scale = 1.0 + np.abs(expected.value_gradient).max()
        np.testing.assert_allclose(
            dut.value_gradient, expected.value_gradient[:, axis], rtol=0, atol=1e-7 * scale
        )
        np.testing.assert_allclose(
            dut.value_hessian, expected.value_hessian[:, axis, axis], rtol=1e-7, atol=1e-9
        )
        if yaw.weights.omega_max is not None:
            lam = expected.speed_multipliers[:, [axis, 3 + axis]]
            np.testing.assert_allclose(dut.rate_multipliers, lam, rtol=0, atol=1e-7)
    np.testing.assert_allclose(3 * dut.cost, expected.cost, rtol=1e-9, atol=1e-9)


def test_position_solves_are_unchanged_bit_for_bit() -> None:
    problem, yaw = fixed_pose_problem()
    alone = al_ilqr.solve(problem)
    dut = solve_pose(problem, yaw).position
    for name in ("x", "u", "value_gradient", "value_hessian", "speed_multipliers"):
        assert np.array_equal(getattr(dut, name), getattr(alone, name)), name
    assert dut.cost == alone.cost and dut.status == alone.status


# ---------------------------------------------------------------------------------------------
# 3. Costate, V_ψψ and the Hamiltonian
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("omega_max", [None, 1.0])
def test_yaw_costate_is_the_gradient_of_the_optimal_cost(omega_max) -> None:
    # V_ψ,0 = ∂J*/∂ψ_0 of the joint program (Clarabel's J* good to ~1e-11: h = 1e-4 gives ~1e-7;
    # with the box, its active set is stable over ±h).
    problem, yaw = fixed_pose_problem(omega_max)
    dut = solve_pose(problem, yaw)
    X0 = np.append(problem.x0, yaw.psi0)
    h = 1e-4
    fd = np.array(
        [(joint_cost(problem, yaw, X0 + e) - joint_cost(problem, yaw, X0 - e)) / (2 * h)
         for e in h * np.eye(4)]
    )  # fmt: skip
    np.testing.assert_allclose(dut.value_gradient[0], fd, rtol=0, atol=1e-5 * np.abs(fd).max())


def test_yaw_costate_at_a_middle_knot_is_the_gradient_of_the_tail_cost() -> None:
    # V_ψ,i = ∂J*_tail/∂ψ_i for the yaw problem from knot i on (the rate box inactive there).
    problem, yaw = fixed_pose_problem(None)
    dut = solve_yaw(yaw)
    i, h = 8, 1e-4
    tail = replace(
        yaw,
        psi0=dut.psi[i],
        psi_ref=yaw.psi_ref[i:],
        omega_ref=yaw.omega_ref[i:],
        weight=yaw.weight[i:],
        goal=yaw.goal[i:],
    )
    tail_position = replace(
        problem, x0=problem.x_ref[i], x_ref=problem.x_ref[i:], u_ref=problem.u_ref[i:]
    )
    assert np.allclose(tail_position.stage_terms().weight, tail.weight)

    def cost(psi: float) -> float:
        result = solve_pose_with(tail_position, tail.with_psi0(psi), "clarabel", tight=True)
        return result.cost

    fd = (cost(dut.psi[i] + h) - cost(dut.psi[i] - h)) / (2 * h)
    assert math.isclose(dut.value_gradient[i], fd, rel_tol=0, abs_tol=1e-5 * (1 + abs(fd)))


def test_yaw_value_hessian_is_the_hessian_of_the_optimal_cost() -> None:
    # Without the box J*(ψ_0) is quadratic and V_ψψ,0 its second derivative.
    problem, yaw = fixed_pose_problem(None)
    dut = solve_pose(problem, yaw)
    X0 = np.append(problem.x0, yaw.psi0)
    e = np.array([0.0, 0.0, 0.0, 1e-2])
    fd = (
        joint_cost(problem, yaw, X0 + e) - 2 * joint_cost(problem, yaw, X0)
        + joint_cost(problem, yaw, X0 - e)
    ) / 1e-4  # fmt: skip
    np.testing.assert_allclose(dut.value_hessian[0, 3, 3], fd, rtol=1e-6)
    assert np.all(dut.value_hessian[:, 3, :3] == 0.0)  # block diagonal


@pytest.mark.parametrize("omega_max", [None, 1.0])
def test_argmin_of_the_4d_hamiltonian_is_the_first_4d_control(omega_max) -> None:
    problem, yaw = fixed_pose_problem(omega_max)
    dut = solve_pose(problem, yaw)
    H = pose_hamiltonian(
        problem,
        yaw,
        dut.value_gradient,
        dut.position.speed_multipliers,
        dut.yaw.rate_multipliers,
    )
    u_min = newton_minimiser(H, dut.u[0] + np.array([0.3, -0.2, 0.1, 0.7]))
    np.testing.assert_allclose(u_min, dut.u[0], rtol=0, atol=1e-6)
    # The same with Clarabel's costate and multipliers (nothing shared with the solvers).
    expected = solve_pose_with(problem, yaw, "clarabel", tight=True)
    H = pose_hamiltonian(
        problem, yaw, expected.value_gradient, expected.speed_multipliers, expected.rate_multipliers
    )
    u_min = newton_minimiser(H, expected.u[0] + np.array([0.3, -0.2, 0.1, 0.7]))
    np.testing.assert_allclose(u_min, expected.u[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(u_min, dut.u[0], rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# 4. Warm starts, bad input, iterations
# ---------------------------------------------------------------------------------------------


@PROPERTY
@given(pose_problems(), seeds)
def test_warm_starts_return_what_a_cold_solve_returns(case, seed) -> None:
    _, yaw = case
    cold = solve_yaw(yaw)
    rng = np.random.default_rng(seed)
    N = yaw.horizon
    guesses = [
        YawWarmStart(cold.omega, cold.rate_multipliers),  # the answer itself
        YawWarmStart(rng.normal(scale=3.0, size=N), rng.uniform(0.0, 2.0, (N, 2))),  # anything
        YawWarmStart(np.full(N, np.nan), np.zeros((N, 2))),  # unusable: started cold
    ]
    for guess in guesses:
        warm = solve_yaw(yaw, warm_start=guess)
        assert warm.converged
        np.testing.assert_allclose(warm.omega, cold.omega, rtol=0, atol=1e-10)
        np.testing.assert_allclose(warm.value_hessian, cold.value_hessian, rtol=1e-12, atol=0)
    assert solve_yaw(yaw, warm_start=cold).iterations == 1


@PROPERTY
@given(pose_problems(horizon=50))
def test_every_problem_converges_within_the_iteration_bound(case) -> None:
    _, yaw = case
    dut = solve_yaw(yaw)
    assert dut.converged
    assert dut.iterations <= max_iterations(yaw.horizon)
    if yaw.weights.omega_max is not None:
        assert np.all(np.abs(dut.omega) <= yaw.weights.omega_max)


@pytest.mark.parametrize(
    "field", ["psi0", "psi_ref", "omega_ref", "weight", "goal", "dt", "q", "p", "r", "omega_max"]
)
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_nan_or_infinity_anywhere_gives_invalid_input(field: str, bad: float) -> None:
    _, yaw = fixed_pose_problem()
    other = replace(yaw, psi0=0.1)
    if field in ("q", "p", "r", "omega_max"):
        if field == "omega_max" and bad == math.inf:
            pytest.skip("ω_max = inf is no box")
        yaw = replace(yaw, weights=replace(yaw.weights, **{field: bad}))
        other = replace(other, weights=yaw.weights)
    elif field in ("psi0", "dt"):
        yaw = replace(yaw, **{field: bad})
    else:
        array = np.array(getattr(yaw, field))
        array[3] = bad
        yaw = replace(yaw, **{field: array})
    batch = YawBatch.from_problems([yaw, other])
    if field == "dt":
        batch = replace(batch, dt=bad)
    dut = solve_yaw_batch(batch)
    assert dut[0].status == al_ilqr.SolverStatus.INVALID_INPUT
    assert np.all(np.isnan(dut[0].omega)) and np.all(dut[0].rate_multipliers == 0.0)
    shared = field in ("q", "p", "r", "omega_max", "dt")
    assert (dut[1].status == al_ilqr.SolverStatus.INVALID_INPUT) == shared
    if not shared:  # the other problem of the batch is solved as if alone
        alone = solve_yaw(other)
        assert np.array_equal(dut[1].omega, alone.omega)


@pytest.mark.parametrize("r", [0.0, -0.01])
def test_a_yaw_rate_weight_that_is_not_positive_is_invalid_input(r: float) -> None:
    _, yaw = fixed_pose_problem()
    dut = solve_yaw(replace(yaw, weights=replace(yaw.weights, r=r)))
    assert dut.status == al_ilqr.SolverStatus.INVALID_INPUT


def test_negative_weights_are_a_numerical_failure_not_a_solution() -> None:
    _, yaw = fixed_pose_problem()
    dut = solve_yaw(replace(yaw, weights=replace(yaw.weights, q=-50.0, p=-50.0)))
    assert dut.status == al_ilqr.SolverStatus.NUMERICAL_FAILURE


def test_the_4d_status_names_the_half_that_failed() -> None:
    problem, yaw = fixed_pose_problem()
    bad_yaw = replace(yaw, psi0=math.nan)
    assert solve_pose(problem, bad_yaw).status == al_ilqr.SolverStatus.INVALID_INPUT
    bad_position = problem.with_x0(np.array([math.nan, 0.0, 0.0]))
    assert solve_pose(bad_position, yaw).status == al_ilqr.SolverStatus.INVALID_INPUT
    assert solve_pose(problem, yaw).status == al_ilqr.SolverStatus.CONVERGED
    assert solve_pose(example_problem("plane"), replace(yaw, psi0=0.0)).converged
