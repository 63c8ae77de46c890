"""AL-iLQR (docs/solver.md, 'AL-iLQR') against independent answers: Drake's solvers on the reference program
(:mod:`maples_drake.solver.drake_ocp`), closed forms and finite differences.

Nothing here compares the solver with its own output, except the warm-start tests, which compare
a warm solve with a cold solve of the same problem (both checked against Clarabel elsewhere).
The cost and the constraints used for the KKT checks are written out again from docs/solver.md, 'The problem'.
"""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np
import pytest

from maples_drake.solver.al_ilqr import (
    ProblemBatch,
    SolverOptions,
    SolverStatus,
    WarmStart,
    solve,
    solve_batch,
)
from maples_drake.solver.drake_ocp import ReferenceSolution, solve_with
from maples_drake.solver.examples import EXAMPLES, example_problem
from maples_drake.solver.ocp import Constraints, Problem

# ---------------------------------------------------------------------------------------------
# Independent pieces: the cost of eq. 1 and the constraints, from docs/solver.md; cached Drake solves
# ---------------------------------------------------------------------------------------------


def spec_cost(problem: Problem, x: np.ndarray, u: np.ndarray) -> float:
    """``Σ_{i<N} ℓ_i(x_i, u_i) + ℓ_N(x_N)`` (docs/solver.md, 'The problem'), one knot at a time."""
    total = 0.0
    for i, (x_i, x_d) in enumerate(zip(x, problem.x_ref, strict=True)):
        distances = np.linalg.norm(problem.goal_positions - x_d, axis=1)
        j = int(np.argmin(distances))
        w = 1.0 / (1.0 + np.exp(problem.beta - problem.alpha * distances[j]))
        offset = problem.goal_rotations[j] @ (x_i - problem.goal_positions[j])  # R*(x − g*)
        total += w * (x_i - x_d) @ problem.Q @ (x_i - x_d) + (1 - w) * offset @ problem.P @ offset
        if i < problem.horizon:
            du = u[i] - problem.u_ref[i]
            total += du @ problem.R @ du
    return float(total)


def spec_state_constraints(constraints: Constraints, x: np.ndarray) -> np.ndarray:
    """(N, K + E): ``d − nᵀx`` per plane, then ``1 − ‖diag(1/r)(x − o)‖²`` per ellipsoid."""
    columns = [
        d - x @ n for n, d in zip(constraints.plane_normals, constraints.plane_offsets, strict=True)
    ]
    for o, r in zip(constraints.ellipsoid_centers, constraints.ellipsoid_radii, strict=True):
        columns.append(1.0 - (((x - o) / r) ** 2).sum(axis=-1))
    return np.stack(columns, axis=-1)


def controls_of(problem: Problem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """States (N+1, 3) and controls ``u_i = (x_{i+1} − x_i)/dt`` (N, 3) of ``z = x_1..x_N``."""
    x = np.vstack([problem.x0, z])
    return x, np.diff(x, axis=0) / problem.dt


def central_gradient(f, z: np.ndarray, h: float) -> np.ndarray:
    """Central finite-difference gradient of a scalar function of an array."""
    gradient = np.zeros(z.size)
    for k in range(z.size):
        e = np.zeros(z.size)
        e[k] = h
        gradient[k] = (f(z + e.reshape(z.shape)) - f(z - e.reshape(z.shape))) / (2 * h)
    return gradient.reshape(z.shape)


@functools.cache
def reference(name: str, horizon: int = 20, solver: str = "clarabel") -> ReferenceSolution:
    result = solve_with(example_problem(name, horizon), solver, tight=True)
    assert result.success, result.solution_result
    return result


def total_iterations(solution) -> int:
    return int(solution.inner_iterations + solution.outer_iterations)


def plane_and_loose_box(horizon: int = 20) -> Problem:
    """The plane example plus a speed box that never binds (10 m/s): same optimum as ``plane``."""
    problem = example_problem("plane", horizon)
    return replace(problem, constraints=replace(problem.constraints, u_max=10.0))


# ---------------------------------------------------------------------------------------------
# 1. Unconstrained: the LQ problem in one exact Newton (Riccati) step
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [20, 50])
def test_unconstrained_equals_clarabel_in_one_iteration(horizon: int) -> None:
    expected = reference("unconstrained", horizon)
    dut = solve(example_problem("unconstrained", horizon))
    assert dut.status == SolverStatus.CONVERGED
    assert (dut.outer_iterations, dut.inner_iterations) == (1, 1)
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-8)
    np.testing.assert_allclose(dut.u, expected.u, rtol=0, atol=1e-8)
    np.testing.assert_allclose(dut.cost, expected.cost, rtol=1e-10)
    assert dut.max_violation == 0.0


def varied_problems(name: str) -> list[Problem]:
    """Four problems sharing N, dt, Q, R and constraints; start, reference and goals differ."""
    base = example_problem(name)
    rng = np.random.default_rng(7)
    problems = []
    for b in range(4):
        velocity = base.u_ref[0] + rng.normal(scale=0.05, size=3)
        velocity[2] = (-0.3, -0.2, 0.0, 0.1)[b]  # down through the table ... up, away from it
        start = base.x_ref[0] + rng.normal(scale=0.02, size=3)
        steps = np.arange(base.horizon + 1)[:, None]
        problems.append(
            replace(
                base,
                x0=base.x0 + rng.normal(scale=0.01, size=3),
                x_ref=start + steps * base.dt * velocity,
                u_ref=np.tile(velocity, (base.horizon, 1)),
                goal_positions=base.goal_positions + rng.normal(scale=0.03, size=(2, 3)),
            )
        )
    return problems


@pytest.mark.parametrize("name", ["unconstrained", "plane"])
def test_batch_of_different_problems_equals_individual_solves(name: str) -> None:
    problems = varied_problems(name)
    batch = solve_batch(ProblemBatch.from_problems(problems))
    active = []
    for b, problem in enumerate(problems):
        single = solve(problem)
        expected = solve_with(problem, "clarabel")
        assert batch[b].status == single.status == SolverStatus.CONVERGED
        np.testing.assert_allclose(batch[b].x, single.x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch[b].u, single.u, rtol=0, atol=1e-10)
        np.testing.assert_allclose(batch[b].value_gradient, single.value_gradient, atol=1e-8)
        np.testing.assert_allclose(batch[b].x, expected.x, rtol=0, atol=1e-8)
        np.testing.assert_allclose(batch[b].u, expected.u, rtol=0, atol=1e-6)
        active.append(bool(expected.plane_multipliers.max(initial=0.0) > 1e-3))
    if name == "plane":  # the batch mixes problems where the table binds and where it does not
        assert any(active) and not all(active), active


# ---------------------------------------------------------------------------------------------
# 2. Plane (the table) active at the end of the horizon
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [20, 50])
def test_plane_equals_clarabel(horizon: int) -> None:
    problem = example_problem("plane", horizon)
    expected = reference("plane", horizon)
    dut = solve(problem)
    assert dut.status == SolverStatus.CONVERGED
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(dut.u, expected.u, rtol=0, atol=1e-6)
    np.testing.assert_allclose(dut.cost, expected.cost, rtol=1e-9)

    c = spec_state_constraints(problem.constraints, dut.x[1:])[:, 0]  # knots 1..N
    assert dut.max_violation <= 1e-6
    assert c.max() <= 1e-6
    # Clarabel's active set: its duals there are O(1..100); elsewhere below 1e-6.
    active = expected.plane_multipliers[1:, 0] > 1e-3
    assert active.sum() >= 5, active
    assert np.all(np.abs(c[active]) <= 1e-6), c[active]

    # Multipliers. Clarabel is an interior-point method: its duals of inactive knots are
    # λ ≈ gap / |c| (≤ 4e-7 here, at the knot nearest the table), and its active duals carry an
    # error of the same order; 1e-5 absolute (1e-7 of the largest multiplier, ~84 at N = 50)
    # covers that, while a wrong active set or sign moves multipliers by O(1).
    assert np.all(dut.plane_multipliers >= 0.0)
    np.testing.assert_allclose(
        dut.plane_multipliers, expected.plane_multipliers, rtol=1e-6, atol=1e-5
    )
    assert np.all(dut.plane_multipliers[1:, 0][~active] <= 1e-5)


def test_plane_multipliers_are_the_sensitivity_of_the_optimal_cost() -> None:
    # Envelope theorem: the offset d enters every knot's constraint d − nᵀx_i ≤ 0, so
    # ∂J*/∂d = Σ_i λ_i. J* from Clarabel at d ± h (the active set is stable for h = 1e-5 m).
    problem = example_problem("plane")
    dut = solve(problem)
    h = 1e-5

    def optimal_cost(offset: float) -> float:
        planes = replace(problem.constraints, plane_offsets=np.array([offset]))
        return solve_with(replace(problem, constraints=planes), "clarabel").cost

    sensitivity = (optimal_cost(h) - optimal_cost(-h)) / (2 * h)
    np.testing.assert_allclose(dut.plane_multipliers.sum(), sensitivity, rtol=1e-5)


# ---------------------------------------------------------------------------------------------
# 3. Ellipsoid (non-convex): a KKT point
# ---------------------------------------------------------------------------------------------


def test_ellipsoid_solution_is_a_kkt_point() -> None:
    problem = example_problem("ellipsoid")
    constraints = problem.constraints
    dut = solve(problem)
    assert dut.status == SolverStatus.CONVERGED
    assert dut.max_violation <= 1e-6

    # IPOPT (tight) started at our solution stays there.
    ipopt = solve_with(problem, "ipopt", initial_guess=(dut.x, dut.u), tight=True)
    assert ipopt.success, ipopt.solution_result
    np.testing.assert_allclose(dut.x, ipopt.x, rtol=0, atol=1e-5)

    lam = dut.ellipsoid_multipliers[1:, 0]  # knots 1..N
    c = spec_state_constraints(constraints, dut.x[1:])[:, 0]
    assert np.all(lam >= 0.0)
    assert c.max() <= 1e-6
    assert (lam > 1e-3).sum() >= 3, lam  # the obstacle binds
    np.testing.assert_array_less(np.abs(lam * c), 1e-6)  # complementary slackness

    # Stationarity of J + Σ λ_i c_i(x_i) in the free variables x_1..x_N (u eliminated by the
    # dynamics), by central differences of the cost (docs/solver.md): exact for a quadratic up to rounding
    # (~1e-9 at h = 1e-6); the solver's inner tolerance is 1e-8. The cost gradient itself is
    # O(10), so 1e-6 is a strict KKT test.
    def lagrangian(z: np.ndarray) -> float:
        x, u = controls_of(problem, z)
        return spec_cost(problem, x, u) + float(lam @ spec_state_constraints(constraints, z)[:, 0])

    gradient = central_gradient(lagrangian, dut.x[1:], h=1e-6)
    cost_gradient = central_gradient(
        lambda z: spec_cost(problem, *controls_of(problem, z)), dut.x[1:], 1e-6
    )
    assert np.abs(cost_gradient).max() > 1.0  # the constraint really pushes
    np.testing.assert_allclose(gradient, 0.0, atol=1e-6)
    np.testing.assert_allclose(dut.cost, spec_cost(problem, dut.x, dut.u), rtol=1e-12)


# ---------------------------------------------------------------------------------------------
# 4. Speed box
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
def test_speed_box_equals_convex_solvers(solver: str) -> None:
    problem = example_problem("speed_box")
    u_max = problem.constraints.u_max
    expected = reference("speed_box", 20, solver)
    dut = solve(problem)
    assert dut.status == SolverStatus.CONVERGED
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(dut.u, expected.u, rtol=0, atol=1e-6)
    assert np.abs(dut.u).max() <= u_max + 1e-6
    assert dut.max_violation <= 1e-6
    binding = np.abs(np.abs(dut.u) - u_max) <= 1e-6
    assert binding[:, 0].any() and binding[:, 1].any()  # the box binds on x and y
    assert np.all(dut.speed_multipliers >= 0.0)
    # The duals of both solvers agree with ours to their accuracy (observed ≤ 1e-10).
    np.testing.assert_allclose(dut.speed_multipliers, expected.speed_multipliers, atol=1e-5)


# ---------------------------------------------------------------------------------------------
# 5. Costate and cost-to-go Hessian against the optimal cost's derivatives
# ---------------------------------------------------------------------------------------------


def optimal_cost(problem: Problem, x0: np.ndarray) -> float:
    return solve_with(problem.with_x0(x0), "clarabel", tight=True).cost


@pytest.mark.parametrize("name", ["unconstrained", "plane"])
def test_costate_is_the_gradient_of_the_optimal_cost(name: str) -> None:
    # V_x,0 = ∂J*/∂x_0. Clarabel's J* is accurate to ~1e-11, so at h = 1e-4 m the central
    # difference is good to ~1e-7 (J* is quadratic, or piecewise quadratic with an active set
    # that is stable over ±h).
    problem = example_problem(name)
    dut = solve(problem)
    fd = central_gradient(lambda x0: optimal_cost(problem, x0), problem.x0, h=1e-4)
    np.testing.assert_allclose(dut.value_gradient[0], fd, rtol=0, atol=1e-5 * np.linalg.norm(fd))


@pytest.mark.parametrize("name", ["unconstrained", "plane"])
def test_costate_at_a_middle_knot_is_the_gradient_of_the_tail_cost(name: str) -> None:
    # V_x,i = ∂J*_tail/∂x_i for the problem starting at knot i, at a knot where the table is not
    # active (where it is, V_x,i also carries λ_i ∇c_i, which the tail problem does not see).
    i = 7
    problem = example_problem(name)
    dut = solve(problem)
    table = example_problem("plane").constraints
    assert spec_state_constraints(table, dut.x[i : i + 1])[0, 0] < -1e-3
    tail = replace(problem, x0=dut.x[i], x_ref=problem.x_ref[i:], u_ref=problem.u_ref[i:])
    fd = central_gradient(lambda x0: optimal_cost(tail, x0), tail.x0, h=1e-4)
    np.testing.assert_allclose(dut.value_gradient[i], fd, rtol=0, atol=1e-5 * np.linalg.norm(fd))


@pytest.mark.parametrize("name", EXAMPLES)
def test_costate_equals_drake_dynamics_duals(name: str) -> None:
    # Drake's costate is the shadow price of the dynamics row that sets x_i (independent of the
    # solver's adjoint recursion). The ellipsoid is solved by IPOPT; both solutions are
    # accurate to ~4e-8 in u there, which moves V_x = −∇_u L / dt by ~4e-6.
    solver = "ipopt" if name == "ellipsoid" else "clarabel"
    expected = reference(name, 20, solver)
    dut = solve(example_problem(name))
    atol = 2e-5 if name == "ellipsoid" else 1e-6
    np.testing.assert_allclose(dut.value_gradient, expected.value_gradient, rtol=1e-7, atol=atol)


def test_value_hessian_is_the_hessian_of_the_optimal_cost() -> None:
    # Unconstrained: J*(x_0) is quadratic and V_xx,0 its Hessian. Second central differences of
    # Clarabel's J* at h = 1e-3 m: rounding ~1e-11 / h² = 1e-5 against entries of O(1000).
    problem = example_problem("unconstrained")
    dut = solve(problem)
    h, eye = 1e-3, np.eye(3)
    fd = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            ea, eb = h * eye[a], h * eye[b]
            fd[a, b] = (
                optimal_cost(problem, problem.x0 + ea + eb)
                - optimal_cost(problem, problem.x0 + ea - eb)
                - optimal_cost(problem, problem.x0 - ea + eb)
                + optimal_cost(problem, problem.x0 - ea - eb)
            ) / (4 * h * h)
    np.testing.assert_allclose(dut.value_hessian[0], fd, rtol=1e-6, atol=1e-3)


# ---------------------------------------------------------------------------------------------
# 7. Warm start
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_warm_start_from_own_solution_returns_it_faster(name: str) -> None:
    problem = example_problem(name)
    cold = solve(problem)
    warm = solve(problem, warm_start=cold)
    assert warm.status == SolverStatus.CONVERGED
    np.testing.assert_allclose(warm.x, cold.x, rtol=0, atol=1e-8)
    # u = Δx/dt: with linear constraints the solution is exact and u agrees to 1e-8 too; the
    # ellipsoid's AL iterate is only accurate to its violation (~4e-8), so u is held to what
    # 1e-8 in x implies, 2e-8/dt.
    np.testing.assert_allclose(
        warm.u, cold.u, rtol=0, atol=1e-8 if name != "ellipsoid" else 2e-8 / problem.dt
    )
    assert total_iterations(warm) < total_iterations(cold)


@pytest.mark.parametrize("name", EXAMPLES)
def test_batch_as_warm_start_returns_the_same_solution(name: str) -> None:
    batch = ProblemBatch.from_problems([example_problem(name)])
    cold = solve_batch(batch)
    warm = solve_batch(batch, warm_start=cold.as_warm_start())
    assert warm[0].status == SolverStatus.CONVERGED
    np.testing.assert_allclose(warm.x, cold.x, rtol=0, atol=1e-8)
    assert total_iterations(warm[0]) < total_iterations(cold[0])


RECEDING = {name: functools.partial(example_problem, name) for name in EXAMPLES}
RECEDING["plane_and_loose_box"] = plane_and_loose_box


@pytest.mark.parametrize("name", list(RECEDING))
def test_receding_horizon_warm_start_equals_cold_solve(name: str) -> None:
    # MPC loop: step k solves the window [k, k+N] of a longer reference from x_0 = x*_1 of step
    # k−1, warm-started from the previous solution shifted one step (docs/solver.md, 'AL-iLQR').
    N, steps = 20, 6
    long = RECEDING[name](N + steps)
    x0, previous = long.x0, None
    for k in range(steps):
        problem = replace(long, x0=x0, x_ref=long.x_ref[k : k + N + 1], u_ref=long.u_ref[k : k + N])
        batch = ProblemBatch.from_problems([problem])
        cold = solve_batch(batch)
        warm = solve_batch(
            batch, warm_start=None if previous is None else previous.shifted(problem.dt)
        )
        assert cold[0].status == warm[0].status == SolverStatus.CONVERGED, k
        np.testing.assert_allclose(warm.x, cold.x, rtol=0, atol=1e-6, err_msg=f"step {k}")
        np.testing.assert_allclose(warm.u, cold.u, rtol=0, atol=1e-6, err_msg=f"step {k}")
        assert total_iterations(warm[0]) <= total_iterations(cold[0]), k
        x0, previous = cold.x[0, 1], warm


# ---------------------------------------------------------------------------------------------
# 8. Status
# ---------------------------------------------------------------------------------------------


def test_contradictory_planes_are_not_reported_converged() -> None:
    # z ≥ 0.1 and z ≤ 0 at every knot: no point is feasible, and the least possible violation
    # is max(0.1 − z, z) ≥ 0.05 for any z.
    problem = example_problem("plane")
    walls = Constraints(
        plane_normals=np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]),
        plane_offsets=np.array([0.1, 0.0]),
    )
    dut = solve(replace(problem, constraints=walls))
    assert dut.status in (SolverStatus.NOT_FEASIBLE, SolverStatus.MAX_ITERATIONS)
    assert dut.max_violation >= 0.05 - 1e-9
    np.testing.assert_allclose(
        dut.max_violation, spec_state_constraints(walls, dut.x[1:]).max(), rtol=1e-12
    )


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        # Two outer iterations of one Newton step each: the obstacle is not cleared yet.
        (SolverOptions(max_outer_iterations=2, max_inner_iterations=1), "max_iterations"),
        # One Newton step per outer iteration: the penalty reaches its cap (1e10), where the
        # merit's rounding exceeds any decrease a step can make: the line search fails at the
        # first step and nothing projects, a stall, which ends the solve before the limit.
        (SolverOptions(max_inner_iterations=1), "line_search_failed"),
    ],
)
def test_iteration_and_line_search_limits_are_reported(options, expected: str) -> None:
    problem = example_problem("ellipsoid")
    dut = solve(problem, options)
    assert dut.status == expected
    if expected == "max_iterations":
        assert dut.outer_iterations == options.max_outer_iterations
    else:  # the stall: at the penalty's cap, before the limit, and it persists from there
        from maples_drake.solver.al_ilqr import ProblemBatch, solve_batch

        assert dut.outer_iterations < options.max_outer_iterations
        batch = ProblemBatch.from_problems([problem])
        stalled = solve_batch(batch, options)
        np.testing.assert_array_equal(stalled.x[0], dut.x)
        assert stalled.penalty[0] == options.penalty_max
        again = solve_batch(batch, options, stalled.as_warm_start())  # from it, at the cap
        assert again.status[0] == expected and again.outer_iterations[0] == 1
        np.testing.assert_array_equal(again.x, stalled.x)
    # Not a KKT point: the obstacle is violated or the Lagrangian is not stationary.
    lam = dut.ellipsoid_multipliers[1:, 0]
    c = spec_state_constraints(problem.constraints, dut.x[1:])[:, 0]

    def lagrangian(z: np.ndarray) -> float:
        x, u = controls_of(problem, z)
        return spec_cost(problem, x, u) + float(
            lam @ spec_state_constraints(problem.constraints, z)[:, 0]
        )

    stationarity = np.abs(central_gradient(lagrangian, dut.x[1:], h=1e-6)).max()
    assert c.max() > 1e-6 or stationarity > 1e-6, (c.max(), stationarity)


def test_converged_from_a_poor_multiplier_guess_is_the_optimum() -> None:
    # "converged" must mean a KKT point whatever the warm start: here Clarabel's optimal states
    # with λ = 10 at every knot (the table binds at knots 14..20 only; the other λ are stale).
    # The method of multipliers reaches the optimum of this convex QP from any λ ≥ 0.
    problem = example_problem("plane")
    N = problem.horizon
    expected = solve_with(problem, "clarabel")
    guess = WarmStart(
        x=expected.x[None, 1:],
        state_multipliers=np.full((1, N, 1), 10.0),
        speed_multipliers=np.zeros((1, N, 6)),
        penalty=np.array([SolverOptions.penalty_initial]),
    )
    dut = solve(problem, warm_start=guess)
    assert dut.status == SolverStatus.CONVERGED
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-6)
    np.testing.assert_allclose(dut.cost, expected.cost, rtol=1e-9)
