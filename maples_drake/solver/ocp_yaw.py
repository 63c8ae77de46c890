"""The yaw half of the MAPLES problem (issue 14): state ``(x, ψ)``, control ``(u, ω)``, pure math.

Notation as in :mod:`maples_drake.solver.ocp` (docs/solver.md, 'Symbols and conventions') for the position, and for the yaw:

- ``ψ`` the tool yaw about W z (rad) and ``ω`` its rate (rad/s), in the conventions of
  :mod:`maples_drake.base.yaw` (right-handed about z, relative to the arm's home tool orientation).
  The state is ``(x, ψ) ∈ R⁴``, the control ``(u, ω) ∈ R⁴``, and ``ψ_{i+1} = ψ_i + δt ω_i``.
- The operator's yaw reference ``ψ_{d,i}`` (knots 0..N) and rate ``ω_{d,i}`` (stages 0..N−1)
  come from the estimator like ``x_d``, ``u_d`` (docs/solver.md, 'The operator reference').
- Each goal g has a grasp yaw ``ψ_g`` and an n-fold symmetry n; ``ψ ⊖ ψ_g`` is the signed
  difference to the *nearest* of its grasp yaws ``ψ_g + k·2π/n``, in (−π/n, π/n]
  (:func:`maples_drake.base.yaw.grasp_yaw_error`). ``ψ_{g,i}`` and ``n_i`` are those of ``g*_i``, the
  goal eq. 2 selects at knot i.
- Stage cost: eq. 1's position terms plus
  ``ℓ^ψ_i = w_i q (ψ − ψ_{d,i})² + (1 − w_i) p (ψ ⊖ ψ_{g,i})² + r (ω − ω_{d,i})²``
  (``q``, ``p`` in 1/rad², ``r`` in s²/rad²; the terminal cost has no ω term). The weight ``w_i``
  is eq. 2's, position-based: it depends on the reference only.
- The yaw-rate box ``±ω − ω_max ≤ 0`` on stages 0..N−1 (two rows per stage, ``[ω − ω_max,
  −ω − ω_max]``, like the speed box).

**How the wrapped term is made smooth: the branch is fixed per solve.** The solver works in a
continuous (unwrapped) yaw coordinate that starts at the measured yaw ``ψ_0`` (in (−π, π]):

- the operator reference is moved by one whole number of turns for the whole horizon,
  ``ψ_{d,i} + 2πk`` with ``k`` the integer that puts ``ψ_{d,0}`` within π of ``ψ_0`` (the
  estimator's reference is unwrapped, so it may be several turns away; the shape of the horizon
  is kept, so a reference that turns through ±π within it stays continuous);
- the grasp-yaw term uses, at every knot, the grasp yaw of ``g*_i`` nearest the *current* yaw:
  ``γ_i = ψ_0 − (ψ_0 ⊖ ψ_{g,i})``, and ``(ψ ⊖ ψ_{g,i})²`` becomes ``(ψ − γ_i)²``.

Both are functions of the measurements only (like ``w_i`` and ``g*_i``), so the yaw problem is
linear-quadratic in ψ with a box on ω — convex, one exact solution, which Clarabel reproduces —
and ``(ψ − γ_i)² = (ψ ⊖ ψ_{g,i})²`` holds exactly wherever the plan stays within half a symmetry
sector (π/n) of the grasp yaw nearest the tool now: always at knot 0, and along the plan unless
the operator's reference pulls it past the midpoint between two grasp yaws. Choosing the branch
from the current yaw (rather than from the operator's reference) makes it stick: once the tool is
near a grasp yaw, that grasp yaw stays the target while the tool is within π/n of it, so an
operator who overshoots a little does not flip the robot to the next grasp yaw. The smooth
alternative ``(2/n²) p (1 − cos(n(ψ − ψ_g)))`` (no branch, equal to ``p (ψ ⊖ ψ_g)²`` to second
order) would make the problem non-convex and the policy's Hamiltonian non-quadratic in ω; it is
not used.

**The yaw decouples from the position.** Neither the dynamics, nor the cost (``w_i`` is fixed
by the reference), nor the constraints (planes and ellipsoids act on x, the speed box on u, the
yaw-rate box on ω) couple ``(ψ, ω)`` with ``(x, u)``: ``J = J_x(x, u) + J_ψ(ψ, ω)``. So the KKT
conditions of the 4-D problem are those of the position problem together with those of the yaw
problem, the 4-D solution is the pair of the two halves' solutions, its costate is
``(V_x, V_ψ)`` and its cost-to-go Hessian is block diagonal, ``diag(V_xx, V_ψψ)``
(:mod:`maples_drake.solver.yaw_lq` solves the yaw half; tests check the pair against the joint 4-D
program in Clarabel).

The first-stage Hamiltonian gains the yaw terms:
``H(x, ψ, u, ω) = H_x(x, u) + ℓ^ψ_0(ψ, ω) + λ_{ω,0}ᵀ c_ω(ω) + V_{ψ,1} (ψ + δt ω)``
(:func:`yaw_hamiltonian` is the yaw part; ``H_x`` is :func:`maples_drake.solver.ocp.hamiltonian`).

Array functions accept any leading batch shape; those marked *array-API* run on numpy arrays
and torch tensors alike (``xp=numpy`` or ``xp=torch``). Nothing here imports Drake or torch.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from types import ModuleType
from typing import Any

import numpy as np

from maples_drake.base.yaw import TWO_PI, grasp_yaw_error

Array = Any  # numpy.ndarray or torch.Tensor in the array-API functions


# ---------------------------------------------------------------------------------------------
# Problem data
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class YawWeights:
    """The yaw half's weights and limit (the scenario's ``yaw:`` section).

    Attributes:
        q: operator yaw-tracking weight on ``ψ − ψ_d`` (1/rad²), ≥ 0.
        p: grasp-yaw weight on ``ψ ⊖ ψ_g`` (1/rad²), ≥ 0.
        r: yaw-rate weight on ``ω − ω_d`` (s²/rad²), > 0.
        omega_max: the yaw-rate box ``|ω| ≤ ω_max`` (rad/s), or None for no box.
    """

    q: float = 1.0
    p: float = 2.0
    r: float = 0.01
    omega_max: float | None = None


@dataclass(frozen=True)
class YawProblem:
    """The yaw half of one MPC problem, in the solver's continuous coordinate, branch fixed
    (module docstring); build it from measurements with :func:`yaw_problem`.

    Attributes:
        dt: step ``δt`` (s).
        psi0: ``ψ_0``, the measured yaw (rad).
        psi_ref: (N+1,) operator reference ``ψ_{d,i}`` moved to within π of ``ψ_0`` at knot 0.
        omega_ref: (N,) reference yaw rate ``ω_{d,i}`` (rad/s).
        weight: (N+1,) the position's goal weight ``w_i`` (eq. 2).
        goal: (N+1,) ``γ_i``, the grasp yaw of ``g*_i`` nearest ``ψ_0`` (rad).
        weights: q, p, r and the yaw-rate box.
    """

    dt: float
    psi0: float
    psi_ref: np.ndarray
    omega_ref: np.ndarray
    weight: np.ndarray
    goal: np.ndarray
    weights: YawWeights

    @property
    def horizon(self) -> int:
        return len(self.omega_ref)

    def with_psi0(self, psi0: float) -> YawProblem:
        """The same problem (same reference, same branches γ) from another initial yaw."""
        return replace(self, psi0=float(psi0))


def fix_branches(
    psi0: np.ndarray | float,
    psi_ref: np.ndarray,
    grasp_yaw: np.ndarray,
    symmetry: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """The solver's coordinate (module docstring): the reference moved by whole turns and the
    grasp yaws ``γ_i`` nearest the current yaw.

    Args:
        psi0: (...,) measured yaw ψ_0 (rad).
        psi_ref: (..., N+1) operator yaw reference ψ_d (rad, unwrapped).
        grasp_yaw: (..., N+1) ψ_g of ``g*_i`` (rad). symmetry: (..., N+1) its n (≥ 1).

    Returns:
        psi_ref (..., N+1): ``ψ_d + 2πk`` with ``|ψ_{d,0} + 2πk − ψ_0| ≤ π``; goal (..., N+1):
        ``γ_i = ψ_0 − (ψ_0 ⊖ ψ_{g,i})``.
    """
    psi0 = np.asarray(psi0, dtype=float)
    psi_ref = np.asarray(psi_ref, dtype=float)
    turns = np.round((psi0 - psi_ref[..., 0]) / TWO_PI)  # (...,)
    shifted = psi_ref + (TWO_PI * turns)[..., None]
    error = grasp_yaw_error(psi0[..., None], np.asarray(grasp_yaw, dtype=float), symmetry)
    return shifted, psi0[..., None] - np.asarray(error, dtype=float)


def yaw_problem(
    *,
    dt: float,
    psi0: float,
    psi_ref: np.ndarray,
    omega_ref: np.ndarray,
    weight: np.ndarray,
    grasp_yaw: np.ndarray,
    symmetry: np.ndarray,
    weights: YawWeights,
) -> YawProblem:
    """The yaw half of the MPC problem at these measurements (branch fixed, :func:`fix_branches`).

    Args:
        dt: step (s). psi0: measured yaw (rad). psi_ref: (N+1,) reference yaws (rad, unwrapped).
        omega_ref: (N,) reference yaw rates (rad/s). weight: (N+1,) goal weights ``w_i``.
        grasp_yaw, symmetry: (N+1,) ψ_g and n of ``g*_i``. weights: q, p, r, ω_max.
    """
    psi_ref, goal = fix_branches(float(psi0), psi_ref, grasp_yaw, symmetry)
    return YawProblem(
        dt=float(dt),
        psi0=float(psi0),
        psi_ref=psi_ref,
        omega_ref=np.asarray(omega_ref, dtype=float),
        weight=np.asarray(weight, dtype=float),
        goal=goal,
        weights=weights,
    )


# ---------------------------------------------------------------------------------------------
# Cost, constraints and the Hamiltonian's yaw terms
# ---------------------------------------------------------------------------------------------


def yaw_state_cost(
    psi: Array, psi_ref: Array, weight: Array, goal: Array, q: float, p: float
) -> Array:
    """``w q (ψ − ψ_d)² + (1 − w) p (ψ − γ)²`` (array-API); inputs share leading axes."""
    tracking = psi - psi_ref
    grasp = psi - goal
    return weight * (q * (tracking * tracking)) + (1.0 - weight) * (p * (grasp * grasp))


def yaw_control_cost(omega: Array, omega_ref: Array, r: float) -> Array:
    """``r (ω − ω_d)²`` (array-API)."""
    difference = omega - omega_ref
    return r * (difference * difference)


def yaw_rate_constraints(omega: Array, omega_max: float | None, xp: ModuleType = np) -> Array:
    """Yaw-rate box values ``[ω − ω_max, −ω − ω_max]``: (..., 2) for ω (...,), or (..., 0)
    without a box (array-API)."""
    if omega_max is None:
        return xp.stack([omega, omega], -1)[..., :0]
    return xp.stack([omega - omega_max, -omega - omega_max], -1)


def trajectory_cost(problem: YawProblem, psi: np.ndarray, omega: np.ndarray) -> float:
    """``J_ψ``: the yaw terms of eq. 1 summed over the horizon.

    Args:
        psi: (N+1,) yaws, ``psi[0]`` the initial one. omega: (N,) yaw rates.
    """
    w = problem.weights
    states = yaw_state_cost(psi, problem.psi_ref, problem.weight, problem.goal, w.q, w.p)
    return float(states.sum() + yaw_control_cost(omega, problem.omega_ref, w.r).sum())


def yaw_hamiltonian(
    omega: Array,
    *,
    psi: Array,
    psi_ref: Array,
    omega_ref: Array,
    weight: Array,
    goal: Array,
    value_gradient_next: Array,
    rate_multipliers: Array,
    q: float,
    p: float,
    r: float,
    dt: float,
    omega_max: float | None,
    xp: ModuleType = np,
) -> Array:
    """The yaw part of the first-stage Hamiltonian,
    ``ℓ^ψ_0(ψ, ω) + λ_{ω,0}ᵀ c_ω(ω) + V_{ψ,1} (ψ + δt ω)`` (array-API): add it to
    :func:`maples_drake.solver.ocp.hamiltonian` for the 4-D ``H``.

    Args:
        omega: (...,) yaw rate to evaluate (rad/s).
        psi: (...,) yaw where the MPC was solved (in the solver's coordinate).
        psi_ref, omega_ref: (...,) ``ψ_{d,0}`` (moved by whole turns) and ``ω_{d,0}``.
        weight: (...,) ``w_0``. goal: (...,) ``γ_0``.
        value_gradient_next: (...,) ``V_{ψ,1}``.
        rate_multipliers: (..., 2) ``λ_{ω,0}`` of ``[ω − ω_max, −ω − ω_max]`` (zeros without a
            box).
        q, p, r: weights. dt: step (s). omega_max: the box (rad/s) or None.
    """
    stage = yaw_state_cost(psi, psi_ref, weight, goal, q, p) + yaw_control_cost(omega, omega_ref, r)
    if omega_max is not None:
        stage = stage + (rate_multipliers * yaw_rate_constraints(omega, omega_max, xp)).sum(-1)
    return stage + value_gradient_next * (psi + dt * omega)
