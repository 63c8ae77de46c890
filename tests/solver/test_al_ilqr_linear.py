"""AL-iLQR on problems with linear constraints only (planes, the speed box): every feasible one
converges to its KKT point, whatever the control weight.

The problems are the hard ones for the augmented Lagrangian: ``x0`` far from the reference, a
speed box that binds over much of the horizon, planes through the reference (``x0`` strictly on
their free side, so ``u = 0`` is feasible: every problem here is feasible), and ``R`` from 1e-3
to 1e2 (a small ``R`` against a penalty ``μ ≥ 1e3`` on the box rows makes the inner Newton systems
ill-conditioned; with only the augmented Lagrangian, 12 of 400 such MPC problems ended
``not_feasible``). The KKT residual is computed here from the problem data
(:func:`test_al_ilqr_properties.kkt_residual`), and on a subset the answer is Clarabel's, solved
through Drake (:mod:`maples_drake.solver.drake_ocp`). With one outer iteration allowed, the solver's
active-set fallback does most of the work: the same guarantees hold.
"""

from __future__ import annotations

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from maples_drake.solver import al_ilqr
from maples_drake.solver.al_ilqr import SolverOptions, SolverStatus
from maples_drake.solver.drake_ocp import solve_with
from maples_drake.solver.ocp import Constraints, Problem
from maples_drake.solver.yaw_lq import solve_yaw
from tests.solver.test_al_ilqr_properties import (
    DYNAMICS,
    HOME,
    PROPERTY,
    STATIONARITY,
    VIOLATION,
    kkt_residual,
    seeds,
    unit,
    weight_matrix,
)
from tests.solver.test_yaw_solver import pose_case, three_copies_batch

TABLE = np.array([0.0, 0.0, 1.0])


@st.composite
def linear_problems(
    draw, max_horizon: int = 40, log_r: tuple[float, float] = (-3.0, 2.0), hard: bool = False
) -> Problem:
    """A feasible problem with planes and/or a speed box: ``x0`` up to 0.3 m from a reference
    moving at up to 0.5 m/s per axis, ``R = r · R₀`` with ``log10 r`` uniform in ``log_r`` and
    R₀'s eigenvalues in [1, 3], 0-2 planes (maybe the table ``z ≥ 0``) with ``x0`` 1 mm or more
    on their free side, a box of 0.1-1 m/s (always one when there is no plane). ``hard``: the
    box always, 0.2-0.6 m/s, and N ≥ 10 (a box binding over much of the horizon)."""
    N = draw(st.integers(10 if hard else 1, max_horizon))
    dt = draw(st.floats(0.01, 0.05))
    r = 10.0 ** draw(st.floats(*log_r))
    num_planes = draw(st.integers(0, 2))
    table = draw(st.booleans())
    if hard:
        u_max = draw(st.floats(0.2, 0.6))
    else:
        u_max = draw(st.one_of(st.none(), st.floats(0.1, 1.0)))
    if num_planes == 0 and u_max is None:
        u_max = draw(st.floats(0.1, 1.0))
    rng = np.random.default_rng(draw(seeds))
    x0 = HOME + rng.uniform(-0.3, 0.3, 3)
    x0[2] = abs(x0[2]) + 0.02
    start = HOME + rng.uniform(-0.3, 0.3, 3)
    start[2] = abs(start[2]) + 0.01
    velocity = rng.uniform(-0.5, 0.5, 3)
    x_ref = start + dt * np.arange(N + 1)[:, None] * velocity
    u_ref = np.tile(velocity, (N, 1))
    num_goals = int(rng.integers(1, 4))
    goals = x_ref[rng.integers(0, N + 1, num_goals)] + rng.uniform(-0.05, 0.05, (num_goals, 3))
    normals = np.array([unit(rng) for _ in range(num_planes)]).reshape(-1, 3)
    if table and num_planes:
        normals[0] = TABLE
    offsets = np.einsum("kj,kj->k", normals, x_ref[rng.integers(1, N + 1, num_planes)])
    offsets = np.minimum(offsets + rng.uniform(-0.03, 0.03, num_planes), normals @ x0 - 1e-3)
    if table and num_planes:
        offsets[0] = 0.0
    return Problem(
        dt=dt,
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        goal_positions=goals,
        goal_rotations=np.broadcast_to(np.eye(3), (num_goals, 3, 3)).copy(),
        Q=weight_matrix(rng, 1.0, 300.0),
        R=r * weight_matrix(rng, 1.0, 3.0),
        P=weight_matrix(rng, 0.0, 300.0),
        constraints=Constraints(plane_normals=normals, plane_offsets=offsets, u_max=u_max),
    )


def assert_kkt_point(problem: Problem, solution: al_ilqr.Solution) -> None:
    assert solution.status == SolverStatus.CONVERGED, (solution.status, solution.max_violation)
    residual = kkt_residual(problem, solution)
    assert residual["stationarity"] <= STATIONARITY, residual
    assert residual["primal"] <= VIOLATION, residual
    assert residual["dual"] == 0.0, residual
    assert residual["complementarity"] <= VIOLATION, residual
    assert residual["dynamics"] <= DYNAMICS, residual


def binding(solution: al_ilqr.Solution) -> str:
    """How many constraints bind, roughly (for hypothesis' statistics)."""
    active = int((solution.speed_multipliers > 0).sum() + (solution.plane_multipliers > 0).sum())
    return "none" if active == 0 else "1-9" if active < 10 else "10+"


@settings(PROPERTY, max_examples=300)
@given(linear_problems())
def test_every_feasible_problem_with_linear_constraints_converges_to_its_kkt_point(
    problem,
) -> None:
    dut = al_ilqr.solve(problem)
    event(f"binding: {binding(dut)}")
    event(f"outer iterations: {'≤ 3' if dut.outer_iterations <= 3 else '> 3'}")
    assert_kkt_point(problem, dut)


@settings(PROPERTY, max_examples=150)
@given(linear_problems(max_horizon=50, log_r=(-3.0, -2.0), hard=True))
def test_a_small_control_weight_against_a_binding_box_converges_to_the_kkt_point(
    problem,
) -> None:
    """R from 1e-3 to 1e-2 and a box binding over much of a horizon of 10-50 knots: where the
    augmented Lagrangian alone ended not_feasible on about one problem in seven."""
    dut = al_ilqr.solve(problem)
    event(f"binding: {binding(dut)}")
    event(f"outer iterations: {'≤ 3' if dut.outer_iterations <= 3 else '> 3'}")
    assert_kkt_point(problem, dut)


@settings(PROPERTY, max_examples=150)
@given(linear_problems())
def test_the_active_set_fallback_alone_reaches_the_kkt_point(problem) -> None:
    """One outer iteration: where the augmented Lagrangian has not converged by then, the
    active-set QP from its iterate finishes the solve."""
    dut = al_ilqr.solve(problem, SolverOptions(max_outer_iterations=1, penalty_initial=10.0))
    event(f"binding: {binding(dut)}")
    assert_kkt_point(problem, dut)


@settings(PROPERTY, max_examples=25)
@given(linear_problems(max_horizon=15))
def test_the_answer_is_clarabels(problem) -> None:
    dut = al_ilqr.solve(problem)
    expected = solve_with(problem, "clarabel")
    assert expected.success
    assert dut.converged, dut.status
    scale = 1.0 + np.abs(expected.u).max()
    np.testing.assert_allclose(dut.u, expected.u, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(dut.x, expected.x, rtol=0, atol=1e-7)
    assert abs(dut.cost - expected.cost) <= 1e-7 * (1.0 + abs(expected.cost))


def test_a_deadline_during_the_fallback_still_answers_feasibly() -> None:
    """The case of the yaw test that needs the fallback (R ≈ 0.0037, the box binding on 15 of
    18 stages; the augmented Lagrangian alone ended not_feasible), under budgets from 0.01 ms to
    past its solve time: whenever the budget runs out (in the augmented Lagrangian or in the
    active-set rounds) the answer meets the box; with enough time it is the unbudgeted answer,
    the yaw solver's."""
    _, yaw = pose_case(18, 0.05, False, None, 1.0, 21)
    batch = three_copies_batch(yaw)
    free = al_ilqr.solve_batch(batch)[0]
    assert free.converged, free.status
    np.testing.assert_allclose(free.u[:, 0], solve_yaw(yaw).omega, rtol=0, atol=1e-7)
    for budget in np.geomspace(0.01, 20.0 * (1.0 + free.solve_ms), 12):
        dut = al_ilqr.solve_batch(batch, SolverOptions(time_budget_ms=float(budget)))[0]
        assert dut.status in (SolverStatus.DEADLINE, SolverStatus.CONVERGED), dut.status
        assert np.abs(dut.u).max() <= batch.constraints.u_max + 1e-9
        np.testing.assert_allclose(dut.x[1:] - dut.x[:-1], batch.dt * dut.u, rtol=0, atol=1e-12)
        if dut.converged:
            np.testing.assert_array_equal(dut.u, free.u)


def dense_hessian(problem: Problem) -> np.ndarray:
    """``∇²J`` in ``z = (x_1..x_N)`` (3N, 3N), written out from eq. 1 (unit goal weights' knots
    and goal knots alike: ``2(wQ + (1 − w)P̃)`` per knot, ``2 Dᵀ (I ⊗ R) D / dt²`` with D the
    knot differences, ``u_j = (x_{j+1} − x_j)/dt``)."""
    N, dt = problem.horizon, problem.dt
    terms = problem.stage_terms()
    H = np.zeros((3 * N, 3 * N))
    for j in range(N):
        w = terms.weight[j + 1]
        H[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] += 2 * (
            w * problem.Q + (1 - w) * terms.goal_metric[j + 1]
        )
    D = np.zeros((3 * N, 3 * N))  # u = D z / dt (+ x0 terms)
    for j in range(N):
        D[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] = np.eye(3)
        if j > 0:
            D[3 * j : 3 * j + 3, 3 * j - 3 : 3 * j] = -np.eye(3)
    return H + 2 * D.T @ np.kron(np.eye(N), problem.R) @ D / dt**2


def constraint_row(problem: Problem, j: int, m: int) -> np.ndarray:
    """The row of ``∂c/∂z`` of constraint m (planes, then the six box rows) at knot j."""
    N, K, dt = problem.horizon, problem.constraints.num_planes, problem.dt
    row = np.zeros((N, 3))
    if m < K:
        row[j] = -problem.constraints.plane_normals[m]
    else:
        axis, sign = (m - K) % 3, (1.0 if m - K < 3 else -1.0)
        row[j, axis] = sign / dt
        if j > 0:
            row[j - 1, axis] = -sign / dt
    return row.ravel()


@settings(PROPERTY, max_examples=30)
@given(linear_problems(max_horizon=12, hard=True), st.data())
def test_the_working_set_factor_is_the_schur_complements_cholesky_factor(problem, data) -> None:
    """The fallback's incremental factor of ``C_W H⁻¹ C_Wᵀ`` through any sequence of rows added
    and removed equals numpy's Cholesky factor of the matrix built densely; a row that depends
    on those in the factor (here: one added twice) is refused."""
    from maples_drake.solver import al_ilqr_kernels as kernels

    batch = al_ilqr.ProblemBatch.from_problems([problem])
    N, K = problem.horizon, problem.constraints.num_planes
    ws = kernels.workspace(N, K)
    cost = kernels.problem_cost(
        kernels.Problems(
            batch.x0, batch.x_ref, batch.u_ref, batch.weight, batch.goal, batch.goal_metric,
            batch.Q, batch.R, float(batch.dt),
        ),
        0, ws,
    )  # fmt: skip
    c = problem.constraints
    cons = kernels.ConstraintSet(
        c.plane_normals.reshape(K, 3), c.plane_offsets.reshape(K), np.zeros((0, 3)),
        np.zeros((0, 3)), float(c.u_max),
    )  # fmt: skip
    ws.it.z[:] = problem.x_ref[1:]
    kernels.controls(cost, ws.it)
    nw = ws.projection
    kernels.newton_system(cost, cons, ws.ones, ws.it, ws.lam, 0.0, False, True, nw)
    assert kernels.factor(nw)
    H_inv = np.linalg.inv(dense_hessian(problem))
    capacity = N * (K + 6)
    rows = np.empty((capacity, 2), dtype=np.int64)
    Y = np.empty((capacity, N, 3))
    L = np.zeros((capacity, capacity))
    rhs = np.empty((N, 3))
    working: list[tuple[int, int]] = []
    candidates = [(j, m) for j in range(N) for m in range(K + 6)]
    for _ in range(data.draw(st.integers(1, 25))):
        outside = [row for row in candidates if row not in working and row[1] - K not in (3, 4, 5)]
        if working and (not outside or data.draw(st.booleans())):  # remove one
            k = data.draw(st.integers(0, len(working) - 1))
            kernels.factor_delete(rows, Y, L, len(working), k)
            working.pop(k)
        else:  # add one (upper box rows and planes only: never a row and its opposite)
            j, m = data.draw(st.sampled_from(outside))
            C = np.array([constraint_row(problem, *row) for row in [*working, (j, m)]])
            independent = np.linalg.matrix_rank(C) == len(working) + 1
            added = kernels.factor_append(
                cons, K, problem.dt, nw, rows, Y, L, len(working), j, m, rhs
            )
            assert added == independent
            if added:
                working.append((j, m))
            # the same row again depends on the rows in the factor
            assert (
                not kernels.factor_append(
                    cons, K, problem.dt, nw, rows, Y, L, len(working), j, m, rhs
                )
                or not added
            )
        n = len(working)
        assert [tuple(r) for r in rows[:n]] == working
        if n:
            C = np.array([constraint_row(problem, *row) for row in working])
            expected = np.linalg.cholesky(C @ H_inv @ C.T)
            np.testing.assert_allclose(
                L[:n, :n], expected, rtol=1e-8, atol=1e-9 * np.abs(expected).max()
            )
            np.testing.assert_allclose(Y[:n].reshape(n, -1), C @ H_inv, rtol=1e-8, atol=1e-12)
