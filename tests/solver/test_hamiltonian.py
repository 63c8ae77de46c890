"""The first-stage Hamiltonian (docs/solver.md, 'The Hamiltonian') and the cost and constraint functions it is built
from (docs/solver.md, 'The problem'), against finite differences, closed forms and Drake's solutions.

The key identity: at the MPC optimum ``argmin_u H(x*_0, u) = u*_0``. The minimiser is found here
independently of the solver's algebra: ``H`` is quadratic in ``u`` (plus the speed box's linear
term), so one Newton step with a finite-difference gradient and Hessian lands on it exactly.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
import torch

from maples_drake.solver import ocp
from maples_drake.solver.al_ilqr import Solution, solve
from maples_drake.solver.drake_ocp import ReferenceSolution, solve_with
from maples_drake.solver.examples import EXAMPLES, example_problem
from maples_drake.solver.ocp import CONTROL_CONSTRAINT_JACOBIAN, Constraints
from tests.support import first_stage_hamiltonian

# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------


def fd_gradient_and_hessian(f, u: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Central differences: gradient (3,) and Hessian (3, 3) of a scalar function of u (3,)."""
    eye = h * np.eye(len(u))
    gradient = np.array([(f(u + e) - f(u - e)) / (2 * h) for e in eye])
    hessian = np.array(
        [
            [(f(u + a + b) - f(u + a - b) - f(u - a + b) + f(u - a - b)) / (4 * h * h) for b in eye]
            for a in eye
        ]
    )
    return gradient, hessian


def fd_jacobian(f, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    """Central-difference Jacobian of ``f`` (..., 3) → (..., m): (..., m, 3)."""
    columns = []
    for k in range(x.shape[-1]):
        e = np.zeros(x.shape[-1])
        e[k] = h
        columns.append((f(x + e) - f(x - e)) / (2 * h))
    return np.stack(columns, axis=-1)


@functools.cache
def solution(name: str) -> Solution:
    return solve(example_problem(name))


@functools.cache
def drake_solution(name: str) -> ReferenceSolution:
    solver = "ipopt" if name == "ellipsoid" else "clarabel"
    result = solve_with(example_problem(name), solver, tight=True)
    assert result.success
    return result


def minimiser(H, u_start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One Newton step on the quadratic ``H`` from ``u_start``; returns (argmin, Hessian).

    H's magnitude is O(10), so at h = 1e-3 the rounding error of the differences is ~1e-11 (the
    gradient) and ~1e-8 (the Hessian): the step is exact to ~1e-10.
    """
    gradient, hessian = fd_gradient_and_hessian(H, u_start, h=1e-3)
    return u_start - np.linalg.solve(hessian, gradient), hessian


# ---------------------------------------------------------------------------------------------
# argmin_u H = u*_0
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_argmin_of_hamiltonian_is_the_first_control(name: str) -> None:
    problem = example_problem(name)
    dut = solution(name)
    assert dut.converged
    H = first_stage_hamiltonian(problem, dut)
    # Start the Newton step away from the answer, so that it has to find it.
    u_min, hessian = minimiser(H, dut.u[0] + np.array([0.3, -0.2, 0.1]))
    np.testing.assert_allclose(hessian, 2 * problem.R, rtol=1e-6, atol=1e-8)  # ∂²H/∂u² = 2R
    np.testing.assert_allclose(u_min, dut.u[0], rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", EXAMPLES)
def test_argmin_of_hamiltonian_with_drake_costate_is_drake_first_control(name: str) -> None:
    # The same identity with the costate and multipliers of an independent solver (Drake's
    # dynamics and speed-box duals): a check of H's form that shares nothing with AL-iLQR.
    problem = example_problem(name)
    expected = drake_solution(name)
    H = first_stage_hamiltonian(problem, expected)
    u_min, _ = minimiser(H, expected.u[0] + np.array([0.3, -0.2, 0.1]))
    np.testing.assert_allclose(u_min, expected.u[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(u_min, solution(name).u[0], rtol=0, atol=1e-6)


# ---------------------------------------------------------------------------------------------
# numpy and torch agree; autograd matches finite differences
# ---------------------------------------------------------------------------------------------


def random_inputs(rng: np.random.Generator, batch: int, u_max: float | None) -> dict:
    """Random Hamiltonian inputs with a leading batch axis (numpy, float64)."""
    A = rng.normal(size=(batch, 3, 3))
    return dict(
        x=rng.normal(scale=0.3, size=(batch, 3)),
        x_ref=rng.normal(scale=0.3, size=(batch, 3)),
        u_ref=rng.normal(scale=0.2, size=(batch, 3)),
        weight=rng.uniform(size=batch),
        goal=rng.normal(scale=0.3, size=(batch, 3)),
        goal_metric=A @ np.swapaxes(A, -1, -2),  # P̃ ⪰ 0
        value_gradient_next=rng.normal(scale=10.0, size=(batch, 3)),
        speed_multipliers=rng.uniform(0.0, 3.0, size=(batch, 6)),
        state_constraint_term=rng.uniform(0.0, 1.0, size=batch),
        Q=np.diag([100.0, 80.0, 120.0]),
        R=np.array([[1.0, 0.2, 0.0], [0.2, 2.0, 0.1], [0.0, 0.1, 0.5]]),
        dt=0.02,
        u_max=u_max,
    )


def by_hand(u: np.ndarray, p: dict) -> np.ndarray:
    """H (docs/solver.md, 'The Hamiltonian') written out for one sample (no batch axis)."""
    dx, dg, du = p["x"] - p["x_ref"], p["x"] - p["goal"], u - p["u_ref"]
    w = p["weight"]
    value = w * dx @ p["Q"] @ dx + (1 - w) * dg @ p["goal_metric"] @ dg + du @ p["R"] @ du
    value += p["state_constraint_term"] + p["value_gradient_next"] @ (p["x"] + p["dt"] * u)
    if p["u_max"] is not None:
        box = np.concatenate([u - p["u_max"], -u - p["u_max"]])
        value += p["speed_multipliers"] @ box
    return value


def as_torch(inputs: dict) -> dict:
    return {
        k: torch.as_tensor(v, dtype=torch.float64) if isinstance(v, np.ndarray) else v
        for k, v in inputs.items()
    }


@pytest.mark.parametrize("u_max", [0.25, None])
def test_numpy_and_torch_hamiltonians_agree_with_the_spec(u_max: float | None) -> None:
    rng = np.random.default_rng(3)
    inputs = random_inputs(rng, 16, u_max)
    u = rng.normal(scale=0.5, size=(16, 3))
    with_numpy = ocp.hamiltonian(u, **inputs, xp=np)
    with_torch = ocp.hamiltonian(torch.as_tensor(u), **as_torch(inputs), xp=torch)
    assert with_torch.dtype == torch.float64 and with_torch.shape == (16,)
    np.testing.assert_allclose(with_torch.numpy(), with_numpy, rtol=1e-12, atol=1e-12)
    shared = ("Q", "R", "dt", "u_max")  # no batch axis
    samples = [{k: v if k in shared else v[b] for k, v in inputs.items()} for b in range(16)]
    expected = [by_hand(u[b], sample) for b, sample in enumerate(samples)]
    np.testing.assert_allclose(with_numpy, expected, rtol=1e-12)


@pytest.mark.parametrize("u_max", [0.25, None])
def test_torch_autograd_gradient_matches_finite_differences(u_max: float | None) -> None:
    rng = np.random.default_rng(4)
    inputs = random_inputs(rng, 8, u_max)
    u = rng.normal(scale=0.5, size=(8, 3))
    u_torch = torch.tensor(u, requires_grad=True)
    ocp.hamiltonian(u_torch, **as_torch(inputs), xp=torch).sum().backward()

    def H(v: np.ndarray) -> np.ndarray:
        return ocp.hamiltonian(v, **inputs, xp=np)  # (8,): one sample per row

    fd = fd_jacobian(H, u, h=1e-6)  # H of row b depends on u[b] only
    np.testing.assert_allclose(u_torch.grad.numpy(), fd, rtol=1e-7, atol=1e-7)
    # and the closed form 2R(u − u_d) + dt V_x,1 + λ_upper − λ_lower
    analytic = (
        2 * (u - inputs["u_ref"]) @ inputs["R"].T + inputs["dt"] * inputs["value_gradient_next"]
    )
    if u_max is not None:
        lam = inputs["speed_multipliers"]
        analytic = analytic + lam[:, :3] - lam[:, 3:]
    np.testing.assert_allclose(u_torch.grad.numpy(), analytic, rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# The cost and the constraints
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_trajectory_cost_value_and_gradient(name: str) -> None:
    problem = example_problem(name)
    rng = np.random.default_rng(5)
    x = problem.x_ref + rng.normal(scale=0.02, size=problem.x_ref.shape)
    u = problem.u_ref + rng.normal(scale=0.1, size=problem.u_ref.shape)

    # Closed form (docs/solver.md, 'The problem'), goal by goal, with its own goal weights.
    value = 0.0
    gradient_x = np.zeros_like(x)
    for i, x_d in enumerate(problem.x_ref):
        distances = np.linalg.norm(problem.goal_positions - x_d, axis=1)
        j = int(np.argmin(distances))
        w = 1.0 / (1.0 + np.exp(problem.beta - problem.alpha * distances[j]))
        metric = problem.goal_rotations[j].T @ problem.P @ problem.goal_rotations[j]
        dx, dg = x[i] - x_d, x[i] - problem.goal_positions[j]
        value += w * dx @ problem.Q @ dx + (1 - w) * dg @ metric @ dg
        gradient_x[i] = 2 * w * problem.Q @ dx + 2 * (1 - w) * metric @ dg
    du = u - problem.u_ref
    value += np.einsum("ni,ij,nj->", du, problem.R, du)
    gradient_u = 2 * du @ problem.R

    np.testing.assert_allclose(ocp.trajectory_cost(problem, x, u), value, rtol=1e-12)

    def cost_of(flat: np.ndarray) -> float:
        return ocp.trajectory_cost(
            problem, flat[: x.size].reshape(x.shape), flat[x.size :].reshape(u.shape)
        )

    flat = np.concatenate([x.ravel(), u.ravel()])
    h = 1e-6
    fd = np.array(
        [(cost_of(flat + h * e) - cost_of(flat - h * e)) / (2 * h) for e in np.eye(flat.size)]
    )
    np.testing.assert_allclose(
        fd, np.concatenate([gradient_x.ravel(), gradient_u.ravel()]), atol=1e-6
    )
    # and it is the objective of Drake's program at Drake's optimum
    reference = drake_solution(name)
    np.testing.assert_allclose(
        ocp.trajectory_cost(problem, reference.x, reference.u), reference.cost, rtol=1e-9
    )


CONSTRAINTS = {
    "planes and ellipsoids": Constraints(
        plane_normals=np.array([[0.0, 0.0, 1.0], [0.6, 0.0, 0.8]]),
        plane_offsets=np.array([0.0, 0.3]),
        ellipsoid_centers=np.array([[0.4, 0.0, 0.2], [0.5, -0.1, 0.1]]),
        ellipsoid_radii=np.array([[0.05, 0.08, 0.03], [0.1, 0.1, 0.1]]),
    ),
    "planes": Constraints(
        plane_normals=np.array([[0.0, 1.0, 0.0]]), plane_offsets=np.array([-0.2])
    ),
    "ellipsoids": Constraints(
        ellipsoid_centers=np.array([[0.4, 0.0, 0.2]]),
        ellipsoid_radii=np.array([[0.05, 0.08, 0.03]]),
    ),
}


@pytest.mark.parametrize("kind", list(CONSTRAINTS))
def test_state_constraints_and_jacobian(kind: str) -> None:
    constraints = CONSTRAINTS[kind]
    x = np.random.default_rng(6).normal(loc=[0.4, 0.0, 0.2], scale=0.1, size=(4, 5, 3))
    values = ocp.state_constraints(constraints, x)
    K, E = constraints.num_planes, constraints.num_ellipsoids
    assert values.shape == (4, 5, K + E)
    # closed form, planes first: d − nᵀx, then 1 − ‖diag(1/r)(x − o)‖²
    for k in range(K):
        n, d = constraints.plane_normals[k], constraints.plane_offsets[k]
        np.testing.assert_allclose(values[..., k], d - x @ n, rtol=1e-13, atol=1e-15)
    for e in range(E):
        o, r = constraints.ellipsoid_centers[e], constraints.ellipsoid_radii[e]
        expected = 1.0 - (((x - o) / r) ** 2).sum(-1)
        np.testing.assert_allclose(values[..., K + e], expected, rtol=1e-13, atol=1e-13)
    # Jacobian against central differences (exact for these quadratics up to rounding)
    jacobian = ocp.state_constraint_jacobian(constraints, x)
    assert jacobian.shape == (4, 5, K + E, 3)
    fd = fd_jacobian(lambda y: ocp.state_constraints(constraints, y), x)
    np.testing.assert_allclose(jacobian, fd, rtol=1e-7, atol=1e-6)


def test_control_constraints_and_jacobian() -> None:
    box = Constraints(u_max=0.25)
    u = np.random.default_rng(8).normal(scale=0.3, size=(7, 3))
    values = ocp.control_constraints(box, u)
    np.testing.assert_allclose(values, np.concatenate([u - 0.25, -u - 0.25], -1), rtol=1e-15)
    np.testing.assert_allclose(
        np.abs(u) - 0.25, np.maximum(values[:, :3], values[:, 3:]), rtol=1e-15
    )  # |u_k| − u_max
    fd = fd_jacobian(lambda v: ocp.control_constraints(box, v), u)
    np.testing.assert_allclose(
        fd, np.broadcast_to(CONTROL_CONSTRAINT_JACOBIAN, fd.shape), atol=1e-9
    )
    with_torch = ocp.control_constraints(box, torch.as_tensor(u), xp=torch)
    np.testing.assert_allclose(with_torch.numpy(), values, rtol=1e-15)
    assert ocp.control_constraints(Constraints(), u).shape == (7, 0)
