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
from collections.abc import Callable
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

    violation_tolerance: float = 1e-6
    stationarity_tolerance: float = 1e-8
    step_tolerance: float = 1e-12
    max_outer_iterations: int = 30
    max_inner_iterations: int = 50
    penalty_initial: float = 1000.0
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
        if len(problems) == 1:
            t = first.stage_terms()
            return cls(
                dt=first.dt,
                x0=np.asarray(first.x0, dtype=float)[None],
                x_ref=np.asarray(first.x_ref, dtype=float)[None],
                u_ref=np.asarray(first.u_ref, dtype=float)[None],
                weight=t.weight[None],
                goal=t.goal[None],
                goal_metric=t.goal_metric[None],
                Q=np.asarray(first.Q, dtype=float),
                R=np.asarray(first.R, dtype=float),
                constraints=first.constraints,
            )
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
        value_hessian: (N+1, 3, 3) cost-to-go Hessian ``V_{xx,i}`` of the augmented Lagrangian
            (computed on first access).
        plane_multipliers: (N+1, K); ellipsoid_multipliers: (N+1, E) (zero at knot 0).
        speed_multipliers: (N, 6) for ``[u − u_max, −u − u_max]``.
        cost: ``J`` of eq. 1 at the solution. max_violation: largest ``max(c, 0)``.
        status, outer_iterations, inner_iterations (Newton steps in all), solve_ms.
    """

    x: np.ndarray
    u: np.ndarray
    value_gradient: np.ndarray
    plane_multipliers: np.ndarray
    ellipsoid_multipliers: np.ndarray
    speed_multipliers: np.ndarray
    cost: float
    max_violation: float
    status: SolverStatus
    outer_iterations: int
    inner_iterations: int
    solve_ms: float
    _value_hessian: Callable[[], np.ndarray] = field(repr=False)

    @functools.cached_property
    def value_hessian(self) -> np.ndarray:
        """(N+1, 3, 3) ``V_xx``, factorised on first access (not part of ``solve_ms``)."""
        return self._value_hessian()

    @property
    def converged(self) -> bool:
        return self.status == SolverStatus.CONVERGED


@dataclass(frozen=True)
class BatchSolution:  # cached_property needs a __dict__: frozen is fine, slots are not
    """:class:`Solution` fields with a leading batch axis; ``solve_ms`` is the whole batch's."""

    x: np.ndarray
    u: np.ndarray
    value_gradient: np.ndarray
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
    _value_hessian: Callable[[], np.ndarray] = field(repr=False)

    @property
    def size(self) -> int:
        return len(self.x)

    @functools.cached_property
    def value_hessian(self) -> np.ndarray:
        """(B, N+1, 3, 3) ``V_xx``, factorised on first access (not part of ``solve_ms``)."""
        return self._value_hessian()

    def __getitem__(self, b: int) -> Solution:
        K = self.num_planes
        return Solution(
            x=self.x[b],
            u=self.u[b],
            value_gradient=self.value_gradient[b],
            plane_multipliers=self.state_multipliers[b, :, :K],
            ellipsoid_multipliers=self.state_multipliers[b, :, K:],
            speed_multipliers=self.speed_multipliers[b],
            cost=float(self.cost[b]),
            max_violation=float(self.max_violation[b]),
            status=SolverStatus(self.status[b]),
            outer_iterations=int(self.outer_iterations[b]),
            inner_iterations=int(self.inner_iterations[b]),
            solve_ms=self.solve_ms / self.size,
            _value_hessian=lambda: self.value_hessian[b],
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
        lam_u = np.array(warm_start.speed_multipliers, dtype=float).reshape(B, N, -1)[..., :U]
        mu = np.maximum(np.asarray(warm_start.penalty, dtype=float), options.penalty_initial)

    status = np.full(B, SolverStatus.ITERATION_LIMIT.value, dtype=object)
    running = np.ones(B, dtype=bool)
    outer = np.zeros(B, dtype=int)
    inner = np.zeros(B, dtype=int)
    last_violation = np.full(B, np.inf)
    point = data.point(z, lam_s, lam_u)
    for _ in range(options.max_outer_iterations):
        point, steps, inner_ok = _minimize_lagrangian(
            data, point, lam_s, lam_u, mu, running, options
        )
        inner += steps
        outer += running
        violation = _max_violation(point.c_s, point.c_u)
        consistent = np.ones(B, dtype=bool)
        if S or U:
            grow = running[:, None, None]
            m = mu[:, None, None]
            m_s = m * data.state_penalty_scale
            # ALTRO's terms act where λ > 0 even when λ + μc < 0; the inner minimum then holds
            # for the multipliers λ + μc, not for max(0, λ + μc): not yet a KKT point.
            trial_s, trial_u = lam_s + m_s * point.c_s, lam_u + m * point.c_u
            consistent = ~_any(point.active_s & (trial_s < 0.0)) & ~_any(
                point.active_u & (trial_u < 0.0)
            )
            lam_s = np.where(grow, np.maximum(0.0, trial_s), lam_s) if S else lam_s
            lam_u = np.where(grow, np.maximum(0.0, trial_u), lam_u) if U else lam_u
        if data.linear_constraints and (S or U):
            # ALTRO's final phase: Newton projection onto the active constraints (exact for
            # linear ones); accepted where it is feasible and its multipliers are non-negative.
            attempt = running & inner_ok & (violation > options.violation_tolerance)
            if attempt.any():
                projected, nu_s, nu_u, good = data.project(point, lam_s, lam_u, options)
                good &= attempt
                if good.any():
                    point = projected.select(good, point)
                    pick = good[:, None, None]
                    lam_s = np.where(pick, nu_s, lam_s) if S else lam_s
                    lam_u = np.where(pick, nu_u, lam_u) if U else lam_u
                    violation = np.where(good, _max_violation(point.c_s, point.c_u), violation)
                    inner += good
        # Converged: feasible, and complementary (no multiplier left on a slack constraint, as a
        # warm start's stale multipliers could leave).
        slack = np.maximum(_max_slack(lam_s, point.c_s), _max_slack(lam_u, point.c_u))
        tolerance = options.violation_tolerance
        converged = (
            running & inner_ok & consistent & (violation <= tolerance) & (slack <= tolerance)
        )
        stalled = (
            running & ~converged & (mu >= options.penalty_max) & (violation > 0.5 * last_violation)
        )
        status[converged] = SolverStatus.CONVERGED.value
        status[stalled] = SolverStatus.NOT_FEASIBLE.value
        running &= ~(converged | stalled)
        if not running.any():
            break
        mu = np.where(running, np.minimum(options.penalty_scaling * mu, options.penalty_max), mu)
        last_violation = np.where(running, violation, last_violation)
        point = point.with_multipliers(lam_s, lam_u)

    z, u = point.z, point.u
    x = np.concatenate([batch.x0[:, None], z], axis=1)
    final = point.with_multipliers(lam_s, lam_u)
    return BatchSolution(
        x=x,
        u=u,
        value_gradient=data.costate(x, u, lam_u),
        state_multipliers=np.concatenate([np.zeros((B, 1, S)), lam_s], axis=1),
        speed_multipliers=lam_u if U else np.zeros((B, N, 6)),
        penalty=mu,
        cost=data.cost(x, u),
        max_violation=_max_violation(point.c_s, point.c_u),
        status=status,
        outer_iterations=outer,
        inner_iterations=inner,
        solve_ms=1e3 * (time.perf_counter() - start),
        num_planes=batch.constraints.num_planes,
        _value_hessian=functools.partial(data.value_hessian, final, lam_s, lam_u, mu),
    )


# ---------------------------------------------------------------------------------------------
# The inner Newton loop
# ---------------------------------------------------------------------------------------------

_ARMIJO = 1e-4
ELLIPSOID_PENALTY_SCALE = 100.0  # tuned on the shipped ellipsoid examples
_STEP_SIZES = 0.5 ** np.arange(16)


class _Point:
    """An iterate and what the inner loop reuses of it (batch leading axis).

    ``z`` (B, N, 3) states at knots 1..N; ``u`` (B, N, 3) controls; ``c_s`` (B, N, S) state and
    ``c_u`` (B, N, U) speed-box constraint values; ``active_s``, ``active_u`` the ALTRO activation;
    ``merit`` (B,) the augmented Lagrangian, computed only when a line search needs it.
    """

    __slots__ = ("z", "u", "c_s", "c_u", "active_s", "active_u", "merit")
    _FIELDS = __slots__

    def __init__(self, z, u, c_s, c_u, active_s, active_u, merit=None):
        self.z, self.u, self.c_s, self.c_u = z, u, c_s, c_u
        self.active_s, self.active_u, self.merit = active_s, active_u, merit

    def with_multipliers(self, lam_s: np.ndarray, lam_u: np.ndarray) -> _Point:
        """The same states with the activation of new multipliers (merit to be recomputed)."""
        return _Point(
            self.z, self.u, self.c_s, self.c_u, _active(self.c_s, lam_s), _active(self.c_u, lam_u)
        )

    def select(self, mask: np.ndarray, other: _Point) -> _Point:
        """This point where ``mask`` (B,) holds, ``other`` elsewhere."""
        if mask.all():
            return self
        if not mask.any():
            return other
        picked = []
        for name in self._FIELDS:
            a, b = getattr(self, name), getattr(other, name)
            if a is None or b is None:
                picked.append(None)
            else:
                picked.append(np.where(mask.reshape(-1, *([1] * (a.ndim - 1))), a, b))
        return _Point(*picked)


def _active(c: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """ALTRO's activation: the penalty acts where ``c ≥ 0`` or ``λ > 0``."""
    return (c >= 0.0) | (lam > 0.0) if c.shape[-1] else c.astype(bool)


def _minimize_lagrangian(
    data: _Data,
    point: _Point,
    lam_s: np.ndarray,
    lam_u: np.ndarray,
    mu: np.ndarray,
    running: np.ndarray,
    options: SolverOptions,
) -> tuple[_Point, np.ndarray, np.ndarray]:
    """Newton iterations on ``L_A(·; λ, μ)`` for the running problems.

    With linear constraints only (planes, speed box), ``L_A`` is piecewise quadratic and its
    Hessian is exact: a full Newton step that keeps the activation pattern lands on the minimiser,
    which ends the inner loop without another gradient or merit evaluation. Otherwise an Armijo
    backtracking line search on ``L_A`` safeguards the step.

    Returns the new point, the Newton steps taken per problem, and whether each problem's inner
    loop met its tolerance.
    """
    B = len(point.z)
    steps = np.zeros(B, dtype=int)
    done = ~running
    ok = np.zeros(B, dtype=bool)
    curved = not data.linear_constraints
    for _ in range(options.max_inner_iterations):
        gradient, diagonal, off_diagonal = data.newton_system(point, lam_s, lam_u, mu, curved)
        small = np.abs(gradient).reshape(B, -1).max(axis=1) <= options.stationarity_tolerance
        ok |= ~done & small
        done |= small
        if done.all():
            break
        try:
            step = -_banded_solve(diagonal, off_diagonal, gradient)
        except np.linalg.LinAlgError:  # indefinite with the ellipsoids' curvature: Gauss-Newton
            _, diagonal, off_diagonal = data.newton_system(point, lam_s, lam_u, mu)
            step = -_banded_solve(diagonal, off_diagonal, gradient)
        trial = data.point(point.z + step, lam_s, lam_u)
        exact = np.zeros(B, dtype=bool)
        if not curved:
            exact = _same(trial.active_s, point.active_s) & _same(trial.active_u, point.active_u)
        alpha = np.ones(B)
        if not exact.all():
            slope = np.einsum("bni,bni->b", gradient, step)
            if point.merit is None:
                point.merit = data.merit(point, lam_s, lam_u, mu)
            trial.merit = data.merit(trial, lam_s, lam_u, mu)
            failed = ~exact & (trial.merit > point.merit + _ARMIJO * slope)
            if failed.any():
                candidates = point.z[:, None] + _STEP_SIZES[None, :, None, None] * step[:, None]
                tried = data.point(candidates, lam_s[:, None], lam_u[:, None])
                merits = data.merit(tried, lam_s[:, None], lam_u[:, None], mu[:, None])
                accept = merits <= point.merit[:, None] + _ARMIJO * _STEP_SIZES * slope[:, None]
                best = np.where(accept.any(axis=1), accept.argmax(axis=1), merits.argmin(axis=1))
                alpha = np.where(failed, _STEP_SIZES[best], 1.0)
                backtracked = data.point(point.z + alpha[:, None, None] * step, lam_s, lam_u)
                backtracked.merit = merits[np.arange(B), best]
                trial = backtracked.select(failed, trial)
        update = ~done
        point = trial.select(update, point)
        steps += update
        moved = alpha * np.abs(step).reshape(B, -1).max(axis=1)
        finished = update & (exact | (moved <= options.step_tolerance))
        ok |= finished
        done |= finished
        if done.all():
            break
    return point, steps, ok


def _same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per problem: do two activation patterns (B, N, C) agree?"""
    if a.shape[-1] == 0:
        return np.ones(len(a), dtype=bool)
    return (a == b).reshape(len(a), -1).all(axis=1)


def _initial_guess(batch: ProblemBatch) -> np.ndarray:
    """Roll out the operator's velocity reference from ``x0``: (B, N, 3)."""
    return batch.x0[:, None] + batch.dt * np.cumsum(batch.u_ref, axis=1)


def _any(mask: np.ndarray) -> np.ndarray:
    """(B,) whether any entry of a (B, ...) mask is set."""
    return mask.reshape(len(mask), -1).any(axis=1)


def _max_slack(lam: np.ndarray, c: np.ndarray) -> np.ndarray:
    """(B,) largest ``−c`` over the constraints that carry a multiplier ``λ > 0``."""
    if not c.shape[-1]:
        return np.zeros(len(c))
    return np.where(lam > 0.0, -c, 0.0).reshape(len(c), -1).max(axis=1)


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
    """Per-batch constants: the state cost ``½ xᵀ H x − bᵀ x + k`` per knot and the constant part
    of the Newton matrix."""

    batch: ProblemBatch
    H_state: np.ndarray  # (B, N+1, 3, 3)
    b_state: np.ndarray  # (B, N+1, 3)
    k_state: np.ndarray  # (B, N+1)
    R2: np.ndarray  # (3, 3) = 2R
    diagonal: np.ndarray  # (B, N, 3, 3) Hessian blocks of knots 1..N without constraint terms
    off_diagonal: np.ndarray  # (1, N-1, 3, 3) coupling of knots j and j+1 without constraint terms
    plane_outer: np.ndarray  # (K, 3, 3) n nᵀ
    state_penalty_scale: np.ndarray  # (S,) per-constraint factor on μ (see make)
    num_state_constraints: int
    linear_constraints: bool

    @classmethod
    def make(cls, batch: ProblemBatch) -> _Data:
        w = batch.weight[..., None, None]
        Qw = w * batch.Q
        Pw = (1.0 - w) * batch.goal_metric
        H = 2.0 * (Qw + Pw)
        Qx = (Qw @ batch.x_ref[..., None])[..., 0]
        Pg = (Pw @ batch.goal[..., None])[..., 0]
        b = 2.0 * (Qx + Pg)
        k = np.einsum("bki,bki->bk", batch.x_ref, Qx) + np.einsum("bki,bki->bk", batch.goal, Pg)
        R2 = 2.0 * batch.R
        N, dt2 = batch.horizon, batch.dt**2
        diagonal = H[:, 1:] + (2.0 / dt2) * R2  # knots 1..N-1 appear in two control terms,
        diagonal[:, -1] -= R2 / dt2  # knot N in one
        off_diagonal = np.empty((1, max(N - 1, 0), 3, 3))
        off_diagonal[:] = -R2 / dt2
        cons = batch.constraints
        normals = cons.plane_normals
        return cls(
            batch=batch,
            H_state=H,
            b_state=b,
            k_state=k,
            R2=R2,
            diagonal=diagonal,
            off_diagonal=off_diagonal,
            plane_outer=normals[:, :, None] * normals[:, None, :],
            # Per-constraint penalties in the ALTRO manner, normalised so that μ ‖∇c‖² is alike:
            # a unit-normal plane has ‖∇c‖ = 1, an ellipsoid ‖∇c‖ ≈ 2 / r on its surface.
            state_penalty_scale=np.concatenate(
                [
                    np.ones(cons.num_planes),
                    ELLIPSOID_PENALTY_SCALE * cons.ellipsoid_radii.min(axis=1) ** 2 / 4.0,
                ]
            ),
            num_state_constraints=cons.num_planes + cons.num_ellipsoids,
            linear_constraints=cons.num_ellipsoids == 0,
        )

    # -- values ------------------------------------------------------------------------------

    def _controls(self, z: np.ndarray) -> np.ndarray:
        """``u_i = (x_{i+1} − x_i)/dt`` for states z (B, N, 3) or candidates (B, A, N, 3)."""
        u = np.empty_like(z)
        np.subtract(
            z[..., 0, :], self.batch.x0 if z.ndim == 3 else self.batch.x0[:, None], out=u[..., 0, :]
        )
        np.subtract(z[..., 1:, :], z[..., :-1, :], out=u[..., 1:, :])
        u *= 1.0 / self.batch.dt
        return u

    def point(self, z: np.ndarray, lam_s: np.ndarray, lam_u: np.ndarray) -> _Point:
        """Controls, constraint values and activation at states z (B, N, 3) or (B, A, N, 3)."""
        cons = self.batch.constraints
        u = self._controls(z)
        c_s = ocp.state_constraints(cons, z)
        c_u = ocp.control_constraints(cons, u)
        return _Point(z, u, c_s, c_u, _active(c_s, lam_s), _active(c_u, lam_u))

    def merit(self, p: _Point, lam_s: np.ndarray, lam_u: np.ndarray, mu: np.ndarray) -> np.ndarray:
        """``L_A`` at a point, (B,) or (B, A) for line-search candidates (then the multipliers
        carry a candidate axis of size 1 and ``mu`` is (B, 1))."""
        z = p.z
        H, b, u_ref = self.H_state[:, 1:], self.b_state[:, 1:], self.batch.u_ref
        if z.ndim == 4:
            H, b, u_ref = H[:, None], b[:, None], u_ref[:, None]
        Hz = (H @ z[..., None])[..., 0]
        du = p.u - u_ref
        value = np.einsum("...ni,...ni->...", z, 0.5 * Hz - b)
        value += np.einsum("...ni,...ni->...", du, du @ self.batch.R)
        m_u = mu[..., None, None]
        for c, lam, active, m in (
            (p.c_s, lam_s, p.active_s, m_u * self.state_penalty_scale),
            (p.c_u, lam_u, p.active_u, m_u),
        ):
            if c.shape[-1]:
                terms = np.where(active, c * (lam + 0.5 * m * c), 0.0)
                value += terms.reshape(*terms.shape[:-2], -1).sum(axis=-1)
        return value

    def cost(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """``J`` of eq. 1 for full trajectories x (B, N+1, 3), u (B, N, 3): (B,)."""
        Hx = (self.H_state @ x[..., None])[..., 0]
        state = np.sum(x * (0.5 * Hx - self.b_state), axis=(-1, -2)) + self.k_state.sum(axis=-1)
        du = u - self.batch.u_ref
        return state + np.sum(du * (du @ self.batch.R), axis=(-1, -2))

    # -- derivatives -------------------------------------------------------------------------

    def _control_gradient(
        self, p: _Point, lam_u: np.ndarray, mu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """``∇_u`` of the control cost and speed-box terms (B, N, 3), and the extra diagonal of
        their Gauss-Newton Hessian beyond ``2R`` (B, N, 3), or None without a speed box."""
        gradient = (p.u - self.batch.u_ref) @ self.R2
        if not p.c_u.shape[-1]:
            return gradient, None
        coef = np.where(p.active_u, lam_u + mu[:, None, None] * p.c_u, 0.0)
        on = p.active_u * mu[:, None, None]
        return gradient + coef[..., :3] - coef[..., 3:], on[..., :3] + on[..., 3:]

    def cost_gradient(self, p: _Point) -> np.ndarray:
        """``∇_z J`` (B, N, 3) of the cost alone."""
        gradient = (self.H_state[:, 1:] @ p.z[..., None])[..., 0] - self.b_state[:, 1:]
        g_u = (p.u - self.batch.u_ref) @ self.R2
        gradient += g_u / self.batch.dt
        gradient[:, :-1] -= g_u[:, 1:] / self.batch.dt
        return gradient

    def newton_system(
        self,
        p: _Point,
        lam_s: np.ndarray,
        lam_u: np.ndarray,
        mu: np.ndarray,
        exact_hessian: bool = False,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gradient (B, N, 3) of ``L_A`` in ``z`` and its Hessian as block-tridiagonal diagonal
        (B, N, 3, 3) and coupling (B|1, N-1, 3, 3) blocks (knot order 1..N).

        The Hessian is exact for planes and the speed box. For ellipsoids it is Gauss-Newton
        (``μ ∇c ∇cᵀ``) unless ``exact_hessian`` adds their negative curvature too."""
        dt = self.batch.dt
        cons = self.batch.constraints
        gradient = (self.H_state[:, 1:] @ p.z[..., None])[..., 0] - self.b_state[:, 1:]
        diagonal = self.diagonal
        if self.num_state_constraints:
            K = cons.num_planes
            m = mu[:, None, None] * self.state_penalty_scale
            coef = np.where(p.active_s, lam_s + m * p.c_s, 0.0)
            weight = p.active_s * m
            if K:
                gradient = gradient - coef[..., :K] @ cons.plane_normals
                outer = weight[..., :K] @ self.plane_outer.reshape(K, 9)
                diagonal = diagonal + outer.reshape(*outer.shape[:-1], 3, 3)
            if cons.num_ellipsoids:
                jac = ocp.state_constraint_jacobian(
                    Constraints(
                        ellipsoid_centers=cons.ellipsoid_centers,
                        ellipsoid_radii=cons.ellipsoid_radii,
                    ),
                    p.z,
                )  # (B, N, E, 3)
                gradient = gradient + np.einsum("bne,bnei->bni", coef[..., K:], jac)
                diagonal = diagonal + np.einsum("bne,bnei,bnej->bnij", weight[..., K:], jac, jac)
                if exact_hessian:  # + (λ + μc) ∇²c, ∇²c = −2 diag(1/r²): negative curvature
                    curvature = -2.0 * coef[..., K:] @ (1.0 / cons.ellipsoid_radii**2)
                    diagonal = diagonal + curvature[..., None] * np.eye(3)
        g_u, h_u = self._control_gradient(p, lam_u, mu)
        gradient = gradient + g_u / dt
        gradient[:, :-1] -= g_u[:, 1:] / dt
        off_diagonal = self.off_diagonal
        if h_u is not None:
            h = h_u / dt**2
            h_sum = h.copy()
            h_sum[:, :-1] += h[:, 1:]
            diagonal = diagonal + h_sum[..., None] * np.eye(3)
            off_diagonal = off_diagonal - h[:, 1:, :, None] * np.eye(3)
        return gradient, diagonal, off_diagonal

    def project(
        self, p: _Point, lam_s: np.ndarray, lam_u: np.ndarray, options: SolverOptions
    ) -> tuple[_Point, np.ndarray, np.ndarray, np.ndarray]:
        """Newton step onto the active linear constraints (planes, speed box) with exact KKT
        multipliers: ``min J`` s.t. ``c_A = 0`` from ``z`` solves ``H Δ + ∇J + C_Aᵀ ν = 0``,
        ``c_A + C_A Δ = 0`` by the Schur complement ``C_A H⁻¹ C_Aᵀ`` (batched, padded). Constraints
        whose ``ν`` comes out negative leave the active set and the step is solved again (a few
        rounds of a primal active-set method).

        Returns the projected point, the multipliers (B, N, S) and (B, N, U), and per problem
        whether the projection is a KKT point (feasible within tolerance, ``ν ≥ 0``).
        """
        B = len(p.z)
        active = np.concatenate([p.active_s, p.active_u], axis=-1)  # (B, N, S+U)
        gradient = self.cost_gradient(p)
        fail = (p, lam_s, lam_u, np.zeros(B, dtype=bool))
        for _ in range(4):
            try:
                z, multipliers = self._solve_active_set(p, active, gradient)
            except np.linalg.LinAlgError:
                return fail
            negative = multipliers < 0.0
            if not negative.any():
                break
            active &= ~negative
        else:
            return fail
        S = p.c_s.shape[-1]
        nu_s, nu_u = multipliers[..., :S], multipliers[..., S:]
        projected = self.point(z, nu_s, nu_u)
        feasible = _max_violation(projected.c_s, projected.c_u) <= options.violation_tolerance
        return projected, nu_s, nu_u, feasible

    def _solve_active_set(
        self, p: _Point, active: np.ndarray, gradient: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The equality-constrained QP step of :meth:`project` for one active set (B, N, S+U)."""
        B, N = p.z.shape[:2]
        dt = self.batch.dt
        normals = self.batch.constraints.plane_normals
        S = p.c_s.shape[-1]
        counts = active.reshape(B, -1).sum(axis=1)
        k_max = max(int(counts.max()), 1)
        b_idx, n_idx, c_idx = np.nonzero(active)
        slot = np.arange(len(b_idx)) - np.concatenate([[0], np.cumsum(counts)[:-1]])[b_idx]
        # Constraint rows in z-space: C (B, k_max, N, 3), values c (B, k_max).
        C = np.zeros((B, k_max, N, 3))
        c = np.zeros((B, k_max))
        c[b_idx, slot] = np.concatenate([p.c_s, p.c_u], axis=-1)[b_idx, n_idx, c_idx]
        plane = c_idx < S
        C[b_idx[plane], slot[plane], n_idx[plane]] = -normals[c_idx[plane]]
        bb, sb, nb, cb = b_idx[~plane], slot[~plane], n_idx[~plane], c_idx[~plane] - S
        axis, sign = cb % 3, np.where(cb < 3, 1.0, -1.0) / dt  # ∂(±u_n)/∂z_n
        C[bb, sb, nb, axis] = sign
        earlier = nb > 0  # u_n also depends on z_{n-1}, with the opposite sign
        C[bb[earlier], sb[earlier], nb[earlier] - 1, axis[earlier]] = -sign[earlier]
        rhs = np.concatenate([gradient[..., None], np.moveaxis(C, 1, -1)], axis=-1)
        solved = _banded_solve(self.diagonal, self.off_diagonal, rhs)  # (B, N, 3, 1 + k_max)
        h, Y = solved[..., 0], np.moveaxis(solved[..., 1:], -1, 1)  # H⁻¹∇J, H⁻¹C_Aᵀ
        schur = np.einsum("bknj,blnj->bkl", C, Y)
        residual = c - np.einsum("bknj,bnj->bk", C, h)
        padding = np.arange(k_max) >= counts[:, None]
        schur[padding] = 0.0
        schur[:, np.arange(k_max), np.arange(k_max)] += padding
        residual[padding] = 0.0
        nu = np.linalg.solve(schur, residual[..., None])[..., 0]
        z = p.z - h - np.einsum("bk,bknj->bnj", nu, Y)
        multipliers = np.zeros(active.shape)
        multipliers[b_idx, n_idx, c_idx] = nu[b_idx, slot]
        return z, multipliers

    # -- what the solution reports -----------------------------------------------------------

    def costate(self, x: np.ndarray, u: np.ndarray, lam_u: np.ndarray) -> np.ndarray:
        """``V_{x,i}`` (B, N+1, 3): ``V_{x,i+1} = −∇_u L_i / dt``, ``V_{x,0} = ∇_x ℓ_0 + V_{x,1}``.

        ``∇_u L_i = 2R(u_i − u_{d,i}) + λ_iᵀ ∂c/∂u`` with the converged multipliers.
        """
        g_u = (u - self.batch.u_ref) @ self.R2
        if lam_u.shape[-1]:
            g_u = g_u + lam_u[..., :3] - lam_u[..., 3:]
        later = -g_u / self.batch.dt  # V_x at knots 1..N
        g0 = (self.H_state[:, 0] @ x[:, 0, :, None])[..., 0] - self.b_state[:, 0]
        return np.concatenate([(g0 + later[:, 0])[:, None], later], axis=1)

    def value_hessian(
        self, p: _Point, lam_s: np.ndarray, lam_u: np.ndarray, mu: np.ndarray
    ) -> np.ndarray:
        """``V_{xx,i}`` (B, N+1, 3, 3) from the reverse-order Cholesky factor at the solution."""
        dt2 = self.batch.dt**2
        _, diagonal, off_diagonal = self.newton_system(p, lam_s, lam_u, mu)
        schur = _schur_complements(diagonal, off_diagonal)  # (B, N, 3, 3), knots 1..N
        _, h_u = self._control_gradient(p, lam_u, mu)
        Hu = np.broadcast_to(self.R2, schur.shape)
        if h_u is not None:
            Hu = Hu + h_u[..., None] * np.eye(3)
        later = schur - Hu / dt2  # remove stage i-1's control term from knot i
        M = Hu[:, 0] / dt2
        first = self.H_state[:, 0] + M - M @ np.linalg.solve(schur[:, 0], M)
        return np.concatenate([first[:, None], later], axis=1)


# ---------------------------------------------------------------------------------------------
# Banded linear algebra
# ---------------------------------------------------------------------------------------------

_KD = 5  # lower bandwidth of a block-tridiagonal matrix with 3x3 blocks


@functools.lru_cache(maxsize=64)
def _band_layout(B: int, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Where each Hessian entry goes in LAPACK lower band storage of the reverse-order matrix.

    The matrix is ordered knot N first (block ``m`` is knot ``N − m``), so that its Cholesky
    factorisation eliminates the last knot first, as the Riccati recursion does. Band storage is
    ``ab[i − j, j] = A[i, j]``, held as the C-order (n, 6) buffer of a Fortran (6, n) array, so
    entry ``(row, col)`` is at ``6 col + row``.

    Returns ``(diag_take, diag_put, off_take, off_put, off_take_shared)``: indices into
    ``diagonal.ravel()`` (B, N, 3, 3) and ``off_diagonal.ravel()`` (B, N-1, 3, 3) — or (1, N-1, 3,
    3) shared by the batch — and the buffer positions they go to.
    """
    b, j, r, c = np.meshgrid(*map(np.arange, (B, N, 3, 3)), indexing="ij")
    lower = (r >= c).ravel()
    column = b * 3 * N + 3 * (N - 1 - j) + c
    diag_take = np.flatnonzero(lower)
    diag_put = (6 * column + (r - c)).ravel()[lower]
    # The sub-diagonal block below block m (knot j+1 = N-m) holds A[z_j, z_{j+1}] = off[j]ᵀ.
    b, j, r, c = np.meshgrid(*map(np.arange, (B, max(N - 1, 0), 3, 3)), indexing="ij")
    column = b * 3 * N + 3 * (N - 2 - j) + c
    off_take = (((b * (N - 1) + j) * 3 + c) * 3 + r).ravel()
    off_put = (6 * column + 3 + r - c).ravel()
    off_take_shared = off_take % (9 * max(N - 1, 1))  # one coupling set for the whole batch
    return diag_take, diag_put, off_take, off_put, off_take_shared


def _band_matrix(diagonal: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """Fortran-ordered (6, 3BN) lower band storage of the batch's reverse-order matrices."""
    B, N = diagonal.shape[:2]
    diag_take, diag_put, off_take, off_put, off_take_shared = _band_layout(B, N)
    buffer = np.zeros(18 * B * N)
    buffer[diag_put] = diagonal.ravel()[diag_take]
    if N > 1:
        shared = len(off_diagonal) == 1
        buffer[off_put] = off_diagonal.ravel()[off_take_shared if shared else off_take]
    return buffer.reshape(3 * B * N, 6).T


def _banded_solve(diagonal: np.ndarray, off_diagonal: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solves the block-tridiagonal SPD systems in one LAPACK ``dpbsv`` call.

    ``rhs`` is (B, N, 3), or (B, N, 3, M) for M right-hand sides; the solution has its shape."""
    B, N = rhs.shape[:2]
    ab = _band_matrix(diagonal, off_diagonal)
    flat = rhs[:, ::-1].reshape(3 * B * N, -1)
    _, solution, info = lapack.dpbsv(ab, flat, lower=1, overwrite_ab=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"Newton system not positive definite (dpbsv info {info})")
    return solution.reshape(rhs.shape)[:, ::-1]


def _schur_complements(diagonal: np.ndarray, off_diagonal: np.ndarray) -> np.ndarray:
    """``S_i`` (B, N, 3, 3): the Hessian block of knot i after eliminating knots i+1..N.

    The 3×3 diagonal blocks ``L_i`` of the reverse-order Cholesky factor satisfy
    ``L_i L_iᵀ = S_i``."""
    B, N = diagonal.shape[:2]
    factor, info = lapack.dpbtrf(_band_matrix(diagonal, off_diagonal), lower=1)
    if info != 0:
        raise np.linalg.LinAlgError(f"Hessian not positive definite (dpbtrf info {info})")
    diag_take, diag_put, *_ = _band_layout(B, N)
    L = np.zeros(9 * B * N)
    L[diag_take] = np.asfortranarray(factor).T.ravel()[diag_put]
    L = L.reshape(B, N, 3, 3)
    return L @ np.swapaxes(L, -1, -2)
