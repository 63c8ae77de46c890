"""The MAPLES optimal control problem (docs/solver.md) as pure array math.

Notation, fixed once for this module and the solver:

- ``x ∈ R³`` tool position and ``u ∈ R³`` commanded tool velocity, world frame W, metres, seconds.
- Horizon of ``N`` steps of ``dt``. Knots ``i = 0..N`` carry the state terms, stages ``i = 0..N-1``
  the control terms. ``x_{i+1} = x_i + dt u_i`` (point mass, paper eq. 3).
- ``‖v‖²_M = vᵀ M v`` (no ½).
- Goal weight (eq. 2) ``w(x_d, g) = 1 / (1 + exp(β − α ‖x_d − g‖))``. At knot ``i`` the weight is the
  minimum over goals, ``w_i = min_j w(x_{d,i}, g_j)``, and ``g*_i`` the goal attaining it.
- Stage cost (eq. 1) ``ℓ_i = w_i ‖x − x_{d,i}‖²_Q + (1 − w_i) ‖R*_i (x − g*_i)‖²_P + ‖u − u_{d,i}‖²_R``;
  the terminal cost has no ``u`` term. We write ``P̃_i = R*_iᵀ P R*_i`` ("goal metric").
- Constraints ``c ≤ 0``: planes ``d − nᵀx``, ellipsoids ``1 − ‖diag(1/r)(x − o)‖²`` (both on the
  state, at knots 1..N: ``x_0`` is given), and the speed box ``±u_k − u_max`` (on stages 0..N−1).
- Hamiltonian of the first stage (eq. 4; docs/solver.md, 'The Hamiltonian')
  ``H(x, u) = ℓ_0(x, u) + λ_0ᵀ c_0(x, u) + V_{x,1}ᵀ (x + dt u)``.

Array functions accept any leading batch shape. The functions marked *array-API* are written with
operators and ``xp.einsum`` only, so the same code runs on numpy arrays and torch tensors
(``xp=numpy`` or ``xp=torch``). Nothing here imports Drake or torch; the per-step goal selection
is compiled with numba, like the solver.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from types import ModuleType
from typing import Any

import numba
import numpy as np

Array = Any  # numpy.ndarray or torch.Tensor in the array-API functions


# ---------------------------------------------------------------------------------------------
# Problem data
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Constraints:
    """Optional constraints shared by every knot (docs/solver.md, 'The problem').

    Attributes:
        plane_normals: (K, 3) unit normals ``n``; the feasible side is ``nᵀx ≥ d``.
        plane_offsets: (K,) offsets ``d`` in metres.
        ellipsoid_centers: (E, 3) obstacle centres ``o`` in metres.
        ellipsoid_radii: (E, 3) semi-axes ``r`` in metres (world-aligned).
        u_max: per-axis speed limit in m/s, or ``None`` for no speed box.
    """

    plane_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    plane_offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))
    ellipsoid_centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    ellipsoid_radii: np.ndarray = field(default_factory=lambda: np.ones((0, 3)))
    u_max: float | None = None

    @property
    def num_planes(self) -> int:
        return len(self.plane_offsets)

    @property
    def num_ellipsoids(self) -> int:
        return len(self.ellipsoid_centers)

    @property
    def has_speed_box(self) -> bool:
        return self.u_max is not None

    @property
    def empty(self) -> bool:
        return self.num_planes == 0 and self.num_ellipsoids == 0 and not self.has_speed_box


@dataclass(frozen=True)
class Problem:
    """One MPC problem (docs/solver.md, 'The problem'), in the units of PROBLEM.json (docs/solver.md).

    Attributes:
        dt: step ``δt`` in seconds.
        x0: (3,) initial tool position.
        x_ref: (N+1, 3) operator reference ``x_d`` per knot.
        u_ref: (N, 3) operator velocity reference ``u_d`` per stage.
        goal_positions: (G, 3) goal positions ``g_j``.
        goal_rotations: (G, 3, 3) rotations ``R_j = ᵍR_b`` (base → goal frame).
        Q, R, P: (3, 3) weights; ``Q ⪰ 0``, ``R ≻ 0``, ``P ⪰ 0`` (``P`` in the goal frame).
        alpha: goal-weight slope ``α`` in 1/m.
        beta: goal-weight offset ``β`` (dimensionless).
        constraints: the optional constraints.
    """

    dt: float
    x0: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    goal_positions: np.ndarray
    goal_rotations: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    alpha: float = 60.0
    beta: float = 6.0
    constraints: Constraints = field(default_factory=Constraints)

    @property
    def horizon(self) -> int:
        return len(self.u_ref)

    def stage_terms(self) -> StageTerms:
        """Goal weights, selected goals and goal metrics of every knot."""
        return stage_terms(
            self.x_ref, self.goal_positions, self.goal_rotations, self.P, self.alpha, self.beta
        )

    def with_x0(self, x0: np.ndarray) -> Problem:
        return replace(self, x0=np.asarray(x0, dtype=float))


@dataclass(frozen=True)
class StageTerms:
    """What eq. 2 fixes per knot; leading shape ``(..., N+1)``.

    Attributes:
        weight: (..., N+1) goal weight ``w_i``.
        goal_index: (..., N+1) index of the selected goal ``g*_i``.
        goal: (..., N+1, 3) selected goal position ``g*_i``.
        goal_metric: (..., N+1, 3, 3) ``P̃_i = R*_iᵀ P R*_i``.
    """

    weight: np.ndarray
    goal_index: np.ndarray
    goal: np.ndarray
    goal_metric: np.ndarray


# ---------------------------------------------------------------------------------------------
# Goal weight (eq. 2)
# ---------------------------------------------------------------------------------------------


def goal_weight(distance: Array, alpha: float, beta: float, xp: ModuleType = np) -> Array:
    """``w = 1 / (1 + exp(β − α d))`` for distances ``d`` in metres (array-API).

    Evaluated as the identical ``½ (1 + tanh((α d − β) / 2))``, which cannot overflow."""
    return 0.5 * (1.0 + xp.tanh(0.5 * (alpha * distance - beta)))


def select_goals(
    x_ref: np.ndarray, goal_positions: np.ndarray, alpha: float, beta: float
) -> tuple[np.ndarray, np.ndarray]:
    """Per reference point, the minimum goal weight and the goal attaining it.

    Args:
        x_ref: (..., 3) reference positions ``x_d``.
        goal_positions: (G, 3) goals, or (..., G, 3) with the leading shape of ``x_ref[..., 0]``
            minus its last axis broadcast (one goal set per problem of a batch).

    Returns:
        weight (...,) and goal_index (...,): ``w_min`` and ``argmin_j w(x_d, g_j)`` (the nearest
        goal, since ``w`` increases with distance; the first of equally near ones).
    """
    weight, index, _ = _select_goals(x_ref, goal_positions, alpha, beta)
    return weight, index


def _select_goals(
    x_ref: np.ndarray, goal_positions: np.ndarray, alpha: float, beta: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`select_goals` plus the selected goal positions (..., 3)."""
    x_ref = np.asarray(x_ref, dtype=float)
    goals = np.asarray(goal_positions, dtype=float)
    if goals.ndim == 2:  # one goal set: every point against it
        points = x_ref.reshape(1, -1, 3)
        goal_sets = goals.reshape(1, -1, 3)
    else:  # (..., G, 3) goals against (..., K, 3) references
        lead = x_ref.shape[:-2]
        points = x_ref.reshape(-1, x_ref.shape[-2], 3)
        goal_sets = np.broadcast_to(goals, lead + goals.shape[-2:]).reshape(-1, goals.shape[-2], 3)
    weight = np.empty(points.shape[:2])
    index = np.empty(points.shape[:2], dtype=np.int64)
    goal = np.empty(points.shape)
    select_goals_into(
        np.ascontiguousarray(points),
        np.ascontiguousarray(goal_sets),
        float(alpha),
        float(beta),
        weight,
        index,
        goal,
    )
    lead = x_ref.shape[:-1]
    return weight.reshape(lead), index.reshape(lead), goal.reshape(x_ref.shape)


@numba.njit(cache=True, nogil=True)
def select_goals_into(
    points, goal_sets, alpha, beta, weight, index, goal
):  # pragma: no cover - compiled
    """:func:`select_goals` of points (B, K, 3) against goal sets (B, G, 3) (C-contiguous
    float64), written into ``weight``, ``index`` (B, K) and the selected goal positions ``goal``
    (B, K, 3): one compiled pass with no temporaries, for the diagram's goal-weight block, which
    evaluates it every control step (where numpy's per-call cost dominated).
    :func:`goal_weight`'s tanh form of the nearest distance."""
    for b in range(points.shape[0]):
        for k in range(points.shape[1]):
            best = np.inf
            arg = 0
            for j in range(goal_sets.shape[1]):
                dx = points[b, k, 0] - goal_sets[b, j, 0]
                dy = points[b, k, 1] - goal_sets[b, j, 1]
                dz = points[b, k, 2] - goal_sets[b, j, 2]
                squared = dx * dx + dy * dy + dz * dz
                if squared < best:
                    best = squared
                    arg = j
            weight[b, k] = 0.5 * (1.0 + math.tanh(0.5 * (alpha * math.sqrt(best) - beta)))
            index[b, k] = arg
            for i in range(3):
                goal[b, k, i] = goal_sets[b, arg, i]


def stage_terms(
    x_ref: np.ndarray,
    goal_positions: np.ndarray,
    goal_rotations: np.ndarray,
    P: np.ndarray,
    alpha: float,
    beta: float,
) -> StageTerms:
    """Eq. 2 at every knot: ``w_i``, ``g*_i`` and ``P̃_i = R*_iᵀ P R*_i``.

    Args:
        x_ref: (..., N+1, 3) reference.
        goal_positions: (G, 3) or (B, G, 3) (per problem of a batch ``x_ref`` of shape (B, N+1, 3)).
        goal_rotations: (G, 3, 3) or (B, G, 3, 3).
        P: (3, 3) goal-frame weight.
    """
    weight, index, goal = _select_goals(x_ref, goal_positions, alpha, beta)
    rotations = np.asarray(goal_rotations, dtype=float)
    metrics = np.swapaxes(rotations, -1, -2) @ P @ rotations  # (.., G, 3, 3)
    if np.ndim(goal_positions) == 2:
        metric = metrics[index]
    else:
        metric = np.take_along_axis(metrics, index[..., None, None], axis=-3)
    return StageTerms(weight=weight, goal_index=index, goal=goal, goal_metric=metric)


# ---------------------------------------------------------------------------------------------
# Cost and constraints (eq. 1; docs/solver.md, 'The problem')
# ---------------------------------------------------------------------------------------------


def quadratic_form(v: Array, M: Array, xp: ModuleType = np) -> Array:
    """``‖v‖²_M = vᵀ M v`` over leading axes; ``M`` is (3, 3) or batched like ``v`` (array-API)."""
    if M.ndim == 2:
        return xp.einsum("...i,ij,...j->...", v, M, v)
    return xp.einsum("...i,...ij,...j->...", v, M, v)


def state_cost(
    x: Array,
    x_ref: Array,
    weight: Array,
    goal: Array,
    goal_metric: Array,
    Q: Array,
    xp: ModuleType = np,
) -> Array:
    """``w ‖x − x_d‖²_Q + (1 − w) ‖x − g*‖²_P̃`` (array-API); inputs share leading axes."""
    return weight * quadratic_form(x - x_ref, Q, xp) + (1.0 - weight) * quadratic_form(
        x - goal, goal_metric, xp
    )


def control_cost(u: Array, u_ref: Array, R: Array, xp: ModuleType = np) -> Array:
    """``‖u − u_d‖²_R`` (array-API)."""
    return quadratic_form(u - u_ref, R, xp)


def trajectory_cost(problem: Problem, x: np.ndarray, u: np.ndarray) -> float:
    """Cost of eq. 1 summed over the horizon: ``Σ_{i<N} ℓ_i(x_i, u_i) + ℓ_N(x_N)``.

    Args:
        x: (N+1, 3) states, ``x[0]`` the initial state.
        u: (N, 3) controls.
    """
    terms = problem.stage_terms()
    states = state_cost(x, problem.x_ref, terms.weight, terms.goal, terms.goal_metric, problem.Q)
    return float(states.sum() + control_cost(u, problem.u_ref, problem.R).sum())


def state_constraints(constraints: Constraints, x: np.ndarray) -> np.ndarray:
    """State constraint values ``c(x) ≤ 0``: (..., K + E), planes first then ellipsoids."""
    parts = []
    if constraints.num_planes:
        parts.append(constraints.plane_offsets - x @ constraints.plane_normals.T)  # (..., K)
    if constraints.num_ellipsoids:
        scaled = (x[..., None, :] - constraints.ellipsoid_centers) / constraints.ellipsoid_radii
        parts.append(1.0 - np.sum(scaled * scaled, axis=-1))  # (..., E)
    if len(parts) == 1:
        return parts[0]
    return np.concatenate(parts, axis=-1) if parts else x[..., :0]


def state_constraint_jacobian(constraints: Constraints, x: np.ndarray) -> np.ndarray:
    """``∂c/∂x`` of :func:`state_constraints`: (..., K + E, 3)."""
    planes = np.broadcast_to(-constraints.plane_normals, (*x.shape[:-1], constraints.num_planes, 3))
    radii_sq = constraints.ellipsoid_radii**2
    ellipsoids = -2.0 * (x[..., None, :] - constraints.ellipsoid_centers) / radii_sq
    return np.concatenate([planes, ellipsoids], axis=-2)


def control_constraints(constraints: Constraints, u: Array, xp: ModuleType = np) -> Array:
    """Speed-box values ``[u − u_max, −u − u_max]``: (..., 6), or (..., 0) without a box.

    Array-API, so the Hamiltonian uses it in torch too.
    """
    if not constraints.has_speed_box:
        return u[..., :0]
    return xp.concatenate([u - constraints.u_max, -u - constraints.u_max], -1)


#: ``∂c/∂u`` of :func:`control_constraints` with a speed box: (6, 3).
CONTROL_CONSTRAINT_JACOBIAN = np.concatenate([np.eye(3), -np.eye(3)])


# ---------------------------------------------------------------------------------------------
# The Hamiltonian of the first stage (eq. 4-6; docs/solver.md, 'The Hamiltonian')
# ---------------------------------------------------------------------------------------------


def hamiltonian(
    u: Array,
    *,
    x: Array,
    x_ref: Array,
    u_ref: Array,
    weight: Array,
    goal: Array,
    goal_metric: Array,
    value_gradient_next: Array,
    speed_multipliers: Array,
    state_constraint_term: Array,
    Q: Array,
    R: Array,
    dt: float,
    u_max: float | None,
    xp: ModuleType = np,
) -> Array:
    """``H(x, u) = ℓ_0(x, u) + λ_0ᵀ c_0(x, u) + V_{x,1}ᵀ (x + dt u)`` (array-API).

    Every argument carries the same leading (batch) axes.

    Args:
        u: (..., 3) control to evaluate.
        x: (..., 3) state where the MPC was solved.
        x_ref, u_ref: (..., 3) operator reference at the first knot, ``x_{d,0}`` and ``u_{d,0}``.
        weight: (...,) ``w_0``. goal: (..., 3) ``g*_0``. goal_metric: (..., 3, 3) ``P̃_0``.
        value_gradient_next: (..., 3) costate ``V_{x,1}``.
        speed_multipliers: (..., 6) ``λ_0`` of the speed box ``[u − u_max, −u − u_max]`` (zeros
            when there is no box).
        state_constraint_term: (...,) ``λ_0ᵀ c_0`` of the state constraints at ``x`` (it does not
            depend on ``u``; zero with the solver's convention that ``x_0`` is given).
        Q, R: (3, 3) weights. dt: step in seconds. u_max: speed limit or ``None``.
    """
    stage = state_cost(x, x_ref, weight, goal, goal_metric, Q, xp) + control_cost(u, u_ref, R, xp)
    box = Constraints(u_max=u_max)
    constraint = state_constraint_term
    if box.has_speed_box:
        constraint = constraint + (speed_multipliers * control_constraints(box, u, xp)).sum(-1)
    dynamics = (value_gradient_next * (x + dt * u)).sum(-1)
    return stage + constraint + dynamics
