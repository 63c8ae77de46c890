"""The Drake reference formulation against a hand derivation and a dense numpy KKT solve.

The KKT system here is built from docs/solver.md, 'The problem', directly (its own goal weights, its own cost and
dynamics matrices), so it shares no code with :mod:`maples_drake.solver.drake_ocp`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from maples_drake.solver import ocp
from maples_drake.solver.drake_ocp import build_program, solve_with
from maples_drake.solver.examples import example_problem
from maples_drake.solver.ocp import Constraints, Problem
from tests.support import first_stage_hamiltonian

QP_SOLVERS = ("clarabel", "osqp", "ipopt")


# ---------------------------------------------------------------------------------------------
# An independent dense formulation: z = [x_1..x_N, u_0..u_{N-1}] (6N,)
# ---------------------------------------------------------------------------------------------


def knot_terms(problem: Problem) -> tuple[np.ndarray, np.ndarray]:
    """Per knot ``H_i = w Q + (1 − w) RᵀPR`` (N+1, 3, 3) and ``h_i`` (N+1, 3), from eq. 1–2."""
    hessians, linears = [], []
    for x_d in problem.x_ref:
        distances = np.linalg.norm(problem.goal_positions - x_d, axis=1)
        j = int(np.argmin(distances))
        w = 1.0 / (1.0 + np.exp(problem.beta - problem.alpha * distances[j]))
        rotation = problem.goal_rotations[j]
        metric = rotation.T @ problem.P @ rotation
        hessians.append(w * problem.Q + (1 - w) * metric)
        linears.append(w * problem.Q @ x_d + (1 - w) * metric @ problem.goal_positions[j])
    return np.array(hessians), np.array(linears)


def dense_qp(problem: Problem):
    """``J(z) = ½ zᵀHz + gᵀz + const`` and dynamics ``A z = b`` of the problem."""
    N, dt = problem.horizon, problem.dt
    Hk, hk = knot_terms(problem)
    H = np.zeros((6 * N, 6 * N))
    g = np.zeros(6 * N)
    for i in range(1, N + 1):
        s = slice(3 * (i - 1), 3 * i)
        H[s, s] = 2 * Hk[i]
        g[s] = -2 * hk[i]
    for i in range(N):
        s = slice(3 * N + 3 * i, 3 * N + 3 * i + 3)
        H[s, s] = 2 * problem.R
        g[s] = -2 * problem.R @ problem.u_ref[i]
    A = np.zeros((3 * N, 6 * N))
    b = np.zeros(3 * N)
    for i in range(N):
        rows = slice(3 * i, 3 * i + 3)
        A[rows, 3 * i : 3 * i + 3] = np.eye(3)  # x_{i+1}
        if i > 0:
            A[rows, 3 * (i - 1) : 3 * i] = -np.eye(3)  # − x_i
        A[rows, 3 * N + 3 * i : 3 * N + 3 * i + 3] = -dt * np.eye(3)  # − dt u_i
    b[:3] = problem.x0
    return H, g, A, b


def inequality_rows(problem: Problem) -> tuple[np.ndarray, np.ndarray, list[tuple[str, int, int]]]:
    """Linear inequalities ``G z ≤ e`` (planes at knots 1..N, speed box) and their labels."""
    N, c = problem.horizon, problem.constraints
    G, e, labels = [], [], []
    for i in range(1, N + 1):
        for k in range(c.num_planes):
            row = np.zeros(6 * N)
            row[3 * (i - 1) : 3 * i] = -c.plane_normals[k]  # d − nᵀx ≤ 0
            G.append(row)
            e.append(-c.plane_offsets[k])
            labels.append(("plane", i, k))
    if c.has_speed_box:
        for i in range(N):
            for side, sign in ((0, 1.0), (1, -1.0)):  # [u − u_max, −u − u_max]
                for axis in range(3):
                    row = np.zeros(6 * N)
                    row[3 * N + 3 * i + axis] = sign
                    G.append(row)
                    e.append(c.u_max)
                    labels.append(("speed", i, 3 * side + axis))
    return np.array(G).reshape(-1, 6 * N), np.array(e), labels


def kkt_solve(problem: Problem, active: np.ndarray | None = None):
    """Solves the equality-constrained QP (dynamics plus the ``active`` inequalities as equalities).

    Returns:
        z (6N,), dynamics multipliers ν (3N,) and inequality multipliers μ (len(active),), with
        ``Hz + g + Aᵀν + G_aᵀμ = 0``.
    """
    H, g, A, b = dense_qp(problem)
    G, e, _ = inequality_rows(problem)
    if active is not None and active.any():
        A = np.vstack([A, G[active]])
        b = np.concatenate([b, e[active]])
    m = len(b)
    K = np.block([[H, A.T], [A, np.zeros((m, m))]])
    solution = np.linalg.solve(K, np.concatenate([-g, b]))
    z, multipliers = solution[: len(g)], solution[len(g) :]
    return z, multipliers[: 3 * problem.horizon], multipliers[3 * problem.horizon :]


def split(problem: Problem, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    N = problem.horizon
    return np.vstack([problem.x0, z[: 3 * N].reshape(N, 3)]), z[3 * N :].reshape(N, 3)


def optimal_by_active_set(problem: Problem):
    """The QP optimum by a primal active-set guess verified with KKT (independent of Drake).

    Starting from the unconstrained optimum, adds violated inequalities and drops those with
    negative multipliers until the KKT conditions hold.
    """
    G, e, labels = inequality_rows(problem)
    active = np.zeros(len(e), dtype=bool)
    for _ in range(200):
        z, nu, mu = kkt_solve(problem, active)
        slack = G @ z - e
        multipliers = np.zeros(len(e))
        multipliers[active] = mu
        if (slack <= 1e-10).all() and (multipliers >= -1e-10).all():
            return z, nu, multipliers, labels
        if (multipliers < -1e-10).any():
            active[np.argmin(multipliers)] = False
        else:
            active[np.argmax(np.where(active, -np.inf, slack))] = True
    raise AssertionError("active set did not settle")


def multipliers_by_kind(problem: Problem, multipliers, labels):
    N, c = problem.horizon, problem.constraints
    planes = np.zeros((N + 1, c.num_planes))
    speed = np.zeros((N, 6))
    for value, (kind, i, k) in zip(multipliers, labels, strict=True):
        if kind == "plane":
            planes[i, k] = value
        else:
            speed[i, k] = value
    return planes, speed


# ---------------------------------------------------------------------------------------------
# N = 1 by hand
# ---------------------------------------------------------------------------------------------


def one_step_problem(constraints: Constraints = Constraints()) -> Problem:  # noqa: B008
    return Problem(
        dt=0.05,
        x0=np.array([0.10, -0.20, 0.30]),
        x_ref=np.array([[0.12, -0.18, 0.28], [0.15, -0.17, 0.25]]),
        u_ref=np.array([[0.4, 0.2, -0.6]]),
        goal_positions=np.array([[0.20, -0.10, 0.22], [1.0, 1.0, 1.0]]),
        goal_rotations=np.array([np.eye(3), np.eye(3)]),
        Q=np.diag([50.0, 60.0, 70.0]),
        R=np.diag([1.0, 2.0, 0.5]),
        P=np.diag([300.0, 200.0, 100.0]),
        alpha=60.0,
        beta=6.0,
        constraints=constraints,
    )


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_one_step_matches_hand_derivation(solver: str) -> None:
    # ℓ = ‖u − u_d‖²_R + state cost at x_1 = x_0 + dt u, with state cost xᵀH_1x − 2h_1ᵀx + const:
    # 2R(u − u_d) + 2 dt (H_1 x_1 − h_1) = 0  ⇒  (R + dt² H_1) u = R u_d − dt (H_1 x_0 − h_1).
    problem = one_step_problem()
    dt, x0, x_ref, R = problem.dt, problem.x0, problem.x_ref, problem.R
    g = problem.goal_positions[0]  # nearest goal of both knots
    w = 1.0 / (1.0 + np.exp(6.0 - 60.0 * np.linalg.norm(x_ref - g, axis=1)))  # (2,)
    assert 0.05 < w[1] < 0.95  # both cost terms matter
    H1 = w[1] * problem.Q + (1 - w[1]) * problem.P
    h1 = w[1] * problem.Q @ x_ref[1] + (1 - w[1]) * problem.P @ g
    u = np.linalg.solve(R + dt**2 * H1, R @ problem.u_ref[0] - dt * (H1 @ x0 - h1))
    x1 = x0 + dt * u

    def state_cost(x, i):
        tracking = (x - x_ref[i]) @ problem.Q @ (x - x_ref[i])
        goal = (x - g) @ problem.P @ (x - g)
        return w[i] * tracking + (1 - w[i]) * goal

    du = u - problem.u_ref[0]
    cost = state_cost(x0, 0) + state_cost(x1, 1) + du @ R @ du
    H0 = w[0] * problem.Q + (1 - w[0]) * problem.P
    h0 = w[0] * problem.Q @ x_ref[0] + (1 - w[0]) * problem.P @ g
    V1 = 2 * (H1 @ x1 - h1)

    dut = solve_with(problem, solver)
    assert dut.success
    np.testing.assert_allclose(dut.u[0], u, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(dut.x, [x0, x1], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(dut.cost, cost, rtol=1e-9)
    np.testing.assert_allclose(dut.value_gradient[1], V1, rtol=1e-7, atol=1e-8)
    np.testing.assert_allclose(dut.value_gradient[0], 2 * (H0 @ x0 - h0) + V1, rtol=1e-7)


@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_one_step_plane_by_hand(solver: str) -> None:
    # With the plane zᵀx ≥ d active at x_1: x_1 is fixed in z, so the problem splits per axis
    # (all matrices diagonal): u_z = (d − z_0)/dt, and λ from the z-row of stationarity,
    # 2R_z(u_z − u_dz) + 2 dt (H_1,z x_1z − h_1z) − dt λ = 0.
    d = 0.26  # above the unconstrained x_1z (checked next)
    plane = Constraints(plane_normals=np.array([[0.0, 0.0, 1.0]]), plane_offsets=np.array([d]))
    free = solve_with(one_step_problem(), "clarabel")
    assert free.x[1, 2] < d  # the plane cuts off the unconstrained optimum
    problem = one_step_problem(plane)
    dt, x0 = problem.dt, problem.x0
    g = problem.goal_positions[0]
    w1 = 1.0 / (1.0 + np.exp(6.0 - 60.0 * np.linalg.norm(problem.x_ref[1] - g)))
    H1 = np.diag(w1 * problem.Q + (1 - w1) * problem.P)
    h1 = w1 * np.diag(problem.Q) * problem.x_ref[1] + (1 - w1) * np.diag(problem.P) * g
    r, ud = np.diag(problem.R), problem.u_ref[0]
    u = (r * ud - dt * (H1 * x0 - h1)) / (r + dt**2 * H1)  # free axes
    u[2] = (d - x0[2]) / dt
    x1 = x0 + dt * u
    lam = (2 * r[2] * (u[2] - ud[2]) + 2 * dt * (H1[2] * x1[2] - h1[2])) / dt

    dut = solve_with(problem, solver)
    assert dut.success
    np.testing.assert_allclose(dut.u[0], u, rtol=1e-7, atol=1e-9)
    assert lam > 0
    np.testing.assert_allclose(dut.plane_multipliers, [[0.0], [lam]], rtol=1e-6, atol=1e-8)


# ---------------------------------------------------------------------------------------------
# Examples against the dense KKT solve
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("horizon", [20, 50])
@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_unconstrained_matches_dense_kkt(solver: str, horizon: int) -> None:
    problem = example_problem("unconstrained", horizon)
    z, nu, _ = kkt_solve(problem)
    x, u = split(problem, z)

    dut = solve_with(problem, solver)

    assert dut.success
    np.testing.assert_allclose(dut.x, x, atol=1e-8)
    np.testing.assert_allclose(dut.u, u, atol=1e-7)
    np.testing.assert_allclose(dut.cost, ocp.trajectory_cost(problem, x, u), rtol=1e-9)
    # Costate = shadow price of the dynamics row that sets x_{i+1}: ∂J*/∂b = −ν.
    np.testing.assert_allclose(dut.value_gradient[1:], -nu.reshape(-1, 3), rtol=1e-6, atol=1e-5)
    assert dut.max_violation < 1e-9


@pytest.mark.parametrize("name", ["plane", "speed_box"])
@pytest.mark.parametrize("solver", QP_SOLVERS)
def test_constrained_matches_active_set_kkt(solver: str, name: str) -> None:
    problem = example_problem(name, 20)
    z, nu, multipliers, labels = optimal_by_active_set(problem)
    x, u = split(problem, z)
    planes, speed = multipliers_by_kind(problem, multipliers, labels)
    assert planes.sum() + speed.sum() > 1.0  # the example's constraint binds

    dut = solve_with(problem, solver)

    assert dut.success
    np.testing.assert_allclose(dut.x, x, atol=1e-8)
    np.testing.assert_allclose(dut.u, u, atol=1e-6)
    np.testing.assert_allclose(dut.cost, ocp.trajectory_cost(problem, x, u), rtol=1e-9)
    np.testing.assert_allclose(dut.plane_multipliers, planes, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dut.speed_multipliers, speed, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(dut.value_gradient[1:], -nu.reshape(-1, 3), rtol=1e-5, atol=1e-4)
    assert dut.max_violation < 1e-8


def test_examples_bind_where_documented() -> None:
    plane = solve_with(example_problem("plane", 20))
    np.testing.assert_array_equal(
        np.flatnonzero(plane.plane_multipliers[:, 0] > 1e-6), range(14, 21)
    )
    plane50 = solve_with(example_problem("plane", 50))
    np.testing.assert_array_equal(
        np.flatnonzero(plane50.plane_multipliers[:, 0] > 1e-6), range(14, 51)
    )
    box = solve_with(example_problem("speed_box", 20))
    assert (box.speed_multipliers[:, [0, 4]] > 1e-6).all()  # x at +u_max, y at −u_max


def test_solvers_agree_on_plane_problem_n50() -> None:
    problem = example_problem("plane", 50)
    answers = [solve_with(problem, solver) for solver in QP_SOLVERS]
    for other in answers[1:]:
        np.testing.assert_allclose(other.u, answers[0].u, atol=1e-6)
        np.testing.assert_allclose(other.cost, answers[0].cost, rtol=1e-9)
        np.testing.assert_allclose(
            other.plane_multipliers, answers[0].plane_multipliers, rtol=1e-5, atol=1e-5
        )


# ---------------------------------------------------------------------------------------------
# Costate and Hamiltonian
# ---------------------------------------------------------------------------------------------


def test_value_gradient_is_the_derivative_of_the_optimal_cost() -> None:
    problem = example_problem("plane", 20)
    dut = solve_with(problem)
    h = 1e-5
    for axis in range(3):
        step = h * np.eye(3)[axis]
        plus = solve_with(problem.with_x0(problem.x0 + step)).cost
        minus = solve_with(problem.with_x0(problem.x0 - step)).cost
        np.testing.assert_allclose(dut.value_gradient[0, axis], (plus - minus) / (2 * h), rtol=1e-5)


@pytest.mark.parametrize("name", ["unconstrained", "plane", "speed_box"])
def test_first_control_minimises_the_hamiltonian(name: str) -> None:
    # docs/solver.md, 'The Hamiltonian': argmin_u H(x_0, u) = u*_0 with H = ℓ_0 + λ_0ᵀc_0 + V_x,1ᵀ(x_0 + dt u). H is
    # quadratic in u, so a central difference of it is its exact gradient.
    problem = example_problem(name, 20)
    dut = solve_with(problem)
    hamiltonian = first_stage_hamiltonian(problem, dut)

    h = 1e-4
    gradient = [
        (hamiltonian(dut.u[0] + h * e) - hamiltonian(dut.u[0] - h * e)) / (2 * h) for e in np.eye(3)
    ]
    np.testing.assert_allclose(gradient, 0.0, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Ellipsoids (IPOPT)
# ---------------------------------------------------------------------------------------------


def test_ellipsoid_solution_satisfies_kkt() -> None:
    problem = example_problem("ellipsoid", 20)
    dut = solve_with(problem, "ipopt")
    assert dut.success
    c = problem.constraints
    D2 = 1.0 / c.ellipsoid_radii[0] ** 2
    scaled = (dut.x[1:] - c.ellipsoid_centers[0]) ** 2 * D2
    values = 1.0 - scaled.sum(axis=1)  # (N,) c ≤ 0
    lam = dut.ellipsoid_multipliers[1:, 0]
    assert values.max() < 1e-9
    assert lam.min() > -1e-9 and lam.max() > 1e-3  # the obstacle is in the way
    np.testing.assert_allclose(lam * values, 0.0, atol=1e-8)  # complementarity

    # Stationarity: ∇J + Σ λ ∇c + Aᵀν = 0 for some ν (∇c = −2 D²(x − o) at its knot).
    H, g, A, _ = dense_qp(problem)
    N = problem.horizon
    z = np.concatenate([dut.x[1:].ravel(), dut.u.ravel()])
    residual = H @ z + g
    residual[: 3 * N] += (lam[:, None] * -2 * D2 * (dut.x[1:] - c.ellipsoid_centers[0])).ravel()
    nu, *_ = np.linalg.lstsq(A.T, -residual, rcond=None)
    assert np.abs(residual + A.T @ nu).max() < 1e-6 * np.abs(residual).max()
    np.testing.assert_allclose(dut.value_gradient[1:], -nu.reshape(-1, 3), rtol=1e-5, atol=1e-5)

    free = solve_with(replace(problem, constraints=Constraints()), "clarabel")
    assert dut.cost > free.cost + 1e-3
    np.testing.assert_allclose(dut.cost, ocp.trajectory_cost(problem, dut.x, dut.u), rtol=1e-9)


@pytest.mark.parametrize("solver", ["clarabel", "osqp"])
def test_convex_solvers_refuse_ellipsoids(solver: str) -> None:
    with pytest.raises(ValueError, match="ipopt"):
        solve_with(example_problem("ellipsoid"), solver)


def test_unknown_solver_is_an_error() -> None:
    with pytest.raises(ValueError, match="unknown solver"):
        solve_with(example_problem("plane"), "gurobi")


def test_program_shape() -> None:
    program = build_program(example_problem("plane", 20))
    assert program.x.shape == (20, 3) and program.u.shape == (20, 3)
    assert program.prog.num_vars() == 120
    assert len(program.dynamics) == 20 and len(program.planes) == 20
    assert program.is_convex and not program.speed_box
