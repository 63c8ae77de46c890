"""Augmented-Lagrangian iLQR for the MAPLES problem (spec section 4), exact and structure-exploiting.

Notation as in :mod:`maples_drake.ocp`. The dynamics ``x_{i+1} = x_i + dt u_i`` have ``A = I`` and
``B = dt I``, so iLQR's backward/forward pass is a Newton step of the problem written in the states
alone: with ``z = (x_1, …, x_N)`` and ``u_i = (x_{i+1} − x_i)/dt``, the Hessian of the augmented
Lagrangian is block tridiagonal with 3×3 blocks, and its block Cholesky factorisation eliminating
the last knot first *is* the Riccati recursion: its Schur complements give the cost-to-go Hessians
``V_xx``. The loops over knots run compiled (numba), one problem per thread for large batches.

ALTRO-style augmented Lagrangian (Howell, Jackson & Manchester 2019): the inner loop minimises
``L_A = J + Σ λ c + ½ μ c²`` over the terms active where ``c ≥ 0`` or ``λ > 0``, by Newton steps with
an Armijo backtracking line search; the outer loop updates ``λ ← max(0, λ + μ c)`` and
``μ ← min(φ μ, μ_max)``. For linear constraints (planes, speed box) ALTRO's final active-set
projection lands on the exact KKT point. For a problem without active constraints the first Newton
step is the exact LQ solution (one iteration). "Converged" means a KKT point to tolerance: feasible,
complementary, and with multipliers consistent with the inner minimum.

At the solution we report, per knot, the costate ``V_{x,i}`` (value-function gradient: the adjoint
of the dynamics, ``V_{x,i+1} = −∇_u L_i / dt`` and ``V_{x,0} = ∇_x ℓ_0 + V_{x,1}``), the cost-to-go
Hessian ``V_{xx,i}`` of the augmented Lagrangian, and the multipliers ``λ``. State constraints act
at knots 1..N (``x_0`` is given); their multipliers at knot 0 are reported as zero.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numba
import numpy as np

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
        value_hessian: (N+1, 3, 3) cost-to-go Hessian ``V_{xx,i}`` of the augmented Lagrangian.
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
    value_hessian: np.ndarray

    @property
    def converged(self) -> bool:
        return self.status == SolverStatus.CONVERGED


@dataclass(frozen=True)
class BatchSolution:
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
    value_hessian: np.ndarray  # (B, N+1, 3, 3)

    @property
    def size(self) -> int:
        return len(self.x)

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
            value_hessian=self.value_hessian[b],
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
    """Solves B problems, each independently (in parallel threads for large batches).

    The first call compiles the kernel (about a minute; cached on disk for later processes)."""
    kernel = _solve_all_parallel if batch.size >= _PARALLEL_BATCH else _solve_all
    if kernel not in _WARM:  # compile, or load from the disk cache, before the clock starts
        _run(kernel, _ONE_STEP_PROBLEM, SolverOptions(), None)
        _WARM.add(kernel)
    return _run(kernel, batch, options or SolverOptions(), warm_start)


def _run(kernel, batch: ProblemBatch, options: SolverOptions, warm_start: WarmStart | None):
    start = time.perf_counter()
    B, N = batch.size, batch.horizon
    cons = batch.constraints
    K, E = cons.num_planes, cons.num_ellipsoids
    S = K + E
    if warm_start is None:  # the kernel rolls out u_ref from x0 where μ is NaN
        z0 = np.empty((B, N, 3))
        lam_s0, lam_u0 = np.zeros((B, N, S)), np.zeros((B, N, 6))
        mu0 = np.full(B, np.nan)
    else:
        z0 = np.array(warm_start.x, dtype=float).reshape(B, N, 3)
        lam_s0 = np.array(warm_start.state_multipliers, dtype=float).reshape(B, N, S)
        lam_u0 = np.zeros((B, N, 6))
        if cons.has_speed_box:
            lam_u0[:] = np.asarray(warm_start.speed_multipliers, dtype=float).reshape(B, N, 6)
        mu0 = np.maximum(
            np.broadcast_to(np.asarray(warm_start.penalty, dtype=float), (B,)),
            options.penalty_initial,
        )
    settings = np.array(
        [
            options.violation_tolerance,
            options.stationarity_tolerance,
            options.step_tolerance,
            options.max_outer_iterations,
            options.max_inner_iterations,
            options.penalty_scaling,
            options.penalty_max,
            cons.u_max if cons.has_speed_box else np.inf,
            options.penalty_initial,
            ELLIPSOID_PENALTY_SCALE,
            4 * numba.get_num_threads(),  # work chunks of the parallel kernel
        ]
    )
    out_x = np.empty((B, N + 1, 3))
    out_u = np.empty((B, N, 3))
    out_vx = np.empty((B, N + 1, 3))
    out_vxx = np.empty((B, N + 1, 3, 3))
    out_lam_s = np.zeros((B, N + 1, S))
    out_lam_u = np.zeros((B, N, 6))
    out_scalars = np.empty((B, 6))  # cost, violation, status, outer, inner, penalty
    kernel(
        _c(batch.x0),
        _c(batch.x_ref),
        _c(batch.u_ref),
        _c(batch.weight),
        _c(batch.goal),
        _c(batch.goal_metric),
        _c(batch.Q),
        _c(batch.R),
        float(batch.dt),
        _c(cons.plane_normals).reshape(K, 3),
        _c(cons.plane_offsets).reshape(K),
        _c(cons.ellipsoid_centers).reshape(E, 3),
        _c(cons.ellipsoid_radii).reshape(E, 3),
        settings,
        _c(z0),
        _c(lam_s0),
        _c(lam_u0),
        _c(mu0),
        out_x,
        out_u,
        out_vx,
        out_vxx,
        out_lam_s,
        out_lam_u,
        out_scalars,
    )
    status = _STATUS_NAMES[out_scalars[:, 2].astype(int)]
    return BatchSolution(
        x=out_x,
        u=out_u,
        value_gradient=out_vx,
        state_multipliers=out_lam_s,
        speed_multipliers=out_lam_u,
        penalty=out_scalars[:, 5].copy(),
        cost=out_scalars[:, 0].copy(),
        max_violation=out_scalars[:, 1].copy(),
        status=status,
        outer_iterations=out_scalars[:, 3].astype(int),
        inner_iterations=out_scalars[:, 4].astype(int),
        solve_ms=1e3 * (time.perf_counter() - start),
        num_planes=K,
        value_hessian=out_vxx,
    )


_WARM: set = set()  # kernels already run in this process


def _c(a) -> np.ndarray:
    """A C-contiguous, writable float64 array (one compiled signature for every caller)."""
    return np.require(a, dtype=np.float64, requirements=("C", "W"))


_ONE_STEP_PROBLEM = ProblemBatch(
    dt=0.1,
    x0=np.zeros((1, 3)),
    x_ref=np.zeros((1, 2, 3)),
    u_ref=np.zeros((1, 1, 3)),
    weight=np.ones((1, 2)),
    goal=np.zeros((1, 2, 3)),
    goal_metric=np.zeros((1, 2, 3, 3)),
    Q=np.eye(3),
    R=np.eye(3),
)


ELLIPSOID_PENALTY_SCALE = 100.0
"""Per-constraint penalties in the ALTRO manner are normalised so that ``μ ‖∇c‖²`` is alike: a
unit-normal plane has ``‖∇c‖ = 1``, an ellipsoid ``‖∇c‖ ≈ 2/r`` on its surface; this factor on top
was tuned on the shipped ellipsoid examples."""

_PARALLEL_BATCH = 64  # batches at least this large are solved in parallel threads
_STATUS_NAMES = np.array([s.value for s in SolverStatus], dtype=object)  # kernel codes 0, 1, 2
_CONVERGED, _ITERATION_LIMIT, _NOT_FEASIBLE = 0, 1, 2


# ---------------------------------------------------------------------------------------------
# The compiled solver. Notation: z_j = x_{j+1} (j = 0..N-1) are the unknowns, u_j = (z_j − z_{j-1})/dt
# with z_{-1} = x0. Constraint values: c_s (N, S) planes then ellipsoids at knots 1..N, c_u (N, 6)
# the speed box [u − u_max, −u − u_max] (absent when u_max = inf).
# ---------------------------------------------------------------------------------------------

_jit = numba.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _cholesky3(A, L):
    """L Lᵀ = A for a 3×3 SPD block; False if A is not positive definite."""
    a = A[0, 0]
    if not a > 0.0:
        return False
    l00 = np.sqrt(a)
    l10 = A[1, 0] / l00
    l20 = A[2, 0] / l00
    a = A[1, 1] - l10 * l10
    if not a > 0.0:
        return False
    l11 = np.sqrt(a)
    l21 = (A[2, 1] - l20 * l10) / l11
    a = A[2, 2] - l20 * l20 - l21 * l21
    if not a > 0.0:
        return False
    L[0, 0], L[1, 0], L[2, 0] = l00, l10, l20
    L[0, 1], L[1, 1], L[2, 1] = 0.0, l11, l21
    L[0, 2], L[1, 2], L[2, 2] = 0.0, 0.0, np.sqrt(a)
    return True


@_jit
def _cholesky_solve3(L, r, out):
    """out = (L Lᵀ)⁻¹ r for 3-vectors (out may alias r)."""
    y0 = r[0] / L[0, 0]
    y1 = (r[1] - L[1, 0] * y0) / L[1, 1]
    y2 = (r[2] - L[2, 0] * y0 - L[2, 1] * y1) / L[2, 2]
    x2 = y2 / L[2, 2]
    x1 = (y1 - L[2, 1] * x2) / L[1, 1]
    out[0] = (y0 - L[1, 0] * x1 - L[2, 0] * x2) / L[0, 0]
    out[1] = x1
    out[2] = x2


@_jit
def _factor(D, O, L, Sinv, W):
    """Block Cholesky of the block-tridiagonal matrix, eliminating the last knot first.

    D (N, 3, 3) diagonal blocks, O (N-1, 3, 3) with O[j] = A[z_{j+1}, z_j]. Writes L[j], the
    Cholesky factor of the Schur complement ``S_j = D_j − O_jᵀ S_{j+1}⁻¹ O_j`` (the Riccati
    recursion: S_j is the Hessian of knot j after eliminating the knots after it), its inverse
    Sinv[j], and W[j] = S_{j+1}⁻¹ O_j. False if the matrix is not positive definite.
    """
    N = D.shape[0]
    S = np.empty((3, 3))
    col = np.empty(3)
    for j in range(N - 1, -1, -1):
        for r in range(3):
            for c in range(3):
                acc = D[j, r, c]
                if j < N - 1:
                    for m in range(3):
                        acc -= O[j, m, r] * W[j, m, c]
                S[r, c] = acc
        if not _cholesky3(S, L[j]):
            return False
        for c in range(3):
            col[0], col[1], col[2] = 0.0, 0.0, 0.0
            col[c] = 1.0
            _cholesky_solve3(L[j], col, col)
            for r in range(3):
                Sinv[j, r, c] = col[r]
        if j > 0:  # W[j-1] = S_j⁻¹ O[j-1]
            for r in range(3):
                for c in range(3):
                    acc = 0.0
                    for m in range(3):
                        acc += Sinv[j, r, m] * O[j - 1, m, c]
                    W[j - 1, r, c] = acc
    return True


@_jit
def _block_solve(Sinv, W, O, r, out):
    """Solves the factored system for one right-hand side r (N, 3) into out (N, 3)."""
    N = r.shape[0]
    y = np.empty((N, 3))
    for i in range(3):
        y[N - 1, i] = (
            Sinv[N - 1, i, 0] * r[N - 1, 0]
            + Sinv[N - 1, i, 1] * r[N - 1, 1]
            + Sinv[N - 1, i, 2] * r[N - 1, 2]
        )
    for j in range(N - 2, -1, -1):
        t0 = r[j, 0] - (
            O[j, 0, 0] * y[j + 1, 0] + O[j, 1, 0] * y[j + 1, 1] + O[j, 2, 0] * y[j + 1, 2]
        )
        t1 = r[j, 1] - (
            O[j, 0, 1] * y[j + 1, 0] + O[j, 1, 1] * y[j + 1, 1] + O[j, 2, 1] * y[j + 1, 2]
        )
        t2 = r[j, 2] - (
            O[j, 0, 2] * y[j + 1, 0] + O[j, 1, 2] * y[j + 1, 1] + O[j, 2, 2] * y[j + 1, 2]
        )
        for i in range(3):
            y[j, i] = Sinv[j, i, 0] * t0 + Sinv[j, i, 1] * t1 + Sinv[j, i, 2] * t2
    for i in range(3):
        out[0, i] = y[0, i]
    for j in range(N - 1):
        for i in range(3):
            out[j + 1, i] = y[j + 1, i] - (
                W[j, i, 0] * out[j, 0] + W[j, i, 1] * out[j, 1] + W[j, i, 2] * out[j, 2]
            )


@_jit
def _dense_cholesky_solve(A, r, out):
    """out = A⁻¹ r for a small SPD matrix (A is overwritten); False if A is not (numerically)
    positive definite."""
    n = A.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(A[i, i]))
    for k in range(n):
        d = A[k, k]
        for m in range(k):
            d -= A[k, m] * A[k, m]
        if not d > 1e-12 * scale:
            return False
        d = np.sqrt(d)
        A[k, k] = d
        for i in range(k + 1, n):
            acc = A[i, k]
            for m in range(k):
                acc -= A[i, m] * A[k, m]
            A[i, k] = acc / d
    for i in range(n):
        acc = r[i]
        for m in range(i):
            acc -= A[i, m] * out[m]
        out[i] = acc / A[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for m in range(i + 1, n):
            acc -= A[m, i] * out[m]
        out[i] = acc / A[i, i]
    return True


@_jit
def _controls(x0, z, dt, u):
    N = z.shape[0]
    for i in range(3):
        u[0, i] = (z[0, i] - x0[i]) / dt
    for j in range(1, N):
        for i in range(3):
            u[j, i] = (z[j, i] - z[j - 1, i]) / dt


@_jit
def _constraints(z, u, normals, offsets, centers, radii, u_max, c_s, c_u):
    N = z.shape[0]
    K = offsets.shape[0]
    E = centers.shape[0]
    for j in range(N):
        for p in range(K):
            c_s[j, p] = offsets[p] - (
                normals[p, 0] * z[j, 0] + normals[p, 1] * z[j, 1] + normals[p, 2] * z[j, 2]
            )
        for e in range(E):
            acc = 1.0
            for i in range(3):
                s = (z[j, i] - centers[e, i]) / radii[e, i]
                acc -= s * s
            c_s[j, K + e] = acc
        if u_max < np.inf:
            for i in range(3):
                c_u[j, i] = u[j, i] - u_max
                c_u[j, 3 + i] = -u[j, i] - u_max


@_jit
def _activation(c, lam, active):
    """ALTRO: a penalty term acts where ``c ≥ 0`` or ``λ > 0``. Returns the number active."""
    count = 0
    for j in range(c.shape[0]):
        for m in range(c.shape[1]):
            on = c[j, m] >= 0.0 or lam[j, m] > 0.0
            active[j, m] = on
            count += on
    return count


@_jit
def _merit(z, u, u_ref, H, b, R, c_s, c_u, lam_s, lam_u, act_s, act_u, mu_s, mu, has_box):
    """``L_A`` without the constant knot-0 term."""
    N = z.shape[0]
    S = c_s.shape[1]
    value = 0.0
    for j in range(N):
        for r in range(3):
            hz = 0.0
            for c in range(3):
                hz += H[j + 1, r, c] * z[j, c]
            value += z[j, r] * (0.5 * hz - b[j + 1, r])
        for r in range(3):
            ru = 0.0
            for c in range(3):
                ru += R[r, c] * (u[j, c] - u_ref[j, c])
            value += (u[j, r] - u_ref[j, r]) * ru
        for m in range(S):
            if act_s[j, m]:
                c = c_s[j, m]
                value += c * (lam_s[j, m] + 0.5 * mu * mu_s[m] * c)
        if has_box:
            for m in range(6):
                if act_u[j, m]:
                    c = c_u[j, m]
                    value += c * (lam_u[j, m] + 0.5 * mu * c)
    return value


@_jit
def _newton_system(
    z, u, u_ref, H, b, R, dt, normals, centers, radii, c_s, c_u, lam_s, lam_u, act_s, act_u,
    mu_s, mu, has_box, curvature, cost_only, g, D, O,
):  # fmt: skip
    """Gradient g (N, 3) of ``L_A`` (or of J alone) and its Hessian blocks D (N,3,3), O (N-1,3,3).

    Exact for planes and the speed box; ellipsoids add ``μ ∇c∇cᵀ`` and, with ``curvature``,
    their negative curvature ``(λ + μc) ∇²c``."""
    N = z.shape[0]
    K = normals.shape[0]
    E = centers.shape[0]
    g_u = np.empty((N, 3))
    h_u = np.zeros((N, 3))
    for j in range(N):
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += 2.0 * R[r, c] * (u[j, c] - u_ref[j, c])
            g_u[j, r] = acc
        if has_box and not cost_only:
            for i in range(3):
                if act_u[j, i]:
                    g_u[j, i] += lam_u[j, i] + mu * c_u[j, i]
                    h_u[j, i] += mu
                if act_u[j, 3 + i]:
                    g_u[j, i] -= lam_u[j, 3 + i] + mu * c_u[j, 3 + i]
                    h_u[j, i] += mu
    for j in range(N):
        for r in range(3):
            acc = -b[j + 1, r]
            for c in range(3):
                acc += H[j + 1, r, c] * z[j, c]
                D[j, r, c] = H[j + 1, r, c]
            acc += g_u[j, r] / dt
            if j + 1 < N:
                acc -= g_u[j + 1, r] / dt
            g[j, r] = acc
        for r in range(3):
            for c in range(3):
                hu = 2.0 * R[r, c] + (h_u[j, r] if r == c else 0.0)
                D[j, r, c] += hu / (dt * dt)
                if j + 1 < N:
                    hn = 2.0 * R[r, c] + (h_u[j + 1, r] if r == c else 0.0)
                    D[j, r, c] += hn / (dt * dt)
                    O[j, r, c] = -hn / (dt * dt)
        if cost_only:
            continue
        for p in range(K):
            if act_s[j, p]:
                m = mu * mu_s[p]
                coef = lam_s[j, p] + m * c_s[j, p]
                for r in range(3):
                    g[j, r] -= coef * normals[p, r]
                    for c in range(3):
                        D[j, r, c] += m * normals[p, r] * normals[p, c]
        for e in range(E):
            if act_s[j, K + e]:
                m = mu * mu_s[K + e]
                coef = lam_s[j, K + e] + m * c_s[j, K + e]
                grad = np.empty(3)
                for i in range(3):
                    grad[i] = -2.0 * (z[j, i] - centers[e, i]) / (radii[e, i] * radii[e, i])
                for r in range(3):
                    g[j, r] += coef * grad[r]
                    for c in range(3):
                        D[j, r, c] += m * grad[r] * grad[c]
                    if curvature:
                        D[j, r, r] -= 2.0 * coef / (radii[e, r] * radii[e, r])


@_jit
def _max_violation(c_s, c_u, has_box):
    worst = 0.0
    for j in range(c_s.shape[0]):
        for m in range(c_s.shape[1]):
            worst = max(worst, c_s[j, m])
        if has_box:
            for m in range(6):
                worst = max(worst, c_u[j, m])
    return worst


@_jit
def _project(
    z, u, x0, u_ref, H, b, R, dt, normals, offsets, centers, radii, u_max, act_s, act_u, has_box,
    violation_tolerance, z_out, nu_s, nu_u,
):  # fmt: skip
    """ALTRO's final phase for linear constraints: the Newton step onto the active constraints
    with exact KKT multipliers. ``min J`` s.t. ``c_A = 0`` solves ``H Δ + ∇J + C_Aᵀ ν = 0``,
    ``c_A + C_A Δ = 0`` by the Schur complement ``C_A H⁻¹ C_Aᵀ``; constraints whose ν comes out
    negative leave the active set and the step is solved again (a few rounds of a primal
    active-set method). True when the result is a KKT point (ν ≥ 0, feasible)."""
    N = z.shape[0]
    K = normals.shape[0]
    S = act_s.shape[1]
    g = np.empty((N, 3))
    D = np.empty((N, 3, 3))
    O = np.empty((max(N - 1, 1), 3, 3))
    dummy = np.zeros((N, S))
    dummy_u = np.zeros((N, 6))
    _newton_system(
        z, u, u_ref, H, b, R, dt, normals, centers, radii, dummy, dummy_u, dummy, dummy_u, act_s,
        act_u, np.ones(S), 0.0, has_box, False, True, g, D, O,
    )  # fmt: skip
    L = np.empty((N, 3, 3))
    Sinv = np.empty((N, 3, 3))
    W = np.empty((max(N - 1, 1), 3, 3))
    if not _factor(D, O, L, Sinv, W):
        return False
    h = np.empty((N, 3))
    _block_solve(Sinv, W, O, g, h)  # H⁻¹ ∇J
    on_s = act_s.copy()
    on_u = act_u.copy()
    c_s = np.empty((N, S))
    c_u = np.empty((N, 6))
    for _round in range(4):
        # Active constraints: (knot, index) with index < K a plane, K + i a box row i.
        count = 0
        for j in range(N):
            for p in range(K):
                count += on_s[j, p]
            if has_box:
                for m in range(6):
                    count += on_u[j, m]
        if count == 0:
            return False
        knot = np.empty(count, dtype=np.int64)
        which = np.empty(count, dtype=np.int64)
        n = 0
        for j in range(N):
            for p in range(K):
                if on_s[j, p]:
                    knot[n], which[n] = j, p
                    n += 1
            if has_box:
                for m in range(6):
                    if on_u[j, m]:
                        knot[n], which[n] = j, K + m
                        n += 1
        C = np.zeros((count, N, 3))
        value = np.empty(count)
        for a in range(count):
            j, m = knot[a], which[a]
            if m < K:
                for i in range(3):
                    C[a, j, i] = -normals[m, i]
                value[a] = offsets[m] - (
                    normals[m, 0] * z[j, 0] + normals[m, 1] * z[j, 1] + normals[m, 2] * z[j, 2]
                )
            else:
                axis = (m - K) % 3
                sign = 1.0 if m - K < 3 else -1.0
                C[a, j, axis] = sign / dt
                if j > 0:
                    C[a, j - 1, axis] = -sign / dt
                value[a] = sign * u[j, axis] - u_max
        Y = np.empty((count, N, 3))
        for a in range(count):
            _block_solve(Sinv, W, O, C[a], Y[a])  # H⁻¹ C_aᵀ
        schur = np.empty((count, count))
        residual = np.empty(count)
        for a in range(count):  # each row of C_A touches knot j (and j-1 for the speed box)
            j = knot[a]
            first = j - 1 if (which[a] >= K and j > 0) else j
            acc = value[a]
            for jj in range(first, j + 1):
                for i in range(3):
                    acc -= C[a, jj, i] * h[jj, i]
            residual[a] = acc
            for c in range(count):
                acc = 0.0
                for jj in range(first, j + 1):
                    for i in range(3):
                        acc += C[a, jj, i] * Y[c, jj, i]
                schur[a, c] = acc
        nu = np.empty(count)
        if not _dense_cholesky_solve(schur, residual, nu):  # dependent active constraints
            return False
        negative = False
        for a in range(count):
            if nu[a] < 0.0:
                negative = True
                j, m = knot[a], which[a]
                if m < K:
                    on_s[j, m] = False
                else:
                    on_u[j, m - K] = False
        if negative:
            continue
        for j in range(N):
            for i in range(3):
                acc = z[j, i] - h[j, i]
                for a in range(count):
                    acc -= nu[a] * Y[a, j, i]
                z_out[j, i] = acc
        nu_s[:] = 0.0
        nu_u[:] = 0.0
        for a in range(count):
            j, m = knot[a], which[a]
            if m < K:
                nu_s[j, m] = nu[a]
            else:
                nu_u[j, m - K] = nu[a]
        u_new = np.empty((N, 3))
        _controls(x0, z_out, dt, u_new)
        _constraints(z_out, u_new, normals, offsets, centers, radii, u_max, c_s, c_u)
        return _max_violation(c_s, c_u, has_box) <= violation_tolerance
    return False


@_jit
def _solve_one(
    x0, u_ref, H, b, kc, R, dt, normals, offsets, centers, radii, mu_s, settings, z, lam_s, lam_u,
    mu, out_vx, out_vxx, out_lam_s, out_lam_u, out_scalars,
):  # fmt: skip
    """AL-iLQR for one problem; z, lam_s, lam_u hold the warm start and return the solution."""
    violation_tolerance, stationarity_tolerance, step_tolerance = (
        settings[0],
        settings[1],
        settings[2],
    )
    max_outer, max_inner = int(settings[3]), int(settings[4])
    phi, mu_max, u_max = settings[5], settings[6], settings[7]
    has_box = u_max < np.inf
    N = z.shape[0]
    K = normals.shape[0]
    E = centers.shape[0]
    S = K + E
    linear = E == 0
    u = np.empty((N, 3))
    c_s = np.zeros((N, S))
    c_u = np.zeros((N, 6))
    act_s = np.zeros((N, S), dtype=np.bool_)
    act_u = np.zeros((N, 6), dtype=np.bool_)
    g = np.empty((N, 3))
    D = np.empty((N, 3, 3))
    O = np.empty((max(N - 1, 1), 3, 3))
    L = np.empty((N, 3, 3))
    Sinv = np.empty((N, 3, 3))
    W = np.empty((max(N - 1, 1), 3, 3))
    step = np.empty((N, 3))
    zt = np.empty((N, 3))
    ut = np.empty((N, 3))
    ct_s = np.zeros((N, S))
    ct_u = np.zeros((N, 6))
    at_s = np.zeros((N, S), dtype=np.bool_)
    at_u = np.zeros((N, 6), dtype=np.bool_)
    z_proj = np.empty((N, 3))
    nu_s = np.zeros((N, S))
    nu_u = np.zeros((N, 6))

    _controls(x0, z, dt, u)
    _constraints(z, u, normals, offsets, centers, radii, u_max, c_s, c_u)
    status = _ITERATION_LIMIT
    outer = 0
    inner = 0
    last_violation = np.inf
    violation = 0.0
    for _ in range(max_outer):
        outer += 1
        # ---- inner loop: Newton (iLQR) steps on L_A(·; λ, μ) ----
        _activation(c_s, lam_s, act_s)
        _activation(c_u, lam_u, act_u)
        merit = np.nan
        inner_ok = False
        for _it in range(max_inner):
            _newton_system(
                z, u, u_ref, H, b, R, dt, normals, centers, radii, c_s, c_u, lam_s, lam_u, act_s,
                act_u, mu_s, mu, has_box, not linear, False, g, D, O,
            )  # fmt: skip
            gmax = 0.0
            for j in range(N):
                for i in range(3):
                    gmax = max(gmax, abs(g[j, i]))
            if gmax <= stationarity_tolerance:
                inner_ok = True
                break
            if not _factor(D, O, L, Sinv, W):  # indefinite with ellipsoid curvature: Gauss-Newton
                _newton_system(
                    z, u, u_ref, H, b, R, dt, normals, centers, radii, c_s, c_u, lam_s, lam_u,
                    act_s, act_u, mu_s, mu, has_box, False, False, g, D, O,
                )  # fmt: skip
                _factor(D, O, L, Sinv, W)
            _block_solve(Sinv, W, O, g, step)
            slope = 0.0
            for j in range(N):
                for i in range(3):
                    step[j, i] = -step[j, i]
                    slope += g[j, i] * step[j, i]
            alpha = 1.0
            exact = False
            for _ls in range(16):
                for j in range(N):
                    for i in range(3):
                        zt[j, i] = z[j, i] + alpha * step[j, i]
                _controls(x0, zt, dt, ut)
                _constraints(zt, ut, normals, offsets, centers, radii, u_max, ct_s, ct_u)
                _activation(ct_s, lam_s, at_s)
                _activation(ct_u, lam_u, at_u)
                if alpha == 1.0 and linear:
                    same = True
                    for j in range(N):
                        for m in range(S):
                            same &= at_s[j, m] == act_s[j, m]
                        for m in range(6):
                            same &= at_u[j, m] == act_u[j, m]
                    if same:  # piecewise quadratic and unchanged piece: the exact minimiser
                        exact = True
                        break
                if np.isnan(merit):
                    merit = _merit(
                        z, u, u_ref, H, b, R, c_s, c_u, lam_s, lam_u, act_s, act_u, mu_s, mu,
                        has_box,
                    )  # fmt: skip
                trial = _merit(
                    zt, ut, u_ref, H, b, R, ct_s, ct_u, lam_s, lam_u, at_s, at_u, mu_s, mu, has_box
                )
                if trial <= merit + 1e-4 * alpha * slope:
                    merit = trial
                    break
                alpha *= 0.5
            else:
                merit = np.nan
            z[:] = zt
            u[:] = ut
            c_s[:] = ct_s
            c_u[:] = ct_u
            act_s[:] = at_s
            act_u[:] = at_u
            inner += 1
            moved = 0.0
            for j in range(N):
                for i in range(3):
                    moved = max(moved, abs(alpha * step[j, i]))
            if exact or moved <= step_tolerance:
                inner_ok = True
                break
        # ---- outer loop: multipliers, projection, convergence ----
        violation = _max_violation(c_s, c_u, has_box)
        consistent = True
        for j in range(N):
            for m in range(S):
                trial_lam = lam_s[j, m] + mu * mu_s[m] * c_s[j, m]
                consistent &= not (act_s[j, m] and trial_lam < 0.0)
                lam_s[j, m] = max(0.0, trial_lam)
            if has_box:
                for m in range(6):
                    trial_lam = lam_u[j, m] + mu * c_u[j, m]
                    consistent &= not (act_u[j, m] and trial_lam < 0.0)
                    lam_u[j, m] = max(0.0, trial_lam)
        if linear and (S > 0 or has_box) and inner_ok and violation > violation_tolerance:
            if _project(
                z, u, x0, u_ref, H, b, R, dt, normals, offsets, centers, radii, u_max, act_s,
                act_u, has_box, violation_tolerance, z_proj, nu_s, nu_u,
            ):  # fmt: skip
                z[:] = z_proj
                lam_s[:] = nu_s
                lam_u[:] = nu_u
                _controls(x0, z, dt, u)
                _constraints(z, u, normals, offsets, centers, radii, u_max, c_s, c_u)
                violation = _max_violation(c_s, c_u, has_box)
                consistent = True
                inner += 1
        slack = 0.0  # no multiplier may be left on a slack constraint (stale warm starts)
        for j in range(N):
            for m in range(S):
                if lam_s[j, m] > 0.0:
                    slack = max(slack, -c_s[j, m])
            if has_box:
                for m in range(6):
                    if lam_u[j, m] > 0.0:
                        slack = max(slack, -c_u[j, m])
        tol = violation_tolerance
        if inner_ok and consistent and violation <= tol and slack <= tol:
            status = _CONVERGED
            break
        if mu >= mu_max and violation > 0.5 * last_violation:
            status = _NOT_FEASIBLE
            break
        last_violation = violation
        mu = min(phi * mu, mu_max)

    # ---- what the solution reports ----
    # Costate: V_{x,j+1} = −∇_u L_j / dt; V_{x,0} = ∇_x ℓ_0(x0) + V_{x,1}.
    for j in range(N):
        for r in range(3):
            acc = 0.0
            for c in range(3):
                acc += 2.0 * R[r, c] * (u[j, c] - u_ref[j, c])
            if has_box:
                acc += lam_u[j, r] - lam_u[j, 3 + r]
            out_vx[j + 1, r] = -acc / dt
    for r in range(3):
        acc = -b[0, r]
        for c in range(3):
            acc += H[0, r, c] * x0[c]
        out_vx[0, r] = acc + out_vx[1, r]
    # Cost-to-go Hessians from the Schur complements at the solution: V_xx,j+1 = S_j − Hu_j/dt².
    _activation(c_s, lam_s, act_s)
    _activation(c_u, lam_u, act_u)
    _newton_system(
        z, u, u_ref, H, b, R, dt, normals, centers, radii, c_s, c_u, lam_s, lam_u, act_s, act_u,
        mu_s, mu, has_box, False, False, g, D, O,
    )  # fmt: skip
    _factor(D, O, L, Sinv, W)
    dt2 = dt * dt
    M = np.empty((3, 3))
    for j in range(N):
        for r in range(3):
            for c in range(3):
                s = 0.0
                for m in range(3):
                    s += L[j, r, m] * L[j, c, m]
                hu = 2.0 * R[r, c]
                if r == c and has_box:
                    hu += mu * (act_u[j, r] + act_u[j, 3 + r])
                out_vxx[j + 1, r, c] = s - hu / dt2
                if j == 0:
                    M[r, c] = hu / dt2
    # V_xx,0 = H_0 + M − M S_0⁻¹ M with M the first stage's control Hessian / dt².
    col = np.empty(3)
    for c in range(3):
        for r in range(3):
            col[r] = M[r, c]
        _cholesky_solve3(L[0], col, col)
        for r in range(3):
            acc = H[0, r, c] + M[r, c]
            for m in range(3):
                acc -= M[r, m] * col[m]
            out_vxx[0, r, c] = acc
    # Cost J of eq. 1.
    cost = kc[0]
    for r in range(3):
        hx = 0.0
        for c in range(3):
            hx += H[0, r, c] * x0[c]
        cost += x0[r] * (0.5 * hx - b[0, r])
    for j in range(N):
        cost += kc[j + 1]
        for r in range(3):
            hz = 0.0
            ru = 0.0
            for c in range(3):
                hz += H[j + 1, r, c] * z[j, c]
                ru += R[r, c] * (u[j, c] - u_ref[j, c])
            cost += z[j, r] * (0.5 * hz - b[j + 1, r]) + (u[j, r] - u_ref[j, r]) * ru
    for j in range(N):
        for m in range(S):
            out_lam_s[j + 1, m] = lam_s[j, m]
        if has_box:
            for m in range(6):
                out_lam_u[j, m] = lam_u[j, m]
    out_scalars[0] = cost
    out_scalars[1] = violation
    out_scalars[2] = status
    out_scalars[3] = outer
    out_scalars[4] = inner
    out_scalars[5] = mu


@_jit
def _solve_range(
    begin, end, x0, x_ref, u_ref, weight, goal, metric, Q, R, dt, normals, offsets, centers, radii,
    settings, z, lam_s, lam_u, mu, out_x, out_u, out_vx, out_vxx, out_lam_s, out_lam_u,
    out_scalars,
):  # fmt: skip
    N = z.shape[1]
    K, E = normals.shape[0], centers.shape[0]
    mu_s = np.ones(K + E)  # per-constraint penalty factors (see ELLIPSOID_PENALTY_SCALE)
    for e in range(E):
        mu_s[K + e] = settings[9] * min(radii[e, 0], radii[e, 1], radii[e, 2]) ** 2 / 4.0
    H = np.empty((N + 1, 3, 3))
    b = np.empty((N + 1, 3))
    kc = np.empty(N + 1)
    for p in range(begin, end):
        _state_cost(x_ref[p], weight[p], goal[p], metric[p], Q, H, b, kc)
        zp = z[p].copy()
        mu_p = mu[p]
        if np.isnan(mu_p):  # cold start: roll out the operator's velocity from x0
            mu_p = settings[8]
            for i in range(3):
                zp[0, i] = x0[p, i] + dt * u_ref[p, 0, i]
            for j in range(1, N):
                for i in range(3):
                    zp[j, i] = zp[j - 1, i] + dt * u_ref[p, j, i]
        ls = lam_s[p].copy()
        lu = lam_u[p].copy()
        _solve_one(
            x0[p], u_ref[p], H, b, kc, R, dt, normals, offsets, centers, radii, mu_s,
            settings, zp, ls, lu, mu_p, out_vx[p], out_vxx[p], out_lam_s[p], out_lam_u[p],
            out_scalars[p],
        )  # fmt: skip
        out_x[p, 0] = x0[p]
        out_x[p, 1:] = zp
        _controls(x0[p], zp, dt, out_u[p])


@_jit
def _state_cost(x_ref, weight, goal, metric, Q, H, b, kc):
    """The state cost of eq. 1 per knot as ``½ xᵀ H x − bᵀ x + k``:
    ``H = 2(w Q + (1 − w) P̃)``, ``b = 2(w Q x_d + (1 − w) P̃ g*)``, ``k = w x_dᵀQx_d + (1−w) g*ᵀP̃g*``."""
    for n in range(x_ref.shape[0]):
        w = weight[n]
        k = 0.0
        for r in range(3):
            qx = 0.0
            pg = 0.0
            for c in range(3):
                q = w * Q[r, c]
                pm = (1.0 - w) * metric[n, r, c]
                H[n, r, c] = 2.0 * (q + pm)
                qx += q * x_ref[n, c]
                pg += pm * goal[n, c]
            b[n, r] = 2.0 * (qx + pg)
            k += x_ref[n, r] * qx + goal[n, r] * pg
        kc[n] = k


@_jit
def _solve_all(
    x0, x_ref, u_ref, weight, goal, metric, Q, R, dt, normals, offsets, centers, radii,
    settings, z, lam_s, lam_u, mu, out_x, out_u, out_vx, out_vxx, out_lam_s, out_lam_u, out_scalars,
):  # fmt: skip
    _solve_range(
        0, x0.shape[0], x0, x_ref, u_ref, weight, goal, metric, Q, R, dt, normals, offsets,
        centers, radii, settings, z, lam_s, lam_u, mu, out_x, out_u, out_vx, out_vxx,
        out_lam_s, out_lam_u, out_scalars,
    )  # fmt: skip


@numba.njit(cache=True, parallel=True, nogil=True)
def _solve_all_parallel(
    x0, x_ref, u_ref, weight, goal, metric, Q, R, dt, normals, offsets, centers, radii,
    settings, z, lam_s, lam_u, mu, out_x, out_u, out_vx, out_vxx, out_lam_s, out_lam_u, out_scalars,
):  # fmt: skip
    B = x0.shape[0]
    chunks = int(settings[10])
    size = (B + chunks - 1) // chunks
    for chunk in numba.prange(chunks):
        begin = chunk * size
        end = min(B, begin + size)
        if begin < end:
            _solve_range(
                begin, end, x0, x_ref, u_ref, weight, goal, metric, Q, R, dt, normals, offsets,
                centers, radii, settings, z, lam_s, lam_u, mu, out_x, out_u, out_vx,
                out_vxx, out_lam_s, out_lam_u, out_scalars,
            )  # fmt: skip
