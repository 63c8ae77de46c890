"""Augmented-Lagrangian iLQR for the MAPLES problem (docs/solver.md, 'AL-iLQR'), exact and structure-exploiting.

Notation as in :mod:`maples_drake.solver.ocp`. The dynamics ``x_{i+1} = x_i + dt u_i`` have ``A = I`` and
``B = dt I``, so iLQR's backward/forward pass is a Newton step of the problem written in the states
alone: with ``z = (x_1, …, x_N)`` and ``u_i = (x_{i+1} − x_i)/dt``, the Hessian of the augmented
Lagrangian is block tridiagonal with 3×3 blocks, and its block Cholesky factorisation eliminating
the last knot first *is* the Riccati recursion: its Schur complements give the cost-to-go Hessians
``V_xx``. The loops over knots run compiled (numba, :mod:`maples_drake.solver.al_ilqr_kernels`), one
problem per thread for large batches; this module is the public API: the problem batch, the
options, the solutions, and :func:`solve` / :func:`solve_batch`.

ALTRO-style augmented Lagrangian (Howell, Jackson & Manchester 2019): the inner loop minimises
``L_A = J + Σ λ c + ½ μ c²`` over the terms active where ``c ≥ 0`` or ``λ > 0``, by Newton steps with
an Armijo backtracking line search; the outer loop updates ``λ ← max(0, λ + μ c)`` and
``μ ← min(φ μ, μ_max)``. After every outer iteration, ALTRO's active-set projection polishes the
iterate: Newton's method on the KKT conditions of ``min J`` s.t. ``c_A = 0`` over the active
constraints A, with exact multipliers (one step for planes and the speed box; a few quadratically
converging steps with an ellipsoid's curvature), adding and dropping constraints as their value
and multiplier ask. Each of its steps costs O(N): a speed-box row fixes one control component and
a plane active at consecutive knots is, from its second knot on, a row of one stage's control, so
both are eliminated exactly by a Riccati recursion in the controls; the few rows left (a plane's
first knot of each run, the ellipsoids) couple through a Schur complement of their own size. For a
problem without active constraints the first Newton step is the exact LQ solution (one iteration).

**Linear constraints: a fallback that always finishes.** With planes and the speed box only the
problem is a strictly convex QP (``R ≻ 0``). Where the augmented Lagrangian ends unconverged on one
(``not_feasible``, ``max_iterations`` or ``line_search_failed``: seen with a small ``R`` against a
box binding over most of the horizon, where the penalty on the box rows makes the Newton systems
ill-conditioned and the projection's few rounds do not reach the active set), a primal active-set
method (Nocedal & Wright, algorithm 16.3) starts from the iterate made feasible as the deadline's
answer is: each round an exact equality-QP step on the block-tridiagonal structure, a blocking
constraint joining the working set or the most negative multiplier's leaving it, until the
multipliers are non-negative; then the KKT check below decides. A feasible such problem ends
``converged`` (a primal active-set method terminates in finitely many rounds; the rounds are
capped at 4 per constraint row, and the tests check it over generated problems); a problem the augmented Lagrangian solves never reaches the fallback, so its answer
is unchanged. Its rounds count among the inner iterations.

**"Converged" is checked, not inferred.** However the inner loop ended (gradient small, exact
step, small step), the outer loop re-checks the KKT conditions of the original problem from
scratch at the iterate it would return: ``‖∇_z (J + λᵀc)‖_∞ ≤ stationarity_tolerance`` (no penalty
term), ``max(c, 0) ≤ violation_tolerance``, ``λ ≥ 0`` and ``|min(λ, −c)| ≤ violation_tolerance``;
only then is the status ``converged``. A line search that finds no decrease keeps the iterate and
ends the inner loop; if the outer iterations then run out the status is ``line_search_failed``,
else ``max_iterations``. Every maximum over a residual propagates NaN (numba's and Python's
``max(a, nan)`` return ``a``), and every comparison that decides convergence fails on NaN. The
input is checked on entry (:class:`SolverStatus` ``invalid_input``: NaN or infinity in ``x0``, the
reference, goals, goal metric or weights, ``Q``, ``R``, ``dt``, the constraints), and the outputs
before they are reported (``numerical_failure`` when not finite).

**No history in the answer.** The penalty μ starts at ``penalty_initial`` in every solve (a warm
start carries states and multipliers; :meth:`BatchSolution.shifted` leaves μ out), and the answer
is the projection's KKT point, which the iterate that led there does not change beyond rounding.
The reported ``V_xx`` is the cost-to-go Hessian of the augmented Lagrangian at the solution with a
*fixed reporting penalty* ``μ_V`` (``SolverOptions.value_hessian_penalty``) on the terms whose
multiplier is positive: ``J + λ*ᵀc + ½ μ_V Σ_{λ*>0} s c²`` (``s`` the per-constraint factors of
:data:`ELLIPSOID_PENALTY_SCALE`; Gauss-Newton for an ellipsoid's curvature), so ``x*``, ``u*``,
``V_x`` and ``V_xx`` are functions of the problem (and the options) alone: a warm start from any
earlier step, whatever penalty it carried, returns them as a cold solve does (a non-convex
ellipsoid problem may of course have several local minima, and a warm start may find another).

At the solution we report, per knot, the costate ``V_{x,i}`` (value-function gradient: the adjoint
of the dynamics, ``V_{x,i+1} = −∇_u L_i / dt`` and ``V_{x,0} = ∇_x ℓ_0 + V_{x,1}``), ``V_{xx,i}``
as above, and the multipliers ``λ``. State constraints act at knots 1..N (``x_0`` is given); their
multipliers at knot 0 are reported as zero.
"""

from __future__ import annotations

import enum
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numba
import numpy as np

from maples_drake.solver import al_ilqr_kernels as kernels
from maples_drake.solver.ocp import Constraints, Problem


class SolverStatus(enum.StrEnum):
    """Why the solver stopped (the order is the MPC block's status code 0, 1, 2, …).

    - ``converged``: the returned point passed the KKT check at exit (module docstring).
    - ``max_iterations``: the outer iterations ran out before the KKT check passed.
    - ``not_feasible``: the penalty reached its cap and the violation stopped falling (with
      planes and the speed box only: and the active-set fallback found no feasible point).
    - ``line_search_failed``: as ``max_iterations``, but the last inner loop ended because no
      step along the Newton direction decreased the merit function.
    - ``invalid_input``: a NaN or infinity in ``x0``, the reference, the goals, the goal metric,
      the goal weights, ``Q``, ``R``, ``dt`` or the constraints, or ``dt ≤ 0`` (or so small that
      ``1/dt²`` overflows), a radius ≤ 0,
      an ``R`` that is not positive definite: nothing was solved; ``x``, ``u``, ``V_x``,
      ``V_xx``, cost and violation are NaN and the multipliers zero.
    - ``numerical_failure``: valid input, but the iterates or the reported quantities came out
      non-finite (overflow, or a ``Q`` or ``P̃`` that is not positive semidefinite).
    - ``deadline``: the time budget (:attr:`SolverOptions.time_budget_ms`) ran out first; the
      answer is the iterate at that moment made to meet the planes and the speed box (each
      control the closest one within the box whose next state meets every plane, rolled out
      from ``x0``; ellipsoids are not guaranteed), with ``V_x``, ``V_xx`` and the multipliers
      reported at it. Not a KKT point: a step whose budget ran out.
    """

    CONVERGED = "converged"
    MAX_ITERATIONS = "max_iterations"
    NOT_FEASIBLE = "not_feasible"
    LINE_SEARCH_FAILED = "line_search_failed"
    INVALID_INPUT = "invalid_input"
    NUMERICAL_FAILURE = "numerical_failure"
    DEADLINE = "deadline"


@dataclass(frozen=True)
class SolverOptions:
    """Tolerances and penalty schedule.

    Attributes:
        violation_tolerance: the KKT check's bound on every ``max(c, 0)`` and on the
            complementarity ``|min(λ, −c)|`` (m for planes and ellipsoids' normalised values, m/s
            for the speed box).
        stationarity_tolerance: the inner loop stops when ``‖∇_z L_A‖_∞`` is below this, and the
            KKT check at exit requires ``‖∇_z (J + λᵀc)‖_∞`` below it (cost per m).
        step_tolerance: the inner loop also stops when a Newton step moves no state by more than
            this, and the projection's Newton iterations stop at a step this small (m).
        max_outer_iterations: dual/penalty updates at most.
        max_inner_iterations: Newton steps per outer iteration at most.
        penalty_initial: ``μ`` at the first outer iteration (of every solve: a warm start's
            penalty is not carried between MPC steps unless given explicitly).
        penalty_scaling: ``φ`` (``μ ← φ μ`` after each outer iteration that is not converged).
        penalty_max: cap on ``μ``.
        value_hessian_penalty: the fixed ``μ_V`` of the reported ``V_xx`` (module docstring), in
            cost per squared constraint unit.
        time_budget_ms: wall-clock time (ms, from the start of the solve call) after which the
            solver stops and returns its current iterate made feasible for the planes and the
            speed box, with status ``deadline`` (checked before every outer iteration and Newton
            step, so it may be passed by up to one of those, or one projection); None: no
            budget. A budget makes results depend on the machine's speed, so a run with one is
            not bit-reproducible; without one nothing changes.
    """

    violation_tolerance: float = 1e-6
    stationarity_tolerance: float = 1e-8
    step_tolerance: float = 1e-12
    max_outer_iterations: int = 30
    max_inner_iterations: int = 50
    penalty_initial: float = 1000.0
    penalty_scaling: float = 10.0
    penalty_max: float = 1e10
    value_hessian_penalty: float = 1000.0
    time_budget_ms: float | None = None

    def __post_init__(self) -> None:
        if not (self.penalty_scaling > 1.0 and math.isfinite(self.penalty_scaling)):
            raise ValueError(
                f"SolverOptions: penalty_scaling must be finite and above 1, got"
                f" {self.penalty_scaling}"
            )
        budget = self.time_budget_ms
        if budget is not None and not (budget > 0.0 and math.isfinite(budget)):
            raise ValueError(f"SolverOptions: time_budget_ms must be positive, got {budget}")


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
        """Stacks problems that share ``dt``, ``N``, ``Q``, ``R``, ``P``, α, β and constraints.

        A problem with a NaN or infinity among its goals, goal rotations, ``P``, α or β (which the
        per-knot selection might not pass on) gets NaN weights, so it is solved as
        ``invalid_input``."""
        first = problems[0]
        if len(problems) == 1:
            t = first.stage_terms()
            return cls(
                dt=first.dt,
                x0=np.asarray(first.x0, dtype=float)[None],
                x_ref=np.asarray(first.x_ref, dtype=float)[None],
                u_ref=np.asarray(first.u_ref, dtype=float)[None],
                weight=_poisoned(t.weight, first)[None],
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
            weight=np.stack([_poisoned(t.weight, p) for t, p in zip(terms, problems, strict=True)]),
            goal=np.stack([t.goal for t in terms]),
            goal_metric=np.stack([t.goal_metric for t in terms]),
            Q=np.asarray(first.Q, dtype=float),
            R=np.asarray(first.R, dtype=float),
            constraints=first.constraints,
        )


def _poisoned(weight: np.ndarray, problem: Problem) -> np.ndarray:
    """``weight``, or NaN weights if the problem's goal data is not finite (``P`` reaches the
    solver through every goal metric; a sum is finite only if every term is)."""
    positions, rotations = np.asarray(problem.goal_positions), np.asarray(problem.goal_rotations)
    total = float(positions.sum()) + float(rotations.sum()) + problem.alpha + problem.beta
    return weight if math.isfinite(total) else np.full_like(weight, np.nan)


@dataclass(frozen=True)
class WarmStart:
    """An initial guess: states ``x_1..x_N``, multipliers and penalty (leading batch axis optional).

    A problem whose guess holds a NaN or infinity, or a negative multiplier, is started cold.

    Attributes:
        x: (B, N, 3) states at knots 1..N.
        state_multipliers: (B, N, K+E) multipliers of the state constraints at knots 1..N.
        speed_multipliers: (B, N, 6).
        penalty: (B,) ``μ`` to start from (at least ``penalty_initial``), or None for
            ``penalty_initial``.
    """

    x: np.ndarray
    state_multipliers: np.ndarray
    speed_multipliers: np.ndarray
    penalty: np.ndarray | None = None


@dataclass(frozen=True)
class Solution:
    """The solver's answer for one problem (docs/solver.md, 'AL-iLQR').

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
        extrapolated at the last control; multipliers shifted likewise. The penalty starts again
        at ``penalty_initial`` (it is not carried from step to step, so that no solve depends on
        how far the penalty of earlier steps grew)."""
        x_next = self.x[:, -1] + dt * self.u[:, -1]
        x = np.concatenate([self.x[:, 2:], x_next[:, None]], axis=1)
        lam_s = np.concatenate([self.state_multipliers[:, 2:], self.state_multipliers[:, -1:]], 1)
        lam_u = np.concatenate([self.speed_multipliers[:, 1:], self.speed_multipliers[:, -1:]], 1)
        return WarmStart(x=x, state_multipliers=lam_s, speed_multipliers=lam_u)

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
            penalty=None if warm_start.penalty is None else np.atleast_1d(warm_start.penalty),
        )
    return solve_batch(ProblemBatch.from_problems([problem]), options, warm_start)[0]


def _warm_start_from_solution(solution: Solution) -> WarmStart:
    lam_s = np.concatenate([solution.plane_multipliers, solution.ellipsoid_multipliers], axis=1)
    return WarmStart(
        x=solution.x[None, 1:],
        state_multipliers=lam_s[None, 1:],
        speed_multipliers=solution.speed_multipliers[None],
    )


def solve_batch(
    batch: ProblemBatch,
    options: SolverOptions | None = None,
    warm_start: WarmStart | None = None,
) -> BatchSolution:
    """Solves B problems, each independently (in parallel threads for large batches).

    The first call compiles the kernels (about a minute; cached on disk for later processes).
    A caller that solves problems of one shape again and again (an MPC, a data generator) keeps
    a :class:`PreparedSolver` instead: the same kernels, without building arrays per call."""
    parallel = batch.size >= _PARALLEL_BATCH
    if parallel not in _WARM:  # compile, or load from the disk cache, before the clock starts
        _run(parallel, _ONE_STEP_PROBLEM, SolverOptions(), None)
        _WARM.add(parallel)
    return _run(parallel, batch, options or SolverOptions(), warm_start)


def _run(
    parallel: bool, batch: ProblemBatch, options: SolverOptions, warm_start: WarmStart | None
) -> BatchSolution:
    start = time.perf_counter()
    solver = PreparedSolver(
        horizon=batch.horizon,
        dt=batch.dt,
        Q=batch.Q,
        R=batch.R,
        constraints=batch.constraints,
        options=options,
        batch_size=batch.size,
        parallel=parallel,
        warm=False,
    )
    solver.set_problems(batch)
    solver.set_warm_start(warm_start)
    solution = solver.solve()
    return replace_solve_ms(solution, 1e3 * (time.perf_counter() - start))


def replace_solve_ms(solution: BatchSolution, solve_ms: float) -> BatchSolution:
    """``solution`` with its ``solve_ms`` set (the whole call's time, not just the kernel's)."""
    vars(solution)["solve_ms"] = solve_ms  # a frozen dataclass: no setter, same object
    return solution


class PreparedSolver:
    """The solver built once for a problem shape — B problems of horizon N, ``dt``, ``Q``, ``R``,
    the constraints and the options — holding every array the compiled kernels read, so that a
    step only writes its new data and solves.

    The per-problem arrays are public and written in place by the caller: :attr:`x0` (B, 3),
    :attr:`x_ref` (B, N+1, 3), :attr:`u_ref` (B, N, 3), :attr:`weight` (B, N+1), :attr:`goal`
    (B, N+1, 3), :attr:`goal_metric` (B, N+1, 3, 3) (:class:`ProblemBatch`'s fields), and the
    initial guess :attr:`z` (B, N, 3) (states at knots 1..N), :attr:`lam_s` (B, N, K+E),
    :attr:`lam_u` (B, N, 6) and :attr:`penalty` (B,) (NaN: start that problem cold; see
    :meth:`set_warm_start`). Replace an array's contents, never the array (``solver.x0[:] =
    x``): the kernels' argument list is built once, from these very arrays.

    :meth:`solve` calls the compiled kernels on them — nothing is converted or checked in
    Python, the kernels check the input as :func:`solve_batch` documents — and returns a
    :class:`BatchSolution` in arrays of its own (the next solve does not overwrite them). The
    kernels' workspace is allocated here once too (three buffers, a row per parallel range),
    and set up again from them by every solve (no state passes from one solve to the next).
    :func:`solve_batch` is this class used once, so both give the same answers bit for bit.
    """

    def __init__(
        self,
        *,
        horizon: int,
        dt: float,
        Q: np.ndarray,
        R: np.ndarray,
        constraints: Constraints | None = None,
        options: SolverOptions | None = None,
        batch_size: int = 1,
        parallel: bool | None = None,
        warm: bool = True,
    ):
        """parallel: solve in parallel threads (None: for batches of at least 64 problems).
        warm: load the compiled kernels now (one solve of a problem at rest), not in the first
        :meth:`solve`."""
        B, N = int(batch_size), int(horizon)
        cons = constraints or Constraints()
        options = options or SolverOptions()
        K, E = cons.num_planes, cons.num_ellipsoids
        S = K + E
        self.batch_size, self.horizon, self.constraints, self.options = B, N, cons, options
        self.dt = float(dt)
        self.parallel = B >= _PARALLEL_BATCH if parallel is None else bool(parallel)
        self.has_speed_box = cons.has_speed_box
        self.x0 = np.zeros((B, 3))
        self.x_ref = np.zeros((B, N + 1, 3))
        self.u_ref = np.zeros((B, N, 3))
        self.weight = np.ones((B, N + 1))
        self.goal = np.zeros((B, N + 1, 3))
        self.goal_metric = np.zeros((B, N + 1, 3, 3))
        self.z = np.zeros((B, N, 3))
        self.lam_s = np.zeros((B, N, S))
        self.lam_u = np.zeros((B, N, 6))
        self.penalty = np.full(B, np.nan)
        self._num_planes = K
        self._shape = (B, N, S)
        head = (
            self.x0,
            self.x_ref,
            self.u_ref,
            self.weight,
            self.goal,
            self.goal_metric,
            np.array(Q, dtype=float, order="C"),
            np.array(R, dtype=float, order="C"),
            self.dt,
            np.array(cons.plane_normals, dtype=float, order="C").reshape(K, 3),
            np.array(cons.plane_offsets, dtype=float, order="C").reshape(K),
            np.array(cons.ellipsoid_centers, dtype=float, order="C").reshape(E, 3),
            np.array(cons.ellipsoid_radii, dtype=float, order="C").reshape(E, 3),
            float(cons.u_max) if cons.has_speed_box else np.inf,
        )
        settings = tuple(_settings(options))
        self._budget_ns = (
            None if options.time_budget_ms is None else int(1e6 * options.time_budget_ms)
        )
        self._before = head + settings[:_DEADLINE_FIELD]  # the arguments before deadline_ns
        self._after = settings[_DEADLINE_FIELD + 1 :] + (
            self.z,
            self.lam_s,
            self.lam_u,
            self.penalty,
        )
        self._args = self._before + (-1,) + self._after
        # The kernels' workspace, allocated once here: a row per parallel range.
        self._chunks = 4 * numba.get_num_threads() if self.parallel else 0
        sizes = kernels.workspace_sizes(N, S)
        rows = (self._chunks,) if self.parallel else ()
        self._work = tuple(
            np.empty(rows + (n,), dtype=t) for n, t in zip(sizes, kernels.WORK_TYPES, strict=True)
        )
        if warm and self.parallel not in _WARM:
            _run(self.parallel, _ONE_STEP_PROBLEM, SolverOptions(), None)
            _WARM.add(self.parallel)

    def set_problems(self, batch: ProblemBatch) -> None:
        """Copies a :class:`ProblemBatch`'s per-problem arrays (of this shape) into the solver's
        (``dt``, ``Q``, ``R`` and the constraints are the solver's own)."""
        self.x0[:] = batch.x0
        self.x_ref[:] = batch.x_ref
        self.u_ref[:] = batch.u_ref
        self.weight[:] = batch.weight
        self.goal[:] = batch.goal
        self.goal_metric[:] = batch.goal_metric

    def set_warm_start(self, warm_start: WarmStart | None) -> None:
        """The initial guess of the next :meth:`solve`: ``warm_start`` (as :func:`solve_batch`
        takes it; its penalty at least ``penalty_initial``), or None to start every problem
        cold (from the rollout of ``u_ref``; see also :meth:`set_cold`)."""
        B, N, S = self._shape
        if warm_start is None:
            self.set_cold()
            return
        self.z[:] = np.asarray(warm_start.x, dtype=float).reshape(B, N, 3)
        self.lam_s[:] = np.asarray(warm_start.state_multipliers, dtype=float).reshape(B, N, S)
        if self.has_speed_box:
            self.lam_u[:] = np.asarray(warm_start.speed_multipliers, dtype=float).reshape(B, N, 6)
        else:
            self.lam_u[:] = 0.0
        initial = self.options.penalty_initial
        penalty = initial if warm_start.penalty is None else warm_start.penalty
        np.maximum(np.asarray(penalty, dtype=float), initial, out=self.penalty)

    def set_cold(self) -> None:
        """Every problem of the next :meth:`solve` starts cold (its guess is ignored)."""
        self.penalty[:] = np.nan
        self.lam_s[:] = 0.0
        self.lam_u[:] = 0.0

    def kernel_only(self) -> Callable[[], None]:
        """A call of the compiled kernels alone on this solver's arrays, into results allocated
        once (what :meth:`solve` adds on top of it is its fixed per-call cost; for timing; no
        time budget)."""
        B, N, S = self._shape
        results = (
            *(np.empty(shape) for shape in [(B, N + 1, 3), (B, N, 3), (B, N + 1, 3)]),
            np.empty((B, N + 1, 3, 3)),
            np.zeros((B, N + 1, S)),
            np.zeros((B, N, 6)),
            np.empty(B),
            np.empty(B),
            *(np.empty(B, dtype=np.int64) for _ in range(3)),
            np.empty(B),
        )
        args = self._args + results + (0, B) + self._work
        return lambda: kernels.solve_serial(*args)

    def solve(
        self, solution_type: type[BatchSolution] = BatchSolution, read_only: bool = False
    ) -> BatchSolution:
        """Solves the problems in the solver's arrays from their guesses; with a time budget
        (``options.time_budget_ms``) the clock starts here.

        Args:
            solution_type: :class:`BatchSolution` or a subclass adding no fields, the type of
                the answer.
            read_only: make the answer's arrays read-only (a solution to be shared, not
                copied)."""
        start = time.perf_counter()
        B, N, S = self._shape
        x = np.empty((B, N + 1, 3))
        u = np.empty((B, N, 3))
        vx = np.empty((B, N + 1, 3))
        vxx = np.empty((B, N + 1, 3, 3))
        lam_s = np.zeros((B, N + 1, S))
        lam_u = np.zeros((B, N, 6))
        cost = np.empty(B)
        violation = np.empty(B)
        status = np.empty(B, dtype=np.int64)
        outer = np.empty(B, dtype=np.int64)
        inner = np.empty(B, dtype=np.int64)
        penalty = np.empty(B)
        args = self._args
        if self._budget_ns is not None:  # an absolute time on the kernels' clock
            deadline = time.clock_gettime_ns(_CLOCK) + self._budget_ns
            args = self._before + (deadline,) + self._after
        results = (x, u, vx, vxx, lam_s, lam_u, cost, violation, status, outer, inner, penalty)
        if self.parallel:
            kernels.solve_parallel(*args, *results, self._chunks, *self._work)
        else:
            kernels.solve_serial(*args, *results, 0, B, *self._work)
        if read_only:
            for array in results:
                array.setflags(write=False)
        solution = object.__new__(solution_type)  # the fields as they are (frozen: no checks)
        vars(solution).update(
            x=x,
            u=u,
            value_gradient=vx,
            state_multipliers=lam_s,
            speed_multipliers=lam_u,
            penalty=penalty,
            cost=cost,
            max_violation=violation,
            status=_STATUS_NAMES[status],
            outer_iterations=outer,
            inner_iterations=inner,
            solve_ms=1e3 * (time.perf_counter() - start),
            num_planes=self._num_planes,
            value_hessian=vxx,
        )
        return solution


@functools.lru_cache(maxsize=64)
def _settings(options: SolverOptions) -> kernels.Settings:
    """The options as the kernels read them (Python floats and ints: one compiled signature)."""
    return kernels.Settings(
        violation_tolerance=float(options.violation_tolerance),
        stationarity_tolerance=float(options.stationarity_tolerance),
        step_tolerance=float(options.step_tolerance),
        max_outer_iterations=int(options.max_outer_iterations),
        max_inner_iterations=int(options.max_inner_iterations),
        penalty_initial=float(options.penalty_initial),
        penalty_scaling=float(options.penalty_scaling),
        penalty_max=float(options.penalty_max),
        value_hessian_penalty=float(options.value_hessian_penalty),
        ellipsoid_penalty_scale=ELLIPSOID_PENALTY_SCALE,
        deadline_ns=-1,  # set per solve from time_budget_ms
        clock_id=int(_CLOCK),
    )


_DEADLINE_FIELD = kernels.Settings._fields.index("deadline_ns")
_CLOCK = time.CLOCK_MONOTONIC  # the clock of the time budget (the kernels read it too)


_WARM: set = set()  # kernels (serial False, parallel True) already run in this process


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
_STATUS_NAMES = np.array([s.value for s in SolverStatus], dtype=object)  # by kernel status code
