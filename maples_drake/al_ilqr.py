"""Augmented-Lagrangian iLQR for the MAPLES problem (spec section 4), batched and structure-exploiting.

Notation as in :mod:`maples_drake.ocp`. The dynamics ``x_{i+1} = x_i + dt u_i`` have ``A = I`` and
``B = dt I``, so iLQR's backward/forward pass is a Newton step of the problem written in the states
alone: with ``z = (x_1, …, x_N)`` and ``u_i = (x_{i+1} − x_i)/dt``, the Gauss-Newton Hessian of the
augmented Lagrangian is block tridiagonal with 3×3 blocks, and its Cholesky factorisation *is* the
Riccati recursion (eliminating ``x_N`` first gives the cost-to-go Hessians ``V_xx``). We factor it as
one banded matrix with LAPACK's ``dpbsv`` — for a whole batch of problems at once, since the
block-diagonal stack of banded matrices is banded with the same bandwidth.

ALTRO-style augmented Lagrangian (Howell, Jackson & Manchester 2019): the inner loop minimises
``L_A = J + Σ λ c + ½ μ c²`` over the terms active where ``c ≥ 0`` or ``λ > 0``, by Newton steps with
an Armijo backtracking line search; the outer loop updates ``λ ← max(0, λ + μ c)`` and
``μ ← min(φ μ, μ_max)`` until the largest violation is below ``violation_tolerance``. For a problem
without active constraints the first Newton step is the exact LQ solution (one iteration).

At the solution we report, per knot, the costate ``V_{x,i}`` (value-function gradient: the adjoint
of the dynamics, ``V_{x,i+1} = −∇_u L_i / dt`` and ``V_{x,0} = ∇_x ℓ_0 + V_{x,1}``), the cost-to-go
Hessian ``V_{xx,i}`` of the augmented Lagrangian (from the reverse-order Cholesky factor), and the
multipliers ``λ``. State constraints act at knots 1..N (``x_0`` is given); their multipliers at
knot 0 are reported as zero.
"""

from __future__ import annotations

import enum
import functools
import time
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lapack

from maples_drake import ocp
from maples_drake.ocp import Constraints, Problem


class SolverStatus(enum.StrEnum):
    """Why the solver stopped."""

    CONVERGED = "converged"
    ITERATION_LIMIT = "iteration_limit"
    NOT_FEASIBLE = "not_feasible"


@dataclass(frozen=True)
class SolverOptions:
    """Tolerances and penalty schedule.

    Attributes:
        violation_tolerance: stop when every ``max(c, 0)`` is below this (m for planes and
            ellipsoids' normalised values, m/s for the speed box).
        stationarity_tolerance: inner loop stops when ``‖∇_z L_A‖_∞`` is below this (cost per m).
        step_tolerance: inner loop also stops when a Newton step moves no state by more than this (m).
        max_outer_iterations: dual/penalty updates at most.
        max_inner_iterations: Newton steps per outer iteration at most.
        penalty_initial: ``μ`` at the first outer iteration.
        penalty_scaling: ``φ`` (``μ ← φ μ`` after each outer iteration that is not converged).
        penalty_max: cap on ``μ``.
    """

    violation_tolerance: float = 1e-8
    stationarity_tolerance: float = 1e-8
    step_tolerance: float = 1e-12
    max_outer_iterations: int = 30
    max_inner_iterations: int = 50
    penalty_initial: float = 100.0
    penalty_scaling: float = 10.0
    penalty_max: float = 1e10


@dataclass(frozen=True)
class ProblemBatch:
    """B problems sharing horizon, ``dt``, ``Q``, ``R`` and constraints; goals may differ.

    Attributes:
        dt: step in seconds.
        x0: (B, 3). x_ref: (B, N+1, 3). u_ref: (B, N, 3).
        weight: (B, N+1) goal weights; goal: (B, N+1, 3); goal_metric: (B, N+1, 3, 3) (eq. 2).
        Q, R: (3, 3). constraints: shared constraints.
    """

    dt: float
    x0: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    weight: np.ndarray
    goal: np.ndarray
    goal_metric: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    constraints: Constraints = field(default_factory=Constraints)

    @property
    def size(self) -> int:
        return len(self.x0)

    @property
    def horizon(self) -> int:
        return self.u_ref.shape[1]

    @classmethod
    def from_problems(cls, problems: list[Problem]) -> ProblemBatch:
        """Stacks problems that share ``dt``, ``N``, ``Q``, ``R``, ``P``, α, β and constraints."""
        first = problems[0]
        terms = [p.stage_terms() for p in problems]
        return cls(
            dt=first.dt,
            x0=np.stack([p.x0 for p in problems]).astype(float),
            x_ref=np.stack([p.x_ref for p in problems]).astype(float),
            u_ref=np.stack([p.u_ref for p in problems]).astype(float),
            weight=np.stack([t.weight for t in terms]),
            goal=np.stack([t.goal for t in terms]),
            goal_metric=np.stack([t.goal_metric for t in terms]),
            Q=np.asarray(first.Q, dtype=float),
            R=np.asarray(first.R, dtype=float),
            constraints=first.constraints,
        )


@dataclass(frozen=True)
class WarmStart:
    """An initial guess: states ``x_1..x_N``, multipliers and penalty (leading batch axis optional).

    Attributes:
        x: (B, N, 3) states at knots 1..N.
        state_multipliers: (B, N, K+E) multipliers of the state constraints at knots 1..N.
        speed_multipliers: (B, N, 6).
        penalty: (B,) ``μ`` to start from.
    """

    x: np.ndarray
    state_multipliers: np.ndarray
    speed_multipliers: np.ndarray
    penalty: np.ndarray


@dataclass(frozen=True)
class Solution:
    """The solver's answer for one problem (spec section 4).

    Attributes:
        x: (N+1, 3) optimal states, ``x[0] = x0``. u: (N, 3) optimal controls.
        value_gradient: (N+1, 3) costate ``V_{x,i}``.
        value_hessian: (N+1, 3, 3) cost-to-go Hessian ``V_{xx,i}`` of the augmented Lagrangian.
        plane_multipliers: (N+1, K); ellipsoid_multipliers: (N+1, E) (zero at knot 0).
        speed_multipliers: (N, 6) for ``[u − u_max, −u − u_max]``.
        cost: ``J`` of eq. 1 at the solution. max_violation: largest ``max(c, 0)``.
        status, outer_iterations, inner_iterations (Newton steps in all), solve_ms.
    """

    x: np.ndarray
    u: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    plane_multipliers: np.ndarray
    ellipsoid_multipliers: np.ndarray
    speed_multipliers: np.ndarray
    cost: float
    max_violation: float
    status: SolverStatus
    outer_iterations: int
    inner_iterations: int
    solve_ms: float

    @property
    def converged(self) -> bool:
        return self.status == SolverStatus.CONVERGED


@dataclass(frozen=True)
class BatchSolution:
    """:class:`Solution` fields with a leading batch axis; ``solve_ms`` is the whole batch's."""

    x: np.ndarray
    u: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    state_multipliers: np.ndarray  # (B, N+1, K+E), planes first
    speed_multipliers: np.ndarray  # (B, N, 6)
    penalty: np.ndarray  # (B,)
    cost: np.ndarray
    max_violation: np.ndarray
    status: np.ndarray  # (B,) of SolverStatus values (str)
    outer_iterations: np.ndarray
    inner_iterations: np.ndarray
    solve_ms: float
    num_planes: int

    @property
    def size(self) -> int:
        return len(self.x)

    def __getitem__(self, b: int) -> Solution:
        K = self.num_planes
        return Solution(
            x=self.x[b],
            u=self.u[b],
            value_gradient=self.value_gradient[b],
            value_hessian=self.value_hessian[b],
            plane_multipliers=self.state_multipliers[b, :, :K],
            ellipsoid_multipliers=self.state_multipliers[b, :, K:],
            speed_multipliers=self.speed_multipliers[b],
            cost=float(self.cost[b]),
            max_violation=float(self.max_violation[b]),
            status=SolverStatus(self.status[b]),
            outer_iterations=int(self.outer_iterations[b]),
            inner_iterations=int(self.inner_iterations[b]),
            solve_ms=self.solve_ms / self.size,
        )

    def shifted(self, dt: float) -> WarmStart:
        """Warm start for the next MPC step: every knot moved one step earlier, the last one
        extrapolated at the last control; multipliers shifted likewise; penalty kept."""
        x_next = self.x[:, -1] + dt * self.u[:, -1]
        x = np.concatenate([self.x[:, 2:], x_next[:, None]], axis=1)
        lam_s = np.concatenate([self.state_multipliers[:, 2:], self.state_multipliers[:, -1:]], 1)
        lam_u = np.concatenate([self.speed_multipliers[:, 1:], self.speed_multipliers[:, -1:]], 1)
        return WarmStart(
            x=x, state_multipliers=lam_s, speed_multipliers=lam_u, penalty=self.penalty
        )

    def as_warm_start(self) -> WarmStart:
        """This solution itself as the initial guess (same problem solved again)."""
        return WarmStart(
            x=self.x[:, 1:],
            state_multipliers=self.state_multipliers[:, 1:],
            speed_multipliers=self.speed_multipliers,
            penalty=self.penalty,
        )


# ---------------------------------------------------------------------------------------------
# Public entry points
# ---------------------------------------------------------------------------------------------


def solve(
    problem: Problem,
    options: SolverOptions | None = None,
    warm_start: WarmStart | Solution | None = None,
) -> Solution:
    """Solves one problem; ``warm_start`` may be a previous :class:`Solution` of it."""
    if isinstance(warm_start, Solution):
        warm_start = _warm_start_from_solution(warm_start)
    elif warm_start is not None and warm_start.x.ndim == 2:
        warm_start = WarmStart(
            x=warm_start.x[None],
            state_multipliers=warm_start.state_multipliers[None],
            speed_multipliers=warm_start.speed_multipliers[None],
            penalty=np.atleast_1d(warm_start.penalty),
        )
    return solve_batch(ProblemBatch.from_problems([problem]), options, warm_start)[0]


def _warm_start_from_solution(solution: Solution) -> WarmStart:
    lam_s = np.concatenate([solution.plane_multipliers, solution.ellipsoid_multipliers], axis=1)
    return WarmStart(
        x=solution.x[None, 1:],
        state_multipliers=lam_s[None, 1:],
        speed_multipliers=solution.speed_multipliers[None],
        penalty=np.array([SolverOptions.penalty_initial]),
    )


def solve_batch(
    batch: ProblemBatch,
    options: SolverOptions | None = None,
    warm_start: WarmStart | None = None,
) -> BatchSolution:
    """Solves B problems together (vectorised; one banded factorisation per Newton step)."""
    options = options or SolverOptions()
    start = time.perf_counter()
    data = _Data.make(batch)
    B, N, S = batch.size, batch.horizon, data.num_state_constraints
    U = 6 if batch.constraints.has_speed_box else 0
    if warm_start is None:
        z = _initial_guess(batch)
        lam_s, lam_u = np.zeros((B, N, S)), np.zeros((B, N, U))
        mu = np.full(B, options.penalty_initial)
    else:
        z = np.array(warm_start.x, dtype=float)
        lam_s = np.array(warm_start.state_multipliers, dtype=float).reshape(B, N, S)
        lam_u = np.array(warm_start.speed_multipliers, dtype=float).reshape(B, N, U)
        mu = np.maximum(np.asarray(warm_start.penalty, dtype=float), options.penalty_initial)

    status = np.full(B, SolverStatus.ITERATION_LIMIT.value, dtype=object)
    running = np.ones(B, dtype=bool)
    outer = np.zeros(B, dtype=int)
    inner = np.zeros(B, dtype=int)
    last_violation = np.full(B, np.inf)
    for _ in range(options.max_outer_iterations):
        z, steps, inner_ok = _minimize_lagrangian(data, z, lam_s, lam_u, mu, running, options)
        inner += steps
        outer += running
        c_s, c_u = data.constraint_values(z)
        violation = _max_violation(c_s, c_u)
        lam_s = np.where(
            running[:, None, None], np.maximum(0.0, lam_s + mu[:, None, None] * c_s), lam_s
        )
        lam_u = np.where(
            running[:, None, None], np.maximum(0.0, lam_u + mu[:, None, None] * c_u), lam_u
        )
        converged = running & inner_ok & (violation <= options.violation_tolerance)
        stalled = (
            running & ~converged & (mu >= options.penalty_max) & (violation > 0.5 * last_violation)
        )
        status[converged] = SolverStatus.CONVERGED.value
        status[stalled] = SolverStatus.NOT_FEASIBLE.value
        running &= ~(converged | stalled)
        mu = np.where(running, np.minimum(options.penalty_scaling * mu, options.penalty_max), mu)
        last_violation = np.where(running, violation, last_violation)
        if not running.any():
            break

    x = np.concatenate([batch.x0[:, None], z], axis=1)
    u = np.diff(x, axis=1) / batch.dt
    c_s, c_u = data.constraint_values(z)
    value_gradient = data.costate(x, u, lam_u)
    value_hessian = data.value_hessian(z, lam_s, lam_u, mu)
    zeros = np.zeros((B, 1, S))
    return BatchSolution(
        x=x,
        u=u,
        value_gradient=value_gradient,
        value_hessian=value_hessian,
        state_multipliers=np.concatenate([zeros, lam_s], axis=1),
        speed_multipliers=lam_u if U else np.zeros((B, N, 6)),
        penalty=mu,
        cost=data.cost(x, u),
        max_violation=_max_violation(c_s, c_u),
        status=status,
        outer_iterations=outer,
        inner_iterations=inner,
        solve_ms=1e3 * (time.perf_counter() - start),
        num_planes=batch.constraints.num_planes,
    )


# ---------------------------------------------------------------------------------------------
# The inner Newton loop
# ---------------------------------------------------------------------------------------------

_ARMIJO = 1e-4
_STEP_SIZES = 0.5 ** np.arange(16)


def _minimize_lagrangian(
    data: _Data,
    z: np.ndarray,
    lam_s: np.ndarray,
    lam_u: np.ndarray,
    mu: np.ndarray,
    running: np.ndarray,
    options: SolverOptions,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Newton iterations on ``L_A(·; λ, μ)`` for the running problems.

    Returns the new states (B, N, 3), the Newton steps taken per problem, and whether each
    problem's inner loop met its tolerance.
    """
    B = len(z)
    steps = np.zeros(B, dtype=int)
    done = ~running
    ok = np.zeros(B, dtype=bool)
    merit = data.merit(z, lam_s, lam_u, mu)
    for _ in range(options.max_inner_iterations):
        gradient, diagonal, off_diagonal = data.newton_system(z, lam_s, lam_u, mu)
        small = np.abs(gradient).reshape(B, -1).max(axis=1) <= options.stationarity_tolerance
        ok |= ~done & small
        done |= small
        if done.all():
            break
        step = -_banded_solve(diagonal, off_diagonal, gradient)
        slope = np.einsum("bni,bni->b", gradient, step)
        # Full step first; backtrack only the problems that fail Armijo.
        trial = data.merit(z + step, lam_s, lam_u, mu)
        alpha = np.ones(B)
        failed = trial > merit + _ARMIJO * slope
        if failed.any():
            candidates = z[:, None] + _STEP_SIZES[None, :, None, None] * step[:, None]
            merits = data.merit(candidates, lam_s[:, None], lam_u[:, None], mu[:, None])
            accept = merits <= merit[:, None] + _ARMIJO * _STEP_SIZES * slope[:, None]
            best = np.where(accept.any(axis=1), accept.argmax(axis=1), merits.argmin(axis=1))
            alpha = np.where(failed, _STEP_SIZES[best], 1.0)
            trial = np.where(failed, merits[np.arange(B), best], trial)
        update = ~done
        moved = alpha[:, None, None] * step
        z = np.where(update[:, None, None], z + moved, z)
        merit = np.where(update, trial, merit)
        steps += update
        tiny = update & (np.abs(moved).reshape(B, -1).max(axis=1) <= options.step_tolerance)
        ok |= tiny
        done |= tiny
    return z, steps, ok


def _initial_guess(batch: ProblemBatch) -> np.ndarray:
    """Roll out the operator's velocity reference from ``x0``: (B, N, 3)."""
    return batch.x0[:, None] + batch.dt * np.cumsum(batch.u_ref, axis=1)


def _max_violation(c_s: np.ndarray, c_u: np.ndarray) -> np.ndarray:
    B = len(c_s)
    worst = np.zeros(B)
    for c in (c_s, c_u):
        if c.size:
            worst = np.maximum(worst, c.reshape(B, -1).max(axis=1))
    return worst


# ---------------------------------------------------------------------------------------------
# Cost, constraints, Newton system (all vectorised over the batch)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Data:
    """Per-batch constants: the quadratic state cost ``½ xᵀ H x − bᵀ x + k`` per knot, etc."""

    batch: ProblemBatch
    H_state: np.ndarray  # (B, N+1, 3, 3)
    b_state: np.ndarray  # (B, N+1, 3)
    k_state: np.ndarray  # (B, N+1)
    R2: np.ndarray  # (3, 3) = 2R
    num_state_constraints: int

    @classmethod
    def make(cls, batch: ProblemBatch) -> _Data:
        w = batch.weight[..., None, None]
        Qw = w * batch.Q
        Pw = (1.0 - w) * batch.goal_metric
        H = 2.0 * (Qw + Pw)
        b = 2.0 * (
            np.einsum("bkij,bkj->bki", Qw, batch.x_ref) + np.einsum("bkij,bkj->bki", Pw, batch.goal)
        )
        k = np.einsum("bki,bkij,bkj->bk", batch.x_ref, Qw, batch.x_ref) + np.einsum(
            "bki,bkij,bkj->bk", batch.goal, Pw, batch.goal
        )
        cons = batch.constraints
        return cls(batch, H, b, k, 2.0 * batch.R, cons.num_planes + cons.num_ellipsoids)

    # -- values ------------------------------------------------------------------------------

    def constraint_values(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """State constraints at knots 1..N (..., N, K+E) and speed box per stage (..., N, 6|0)."""
        cons = self.batch.constraints
        c_s = ocp.state_constraints(cons, z)
        c_u = ocp.control_constraints(cons, self._controls(z))
        return c_s, c_u

    def _controls(self, z: np.ndarray) -> np.ndarray:
        """``u_i = (x_{i+1} − x_i)/dt`` for states z (B, N, 3) or candidates (B, A, N, 3)."""
        x0 = self.batch.x0 if z.ndim == 3 else self.batch.x0[:, None]
        first = np.broadcast_to(x0[..., None, :], z[..., :1, :].shape)
        return np.diff(np.concatenate([first, z], axis=-2), axis=-2) / self.batch.dt

    def cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``J`` of eq. 1 for full trajectories x (B, N+1, 3), u (B, N, 3): (B,)."""
        state = self._state_cost(x, slice(None)).sum(axis=-1)
        du = u - self.batch.u_ref
        return state + np.einsum("...ni,ij,...nj->...", du, self.batch.R, du)

    def _state_cost(self, x: np.ndarray, knots: slice) -> np.ndarray:
        H, b, k = self.H_state[:, knots], self.b_state[:, knots], self.k_state[:, knots]
        extra = x.ndim - 3  # candidate axis of the line search
        if extra:
            H, b, k = H[:, None], b[:, None], k[:, None]
        return (
            0.5 * np.einsum("...ni,...nij,...nj->...n", x, H, x)
            - np.einsum("...ni,...ni->...n", b, x)
            + k
        )

    def merit(
        self, z: np.ndarray, lam_s: np.ndarray, lam_u: np.ndarray, mu: np.ndarray
    ) -> np.ndarray:
        """``L_A`` without the constant knot-0 term: (B,) or (B, A) for candidates (B, A, N, 3)."""
        u = self._controls(z)
        du = u - (self.batch.u_ref if z.ndim == 3 else self.batch.u_ref[:, None])
        value = self._state_cost(z, slice(1, None)).sum(axis=-1)
        value = value + np.einsum("...ni,ij,...nj->...", du, self.batch.R, du)
        c_s, c_u = self.constraint_values(z)
        for c, lam in ((c_s, lam_s), (c_u, lam_u)):
            if c.shape[-1]:
                active = (c >= 0.0) | (lam > 0.0)
                m = mu[..., None, None]
                value = value + np.where(active, lam * c + 0.5 * m * c * c, 0.0).sum(axis=(-1, -2))
        return value

    # -- derivatives -------------------------------------------------------------------------

    def _control_terms(
        self, u: np.ndarray, lam_u: np.ndarray, mu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``∇_u`` of control cost + box terms (B, N, 3) and the diagonal of their GN Hessian
        beyond ``2R`` (B, N, 3)."""
        gradient = np.einsum("ij,bnj->bni", self.R2, u - self.batch.u_ref)
        extra = np.zeros_like(u)
        if self.batch.constraints.has_speed_box:
            c_u = ocp.control_constraints(self.batch.constraints, u)
            active = (c_u >= 0.0) | (lam_u > 0.0)
            coef = np.where(active, lam_u + mu[:, None, None] * c_u, 0.0)
            gradient = gradient + coef[..., :3] - coef[..., 3:]
            on = active * mu[:, None, None]
            extra = on[..., :3] + on[..., 3:]
        return gradient, extra

    def newton_system(
        self, z: np.ndarray, lam_s: np.ndarray, lam_u: np.ndarray, mu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gradient (B, N, 3) of ``L_A`` in ``z`` and its Gauss-Newton Hessian as block-tridiagonal
        diagonal (B, N, 3, 3) and sub-diagonal (B, N-1, 3, 3) blocks (knot order 1..N)."""
        dt = self.batch.dt
        u = self._controls(z)
        g_u, h_u = self._control_terms(u, lam_u, mu)
        gradient = np.einsum("bnij,bnj->bni", self.H_state[:, 1:], z) - self.b_state[:, 1:]
        diagonal = self.H_state[:, 1:].copy()
        if self.num_state_constraints:
            cons = self.batch.constraints
            c_s = ocp.state_constraints(cons, z)
            jac = ocp.state_constraint_jacobian(cons, z)  # (B, N, S, 3)
            active = (c_s >= 0.0) | (lam_s > 0.0)
            coef = np.where(active, lam_s + mu[:, None, None] * c_s, 0.0)
            gradient += np.einsum("bns,bnsi->bni", coef, jac)
            diagonal += np.einsum("bns,bnsi,bnsj->bnij", active * mu[:, None, None], jac, jac)
        g_next = np.concatenate([g_u[:, 1:], np.zeros_like(g_u[:, :1])], axis=1)
        gradient += (g_u - g_next) / dt
        Hu = self.R2 + h_u[..., None] * np.eye(3)  # (B, N, 3, 3)
        Hu_next = np.concatenate([Hu[:, 1:], np.zeros_like(Hu[:, :1])], axis=1)
        diagonal += (Hu + Hu_next) / dt**2
        off_diagonal = -Hu[:, 1:] / dt**2  # coupling of z_{j} and z_{j+1}
        return gradient, diagonal, off_diagonal

    # -- what the solution reports -----------------------------------------------------------

    def costate(self, x: np.ndarray, u: np.ndarray, lam_u: np.ndarray) -> np.ndarray:
        """``V_{x,i}`` (B, N+1, 3): ``V_{x,i+1} = −∇_u L_i / dt``, ``V_{x,0} = ∇_x ℓ_0 + V_{x,1}``."""
        g_u, _ = self._control_terms(u, lam_u, np.zeros(len(u)))
        later = -g_u / self.batch.dt  # V_x at knots 1..N
        g0 = np.einsum("bij,bj->bi", self.H_state[:, 0], x[:, 0]) - self.b_state[:, 0]
        return np.concatenate([(g0 + later[:, 0])[:, None], later], axis=1)

    def value_hessian(
        self, z: np.ndarray, lam_s: np.ndarray, lam_u: np.ndarray, mu: np.ndarray
    ) -> np.ndarray:
        """``V_{xx,i}`` (B, N+1, 3, 3) from the reverse-order Cholesky factor at the solution."""
        dt = self.batch.dt
        _, diagonal, off_diagonal = self.newton_system(z, lam_s, lam_u, mu)
        schur = _schur_complements(diagonal, off_diagonal)  # (B, N, 3, 3), knots 1..N
        _, h_u = self._control_terms(self._controls(z), lam_u, mu)
        Hu = self.R2 + h_u[..., None] * np.eye(3)
        later = schur - Hu / dt**2  # remove stage i-1's control term from knot i
        M = Hu[:, 0] / dt**2
        first = self.H_state[:, 0] + M - M @ np.linalg.solve(schur[:, 0], M)
        return np.concatenate([first[:, None], later], axis=1)


# ---------------------------------------------------------------------------------------------
# Banded linear algebra
# ---------------------------------------------------------------------------------------------

_KD = 5  # lower bandwidth of a block-tridiagonal matrix with 3x3 blocks


@functools.lru_cache(maxsize=64)
def _band_indices(B: int, N: int) -> tuple[np.ndarray, ...]:
    """Indices that scatter reversed-order blocks into LAPACK lower band storage ``ab[i-j, j]``."""
    r_d, c_d = np.tril_indices(3)
    r_o, c_o = np.indices((3, 3)).reshape(2, -1)
    base = 3 * np.arange(B * N).reshape(B, N)  # first column of each block
    diag_rows = np.broadcast_to(r_d - c_d, (B, N, 6)).ravel()
    diag_cols = (base[..., None] + c_d).ravel()
    off_rows = np.broadcast_to(3 + r_o - c_o, (B, N - 1, 9)).ravel()
    off_cols = (base[:, :-1, None] + c_o).ravel()
    return diag_rows, diag_cols, off_rows, off_cols, r_d, c_d, r_o, c_o


def _band_matrix(diagonal: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """LAPACK lower band storage of the block-tridiagonal matrix in reverse knot order."""
    B, N = diagonal.shape[:2]
    diag_rows, diag_cols, off_rows, off_cols, r_d, c_d, r_o, c_o = _band_indices(B, N)
    ab = np.zeros((_KD + 1, 3 * B * N))
    # Reverse order: block m is knot N-m; the sub-diagonal block between m and m+1 couples
    # knots N-m and N-m-1, i.e. off_diagonal[N-2-m] transposed (rows: the earlier knot).
    D = diagonal[:, ::-1]
    O = np.swapaxes(off_diagonal[:, ::-1], -1, -2)
    ab[diag_rows, diag_cols] = D[..., r_d, c_d].ravel()
    if N > 1:
        ab[off_rows, off_cols] = O[..., r_o, c_o].ravel()
    return ab


def _banded_solve(diagonal: np.ndarray, off_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solves the block-tridiagonal SPD systems (B, N, 3) in one LAPACK ``dpbsv`` call."""
    B, N = rhs.shape[:2]
    ab = _band_matrix(diagonal, off_diagonal)
    _, solution, info = lapack.dpbsv(ab, rhs[:, ::-1].reshape(-1), lower=1, overwrite_ab=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"Newton system not positive definite (dpbsv info {info})")
    return solution.reshape(B, N, 3)[:, ::-1]


def _schur_complements(diagonal: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """``S_i`` (B, N, 3, 3): the Hessian block of knot i after eliminating knots i+1..N."""
    B, N = diagonal.shape[:2]
    factor, info = lapack.dpbtrf(_band_matrix(diagonal, off_diagonal), lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"Hessian not positive definite (dpbtrf info {info})")
    diag_rows, diag_cols, _, _, r_d, c_d, _, _ = _band_indices(B, N)
    L = np.zeros((B, N, 3, 3))
    L[..., r_d, c_d] = factor[diag_rows, diag_cols].reshape(B, N, 6)
    S = L @ np.swapaxes(L, -1, -2)
    return S[:, ::-1]
