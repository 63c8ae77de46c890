"""The compiled AL-iLQR behind :mod:`maples_drake.solver.al_ilqr` (which is the public API and documents
the method and its guarantees): numba kernels that take a few named structures.

Sections, one idea each:

1. **Structures**: the named tuples the kernels take — :class:`Problems`, :class:`ConstraintSet`,
   :class:`Settings`, :class:`Guess`, :class:`Results` for a batch, and per problem
   :class:`Cost`, :class:`Iterate`, :class:`Multipliers`, :class:`Newton`, :class:`Workspace` —
   and the dimensions :data:`NX` (the state) and :data:`NB` (speed-box rows).
2. **Linear algebra**: small Cholesky factors, the block-tridiagonal factorisation that is the
   Riccati recursion, a small dense solve, NaN-propagating reductions.
3. **Constraints**: each constraint type's value, gradient and curvature, and the dispatch over
   them.
4. **The augmented Lagrangian**: :func:`outer_loop` (multipliers, penalty, projection, KKT
   check) around :func:`inner_loop` (Newton steps with a line search), :func:`project` (the
   active-set projection), :func:`active_set_qp` (the fallback for linear constraints when the
   augmented Lagrangian ends unconverged), :func:`report` (costate, ``V_xx``, cost);
   :func:`solve_one`, :func:`solve_range`.
5. **Entry points**: :func:`solve` (Python) and the compiled :func:`solve_serial`,
   :func:`solve_parallel`.

All compiled code lives in this one file on purpose: numba's disk cache is invalidated when a
function's own source file changes, not when a function it calls (in another file) does, so a
kernel split over several files could run stale compiled callees after an edit.

**Adding a state-constraint type** (say a cylinder ``c(x) ≤ 0``) touches section 3 and one
structure: its value, gradient and curvature functions of one knot's state (as
:func:`ellipsoid_value`, :func:`ellipsoid_gradient`, :func:`subtract_ellipsoid_curvature`), one
branch in each dispatcher (:func:`state_value`, :func:`state_gradient`,
:func:`subtract_state_curvature`, :func:`is_curved`), its penalty factor
(:func:`penalty_scales`) and count (:func:`num_state`), and its arrays as fields of
:class:`ConstraintSet` (so parameters of the entry points, and checked in
:func:`valid_shared`). The Newton system, the
projection (its rule: the constraint's row of ``C_A`` is its gradient, its curvature enters the
Lagrangian's Hessian), the KKT check and the reporting reach constraints through the dispatchers
and need no change. Outside this module the type needs its field in
:class:`maples_drake.solver.ocp.Constraints` (and the numpy ``state_constraints``), its packing in
``al_ilqr._run``, its reading in :mod:`maples_drake.solver.problem_io` and the scenario, and its
reference formulation in :mod:`maples_drake.solver.drake_ocp`.

**Dimensions and budgets.** The state dimension is :data:`NX` (every loop reads it). The time
budget is :attr:`Settings.deadline_ns` (an absolute time on the monotonic clock, −1 for none),
read by :func:`past_deadline` at the top of every outer iteration, Newton step, projection round
and active-set round and after each inner loop; when it has passed, :func:`outer_loop` ends with
``DEADLINE`` and :func:`feasible_rollout` makes the iterate meet the planes and the speed box.
Without a budget the checks are one comparison each and nothing else changes (bit for bit).

Shapes use ``B`` problems, horizon ``N``, ``K`` planes, ``E`` ellipsoids and ``S = K + E`` state
constraints; every array is C-contiguous float64 (bool where said). Notation: ``z_j = x_{j+1}``
(j = 0..N-1) are the unknowns, ``u_j = (z_j − z_{j−1})/dt`` with ``z_{−1} = x0``; ``c_s`` (N, S)
the state constraints at knots 1..N, ``c_u`` (N, NB) the speed box; ``L_A = J + Σ λ c + ½ μ s c²``
over the active terms, ``s`` the per-constraint penalty factors.

Everything is compiled with :data:`jit`, :data:`hot` or :data:`inline` (no fastmath: IEEE
arithmetic in source order, so results do not depend on how the code is arranged into functions).
:data:`hot` functions (the whole path of a solve, from :func:`solve_serial` down) run without
numba's reference counting and allocate nothing: their arrays are the caller's, the workspace
three buffers (:func:`workspace_sizes`) that the caller keeps and :func:`workspace_carve` makes
into the structures on entry. A :data:`hot` function may not return an array it was not given
(numba refuses to compile one that does), and a function it calls that allocates must be
:data:`jit` (counted) and must not hand it a new array.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

# =============================================================================================
# 1. Structures
# =============================================================================================

#: State dimension: the tool position x ∈ R³ (and the control u ∈ R³, ``x⁺ = x + dt u``).
NX = 3
#: Speed-box rows per stage: ``[u − u_max, −u − u_max]``.
NB = 2 * NX


class Settings(NamedTuple):
    """:class:`~maples_drake.solver.al_ilqr.SolverOptions` as the kernels read them (units there)."""

    violation_tolerance: float
    stationarity_tolerance: float
    step_tolerance: float
    max_outer_iterations: int
    max_inner_iterations: int
    penalty_initial: float
    penalty_scaling: float
    penalty_max: float
    value_hessian_penalty: float
    ellipsoid_penalty_scale: float
    deadline_ns: int
    """The time budget's end on the clock ``clock_id`` (ns, :func:`monotonic_ns`); −1: none."""
    clock_id: int
    """The ``clock_gettime`` clock of ``deadline_ns`` (Python's ``time.CLOCK_MONOTONIC``)."""


class Problems(NamedTuple):
    """B problems sharing ``dt``, ``Q``, ``R`` and the constraints.

    Attributes:
        x0: (B, NX). x_ref: (B, N+1, NX). u_ref: (B, N, NX). weight: (B, N+1).
        goal: (B, N+1, NX). goal_metric: (B, N+1, NX, NX). Q, R: (NX, NX). dt: step (s).
    """

    x0: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    weight: np.ndarray
    goal: np.ndarray
    goal_metric: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt: float


class ConstraintSet(NamedTuple):
    """The constraints every knot shares (docs/solver.md, 'The problem'; section 3 below evaluates them).

    Attributes:
        normals: (K, NX) and offsets: (K,) planes ``d − nᵀx ≤ 0``.
        centers, radii: (E, NX) ellipsoids ``1 − ‖diag(1/r)(x − o)‖² ≤ 0``.
        u_max: the speed box ``±u − u_max ≤ 0`` (m/s), ``inf`` for none.
    """

    normals: np.ndarray
    offsets: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    u_max: float


class Guess(NamedTuple):
    """Initial guesses, per problem: z (B, N, NX) states x_1..x_N, lam_s (B, N, S), lam_u
    (B, N, NB) multipliers, penalty (B,) ``μ`` (NaN: start cold, rolling out ``u_ref``)."""

    z: np.ndarray
    lam_s: np.ndarray
    lam_u: np.ndarray
    penalty: np.ndarray


class Results(NamedTuple):
    """What the kernels write, per problem.

    Attributes:
        x: (B, N+1, NX). u: (B, N, NX). value_gradient: (B, N+1, NX).
        value_hessian: (B, N+1, NX, NX). lam_s: (B, N+1, S) (zero at knot 0). lam_u: (B, N, NB).
        cost, violation, penalty: (B,). status, outer, inner: (B,) int64 (status codes in
        section 4).
    """

    x: np.ndarray
    u: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    lam_s: np.ndarray
    lam_u: np.ndarray
    cost: np.ndarray
    violation: np.ndarray
    status: np.ndarray
    outer: np.ndarray
    inner: np.ndarray
    penalty: np.ndarray


class Cost(NamedTuple):
    """One problem's cost (eq. 1) in the form the solver uses: per knot n the state terms
    ``½ xᵀ H_n x − b_nᵀ x + k_n``, per stage j the control terms ``‖u_j − u_{d,j}‖²_R``.

    Attributes:
        x0: (NX,). u_ref: (N, NX). H: (N+1, NX, NX). b: (N+1, NX). k: (N+1,). R: (NX, NX).
        dt: step (s). inv_dt, inv_dt2: ``1/dt`` and ``1/dt²``, and Rs: (NX, NX) ``2R/dt²`` (the
        control Hessian in z), computed once per problem (:func:`problem_cost`): the kernels
        multiply by them instead of dividing in every block.
    """

    x0: np.ndarray
    u_ref: np.ndarray
    H: np.ndarray
    b: np.ndarray
    k: np.ndarray
    R: np.ndarray
    dt: float
    inv_dt: float
    inv_dt2: float
    Rs: np.ndarray


class Iterate(NamedTuple):
    """A point of the inner loop and what it evaluates to.

    Attributes:
        z: (N, NX) states x_1..x_N. u: (N, NX) controls ``(z_j − z_{j−1})/dt``.
        c_s: (N, S) and c_u: (N, NB) constraint values (c_u zero without a box).
        act_s: (N, S) and act_u: (N, NB) bool, the penalty terms active (``c ≥ 0`` or ``λ > 0``).
    """

    z: np.ndarray
    u: np.ndarray
    c_s: np.ndarray
    c_u: np.ndarray
    act_s: np.ndarray
    act_u: np.ndarray


class Newton(NamedTuple):
    """The Newton system in z and its block Cholesky factors (scratch, reused).

    Attributes:
        g: (N, NX) gradient. D: (N, NX, NX) diagonal blocks. O: (N, NX, NX),
        ``O[j] = A[z_{j+1}, z_j]`` (j < N − 1). L, Sinv: (N, NX, NX) Schur complements' Cholesky
        factors and inverses. W: (N, NX, NX) ``S_{j+1}⁻¹ O_j`` (j < N − 1). g_u, h_u: (N, NX) the control
        terms' gradient and diagonal Hessian. y: (N, NX), block: (NX, NX), column: (NX,)
        scratch of the factorisation and the solves. plain: (1,) bool, whether L, Sinv, W
        factor the cost's own Hessian (no constraint term in the system last factored: what
        :func:`report` factors when no multiplier is positive, so it reuses them).
    """

    g: np.ndarray
    D: np.ndarray
    O: np.ndarray  # noqa: E741 - the off-diagonal blocks, as in the docstrings
    L: np.ndarray
    Sinv: np.ndarray
    W: np.ndarray
    g_u: np.ndarray
    h_u: np.ndarray
    y: np.ndarray
    block: np.ndarray
    column: np.ndarray
    plain: np.ndarray


class Reduced(NamedTuple):
    """The projection's Riccati recursion in the controls with the active rows that are rows of
    one stage's control (box rows, a plane's run) eliminated (scratch, reused;
    :func:`projection_step`, :func:`factor_reduced`, :func:`solve_reduced`).

    Attributes:
        Qs: (N, NX, NX) the state blocks of the model's Hessian per knot. W, Quu, Qr, Lm, K:
        (N, NX, NX) per stage the cost-to-go Hessian on ``Δz_j`` with knot j's own terms, the
        control block ``2R + dt² W``, it in the stage's basis (``Uᵀ Quu U``), the Cholesky factor
        of its free block (identity on the fixed components) and the feedback ``Δu_j = K_j
        Δz_{j−1} + k_j``. k: (N, NX). U: (N, NX, NX) each stage's orthonormal basis, its first
        ``nfix`` (N,) columns spanning the stage's control rows, with ``Rt`` (N, NX, NX) the rows
        in it (upper triangular), ``kept`` (N, NX) their indices among the active rows, ``ev``
        (N, NX) their right-hand sides and ``y`` (N, NX) the fixed components' values.
        plane_row: (N, S) a plane's active row at each knot (−1: none). aligned: (N,) bool,
        every row of the stage a box row (U a signed permutation, built without arithmetic),
        used: (N, NX) bool, the axes those fix. q, r: (N, NX) the model's
        state and control gradients; e, zero: (N, NX) zeros (e: one row's right-hand side);
        sg, du: (N, NX) the step's state-side gradient and controls. p, t, v, s, column: (NX,);
        P, G, M: (NX, NX).
    """

    Qs: np.ndarray
    W: np.ndarray
    Quu: np.ndarray
    Qr: np.ndarray
    Lm: np.ndarray
    K: np.ndarray
    k: np.ndarray
    U: np.ndarray
    Rt: np.ndarray
    nfix: np.ndarray
    kept: np.ndarray
    ev: np.ndarray
    y: np.ndarray
    plane_row: np.ndarray
    aligned: np.ndarray
    used: np.ndarray
    q: np.ndarray
    r: np.ndarray
    e: np.ndarray
    zero: np.ndarray
    sg: np.ndarray
    du: np.ndarray
    p: np.ndarray
    t: np.ndarray
    v: np.ndarray
    s: np.ndarray
    column: np.ndarray
    P: np.ndarray
    G: np.ndarray
    M: np.ndarray


class ProjectionScratch(NamedTuple):
    """The projection's arrays at their largest (:func:`project`, :func:`projection_step`), so
    that it allocates nothing: ``C = N (S + NB)`` active rows and ``M = N S`` Schur rows at most.

    Attributes:
        knot, which: (C,) int64 the active rows (:func:`active_rows`). multiplier, value: (C,)
        their ν and values. schur_row: (C,) bool. rows: (M,) int64 the Schur rows among them.
        T: (M N NX,) their responses, gradients: (M, NX), schur: (M M,), residual, primed: (M,),
        skip: (M,) bool (:func:`dense_cholesky_solve`). u, delta: (N, NX) the model's controls
        and step. on_s (N, S), on_u (N, NB): bool, the active set; dropped_s, dropped_u: the
        same shapes, the rows that left it for a negative ν. curvature, zeros_s, c_s: (N, S);
        zeros_u, c_u: (N, NB).
    """

    knot: np.ndarray
    which: np.ndarray
    multiplier: np.ndarray
    value: np.ndarray
    schur_row: np.ndarray
    rows: np.ndarray
    T: np.ndarray
    gradients: np.ndarray
    schur: np.ndarray
    residual: np.ndarray
    primed: np.ndarray
    skip: np.ndarray
    u: np.ndarray
    delta: np.ndarray
    on_s: np.ndarray
    on_u: np.ndarray
    curvature: np.ndarray
    dropped_s: np.ndarray
    dropped_u: np.ndarray
    zeros_s: np.ndarray
    c_s: np.ndarray
    zeros_u: np.ndarray
    c_u: np.ndarray


class Multipliers(NamedTuple):
    """λ of one problem: s (N, S) state constraints at knots 1..N, u (N, NB) the speed box."""

    s: np.ndarray
    u: np.ndarray


class Workspace(NamedTuple):
    """Every array one problem's solve uses (views of the workspace buffers,
    :func:`workspace_carve`; shared by the problems of a range of a batch).

    Attributes:
        it, trial: the inner loop's iterate and line-search trial. lam: the multipliers.
        nu, z_projected: the projection's result. newton, projection: their Newton systems
        (``projection``: the active-set fallback's). reduced: the projection's Riccati scratch,
        scratch: its other arrays.
        step: (N, NX) the Newton step. every_s (N, S), every_u (N, NB): all True; ones (S,):
        for the KKT check. scale: (S,) per-constraint penalty factors. rho: (S + NB,) the
        projection's ρ. H (N+1, NX, NX), b (N+1, NX), k (N+1,), Rs (NX, NX): the problem's
        :class:`Cost`.
    """

    it: Iterate
    trial: Iterate
    lam: Multipliers
    nu: Multipliers
    newton: Newton
    projection: Newton
    reduced: Reduced
    scratch: ProjectionScratch
    step: np.ndarray
    z_projected: np.ndarray
    every_s: np.ndarray
    every_u: np.ndarray
    ones: np.ndarray
    scale: np.ndarray
    rho: np.ndarray
    H: np.ndarray
    b: np.ndarray
    k: np.ndarray
    Rs: np.ndarray


# =============================================================================================
# 2. Linear algebra
# =============================================================================================

#: The compiler settings of every kernel: cached on disk, IEEE arithmetic, no GIL, and numpy's
#: error model (a division by zero gives inf or NaN, which the checks report, instead of raising).
jit = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", _nrt=True)
#: The same for the small functions called in the innermost loops, inlined where they are called
#: (numba's IR inlining: no call, and no reference counting of the arrays passed).
inline = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", inline="always")
#: The same without reference counting, for the kernels that create no array: they only read and
#: write arrays their callers own for the whole solve (the workspace, the problem data, the
#: results), so counting references to them buys nothing, and the counting (an atomic update of
#: every array in a structure passed, on entry and on exit of every call) was a third of the time
#: of a short solve (measured with perf on N = 20).
hot = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy", _nrt=False)


# ---------------------------------------------------------------------------------------------
# Reductions that propagate NaN (Python's and numba's ``max(a, nan)`` return ``a``)
# ---------------------------------------------------------------------------------------------


@inline
def nanmax(a, b):
    """``max(a, b)`` that propagates NaN."""
    if b > a or b != b:
        return b
    return a


@inline
def positive_part(t):
    """``max(0, t)`` that propagates NaN."""
    if t <= 0.0:
        return 0.0
    return t


@hot
def abs_max(a):
    """``max |a|`` over a 2-D array, NaN-propagating."""
    worst = 0.0
    for j in range(a.shape[0]):
        for i in range(a.shape[1]):
            worst = nanmax(worst, abs(a[j, i]))
    return worst


@inline
def copy_array(source, target):
    """``target[...] = source`` for C-contiguous arrays of one shape, element by element (numba's
    slice assignment may copy through a temporary array)."""
    s, t = source.flat, target.flat
    for i in range(source.size):
        t[i] = s[i]


@hot
def all_finite(a):
    """True when no entry of the (C-contiguous) array is NaN or infinite."""
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


# ---------------------------------------------------------------------------------------------
# Small blocks
# ---------------------------------------------------------------------------------------------


@hot
def cholesky(A, L, j):
    """``L[j] L[j]ᵀ = A`` for an NX×NX symmetric block A; False if A is not positive definite
    (``L[j]`` is then partly written)."""
    for k in range(NX):
        d = A[k, k]
        for m in range(k):
            d -= L[j, k, m] * L[j, k, m]
        if not d > 0.0:
            return False
        L[j, k, k] = np.sqrt(d)
        for i in range(k + 1, NX):
            acc = A[i, k]
            for m in range(k):
                acc -= L[j, i, m] * L[j, k, m]
            L[j, i, k] = acc / L[j, k, k]
        for i in range(k):
            L[j, i, k] = 0.0
    return True


@inline
def cholesky_solve(L, j, r, out):
    """``out = (L[j] L[j]ᵀ)⁻¹ r`` for NX-vectors (out may alias r)."""
    for i in range(NX):  # forward: L y = r (y kept in out)
        acc = r[i]
        for m in range(i):
            acc -= L[j, i, m] * out[m]
        out[i] = acc / L[j, i, i]
    for i in range(NX - 1, -1, -1):  # back: Lᵀ x = y
        acc = out[i]
        for m in range(i + 1, NX):
            acc -= L[j, m, i] * out[m]
        out[i] = acc / L[j, i, i]


@inline
def dot_column(M, j, c, v, k):
    """``Σ_m M[j, m, c] v[k, m]`` in order m = 0, 1, … (the first term starts the sum)."""
    acc = M[j, 0, c] * v[k, 0]
    for m in range(1, NX):
        acc += M[j, m, c] * v[k, m]
    return acc


@inline
def dot_row(M, j, i, v, k):
    """``Σ_m M[j, i, m] v[k, m]`` in order m = 0, 1, …"""
    acc = M[j, i, 0] * v[k, 0]
    for m in range(1, NX):
        acc += M[j, i, m] * v[k, m]
    return acc


# ---------------------------------------------------------------------------------------------
# The block-tridiagonal system: the Riccati recursion
# ---------------------------------------------------------------------------------------------


@hot
def factor(newton):
    """Block Cholesky of the block-tridiagonal matrix (``newton.D``, ``newton.O``), eliminating
    the last knot first.

    Writes ``L[j]``, the Cholesky factor of the Schur complement ``S_j = D_j − O_jᵀ S_{j+1}⁻¹ O_j``
    (the Riccati recursion: S_j is the Hessian of knot j after eliminating the knots after it),
    its inverse ``Sinv[j]``, and ``W[j] = S_{j+1}⁻¹ O_j``. False if the matrix is not positive
    definite.
    """
    D, O, L, Sinv, W = newton.D, newton.O, newton.L, newton.Sinv, newton.W
    S, col = newton.block, newton.column
    N = D.shape[0]
    for j in range(N - 1, -1, -1):
        for r in range(NX):
            for c in range(NX):
                acc = D[j, r, c]
                if j < N - 1:
                    for m in range(NX):
                        acc -= O[j, m, r] * W[j, m, c]
                S[r, c] = acc
        if not cholesky(S, L, j):
            return False
        # S⁻¹ = L⁻ᵀ L⁻¹, with the triangular inverse T = L⁻¹ in S (no longer needed): one
        # division per diagonal entry, the rest products.
        T = S
        for i in range(NX):
            col[i] = 1.0 / L[j, i, i]
        for c in range(NX):
            T[c, c] = col[c]
            for r in range(c + 1, NX):
                acc = L[j, r, c] * T[c, c]
                for m in range(c + 1, r):
                    acc += L[j, r, m] * T[m, c]
                T[r, c] = -acc * col[r]
        for r in range(NX):
            for c in range(r, NX):
                acc = T[c, r] * T[c, c]
                for m in range(c + 1, NX):
                    acc += T[m, r] * T[m, c]
                Sinv[j, r, c] = acc
                Sinv[j, c, r] = acc
        if j > 0:  # W[j-1] = S_j⁻¹ O[j-1]
            for r in range(NX):
                for c in range(NX):
                    acc = 0.0
                    for m in range(NX):
                        acc += Sinv[j, r, m] * O[j - 1, m, c]
                    W[j - 1, r, c] = acc
    return True


@hot
def block_solve(newton, r, out):
    """Solves the factored system for one right-hand side r (N, NX) into out (N, NX)."""
    Sinv, W, O, y = newton.Sinv, newton.W, newton.O, newton.y
    N = r.shape[0]
    for i in range(NX):
        y[N - 1, i] = dot_row(Sinv, N - 1, i, r, N - 1)
    t = newton.column
    for j in range(N - 2, -1, -1):
        for c in range(NX):
            t[c] = r[j, c] - dot_column(O, j, c, y, j + 1)
        for i in range(NX):
            acc = Sinv[j, i, 0] * t[0]
            for m in range(1, NX):
                acc += Sinv[j, i, m] * t[m]
            y[j, i] = acc
    for i in range(NX):
        out[0, i] = y[0, i]
    for j in range(N - 1):
        for i in range(NX):
            out[j + 1, i] = y[j + 1, i] - dot_row(W, j, i, out, j)


@hot
def dense_cholesky_solve(A, r, out, skip):
    """``out = A⁻¹ r`` for a small symmetric positive semidefinite matrix (A is overwritten;
    skip: (n,) bool scratch).

    A row whose pivot falls below 1e-12 of the largest diagonal entry depends (numerically) on
    the rows before it: it is left out, with out = 0 there (for the projection: an active
    constraint implied by the others keeps a zero multiplier). False on NaN or infinity."""
    n = A.shape[0]
    scale = 0.0
    for i in range(n):
        scale = nanmax(scale, abs(A[i, i]))
    if not scale < np.inf:
        return False
    skip[:] = False
    for k in range(n):
        d = A[k, k]
        for m in range(k):
            d -= A[k, m] * A[k, m]
        if d != d:
            return False
        if not d > 1e-12 * scale:
            skip[k] = True
            for m in range(k):
                A[k, m] = 0.0
            A[k, k] = 1.0
            for i in range(k + 1, n):
                A[i, k] = 0.0
            continue
        d = np.sqrt(d)
        A[k, k] = d
        for i in range(k + 1, n):
            acc = A[i, k]
            for m in range(k):
                acc -= A[i, m] * A[k, m]
            A[i, k] = acc / d
    for i in range(n):
        acc = 0.0 if skip[i] else r[i]
        for m in range(i):
            acc -= A[i, m] * out[m]
        out[i] = acc / A[i, i]
    for i in range(n - 1, -1, -1):
        acc = out[i]
        for m in range(i + 1, n):
            acc -= A[m, i] * out[m]
        out[i] = acc / A[i, i]
    return True


# =============================================================================================
# 3. Constraints
# =============================================================================================

# Each function takes the constraint set and the constraint's index, and the state as
# ``z[j]`` (an array and a row: no array views in the innermost loops, whose reference counting
# costs more than the arithmetic).

# ---------------------------------------------------------------------------------------------
# Planes: d − nᵀx ≤ 0
# ---------------------------------------------------------------------------------------------


@inline
def plane_value(cons, k, z, j):
    n = cons.normals
    acc = n[k, 0] * z[j, 0]
    for i in range(1, NX):
        acc += n[k, i] * z[j, i]
    return cons.offsets[k] - acc


@inline
def plane_gradient(cons, k, out):
    for i in range(NX):
        out[i] = -cons.normals[k, i]


# ---------------------------------------------------------------------------------------------
# Ellipsoids: 1 − ‖diag(1/r)(x − o)‖² ≤ 0
# ---------------------------------------------------------------------------------------------


@inline
def ellipsoid_value(cons, e, z, j):
    o, r = cons.centers, cons.radii
    acc = 1.0
    for i in range(NX):
        s = (z[j, i] - o[e, i]) / r[e, i]
        acc -= s * s
    return acc


@inline
def ellipsoid_gradient(cons, e, z, j, out):
    o, r = cons.centers, cons.radii
    for i in range(NX):
        out[i] = -2.0 * (z[j, i] - o[e, i]) / (r[e, i] * r[e, i])


@inline
def subtract_ellipsoid_curvature(cons, e, coef, D, j):
    """``D[j] −= coef ∇²c`` with ``∇²c = −2 diag(1/r²)``, i.e. ``D_rr −= 2 coef / r_r²``."""
    r = cons.radii
    for i in range(NX):
        D[j, i, i] -= 2.0 * coef / (r[e, i] * r[e, i])


# ---------------------------------------------------------------------------------------------
# Dispatch over the state constraints m = 0..S-1 (planes, then ellipsoids)
# ---------------------------------------------------------------------------------------------


@inline
def num_state(cons):
    """S, the number of state constraints."""
    return cons.offsets.shape[0] + cons.centers.shape[0]


@inline
def has_box(cons):
    return cons.u_max < np.inf


@inline
def state_value(cons, m, z, j):
    """``c_m(z_j)``."""
    K = cons.offsets.shape[0]
    if m < K:
        return plane_value(cons, m, z, j)
    return ellipsoid_value(cons, m - K, z, j)


@inline
def state_gradient(cons, m, z, j, out):
    """``∇c_m(z_j)`` into out (NX,)."""
    K = cons.offsets.shape[0]
    if m < K:
        plane_gradient(cons, m, out)
    else:
        ellipsoid_gradient(cons, m - K, z, j, out)


@inline
def is_curved(cons, m):
    """Whether ``c_m`` has curvature (is not linear in x)."""
    return m >= cons.offsets.shape[0]


@inline
def subtract_state_curvature(cons, m, coef, D, j):
    """``D[j] −= coef ∇²c_m`` on the NX×NX block j (nothing for a linear constraint)."""
    K = cons.offsets.shape[0]
    if m >= K:
        subtract_ellipsoid_curvature(cons, m - K, coef, D, j)


@hot
def penalty_scales(cons, ellipsoid_penalty_scale, out):
    """Per-constraint penalty factors (S,), in the ALTRO manner normalising ``μ ‖∇c‖²``: 1 for a
    unit-normal plane, ``scale · min(r)² / 4`` for an ellipsoid (``‖∇c‖ ≈ 2/r`` on its surface)."""
    K = cons.offsets.shape[0]
    for m in range(K):
        out[m] = 1.0
    for e in range(cons.centers.shape[0]):
        r = cons.radii[e]
        out[K + e] = ellipsoid_penalty_scale * min(r[0], r[1], r[2]) ** 2 / 4.0


# ---------------------------------------------------------------------------------------------
# Every constraint of a trajectory
# ---------------------------------------------------------------------------------------------


@hot
def evaluate(cons, it):
    """The constraint values of the iterate ``it`` (its z and u) into ``it.c_s``, ``it.c_u``."""
    z, u, c_s, c_u = it.z, it.u, it.c_s, it.c_u
    N = z.shape[0]
    S = num_state(cons)
    u_max = cons.u_max
    for j in range(N):
        for m in range(S):
            c_s[j, m] = state_value(cons, m, z, j)
        if u_max < np.inf:
            for i in range(NX):
                c_u[j, i] = u[j, i] - u_max
                c_u[j, NX + i] = -u[j, i] - u_max


@hot
def activate(c, lam, active):
    """ALTRO: a penalty term acts where ``c ≥ 0`` or ``λ > 0``. Returns the number active."""
    count = 0
    for j in range(c.shape[0]):
        for m in range(c.shape[1]):
            on = c[j, m] >= 0.0 or lam[j, m] > 0.0
            active[j, m] = on
            count += on
    return count


@hot
def max_violation(cons, it):
    """Largest ``max(c, 0)`` of the iterate (NaN if any constraint value is NaN)."""
    c_s, c_u = it.c_s, it.c_u
    box = has_box(cons)
    worst = 0.0
    for j in range(c_s.shape[0]):
        for m in range(c_s.shape[1]):
            worst = nanmax(worst, c_s[j, m])
        if box:
            for m in range(NB):
                worst = nanmax(worst, c_u[j, m])
    return worst


# =============================================================================================
# 4. The augmented Lagrangian
# =============================================================================================


@intrinsic
def monotonic_ns(typingctx, clock_id):
    """``clock_gettime(clock_id)`` in ns (int64), called from compiled code by the C library's
    symbol name (no address is baked in, so the on-disk cache stays valid; Linux and macOS: a
    64-bit ``struct timespec``)."""
    signature = types.int64(types.int64)

    def codegen(context, builder, sig, args):
        i64, i32 = ir.IntType(64), ir.IntType(32)
        timespec = ir.LiteralStructType([i64, i64])  # tv_sec, tv_nsec
        fnty = ir.FunctionType(i32, [i32, timespec.as_pointer()])
        clock_gettime = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
        ts = cgutils.alloca_once(builder, timespec)
        builder.call(clock_gettime, [builder.trunc(args[0], i32), ts])
        zero = ir.Constant(i32, 0)
        seconds = builder.load(builder.gep(ts, [zero, zero]))
        nanoseconds = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
        return builder.add(builder.mul(seconds, ir.Constant(i64, 1_000_000_000)), nanoseconds)

    return signature, codegen


@inline
def past_deadline(settings):
    """Whether the time budget is spent (never without one: ``deadline_ns`` < 0)."""
    return settings.deadline_ns >= 0 and monotonic_ns(settings.clock_id) >= settings.deadline_ns


#: Status codes, in the order of :class:`maples_drake.solver.al_ilqr.SolverStatus`.
CONVERGED, MAX_ITERATIONS, NOT_FEASIBLE, LINE_SEARCH_FAILED = 0, 1, 2, 3
INVALID_INPUT, NUMERICAL_FAILURE, DEADLINE = 4, 5, 6

PROJECTION_ROUNDS = 6  # active sets the projection tries at most
PROJECTION_ADD = 1e-12  # a constraint left out of the projection's A that ends above this joins A
PROJECTION_RHO_SCALE_MAX = 1e2
"""The projection raises its ρ a aᵀ at most to this times its start (one retry) on a step that
is not positive definite: in the 500 Hz obstacle scene's slowest solves every other such step
stayed indefinite at 10⁴ and 10⁶ too (the sphere's curvature makes the tangent directions
indefinite, which ρ along the normal cannot mend), two wasted factorisations each."""


# ---------------------------------------------------------------------------------------------
# Scratch
# ---------------------------------------------------------------------------------------------


# Every structure's arrays are rows of a few larger arrays (one allocation per shape, not one per
# array: a short solve spent more time in the allocator than in the Riccati pass).


@inline
def newton_in(blocks, vectors, small, columns, flags, a, v, i):
    """A :class:`Newton` in rows of a workspace's arrays: ``blocks[a..a+4]`` (N, NX, NX),
    ``vectors[v..v+3]`` (N, NX), ``small[i]``, ``columns[i]``, ``flags[i]``."""
    return Newton(
        g=vectors[v],
        D=blocks[a],
        O=blocks[a + 1],  # O[j] for j < N − 1 (row N − 1 unused)
        L=blocks[a + 2],
        Sinv=blocks[a + 3],
        W=blocks[a + 4],
        g_u=vectors[v + 1],
        h_u=vectors[v + 2],
        y=vectors[v + 3],
        block=small[i],
        column=columns[i],
        plain=flags[i],
    )


@inline
def iterate_in(vectors, c_s, c_u, act_s, act_u, v, i):
    """An :class:`Iterate` in rows of a workspace's arrays: ``vectors[v..v+1]``, row i of the
    others."""
    return Iterate(
        z=vectors[v], u=vectors[v + 1], c_s=c_s[i], c_u=c_u[i], act_s=act_s[i], act_u=act_u[i]
    )


@jit
def newton_scratch(N):
    return newton_in(
        np.empty((5, N, NX, NX)),
        np.zeros((4, N, NX)),
        np.empty((1, NX, NX)),
        np.empty((1, NX)),
        np.zeros((1, 1), dtype=np.bool_),
        0,
        0,
        0,
    )


@jit
def iterate_scratch(N, S):
    return iterate_in(
        np.empty((2, N, NX)),
        np.zeros((1, N, S)),
        np.zeros((1, N, NB)),
        np.zeros((1, N, S), dtype=np.bool_),
        np.zeros((1, N, NB), dtype=np.bool_),
        0,
        0,
    )


@jit
def workspace_sizes(N, S):
    """How many floats, integers and booleans a workspace for horizon N and S state constraints
    takes (:func:`workspace_carve`; a caller that keeps a workspace allocates them once)."""
    C, M = N * (S + NB), N * S
    floats = 18 * N * NX * NX + 23 * N * NX + 4 * N * S + 4 * N * NB + 6 * NX * NX + 7 * NX
    floats += 2 * S + S + NB + (N + 1) * NX * NX + (N + 1) * NX + N + 1
    floats += 2 * C + M * N * NX + M * NX + M * M + 2 * M + 2 * N * NX + 3 * N * S + 2 * N * NB
    integers = N + N * NX + N * S + 2 * C + M
    flags = 6 * N * S + 6 * N * NB + N + N * NX + 2 + C + M + 2 * N * S + 2 * N * NB
    return floats, integers, flags


@inline
def workspace_carve(floats, integers, flags, N, S):
    """The arrays a :class:`Workspace` is made of, one per shape (:func:`workspace_in` takes
    the structures' arrays as their rows), as views of three buffers of the sizes of
    :func:`workspace_sizes` (floats, int64, bool), set to zeros or ones where a structure needs
    them (the rest is written before it is read): allocates nothing, so :data:`hot` code can
    call it (inlined)."""
    o = 0
    blocks = floats[o : o + 18 * N * NX * NX].reshape((18, N, NX, NX))  # Newton ×2, Reduced
    o += 18 * N * NX * NX
    blocks[16:] = 0.0  # Reduced.U, Reduced.Rt
    zeroed = o
    vectors = floats[o : o + 23 * N * NX].reshape((23, N, NX))
    o += 23 * N * NX
    c_s = floats[o : o + 4 * N * S].reshape((4, N, S))  # it, trial, lam, nu
    o += 4 * N * S
    c_u = floats[o : o + 4 * N * NB].reshape((4, N, NB))
    o += 4 * N * NB
    floats[zeroed:o] = 0.0
    small = floats[o : o + 6 * NX * NX].reshape((6, NX, NX))  # Newton ×2, Reduced P, G, M; Rs
    o += 6 * NX * NX
    columns = floats[o : o + 7 * NX].reshape((7, NX))  # Newton ×2, Reduced p, t, v, s, column
    o += 7 * NX
    ones = floats[o : o + 2 * S].reshape((2, S))  # ones, scale
    ones[:] = 1.0
    o += 2 * S
    rho = floats[o : o + S + NB]
    o += S + NB
    H = floats[o : o + (N + 1) * NX * NX].reshape((N + 1, NX, NX))
    o += (N + 1) * NX * NX
    b = floats[o : o + (N + 1) * NX].reshape((N + 1, NX))
    o += (N + 1) * NX
    k = floats[o : o + N + 1]
    o += N + 1
    C, M = N * (S + NB), N * S
    multiplier = floats[o : o + C]
    o += C
    value = floats[o : o + C]
    o += C
    T = floats[o : o + M * N * NX]
    o += M * N * NX
    gradients = floats[o : o + M * NX].reshape((M, NX))
    o += M * NX
    schur = floats[o : o + M * M]
    o += M * M
    residual = floats[o : o + M]
    o += M
    primed = floats[o : o + M]
    o += M
    u = floats[o : o + N * NX].reshape((N, NX))
    o += N * NX
    delta = floats[o : o + N * NX].reshape((N, NX))
    o += N * NX
    curvature = floats[o : o + N * S].reshape((N, S))
    o += N * S
    zeros_s = floats[o : o + N * S].reshape((N, S))
    o += N * S
    c_s_projected = floats[o : o + N * S].reshape((N, S))
    o += N * S
    zeros_u = floats[o : o + N * NB].reshape((N, NB))
    o += N * NB
    c_u_projected = floats[o : o + N * NB].reshape((N, NB))
    integers[:] = 0
    nfix = integers[0:N]
    kept = integers[N : N + N * NX].reshape((N, NX))
    i = N + N * NX
    plane_row = integers[i : i + N * S].reshape((N, S))
    i += N * S
    knot = integers[i : i + C]
    which = integers[i + C : i + 2 * C]
    rows = integers[i + 2 * C : i + 2 * C + M]
    flags[:] = False
    act_s = flags[0 : 3 * N * S].reshape((3, N, S))  # it, trial, every
    act_s[2] = True
    f = 3 * N * S
    act_u = flags[f : f + 3 * N * NB].reshape((3, N, NB))
    act_u[2] = True
    f += 3 * N * NB
    aligned = flags[f : f + N]
    aligned[:] = True
    f += N
    used = flags[f : f + N * NX].reshape((N, NX))
    f += N * NX
    plain = flags[f : f + 2].reshape((2, 1))
    f += 2
    g = f + C + M  # the projection's four (N, S) / (N, NB) flag arrays from here
    scratch = ProjectionScratch(
        knot=knot,
        which=which,
        multiplier=multiplier,
        value=value,
        schur_row=flags[f : f + C],
        rows=rows,
        T=T,
        gradients=gradients,
        schur=schur,
        residual=residual,
        primed=primed,
        skip=flags[f + C : f + C + M],
        u=u,
        delta=delta,
        on_s=flags[g : g + N * S].reshape((N, S)),
        on_u=flags[g + N * S : g + N * S + N * NB].reshape((N, NB)),
        curvature=curvature,
        dropped_s=flags[g + N * S + N * NB : g + 2 * N * S + N * NB].reshape((N, S)),
        dropped_u=flags[g + 2 * N * S + N * NB : g + 2 * N * S + 2 * N * NB].reshape((N, NB)),
        zeros_s=zeros_s,
        c_s=c_s_projected,
        zeros_u=zeros_u,
        c_u=c_u_projected,
    )
    return (
        blocks, vectors, c_s, c_u, act_s, act_u, small, columns, plain, ones, rho, H, b, k, nfix,
        kept, plane_row, aligned, used, scratch,
    )  # fmt: skip


@jit
def workspace_arrays(N, S):
    """:func:`workspace_carve` in buffers of its own."""
    floats, integers, flags = workspace_sizes(N, S)
    return workspace_carve(
        np.empty(floats), np.empty(integers, dtype=np.int64), np.empty(flags, dtype=np.bool_), N, S
    )


@inline
def workspace_in(arrays):
    """The :class:`Workspace` in the arrays of :func:`workspace_arrays` (their rows: no
    allocation, and inlined, so that :data:`hot` code can make it)."""
    blocks, vectors, c_s, c_u, act_s, act_u, small, columns, plain, ones, rho, H, b, k = arrays[:14]
    nfix, kept, plane_row, aligned, used, scratch = arrays[14:]
    reduced = Reduced(
        Qs=blocks[10],
        W=blocks[11],
        Quu=blocks[12],
        Qr=blocks[13],
        Lm=blocks[14],
        K=blocks[15],
        k=vectors[12],
        U=blocks[16],
        Rt=blocks[17],
        nfix=nfix,
        kept=kept,
        ev=vectors[13],
        y=vectors[14],
        plane_row=plane_row,
        aligned=aligned,
        used=used,
        q=vectors[15],
        r=vectors[16],
        e=vectors[17],
        zero=vectors[18],
        sg=vectors[19],
        du=vectors[20],
        p=columns[2],
        t=columns[3],
        v=columns[4],
        s=columns[5],
        column=columns[6],
        P=small[2],
        G=small[3],
        M=small[4],
    )
    return Workspace(
        it=iterate_in(vectors, c_s, c_u, act_s, act_u, 0, 0),
        trial=iterate_in(vectors, c_s, c_u, act_s, act_u, 2, 1),
        lam=Multipliers(s=c_s[2], u=c_u[2]),
        nu=Multipliers(s=c_s[3], u=c_u[3]),
        newton=newton_in(blocks, vectors, small, columns, plain, 0, 4, 0),
        projection=newton_in(blocks, vectors, small, columns, plain, 5, 8, 1),
        reduced=reduced,
        scratch=scratch,
        step=vectors[21],
        z_projected=vectors[22],
        every_s=act_s[2],
        every_u=act_u[2],
        ones=ones[0],
        scale=ones[1],
        rho=rho,
        H=H,
        b=b,
        k=k,
        Rs=small[5],
    )


@jit
def workspace(N, S):
    """Every array one problem's solve needs (for a caller outside the entry points; they make
    it from :func:`workspace_arrays` themselves)."""
    return workspace_in(workspace_arrays(N, S))


# ---------------------------------------------------------------------------------------------
# The cost and the augmented Lagrangian
# ---------------------------------------------------------------------------------------------


@hot
def quadratic_cost(problems, p, H, b, k):
    """The state cost of eq. 1 per knot as ``½ xᵀ H x − bᵀ x + k``: ``H = 2(w Q + (1 − w) P̃)``,
    ``b = 2(w Q x_d + (1 − w) P̃ g*)``, ``k = w x_dᵀQx_d + (1−w) g*ᵀP̃g*`` (problem p)."""
    x_ref, weight, goal, metric, Q = (
        problems.x_ref[p],
        problems.weight[p],
        problems.goal[p],
        problems.goal_metric[p],
        problems.Q,
    )
    for n in range(x_ref.shape[0]):
        w = weight[n]
        acc = 0.0
        for r in range(NX):
            qx = 0.0
            pg = 0.0
            for c in range(NX):
                q = w * Q[r, c]
                pm = (1.0 - w) * metric[n, r, c]
                H[n, r, c] = 2.0 * (q + pm)
                qx += q * x_ref[n, c]
                pg += pm * goal[n, c]
            b[n, r] = 2.0 * (qx + pg)
            acc += x_ref[n, r] * qx + goal[n, r] * pg
        k[n] = acc


@inline
def problem_cost(problems, p, ws):
    """Problem p's :class:`Cost`, in the workspace's arrays (``ws.H``, ``ws.b``, ``ws.k``,
    ``ws.Rs``; inlined: it returns views, which :data:`hot` code may not)."""
    quadratic_cost(problems, p, ws.H, ws.b, ws.k)
    dt, R = problems.dt, problems.R
    inv_dt = 1.0 / dt
    inv_dt2 = 1.0 / (dt * dt)
    for r in range(NX):
        for c in range(NX):
            ws.Rs[r, c] = 2.0 * R[r, c] * inv_dt2
    return Cost(problems.x0[p], problems.u_ref[p], ws.H, ws.b, ws.k, R, dt, inv_dt, inv_dt2, ws.Rs)


@hot
def controls(cost, it):
    """``it.u`` from ``it.z``: ``u_j = (z_j − z_{j−1})/dt``, ``z_{−1} = x0``."""
    z, u, x0, inv_dt = it.z, it.u, cost.x0, cost.inv_dt
    for i in range(NX):
        u[0, i] = (z[0, i] - x0[i]) * inv_dt
    for j in range(1, z.shape[0]):
        for i in range(NX):
            u[j, i] = (z[j, i] - z[j - 1, i]) * inv_dt


@hot
def merit(cost, cons, scale, it, lam, mu):
    """``L_A`` at the iterate, without the constant knot-0 term."""
    z, u, c_s, c_u, act_s, act_u = it.z, it.u, it.c_s, it.c_u, it.act_s, it.act_u
    H, b, R, u_ref = cost.H, cost.b, cost.R, cost.u_ref
    N, S = c_s.shape
    box = has_box(cons)
    value = 0.0
    for j in range(N):
        for r in range(NX):
            hz = 0.0
            for c in range(NX):
                hz += H[j + 1, r, c] * z[j, c]
            value += z[j, r] * (0.5 * hz - b[j + 1, r])
        for r in range(NX):
            ru = 0.0
            for c in range(NX):
                ru += R[r, c] * (u[j, c] - u_ref[j, c])
            value += (u[j, r] - u_ref[j, r]) * ru
        for m in range(S):
            if act_s[j, m]:
                c = c_s[j, m]
                value += c * (lam.s[j, m] + 0.5 * mu * scale[m] * c)
        if box:
            for m in range(NB):
                if act_u[j, m]:
                    c = c_u[j, m]
                    value += c * (lam.u[j, m] + 0.5 * mu * c)
    return value


@hot
def newton_system(cost, cons, scale, it, lam, mu, curvature, cost_only, nw):
    """Gradient ``nw.g`` (N, NX) of ``L_A`` over the terms ``it.act_*`` (or of J alone, with
    ``cost_only``) and its Hessian blocks ``nw.D``, ``nw.O``.

    Exact for linear constraints and the speed box; a curved constraint adds ``μ s ∇c∇cᵀ`` and,
    with ``curvature``, ``(λ + μ s c) ∇²c`` (negative for an ellipsoid). With μ = 0 and every term
    active, g is the gradient of the Lagrangian ``J + λᵀc``."""
    gradient(cost, cons, scale, it, lam, mu, cost_only, nw)
    hessian(cost, cons, scale, it, lam, mu, curvature, cost_only, nw)


@hot
def gradient(cost, cons, scale, it, lam, mu, cost_only, nw):
    """The gradient half of :func:`newton_system`: ``nw.g``, and the control terms' gradient
    ``nw.g_u`` and diagonal Hessian ``nw.h_u`` that its Hessian half reads."""
    z, u, c_s, c_u, act_s, act_u = it.z, it.u, it.c_s, it.c_u, it.act_s, it.act_u
    H, b, R, u_ref, inv_dt = cost.H, cost.b, cost.R, cost.u_ref, cost.inv_dt
    g, g_u, h_u, grad = nw.g, nw.g_u, nw.h_u, nw.column
    N, S = c_s.shape
    box = has_box(cons)
    h_u[:] = 0.0
    for j in range(N):
        for r in range(NX):
            acc = 0.0
            for c in range(NX):
                acc += 2.0 * R[r, c] * (u[j, c] - u_ref[j, c])
            g_u[j, r] = acc
        if box and not cost_only:
            for i in range(NX):
                if act_u[j, i]:
                    g_u[j, i] += lam.u[j, i] + mu * c_u[j, i]
                    h_u[j, i] += mu
                if act_u[j, NX + i]:
                    g_u[j, i] -= lam.u[j, NX + i] + mu * c_u[j, NX + i]
                    h_u[j, i] += mu
    for j in range(N):
        for r in range(NX):
            acc = -b[j + 1, r]
            for c in range(NX):
                acc += H[j + 1, r, c] * z[j, c]
            next_u = g_u[j + 1, r] if j + 1 < N else 0.0
            g[j, r] = acc + (g_u[j, r] - next_u) * inv_dt
        if cost_only:
            continue
        for m in range(S):
            if act_s[j, m]:
                coef = lam.s[j, m] + mu * scale[m] * c_s[j, m]
                state_gradient(cons, m, z, j, grad)
                for r in range(NX):
                    g[j, r] += coef * grad[r]


@hot
def hessian(cost, cons, scale, it, lam, mu, curvature, cost_only, nw):
    """The Hessian half of :func:`newton_system` (after :func:`gradient`, whose ``nw.h_u`` it
    reads): ``D_j = H_{j+1} + (Hu_j + Hu_{j+1})/dt²``, ``O_j = −Hu_{j+1}/dt²`` with ``Hu_j = 2R +
    diag(h_u_j)``, plus the state constraints' terms."""
    z, c_s, act_s = it.z, it.c_s, it.act_s
    H, Rs, inv_dt2 = cost.H, cost.Rs, cost.inv_dt2
    D, O, h_u, grad = nw.D, nw.O, nw.h_u, nw.column
    N, S = c_s.shape
    for j in range(N):
        for r in range(NX):
            for c in range(NX):
                D[j, r, c] = H[j + 1, r, c] + Rs[r, c]
            D[j, r, r] += h_u[j, r] * inv_dt2
        if j + 1 < N:
            for r in range(NX):
                for c in range(NX):
                    O[j, r, c] = -Rs[r, c]
                O[j, r, r] -= h_u[j + 1, r] * inv_dt2
                for c in range(NX):
                    D[j, r, c] -= O[j, r, c]
        if cost_only:
            continue
        for m in range(S):
            if act_s[j, m]:
                weight = mu * scale[m]
                coef = lam.s[j, m] + weight * c_s[j, m]
                state_gradient(cons, m, z, j, grad)
                for r in range(NX):
                    for c in range(NX):
                        D[j, r, c] += weight * grad[r] * grad[c]
                if curvature:
                    subtract_state_curvature(cons, m, coef, D, j)


# ---------------------------------------------------------------------------------------------
# The inner loop: Newton (iLQR) steps on L_A(·; λ, μ)
# ---------------------------------------------------------------------------------------------


@hot
def copy_iterate(source, target):
    copy_array(source.z, target.z)
    copy_array(source.u, target.u)
    copy_array(source.c_s, target.c_s)
    copy_array(source.c_u, target.c_u)
    copy_array(source.act_s, target.act_s)
    copy_array(source.act_u, target.act_u)


@hot
def inner_loop(cost, cons, scale, settings, it, trial, lam, mu, nw, step):
    """Newton steps on ``L_A`` from ``it`` (updated in place) with an Armijo backtracking line
    search, until the gradient is below the stationarity tolerance, a step is exact (linear
    constraints, the active set unchanged) or small, or the line search finds no decrease (the
    iterate is kept). Returns (steps taken, whether the last line search failed); whether the
    result is a solution is for the KKT check to say."""
    curved = False
    for m in range(num_state(cons)):
        curved |= is_curved(cons, m)
    N, S = it.c_s.shape
    active = activate(it.c_s, lam.s, it.act_s) + activate(it.c_u, lam.u, it.act_u)
    value = np.nan  # L_A at it, evaluated when first needed
    steps = 0
    for _ in range(settings.max_inner_iterations):
        if past_deadline(settings):  # the outer loop ends with status DEADLINE
            break
        newton_system(cost, cons, scale, it, lam, mu, curved, False, nw)
        if abs_max(nw.g) <= settings.stationarity_tolerance:
            break
        factored = factor(nw)
        if not factored:  # indefinite with a curved constraint's curvature: Gauss-Newton
            newton_system(cost, cons, scale, it, lam, mu, False, False, nw)
            factored = factor(nw)
        nw.plain[0] = factored and active == 0
        if not factored:  # indefinite cost (Q or P̃ not ⪰ 0): no step
            return steps, True
        block_solve(nw, nw.g, step)
        slope = 0.0
        for j in range(N):
            for i in range(NX):
                step[j, i] = -step[j, i]
                slope += nw.g[j, i] * step[j, i]
        alpha = 1.0
        exact = False
        accepted = False
        for _ls in range(16):
            for j in range(N):
                for i in range(NX):
                    trial.z[j, i] = it.z[j, i] + alpha * step[j, i]
            controls(cost, trial)
            evaluate(cons, trial)
            trial_active = activate(trial.c_s, lam.s, trial.act_s)
            trial_active += activate(trial.c_u, lam.u, trial.act_u)
            if alpha == 1.0 and not curved:
                same = True
                for j in range(N):
                    for m in range(S):
                        same &= trial.act_s[j, m] == it.act_s[j, m]
                    for m in range(NB):
                        same &= trial.act_u[j, m] == it.act_u[j, m]
                if same:  # piecewise quadratic and unchanged piece: the exact minimiser
                    exact = True
                    accepted = True
                    break
            if np.isnan(value):
                value = merit(cost, cons, scale, it, lam, mu)
            trial_value = merit(cost, cons, scale, trial, lam, mu)
            if alpha == 1.0 and -slope <= 1e-12 * (1.0 + abs(value)) and trial_value < np.inf:
                value = trial_value  # a decrease below the merit's rounding: the Newton step
                accepted = True
                break
            if trial_value <= value + 1e-4 * alpha * slope:
                value = trial_value
                accepted = True
                break
            alpha *= 0.5
        if not accepted:  # no decrease along the Newton direction: keep the iterate
            return steps, True
        copy_iterate(trial, it)
        active = trial_active
        steps += 1
        moved = 0.0
        for j in range(N):
            for i in range(NX):
                moved = nanmax(moved, abs(alpha * step[j, i]))
        if exact or moved <= settings.step_tolerance:
            break
    return steps, False


# ---------------------------------------------------------------------------------------------
# The outer loop: multipliers, projection, KKT check
# ---------------------------------------------------------------------------------------------


@hot
def update_multipliers(cons, scale, it, lam, mu):
    """``λ ← max(0, λ + μ s c)`` (NaN-propagating)."""
    box = has_box(cons)
    N, S = it.c_s.shape
    for j in range(N):
        for m in range(S):
            lam.s[j, m] = positive_part(lam.s[j, m] + mu * scale[m] * it.c_s[j, m])
        if box:
            for m in range(NB):
                lam.u[j, m] = positive_part(lam.u[j, m] + mu * it.c_u[j, m])


@hot
def kkt_check(cost, cons, settings, it, lam, every, ones, nw):
    """The KKT conditions of ``min J`` s.t. ``c ≤ 0`` at ``it`` with multipliers λ, re-checked
    from scratch: primal feasibility ``max(c, 0) ≤ violation_tolerance``, dual feasibility
    ``λ ≥ 0``, complementarity ``|min(λ, −c)| ≤ violation_tolerance``, and stationarity
    ``‖∇_z (J + λᵀc)‖_∞ ≤ stationarity_tolerance`` (u eliminated by the dynamics; no penalty
    term). Every comparison fails on NaN. ``every`` is ``it`` with every term active, ``ones``
    unit penalty factors."""
    c_s, c_u = it.c_s, it.c_u
    N, S = c_s.shape
    box = has_box(cons)
    worst = 0.0
    for j in range(N):
        for m in range(S):
            c, multiplier = c_s[j, m], lam.s[j, m]
            if not multiplier >= 0.0:
                return False
            worst = nanmax(worst, c)
            worst = nanmax(worst, abs(multiplier if multiplier < -c else -c))
        if box:
            for m in range(NB):
                c, multiplier = c_u[j, m], lam.u[j, m]
                if not multiplier >= 0.0:
                    return False
                worst = nanmax(worst, c)
                worst = nanmax(worst, abs(multiplier if multiplier < -c else -c))
    if not worst <= settings.violation_tolerance:
        return False
    gradient(cost, cons, ones, every, lam, 0.0, False, nw)
    return abs_max(nw.g) <= settings.stationarity_tolerance


@inline
def any_active(cons, on_s, on_u):
    """Whether any constraint (any box row, with a box) is marked active."""
    N, S = on_s.shape
    box = has_box(cons)
    for j in range(N):
        for m in range(S):
            if on_s[j, m]:
                return True
        if box:
            for m in range(NB):
                if on_u[j, m]:
                    return True
    return False


@hot
def active_rows(cons, on_s, on_u, knot, which):
    """The active constraints as rows, into knot and which (their first entries): knot j and
    index (``< S`` a state constraint, ``S + i`` box row i). Returns their number and whether
    any active constraint is curved."""
    N, S = on_s.shape
    box = has_box(cons)
    curved = False
    n = 0
    for j in range(N):
        for m in range(S):
            if on_s[j, m]:
                knot[n], which[n] = j, m
                curved |= is_curved(cons, m)
                n += 1
        if box:
            for m in range(NB):
                if on_u[j, m]:
                    knot[n], which[n] = j, S + m
                    n += 1
    return n, curved


@inline
def factor_reduced(ps, R, dt):
    """The Riccati recursion of the projection's model in the controls ``Δu_j = (Δz_j −
    Δz_{j−1})/dt`` (``Δz_{−1} = 0``), each stage's control written as ``Δu_j = U_j ũ_j`` (U_j
    orthogonal, :func:`stage_rows`) whose first ``nfix_j`` components are fixed by the stage's
    control rows: from the last stage, ``W_j = Qs_j + P_{j+1}`` (``P_N = 0``), ``Quu_j = 2R + dt²
    W_j``, the feedback ``K_j = −U_j (Ũ_jᵀ Quu_j Ũ_j)⁻¹ Ũ_jᵀ dt W_j`` over the free components
    Ũ_j, and ``P_j = W_j + K_jᵀ Quu_j K_j + dt (K_jᵀ W_j + W_j K_j)``, the exact Hessian of the
    cost-to-go under that affine policy (fixed components do not minimise, so no term cancels).
    O(N). False when a free block is not positive definite (the model's Hessian reduced to the
    null space of the control rows is not)."""
    Qs, W, Quu, Qr, Lm, K, U, nfix = ps.Qs, ps.W, ps.Quu, ps.Qr, ps.Lm, ps.K, ps.U, ps.nfix
    P, G, M, t = ps.P, ps.G, ps.M, ps.t
    N = Qs.shape[0]
    dt2 = dt * dt
    P[:] = 0.0
    for j in range(N - 1, -1, -1):
        for r in range(NX):
            for c in range(NX):
                w = Qs[j, r, c] + P[r, c]
                W[j, r, c] = w
                Quu[j, r, c] = 2.0 * R[r, c] + dt2 * w
        for r in range(NX):  # G = Quu U
            for c in range(NX):
                acc = 0.0
                for m in range(NX):
                    acc += Quu[j, r, m] * U[j, m, c]
                G[r, c] = acc
        for r in range(NX):  # Qr = Uᵀ Quu U
            for c in range(NX):
                acc = 0.0
                for m in range(NX):
                    acc += U[j, m, r] * G[m, c]
                Qr[j, r, c] = acc
        f = nfix[j]
        for r in range(NX):
            for c in range(NX):
                if r < f or c < f:
                    M[r, c] = 1.0 if r == c else 0.0
                else:
                    M[r, c] = Qr[j, r, c]
        if not cholesky(M, Lm, j):
            return False
        for c in range(NX):  # K' = −M⁻¹ Uᵀ dt W on the free rows; K = U K'
            for r in range(NX):
                if r < f:
                    t[r] = 0.0
                else:
                    acc = 0.0
                    for m in range(NX):
                        acc += U[j, m, r] * W[j, m, c]
                    t[r] = -dt * acc
            cholesky_solve(Lm, j, t, t)
            for r in range(NX):
                acc = 0.0
                for m in range(NX):
                    acc += U[j, r, m] * t[m]
                K[j, r, c] = acc
        if j == 0:
            break
        for r in range(NX):
            for c in range(NX):
                acc = 0.0
                for m in range(NX):
                    acc += Quu[j, r, m] * K[j, m, c]
                G[r, c] = acc
        for r in range(NX):
            for c in range(NX):
                acc = W[j, r, c]
                for m in range(NX):
                    acc += K[j, m, r] * G[m, c]
                    acc += dt * (K[j, m, r] * W[j, m, c] + W[j, r, m] * K[j, m, c])
                P[r, c] = acc
    return True


@inline
def solve_reduced(ps, dt, q, r, y, out, last):
    """The minimiser ``Δz`` (into out, (N, NX)) of the factored model with state gradients q,
    control gradients r and the fixed components of ``ũ_j`` at ``y[j, :nfix_j]``: the backward
    pass for the affine terms ``k_j`` and the cost-to-go gradient, then the rollout ``Δu_j =
    K_j Δz_{j−1} + k_j``, ``Δz_j = Δz_{j−1} + dt Δu_j``. O(N). The right-hand sides are zero
    after stage ``last`` (there ``k_j = 0`` and the cost-to-go gradient stays 0: the backward
    pass starts at ``last``)."""
    W, Quu, Qr, Lm, K, k, U, nfix = ps.W, ps.Quu, ps.Qr, ps.Lm, ps.K, ps.k, ps.U, ps.nfix
    p, t, v, s = ps.p, ps.t, ps.v, ps.s
    N = q.shape[0]
    p[:] = 0.0
    for j in range(last + 1, N):
        for i in range(NX):
            k[j, i] = 0.0
    for j in range(last, -1, -1):
        f = nfix[j]
        for i in range(NX):
            v[i] = r[j, i] + dt * (q[j, i] + p[i])  # qu
        for i in range(NX):  # the rotated right-hand side on the free components
            if i < f:
                t[i] = 0.0
            else:
                acc = 0.0
                for m in range(NX):
                    acc += U[j, m, i] * v[m]
                for c in range(f):
                    acc += Qr[j, i, c] * y[j, c]
                t[i] = -acc
        cholesky_solve(Lm, j, t, t)
        for i in range(f):
            t[i] = y[j, i]
        for i in range(NX):  # k = U k'
            acc = 0.0
            for m in range(NX):
                acc += U[j, i, m] * t[m]
            k[j, i] = acc
        if j == 0:
            break
        for i in range(NX):  # v ← Quu k + qu
            acc = v[i]
            for c in range(NX):
                acc += Quu[j, i, c] * k[j, c]
            v[i] = acc
        for i in range(NX):  # p ← w + Kᵀ(Quu k + qu) + dt W k, w = q_j + p
            acc = q[j, i] + p[i]
            for m in range(NX):
                acc += K[j, m, i] * v[m] + dt * W[j, i, m] * k[j, m]
            s[i] = acc
        for i in range(NX):
            p[i] = s[i]
    for i in range(NX):
        out[0, i] = dt * k[0, i]
    for j in range(1, N):
        for i in range(NX):
            acc = k[j, i]
            for m in range(NX):
                acc += K[j, i, m] * out[j - 1, m]
            out[j, i] = out[j - 1, i] + dt * acc


@inline
def add_stage_row(ps, j, a, vec, e, axis):
    """Control row a of stage j, ``vecᵀ Δu_j = e``, into the stage's orthonormal basis ``U_j``
    (Gram-Schmidt in the rows' order, ``vec = Σ U_s Rt[s, ·]``): False (left out, ν = 0) when
    it depends on the stage's rows before it (the part orthogonal to them below 1e-6 of it).
    ``axis``: the box row's axis (vec = ±e_axis), −1 for another row."""
    U, Rt, nfix, kept, ev = ps.U, ps.Rt, ps.nfix, ps.kept, ps.ev
    f = nfix[j]
    if f >= NX:
        return False
    if axis >= 0 and ps.aligned[j]:  # a box row among box rows: ±e_axis, or the opposite bound
        if ps.used[j, axis]:
            return False
        ps.used[j, axis] = True
        for i in range(NX):
            U[j, i, f] = vec[i]
        for s in range(f):
            Rt[j, s, f] = 0.0
        Rt[j, f, f] = 1.0
        kept[j, f] = a
        ev[j, f] = e
        nfix[j] = f + 1
        return True
    ps.aligned[j] = False
    w = ps.v
    size = 0.0
    for i in range(NX):
        w[i] = vec[i]
        size += vec[i] * vec[i]
    for s in range(f):
        acc = 0.0
        for i in range(NX):
            acc += U[j, i, s] * vec[i]
        Rt[j, s, f] = acc
        for i in range(NX):
            w[i] -= acc * U[j, i, s]
    norm2 = 0.0
    for i in range(NX):
        norm2 += w[i] * w[i]
    if not norm2 > 1e-12 * size:
        return False
    norm = np.sqrt(norm2)
    Rt[j, f, f] = norm
    for i in range(NX):
        U[j, i, f] = w[i] / norm
    kept[j, f] = a
    ev[j, f] = e
    nfix[j] = f + 1
    return True


@inline
def complete_stages(ps):
    """Each stage's basis completed with the free directions (Gram-Schmidt of the unit vectors),
    and the fixed components' values ``y_j`` from ``Rtᵀ y = e`` (forward substitution)."""
    U, Rt, nfix, ev, y = ps.U, ps.Rt, ps.nfix, ps.ev, ps.y
    N = U.shape[0]
    w = ps.v
    for j in range(N):
        f = nfix[j]
        for s in range(f):
            acc = ev[j, s]
            for c in range(s):
                acc -= Rt[j, c, s] * y[j, c]
            y[j, s] = acc / Rt[j, s, s]
        n = f
        if ps.aligned[j]:  # the free axes themselves
            for axis in range(NX):
                if not ps.used[j, axis]:
                    for i in range(NX):
                        U[j, i, n] = 1.0 if i == axis else 0.0
                    n += 1
            continue
        for axis in range(NX):
            if n >= NX:
                break
            for i in range(NX):
                w[i] = 1.0 if i == axis else 0.0
            for s in range(n):
                acc = U[j, axis, s]
                for i in range(NX):
                    w[i] -= acc * U[j, i, s]
            norm2 = 0.0
            for i in range(NX):
                norm2 += w[i] * w[i]
            if norm2 > 1e-3:
                norm = np.sqrt(norm2)
                for i in range(NX):
                    U[j, i, n] = w[i] / norm
                n += 1


#: :func:`projection_step`'s outcomes.
STEP_OK, STEP_INDEFINITE, STEP_FAILED = 0, 1, 2


@hot
def projection_step(
    cost, cons, rho, rho_scale, curved, here, knot, which, curvature, ps, delta, nu, scratch
):
    """One step of :func:`project`: the solution ``Δ`` (delta, (N, NX)) and the multipliers ν
    (nu, one per active row, in the order of ``knot``, ``which``) of ``min ∇Jᵀ Δ + ½ Δᵀ H Δ`` s.t.
    ``c_A + C_A Δ = 0`` at ``here``, H the Hessian of ``J + νᵀc_A`` (``curvature``: ν of the
    curved state rows) plus ``ρ a aᵀ`` on the state rows left to the Schur complement (below)
    when a constraint is curved (ν then comes out of the solve as ``ν + ρ c``, and is corrected).

    In O(N) per stage and no dense system over the stage-wise rows. The active rows are
    rewritten, without changing the feasible set, as rows of one stage's control where they
    can be: a box row fixes ``±Δu_{j,i}``; a plane active at knots j−1 and j is, at knot j, the
    difference of the two, ``−nᵀ dt Δu_j = −(c_j − c_{j−1})``. These are eliminated exactly by
    the Riccati recursion in the controls (:func:`factor_reduced`; a row that depends on its
    stage's rows before it keeps ν = 0, as the dense elimination does). The rest — a plane's
    first knot of each run, the ellipsoids — couple through the small Schur complement ``G =
    C_s H̃⁻¹ C_sᵀ`` (H̃: H on the control rows' null space; one O(N) solve per row), solved by
    :func:`dense_cholesky_solve` (a row implied by the others keeps ν = 0). The control rows' ν
    follow from stationarity in ``Δu_j``: ``D_jᵀ ν_j = −(∂J/∂u_j + dt Σ_{n≥j} g_n)`` with g the
    state-side gradient of the model's Lagrangian at knot n (the costate), and a plane's ν along
    a run from the differences' back: ``ν_j = ν'_j − ν'_{j+1}``.

    Returns :data:`STEP_OK`, :data:`STEP_INDEFINITE` (the reduced Hessian is not positive
    definite) or :data:`STEP_FAILED` (NaN or infinity). ``scratch``: the
    :class:`ProjectionScratch` whose arrays it works in."""
    z, u, dt, u_max = here.z, here.u, cost.dt, cons.u_max
    H, b, R, u_ref = cost.H, cost.b, cost.R, cost.u_ref
    Qs, q, r, e, sg, du = ps.Qs, ps.q, ps.r, ps.e, ps.sg, ps.du
    nfix, kept, plane_row, U, Rt = ps.nfix, ps.kept, ps.plane_row, ps.U, ps.Rt
    grad = ps.column
    N, S = here.c_s.shape
    K_planes = cons.offsets.shape[0]
    on_s = here.act_s
    count = knot.shape[0]
    for j in range(N):
        nfix[j] = 0
        ps.aligned[j] = True
        for i in range(NX):
            ps.used[j, i] = False
            acc = -b[j + 1, i]
            ru = 0.0
            for c in range(NX):
                acc += H[j + 1, i, c] * z[j, c]
                Qs[j, i, c] = H[j + 1, i, c]
                ru += 2.0 * R[i, c] * (u[j, c] - u_ref[j, c])
            q[j, i] = acc
            r[j, i] = ru
        for m in range(S):
            plane_row[j, m] = -1
    value = scratch.value[:count]
    schur_row = scratch.schur_row[:count]
    schur_row[:] = False
    states = 0
    for a in range(count):
        j, m = knot[a], which[a]
        nu[a] = 0.0
        if m < S:
            value[a] = state_value(cons, m, z, j)
            if m < K_planes:
                plane_row[j, m] = a
            if m < K_planes and j > 0 and on_s[j - 1, m]:  # a plane's run: a control row
                for i in range(NX):
                    grad[i] = -dt * cons.normals[m, i]  # (c_j + C_j Δ) − (c_{j−1} + C_{j−1} Δ)
                add_stage_row(ps, j, a, grad, state_value(cons, m, z, j - 1) - value[a], -1)
                continue
            schur_row[a] = True
            states += 1
            if curved:
                subtract_state_curvature(cons, m, curvature[j, m], Qs, j)
                weight = rho_scale * rho[m]
                state_gradient(cons, m, z, j, grad)
                for i in range(NX):
                    for c in range(NX):
                        Qs[j, i, c] += weight * grad[i] * grad[c]
        else:
            axis = (m - S) % NX
            sign = 1.0 if m - S < NX else -1.0
            value[a] = sign * u[j, axis] - u_max
            for i in range(NX):
                grad[i] = sign if i == axis else 0.0
            add_stage_row(ps, j, a, grad, -value[a], axis)
    complete_stages(ps)
    if not factor_reduced(ps, R, dt):
        return STEP_INDEFINITE
    solve_reduced(ps, dt, q, r, ps.y, delta, N - 1)
    # The Schur rows: Δ = Δ0 + Σ ν'_k T_k with T_k the response to a unit force a_k at its knot.
    rows = scratch.rows[:states]
    T = scratch.T[: states * N * NX].reshape((states, N, NX))
    gradients = scratch.gradients[:states]
    n = 0
    for a in range(count):
        if schur_row[a]:
            rows[n] = a
            state_gradient(cons, which[a], z, knot[a], grad)
            for i in range(NX):
                gradients[n, i] = grad[i]
            n += 1
    zero = ps.zero
    for n in range(states):  # the responses: no control gradient, the fixed components at 0
        j = knot[rows[n]]
        for i in range(NX):
            e[j, i] = gradients[n, i]
        solve_reduced(ps, dt, e, zero, zero, T[n], j)
        for i in range(NX):
            e[j, i] = 0.0
    schur = scratch.schur[: states * states].reshape((states, states))
    residual = scratch.residual[:states]
    primed = scratch.primed[:states]
    for n in range(states):
        a = rows[n]
        j = knot[a]
        acc = value[a]
        for i in range(NX):
            acc += gradients[n, i] * delta[j, i]
        residual[n] = acc
        for c in range(states):
            acc = 0.0
            for i in range(NX):
                acc -= gradients[n, i] * T[c, j, i]
            schur[n, c] = acc
    if not dense_cholesky_solve(schur, residual, primed, scratch.skip[:states]):
        return STEP_FAILED
    for j in range(N):
        for i in range(NX):
            acc = delta[j, i]
            for n in range(states):
                acc += primed[n] * T[n, j, i]
            delta[j, i] = acc
    # ν' of the Schur rows (corrected for ρ) and the model's state-side gradient at each knot.
    for j in range(N):
        for i in range(NX):
            acc = q[j, i]
            for c in range(NX):
                acc += Qs[j, i, c] * delta[j, c]
            sg[j, i] = acc
    for n in range(states):
        a = rows[n]
        j, m = knot[a], which[a]
        for i in range(NX):
            sg[j, i] += primed[n] * gradients[n, i]
        nu[a] = primed[n] - rho_scale * rho[m] * value[a] if curved else primed[n]
    # ν' of the control rows from stationarity in the controls (the costate, a backward sum).
    for i in range(NX):
        du[0, i] = delta[0, i] / dt
    for j in range(1, N):
        for i in range(NX):
            du[j, i] = (delta[j, i] - delta[j - 1, i]) / dt
    costate = ps.s
    for i in range(NX):
        costate[i] = 0.0
    t = ps.t
    for j in range(N - 1, -1, -1):
        for i in range(NX):
            costate[i] += sg[j, i]
        f = nfix[j]
        if f == 0:
            continue
        for i in range(NX):  # the control gradient of the Lagrangian without the stage rows
            acc = r[j, i] + dt * costate[i]
            for c in range(NX):
                acc += 2.0 * R[i, c] * du[j, c]
            grad[i] = acc
        for s in range(f - 1, -1, -1):  # Rt ν = −U_fᵀ grad (back substitution)
            acc = 0.0
            for i in range(NX):
                acc -= U[j, i, s] * grad[i]
            for c in range(s + 1, f):
                acc -= Rt[j, s, c] * t[c]
            t[s] = acc / Rt[j, s, s]
        for s in range(f):
            nu[kept[j, s]] = t[s]
    # A plane's ν along each run, from the rows it was written as: ν_j = ν'_j − ν'_{j+1}.
    for m in range(K_planes):
        for j in range(N - 1):
            a = plane_row[j, m]
            if a >= 0 and plane_row[j + 1, m] >= 0:
                nu[a] -= nu[plane_row[j + 1, m]]
    if not (all_finite(delta) and all_finite(nu)):
        return STEP_FAILED
    return STEP_OK


@hot
def add_violated(cons, result, on_s, on_u):
    """Constraints left out of A that ``result`` violates (above :data:`PROJECTION_ADD`) join A.
    Whether any did."""
    N, S = on_s.shape
    box = has_box(cons)
    added = False
    for j in range(N):
        for m in range(S):
            if not on_s[j, m] and result.c_s[j, m] > PROJECTION_ADD:
                on_s[j, m] = True
                added = True
        if box:
            for m in range(NB):
                if not on_u[j, m] and result.c_u[j, m] > PROJECTION_ADD:
                    on_u[j, m] = True
                    added = True
    return added


@hot
def project(cost, cons, rho, settings, it, lam, z_out, nu, ps, scratch):
    """ALTRO's active-set projection: Newton's method on the KKT conditions of ``min J`` s.t.
    ``c_A = 0`` over the active constraints A (``it.act_*``), with exact multipliers.

    Each iteration solves ``H Δ + ∇J + C_Aᵀ ν = 0``, ``c_A + C_A Δ = 0`` in O(N)
    (:func:`projection_step`: the box rows eliminated by a Riccati recursion in the controls,
    the state rows by a small Schur complement), H the Hessian of ``J + νᵀ c_A``: ``∇²J`` for
    linear constraints and the speed box (one step lands on the exact KKT point); an active
    curved constraint adds its curvature ``ν ∇²c`` (ν of the previous iteration, λ at first) and
    ``ρ a aᵀ`` on the active state rows (``rho`` per constraint), which keeps the reduced Hessian
    positive definite and changes neither Δ nor ν; then the iterations go on until a step moves
    no state by more than ``step_tolerance`` (or stops shrinking, at rounding level).
    Constraints whose ν comes out negative leave A, constraints the result violates join it, and
    the step is solved again (at most :data:`PROJECTION_ROUNDS` active sets); a constraint whose
    ν comes out negative a second time, after it left A and joined it again, ends the projection
    (the active sets cycle: next to the sphere they were seen to repeat to the last digit, every
    round and every outer iteration, until the limit). True when the result
    is feasible to ``violation_tolerance`` with ν ≥ 0; ``z_out`` and ``nu`` then hold it.
    Its arrays are those of ``scratch`` (:class:`ProjectionScratch`) and ``ps``.
    """
    N, S = it.act_s.shape
    if not any_active(cons, it.act_s, it.act_u):
        return False
    u, delta, on_s, on_u = scratch.u, scratch.delta, scratch.on_s, scratch.on_u
    copy_array(it.act_s, on_s)
    copy_array(it.act_u, on_u)
    curvature = scratch.curvature  # ν of the curved constraints, for their curvature term
    for j in range(N):
        for m in range(S):
            curvature[j, m] = lam.s[j, m] if is_curved(cons, m) else 0.0
    copy_array(it.z, z_out)
    scratch.zeros_s[:] = 0.0
    scratch.zeros_u[:] = 0.0
    here = Iterate(z_out, u, scratch.zeros_s, scratch.zeros_u, on_s, on_u)  # the model's point
    result = Iterate(z_out, u, scratch.c_s, scratch.c_u, on_s, on_u)  # its constraints
    rounds = 0
    newton = 0
    previous_move = np.inf
    rho_scale = 1.0
    dropped_s, dropped_u = scratch.dropped_s, scratch.dropped_u
    dropped_s[:] = False
    dropped_u[:] = False
    while True:
        if past_deadline(settings):  # out of time: no projection (the outer loop stops next)
            return False
        count, curved = active_rows(cons, on_s, on_u, scratch.knot, scratch.which)
        if count == 0:
            return False
        knot, which = scratch.knot[:count], scratch.which[:count]
        controls(cost, here)
        multiplier = scratch.multiplier[:count]
        outcome = projection_step(
            cost, cons, rho, rho_scale, curved, here, knot, which, curvature, ps, delta,
            multiplier, scratch,
        )  # fmt: skip
        if outcome == STEP_INDEFINITE:
            if not curved or rho_scale >= PROJECTION_RHO_SCALE_MAX:
                return False
            rho_scale *= 100.0  # more of ρ a aᵀ: positive definite at a strict minimum
            continue
        if outcome != STEP_OK:
            return False
        negative = False
        for a in range(count):
            j, m = knot[a], which[a]
            if not multiplier[a] >= 0.0:
                negative = True
                if m < S:
                    on_s[j, m] = False
                    if dropped_s[j, m]:  # it left A before: the sets cycle
                        return False
                    dropped_s[j, m] = True
                else:
                    on_u[j, m - S] = False
                    if dropped_u[j, m - S]:
                        return False
                    dropped_u[j, m - S] = True
        if negative:
            rounds += 1
            if rounds >= PROJECTION_ROUNDS:
                return False
            continue
        move = 0.0
        for j in range(N):
            for i in range(NX):
                z_out[j, i] += delta[j, i]
                move = nanmax(move, abs(delta[j, i]))
        nu.s[:] = 0.0
        nu.u[:] = 0.0
        for a in range(count):
            j, m = knot[a], which[a]
            if m < S:
                nu.s[j, m] = multiplier[a]
                curvature[j, m] = multiplier[a]
            else:
                nu.u[j, m - S] = multiplier[a]
        if curved:
            newton += 1
            if not (
                move <= settings.step_tolerance or (newton >= 3 and move > 0.5 * previous_move)
            ):
                if not move < np.inf or newton >= 12:
                    return False
                previous_move = move
                continue  # the next Newton iteration
        # The step is done (converged, or stalled at rounding level): constraints left out of A
        # that it violates join A, and the step is solved again.
        controls(cost, result)
        evaluate(cons, result)
        if not add_violated(cons, result, on_s, on_u) or rounds + 1 >= PROJECTION_ROUNDS:
            break
        rounds += 1
        newton = 0
        previous_move = np.inf
    return max_violation(cons, result) <= settings.violation_tolerance


#: The fallback's rounds at most, per constraint row (``N (S + NB)`` rows): a primal active-set
#: method adds or drops one constraint per round, and from the warm start few change.
ACTIVE_SET_ROUNDS_PER_ROW = 4
#: A working constraint's multiplier counts as negative below ``−this · stationarity_tolerance ·
#: dt`` (rounding otherwise: it is clipped to 0, moving the KKT check's stationarity by at most
#: this fraction of its tolerance per unit row).
ACTIVE_SET_NEGATIVE = 1e-3
#: A constraint whose value at the feasible start is above ``−this`` (m, m/s) starts in the
#: working set (the rollout's clipped box rows sit at rounding level below 0, and many others
#: within a few 1e-7: left out, each would block the first steps at once, costing a round; in W,
#: the first step moves them onto ``c = 0``, and along it they stay feasible).
ACTIVE_SET_START = 1e-5


@inline
def row_dot(cons, S, dt, j, m, v):
    """``C_a · v`` for constraint row a = (knot j, index m) (a state constraint's gradient at
    knot j, a box row ``±(v_j − v_{j−1})/dt``): linear constraints only."""
    if m < S:
        acc = 0.0
        for i in range(NX):
            acc -= cons.normals[m, i] * v[j, i]
        return acc
    axis = (m - S) % NX
    sign = 1.0 if m - S < NX else -1.0
    acc = v[j, axis]
    if j > 0:
        acc -= v[j - 1, axis]
    return sign * acc / dt


@jit
def factor_append(cons, S, dt, nw, rows, Y, L, count, j, m, rhs):
    """Appends row (j, m) to the working set's factor: ``Y[count] = H⁻¹ C_aᵀ`` and the new row
    of the Cholesky factor L of the Schur complement ``C_W H⁻¹ C_Wᵀ``. False (nothing appended)
    when the row depends on the rows in the factor (pivot below 1e-12 of its diagonal)."""
    rhs[:] = 0.0
    if m < S:
        for i in range(NX):
            rhs[j, i] = -cons.normals[m, i]
    else:
        axis = (m - S) % NX
        sign = 1.0 if m - S < NX else -1.0
        rhs[j, axis] = sign / dt
        if j > 0:
            rhs[j - 1, axis] = -sign / dt
    block_solve(nw, rhs, Y[count])
    diagonal = row_dot(cons, S, dt, j, m, Y[count])
    pivot = diagonal
    for c in range(count):  # forward substitution: L[:count, :count] l = C_W H⁻¹ C_aᵀ
        acc = row_dot(cons, S, dt, rows[c, 0], rows[c, 1], Y[count])
        for k in range(c):
            acc -= L[c, k] * L[count, k]
        L[count, c] = acc / L[c, c]
        pivot -= L[count, c] * L[count, c]
    if not pivot > 1e-12 * diagonal:
        return False
    L[count, count] = np.sqrt(pivot)
    rows[count, 0], rows[count, 1] = j, m
    return True


@jit
def factor_delete(rows, Y, L, count, k):
    """Removes row k of the factor (a rank-one update of the rows after it, then a shift)."""
    for i in range(k + 1, count):  # L33 L33ᵀ + x xᵀ with x = L[k+1:, k]
        a, x = L[i, i], L[i, k]
        r = np.sqrt(a * a + x * x)
        c, s = r / a, x / a
        L[i, i] = r
        for p in range(i + 1, count):
            L[p, i] = (L[p, i] + s * L[p, k]) / c
            L[p, k] = c * L[p, k] - s * L[p, i]
    for r in range(k + 1, count):
        for col in range(k):
            L[r - 1, col] = L[r, col]
        for col in range(k + 1, r + 1):
            L[r - 1, col - 1] = L[r, col]
        rows[r - 1, 0], rows[r - 1, 1] = rows[r, 0], rows[r, 1]
        Y[r - 1] = Y[r]
    L[count - 1, :count] = 0.0


@jit
def active_set_qp(cost, cons, settings, ws):
    """The fallback for linear constraints (planes and the speed box) when the augmented
    Lagrangian ends unconverged: with ``J`` strictly convex in z (``R ≻ 0``), ``min J`` s.t.
    ``c ≤ 0`` is a convex QP whose KKT point a primal active-set method (Nocedal & Wright,
    *Numerical Optimization*, algorithm 16.3) reaches in finitely many rounds.

    Start: the AL iterate ``ws.it`` made feasible by :func:`feasible_rollout` (feasible whenever
    ``x0`` is), the working set W the constraints active there. Each round solves the equality QP
    ``min J(z + Δ)`` s.t. ``c_W(z + Δ) = 0`` exactly on the block-tridiagonal structure
    (``H = ∇²J`` factored once; the Schur complement ``C_W H⁻¹ C_Wᵀ``, as in :func:`project`, but
    its Cholesky factor and the ``H⁻¹ C_aᵀ`` kept from round to round and updated by
    :func:`factor_append` and :func:`factor_delete`: a round costs O(|W|² + |W| N), not
    O(|W|³)), then steps as far along Δ as the constraints outside W allow: a blocking
    constraint joins W; a full step lands on the equality QP's minimiser, whose multipliers are
    then final if none is negative, else the most negative leaves W. A row of W that depends on
    the factor's rows (numerically; a degenerate vertex) waits outside the factor with
    multiplier 0 and joins it after a later removal if it can. At most
    :data:`ACTIVE_SET_ROUNDS_PER_ROW` rounds per constraint row.

    Returns (code, rounds): ``CONVERGED`` with ``ws.it`` and ``ws.lam`` set to the KKT point
    (for the KKT check to confirm), ``DEADLINE`` with ``ws.it`` the last feasible iterate (whose
    cost is at most the start's), or ``NOT_FEASIBLE`` (no feasible start, a singular system or
    the rounds ran out: ``ws.it``, ``ws.lam`` untouched)."""
    it, lam, nw, z = ws.it, ws.lam, ws.projection, ws.trial.z
    N, S = it.c_s.shape
    box = has_box(cons)
    here = ws.trial
    copy_iterate(it, here)
    feasible_rollout(cost, cons, here)
    controls(cost, here)
    evaluate(cons, here)
    if not max_violation(cons, here) <= settings.violation_tolerance:
        return NOT_FEASIBLE, 0  # x0 itself is not feasible
    on_s, on_u = here.act_s, here.act_u  # the working set W
    for j in range(N):
        for m in range(S):
            on_s[j, m] = here.c_s[j, m] > -ACTIVE_SET_START
        for m in range(NB):
            on_u[j, m] = box and here.c_u[j, m] > -ACTIVE_SET_START
    probe = iterate_scratch(N, S)  # z + Δ
    h = np.empty((N, NX))
    delta = ws.step
    dt = cost.dt
    newton_system(cost, cons, ws.ones, here, lam, 0.0, False, True, nw)
    if not factor(nw):
        return NOT_FEASIBLE, 0
    # W's rows in the factor (knot, index), their H⁻¹ C_aᵀ, the Schur complement's factor; W's
    # rows that depend on those (numerically) wait outside the factor, "passive", multiplier 0.
    capacity = N * (S + NB)
    rows = np.empty((capacity, 2), dtype=np.int64)
    Y = np.empty((capacity, N, NX))
    L = np.zeros((capacity, capacity))
    passive_s = np.zeros((N, S), dtype=np.bool_)
    passive_u = np.zeros((N, NB), dtype=np.bool_)
    rhs = np.empty((N, NX))
    residual = np.empty(capacity)
    multiplier = np.empty(capacity)
    count = 0
    for j in range(N):
        for m in range(S + NB):
            on = on_s[j, m] if m < S else on_u[j, m - S]
            if on:
                if factor_append(cons, S, dt, nw, rows, Y, L, count, j, m, rhs):
                    count += 1
                elif m < S:
                    passive_s[j, m] = True
                else:
                    passive_u[j, m - S] = True
    negative_below = -ACTIVE_SET_NEGATIVE * settings.stationarity_tolerance * dt
    max_rounds = ACTIVE_SET_ROUNDS_PER_ROW * capacity + 10
    for rounds in range(1, max_rounds + 1):
        if past_deadline(settings):
            it.z[:] = z
            return DEADLINE, rounds - 1
        newton_system(cost, cons, ws.ones, here, lam, 0.0, False, True, nw)  # ∇J at z (H as is)
        block_solve(nw, nw.g, h)
        # ν = (C_W H⁻¹ C_Wᵀ)⁻¹ (c_W − C_W H⁻¹∇J), Δ = −H⁻¹(∇J + C_Wᵀ ν): onto c_W = 0.
        for a in range(count):
            j, m = rows[a, 0], rows[a, 1]
            value = here.c_s[j, m] if m < S else here.c_u[j, m - S]
            acc = value - row_dot(cons, S, dt, j, m, h)
            for k in range(a):
                acc -= L[a, k] * residual[k]
            residual[a] = acc / L[a, a]
        for a in range(count - 1, -1, -1):
            acc = residual[a]
            for k in range(a + 1, count):
                acc -= L[k, a] * multiplier[k]
            multiplier[a] = acc / L[a, a]
        for j in range(N):
            for i in range(NX):
                acc = -h[j, i]
                for a in range(count):
                    acc -= multiplier[a] * Y[a, j, i]
                delta[j, i] = acc
                probe.z[j, i] = z[j, i] + acc
        controls(cost, probe)
        evaluate(cons, probe)
        # The longest step in [0, 1] that keeps every constraint outside W feasible.
        alpha = 1.0
        block_j, block_m = -1, -1
        for j in range(N):
            for m in range(S + NB):
                if m < S:
                    if on_s[j, m]:
                        continue
                    c0, c1 = here.c_s[j, m], probe.c_s[j, m]
                else:
                    if not box or on_u[j, m - S]:
                        continue
                    c0, c1 = here.c_u[j, m - S], probe.c_u[j, m - S]
                if c1 > 0.0 and c1 > c0:
                    t = max(-c0, 0.0) / (c1 - c0)
                    if t < alpha:
                        alpha, block_j, block_m = t, j, m
        for j in range(N):
            for i in range(NX):
                z[j, i] += alpha * delta[j, i]
        controls(cost, here)
        evaluate(cons, here)
        if block_j >= 0:  # a constraint blocks the step: it joins W
            if factor_append(cons, S, dt, nw, rows, Y, L, count, block_j, block_m, rhs):
                count += 1
            elif block_m < S:
                passive_s[block_j, block_m] = True
            else:
                passive_u[block_j, block_m - S] = True
            if block_m < S:
                on_s[block_j, block_m] = True
            else:
                on_u[block_j, block_m - S] = True
            continue
        # A full step: z minimises J on W's equality constraints, with these multipliers.
        worst, worst_a = negative_below, -1
        for a in range(count):
            if multiplier[a] < worst:
                worst, worst_a = multiplier[a], a
        if worst_a >= 0:  # the most negative multiplier's constraint leaves W
            j, m = rows[worst_a, 0], rows[worst_a, 1]
            if m < S:
                on_s[j, m] = False
            else:
                on_u[j, m - S] = False
            factor_delete(rows, Y, L, count, worst_a)
            count -= 1
            for j in range(N):  # passive rows that no longer depend on the factor's join it
                for m in range(S + NB):
                    waiting = passive_s[j, m] if m < S else passive_u[j, m - S]
                    if waiting and factor_append(cons, S, dt, nw, rows, Y, L, count, j, m, rhs):
                        count += 1
                        if m < S:
                            passive_s[j, m] = False
                        else:
                            passive_u[j, m - S] = False
            continue
        it.z[:] = z
        lam.s[:] = 0.0
        lam.u[:] = 0.0
        for a in range(count):
            j, m = rows[a, 0], rows[a, 1]
            if m < S:
                lam.s[j, m] = positive_part(multiplier[a])
            else:
                lam.u[j, m - S] = positive_part(multiplier[a])
        return CONVERGED, rounds
    return NOT_FEASIBLE, max_rounds


@hot
def outer_loop(cost, cons, settings, ws, mu):
    """The augmented-Lagrangian iterations from the guess in ``ws.it.z``, ``ws.lam`` (updated in
    place) and penalty ``mu``: the inner loop, ``λ ← max(0, λ + μ s c)``, the projection, and the
    KKT check that alone may end in ``converged``; ``μ ← min(φ μ, μ_max)`` otherwise, until
    the iteration limit, ``NOT_FEASIBLE`` at ``μ_max``, or a stall at ``μ_max`` (no inner step
    and no projection: ended as the iteration limit would end it, sooner). With
    planes and the speed box only, an unconverged end (``MAX_ITERATIONS``, ``NOT_FEASIBLE``)
    hands over to :func:`active_set_qp`, whose answer the KKT check then judges.

    Returns (status, outer iterations, inner steps, final μ, max violation)."""
    it, lam, scale = ws.it, ws.lam, ws.scale
    controls(cost, it)
    evaluate(cons, it)
    box = has_box(cons)
    S = num_state(cons)
    linear = True  # planes and the speed box only
    for m in range(S):
        linear &= not is_curved(cons, m)
    every = Iterate(it.z, it.u, it.c_s, it.c_u, ws.every_s, ws.every_u)
    status = MAX_ITERATIONS
    outer = 0
    inner = 0
    last_violation = np.inf
    violation = 0.0
    line_search_failed = False
    for _ in range(settings.max_outer_iterations):
        if past_deadline(settings):  # the time budget is spent: the iterate as it is
            status = DEADLINE
            break
        outer += 1
        steps, line_search_failed = inner_loop(
            cost, cons, scale, settings, it, ws.trial, lam, mu, ws.newton, ws.step
        )
        inner += steps
        if past_deadline(settings):  # ran out in the inner loop: no projection, no check
            status = DEADLINE
            violation = max_violation(cons, it)
            break
        update_multipliers(cons, scale, it, lam, mu)
        projected = False
        if S > 0 or box:
            activate(it.c_s, lam.s, it.act_s)
            activate(it.c_u, lam.u, it.act_u)
            projected = project(
                cost, cons, ws.rho, settings, it, lam, ws.z_projected, ws.nu, ws.reduced, ws.scratch
            )
            if projected:
                copy_array(ws.z_projected, it.z)
                copy_array(ws.nu.s, lam.s)
                copy_array(ws.nu.u, lam.u)
                controls(cost, it)
                evaluate(cons, it)
                inner += 1
        violation = max_violation(cons, it)
        if kkt_check(cost, cons, settings, it, lam, every, ws.ones, ws.newton):
            status = CONVERGED
            break
        if (
            mu >= settings.penalty_max
            and violation > settings.violation_tolerance
            and violation > 0.5 * last_violation
        ):
            status = NOT_FEASIBLE
            break
        if mu >= settings.penalty_max and steps == 0 and line_search_failed and not projected:
            # Stalled: at the largest penalty no Newton step decreases L_A and no projection
            # moved the iterate, so every further iteration starts where this one did; it ends
            # as the iteration limit would (``line_search_failed``), without spending it.
            break
        last_violation = violation
        mu = min(settings.penalty_scaling * mu, settings.penalty_max)
    if (status == MAX_ITERATIONS or status == NOT_FEASIBLE) and linear and (S > 0 or box):
        # Linear constraints only: the active-set QP from the iterate (rare; nothing changes
        # where the augmented Lagrangian converged).
        outcome, rounds = active_set_qp(cost, cons, settings, ws)
        inner += rounds
        if outcome == DEADLINE:
            status = DEADLINE
        elif outcome == CONVERGED:
            controls(cost, it)
            evaluate(cons, it)
            violation = max_violation(cons, it)
            if kkt_check(cost, cons, settings, it, lam, every, ws.ones, ws.newton):
                status = CONVERGED
                line_search_failed = False
    if status == MAX_ITERATIONS and line_search_failed:
        status = LINE_SEARCH_FAILED
    return status, outer, inner, mu, violation


# ---------------------------------------------------------------------------------------------
# What the solution reports
# ---------------------------------------------------------------------------------------------


@hot
def report(cost, cons, settings, ws, x_out, u_out, vx, vxx, lam_s_out, lam_u_out):
    """The answer at the final iterate: states and controls, the costate ``V_{x,j+1} =
    −∇_u L_j / dt`` (``V_{x,0} = ∇_x ℓ_0(x0) + V_{x,1}``), the cost-to-go Hessians ``V_xx``
    of ``J + λᵀc + ½ μ_V Σ_{λ>0} s c²`` (Gauss-Newton for curved constraints; a function of
    ``(x*, λ*)`` only), the multipliers, and the cost J of eq. 1 (returned), with whether every
    reported number is finite."""
    it, lam, nw, scale = ws.it, ws.lam, ws.newton, ws.scale
    z, u = it.z, it.u
    H, b, k, R, u_ref, x0 = cost.H, cost.b, cost.k, cost.R, cost.u_ref, cost.x0
    inv_dt, inv_dt2, Rs = cost.inv_dt, cost.inv_dt2, cost.Rs
    N, S = it.c_s.shape
    box = has_box(cons)
    mu_value = settings.value_hessian_penalty
    for j in range(N):
        for r in range(NX):
            acc = 0.0
            for c in range(NX):
                acc += 2.0 * R[r, c] * (u[j, c] - u_ref[j, c])
            if box:
                acc += lam.u[j, r] - lam.u[j, NX + r]
            vx[j + 1, r] = -acc * inv_dt
    for r in range(NX):
        acc = -b[0, r]
        for c in range(NX):
            acc += H[0, r, c] * x0[c]
        vx[0, r] = acc + vx[1, r]
    # Cost-to-go Hessians from the Schur complements at the solution: V_xx,j+1 = S_j − Hu_j/dt².
    # With no multiplier positive that system is the cost's own Hessian; if the inner loop's
    # last factorisation was of it too (no term active there), it is reused as it is.
    active = 0
    for j in range(N):
        for m in range(S):
            it.act_s[j, m] = lam.s[j, m] > 0.0
            active += it.act_s[j, m]
        for m in range(NB):
            it.act_u[j, m] = box and lam.u[j, m] > 0.0
            active += it.act_u[j, m]
    if active == 0 and nw.plain[0]:
        factored = True
    else:
        newton_system(cost, cons, scale, it, lam, mu_value, False, False, nw)
        factored = factor(nw)
        nw.plain[0] = factored and active == 0
    L, Sinv = nw.L, nw.Sinv
    M = nw.block
    for j in range(N):
        for r in range(NX):
            for c in range(NX):
                s = 0.0
                for m in range(NX):
                    s += L[j, r, m] * L[j, c, m]
                hu = Rs[r, c]
                if r == c and box:
                    hu += mu_value * (it.act_u[j, r] + it.act_u[j, NX + r]) * inv_dt2
                vxx[j + 1, r, c] = s - hu
                if j == 0:
                    M[r, c] = hu
    # V_xx,0 = H_0 + M − M S_0⁻¹ M with M the first stage's control Hessian / dt².
    col = nw.column
    for c in range(NX):
        for r in range(NX):  # col = S_0⁻¹ M[:, c]
            acc = M[r, c]
            if factored:
                acc = Sinv[0, r, 0] * M[0, c]
                for m in range(1, NX):
                    acc += Sinv[0, r, m] * M[m, c]
            col[r] = acc
        for r in range(NX):
            acc = H[0, r, c] + M[r, c]
            for m in range(NX):
                acc -= M[r, m] * col[m]
            vxx[0, r, c] = acc
    if not factored:  # not positive definite (Q or P̃ not ⪰ 0): no Hessian to report
        vxx[:] = np.nan
    # Cost J of eq. 1.
    total = k[0]
    for r in range(NX):
        hx = 0.0
        for c in range(NX):
            hx += H[0, r, c] * x0[c]
        total += x0[r] * (0.5 * hx - b[0, r])
    for j in range(N):
        total += k[j + 1]
        for r in range(NX):
            hz = 0.0
            ru = 0.0
            for c in range(NX):
                hz += H[j + 1, r, c] * z[j, c]
                ru += R[r, c] * (u[j, c] - u_ref[j, c])
            total += z[j, r] * (0.5 * hz - b[j + 1, r]) + (u[j, r] - u_ref[j, r]) * ru
    for j in range(N):
        for m in range(S):
            lam_s_out[j + 1, m] = lam.s[j, m]
        if box:
            for m in range(NB):
                lam_u_out[j, m] = lam.u[j, m]
    finite = np.isfinite(total) and all_finite(z) and all_finite(u) and all_finite(vx)
    finite = finite and all_finite(vxx) and all_finite(lam.s) and all_finite(lam.u)
    for i in range(NX):
        x_out[0, i] = x0[i]
    for j in range(N):
        for i in range(NX):
            x_out[j + 1, i] = z[j, i]
            u_out[j, i] = u[j, i]
    return total, finite


# ---------------------------------------------------------------------------------------------
# The deadline's answer: the iterate made feasible for the planes and the speed box
# ---------------------------------------------------------------------------------------------

ROLLOUT_ITERATIONS = 200  # Dykstra sweeps per knot at most (R³, a box and K half-spaces)
ROLLOUT_SHORTFALL = 1e-12
"""A control whose next state still falls short of a plane by more than this after Dykstra's
sweeps (m; they can end short in an acute corner of planes and the box) is shortened; below it
the shortfall is rounding, and shortening would stop a knot that slides along a plane."""


@jit
def feasible_rollout(cost, cons, it):
    """Makes the iterate ``it.z`` meet every plane and the speed box: from ``x0``, each control
    is replaced by the closest one (Euclidean) to the iterate's ``u_j`` within the speed box
    whose next state ``x_{j+1} = x_j + dt u`` meets every plane, ``nᵀ(x_j + dt u) ≥ d``, by
    Dykstra's alternating projections (the box, then each half-space, with their corrections;
    the exact projection onto the intersection in the limit), the box clipped exactly at the
    end. Where the sweeps end short of a plane by more than :data:`ROLLOUT_SHORTFALL` (an acute
    corner), the control is shortened by the largest ``t ∈ [0, 1]`` whose next state meets
    every plane (the clearance is linear in t and ≥ 0 at t = 0). Then ``x_{j+1}`` is rolled
    out. ``u = 0`` meets them all whenever ``x_j`` does, so from a feasible ``x0`` every knot
    is feasible (to rounding). Ellipsoids are left as they are (not convex)."""
    z, u = it.z, it.u
    N = z.shape[0]
    K = cons.normals.shape[0]
    dt, x0 = cost.dt, cost.x0
    u_max = cons.u_max
    box = has_box(cons)
    x = np.empty(NX)
    y = np.empty(NX)
    w = np.empty(NX)
    previous = np.empty(NX)
    corrections = np.zeros((K + 1, NX))
    for i in range(NX):
        x[i] = x0[i]
    for j in range(N):
        for i in range(NX):
            y[i] = u[j, i]
        corrections[:] = 0.0
        for _ in range(ROLLOUT_ITERATIONS):
            for i in range(NX):
                previous[i] = y[i]
            if box:
                for i in range(NX):
                    w[i] = y[i] + corrections[0, i]
                    y[i] = min(max(w[i], -u_max), u_max)
                    corrections[0, i] = w[i] - y[i]
            for k in range(K):  # n·(x + dt y) ≥ d, i.e. (dt n)·y ≥ d − n·x
                a_w, a_a, bound = 0.0, 0.0, cons.offsets[k]
                for i in range(NX):
                    w[i] = y[i] + corrections[k + 1, i]
                    a_w += dt * cons.normals[k, i] * w[i]
                    a_a += (dt * cons.normals[k, i]) ** 2
                    bound -= cons.normals[k, i] * x[i]
                shift = (bound - a_w) / a_a if a_w < bound else 0.0
                for i in range(NX):
                    y[i] = w[i] + shift * dt * cons.normals[k, i]
                    corrections[k + 1, i] = w[i] - y[i]
            moved = 0.0
            for i in range(NX):
                moved = nanmax(moved, abs(y[i] - previous[i]))
            if moved <= 1e-15:
                break
        if box:
            for i in range(NX):
                y[i] = min(max(y[i], -u_max), u_max)
        t = 1.0
        for k in range(K):  # n·(x + t dt y) − d ≥ 0 for t ∈ [0, t_k]
            here, there = -cons.offsets[k], -cons.offsets[k]
            for i in range(NX):
                here += cons.normals[k, i] * x[i]
                there += cons.normals[k, i] * (x[i] + dt * y[i])
            if there < -ROLLOUT_SHORTFALL:
                t = min(t, max(here, 0.0) / (here - there))
        for i in range(NX):
            x[i] = x[i] + dt * (t * y[i])
            z[j, i] = x[i]


# ---------------------------------------------------------------------------------------------
# One problem, a range of a batch
# ---------------------------------------------------------------------------------------------


@hot
def solve_one(cost, cons, settings, ws, mu, results, p):
    """AL-iLQR for one problem from the guess in ``ws.it.z``, ``ws.lam``; writes row p of
    ``results``."""
    status, outer, inner, mu, violation = outer_loop(cost, cons, settings, ws, mu)
    if status == DEADLINE:  # the best iterate by then, made to meet the planes and the box
        feasible_rollout(cost, cons, ws.it)
        controls(cost, ws.it)
        evaluate(cons, ws.it)
        violation = max_violation(cons, ws.it)
    total, finite = report(
        cost,
        cons,
        settings,
        ws,
        results.x[p],
        results.u[p],
        results.value_gradient[p],
        results.value_hessian[p],
        results.lam_s[p],
        results.lam_u[p],
    )
    if not (finite and np.isfinite(violation)):
        status = NUMERICAL_FAILURE
    results.cost[p] = total
    results.violation[p] = violation
    results.status[p] = status
    results.outer[p] = outer
    results.inner[p] = inner
    results.penalty[p] = mu


@hot
def valid_shared(problems, cons, scratch):
    """The data every problem of a batch shares is finite (``u_max`` may be +inf: no box), with
    ``dt > 0`` (and ``1/dt²`` finite), positive radii and ``R`` positive definite (its Cholesky
    factor written to the first NX² entries of ``scratch``)."""
    dt, u_max = problems.dt, cons.u_max
    if not (dt > 0.0 and dt * dt > 0.0 and np.isfinite(dt) and np.isfinite(1.0 / (dt * dt))):
        return False
    if np.isnan(u_max) or u_max == -np.inf:
        return False
    if not (all_finite(problems.Q) and all_finite(problems.R) and all_finite(cons.normals)):
        return False
    if not (all_finite(cons.offsets) and all_finite(cons.centers) and all_finite(cons.radii)):
        return False
    for v in cons.radii.flat:
        if not v > 0.0:
            return False
    return cholesky(problems.R, scratch[: NX * NX].reshape((1, NX, NX)), 0)  # R ≻ 0


@hot
def valid_problem(problems, p):
    """Problem p's own data is finite."""
    valid = all_finite(problems.x0[p]) and all_finite(problems.x_ref[p])
    valid = valid and all_finite(problems.u_ref[p]) and all_finite(problems.weight[p])
    return valid and all_finite(problems.goal[p]) and all_finite(problems.goal_metric[p])


@hot
def valid_guess(guess, p):
    """A usable initial guess: finite states and finite, non-negative multipliers."""
    if not all_finite(guess.z[p]):
        return False
    for v in guess.lam_s[p].flat:
        if not (v >= 0.0 and v < np.inf):
            return False
    for v in guess.lam_u[p].flat:
        if not (v >= 0.0 and v < np.inf):
            return False
    return True


@jit
def mark_invalid(settings, results, p):
    """Row p of ``results`` for a problem not solved (``invalid_input``): NaN answers."""
    results.x[p] = np.nan
    results.u[p] = np.nan
    results.value_gradient[p] = np.nan
    results.value_hessian[p] = np.nan
    results.lam_s[p] = 0.0
    results.lam_u[p] = 0.0
    results.cost[p] = np.nan
    results.violation[p] = np.nan
    results.status[p] = INVALID_INPUT
    results.outer[p] = 0
    results.inner[p] = 0
    results.penalty[p] = settings.penalty_initial


@hot
def solve_range(problems, cons, settings, guess, results, begin, end, arrays, shared):
    """Problems ``begin..end`` of the batch, one after another, in one workspace (in ``arrays``,
    :func:`workspace_arrays`); ``shared``: whether the data they share is valid
    (:func:`valid_shared`)."""
    ws = workspace_in(arrays)
    N = problems.u_ref.shape[1]
    S = num_state(cons)
    penalty_scales(cons, settings.ellipsoid_penalty_scale, ws.scale)
    for m in range(S + NB):  # the projection's ρ per constraint (and box row)
        ws.rho[m] = settings.penalty_initial * (ws.scale[m] if m < S else 1.0)
    dt = problems.dt
    for p in range(begin, end):
        if not (shared and valid_problem(problems, p)):  # nothing to solve
            mark_invalid(settings, results, p)
            continue
        cost = problem_cost(problems, p, ws)
        z = ws.it.z
        copy_array(guess.z[p], z)
        copy_array(guess.lam_s[p], ws.lam.s)
        copy_array(guess.lam_u[p], ws.lam.u)
        mu = guess.penalty[p]
        if np.isnan(mu) or not valid_guess(guess, p):
            # cold start: roll out the operator's velocity from x0
            mu = settings.penalty_initial
            ws.lam.s[:] = 0.0
            ws.lam.u[:] = 0.0
            x0, u_ref = problems.x0[p], problems.u_ref[p]
            for i in range(NX):
                z[0, i] = x0[i] + dt * u_ref[0, i]
            for j in range(1, N):
                for i in range(NX):
                    z[j, i] = z[j - 1, i] + dt * u_ref[j, i]
        solve_one(cost, cons, settings, ws, mu, results, p)


# ---------------------------------------------------------------------------------------------
# The compiled entry points
# ---------------------------------------------------------------------------------------------
# They take the fields of Problems, ConstraintSet, Settings, Guess and Results flattened, in
# that order (:func:`solve` flattens them): numba's dispatcher
# types named tuples of arrays about 3 µs slower per call than the same arrays (measured), a
# tenth of a short MPC solve. Inside, everything takes the named structures.


@hot
def solve_serial(
    x0, x_ref, u_ref, weight, goal, goal_metric, Q, R, dt,
    normals, offsets, centers, radii, u_max,
    violation_tolerance, stationarity_tolerance, step_tolerance, max_outer_iterations,
    max_inner_iterations, penalty_initial, penalty_scaling, penalty_max, value_hessian_penalty,
    ellipsoid_penalty_scale, deadline_ns, clock_id,
    z, lam_s, lam_u, penalty,
    x, u, value_gradient, value_hessian, lam_s_out, lam_u_out, cost, violation, status, outer,
    inner, penalty_out,
    begin, end,
    work_floats, work_integers, work_flags,
):  # fmt: skip
    """Problems ``begin..end`` of the batch, one after another (see the section comment), in
    the workspace buffers ``work_*`` (:func:`workspace_sizes`), which the caller keeps: nothing
    is allocated, and nothing reference-counted."""
    problems = Problems(x0, x_ref, u_ref, weight, goal, goal_metric, Q, R, dt)
    cons = ConstraintSet(normals, offsets, centers, radii, u_max)
    solve_range(
        problems,
        cons,
        Settings(
            violation_tolerance,
            stationarity_tolerance,
            step_tolerance,
            max_outer_iterations,
            max_inner_iterations,
            penalty_initial,
            penalty_scaling,
            penalty_max,
            value_hessian_penalty,
            ellipsoid_penalty_scale,
            deadline_ns,
            clock_id,
        ),  # fmt: skip
        Guess(z, lam_s, lam_u, penalty),
        Results(
            x,
            u,
            value_gradient,
            value_hessian,
            lam_s_out,
            lam_u_out,
            cost,
            violation,
            status,
            outer,
            inner,
            penalty_out,
        ),  # fmt: skip
        begin,
        end,
        workspace_carve(work_floats, work_integers, work_flags, u_ref.shape[1], num_state(cons)),
        valid_shared(problems, cons, work_floats),
    )


@numba.njit(cache=True, parallel=True, nogil=True, error_model="numpy")
def solve_parallel(
    x0, x_ref, u_ref, weight, goal, goal_metric, Q, R, dt,
    normals, offsets, centers, radii, u_max,
    violation_tolerance, stationarity_tolerance, step_tolerance, max_outer_iterations,
    max_inner_iterations, penalty_initial, penalty_scaling, penalty_max, value_hessian_penalty,
    ellipsoid_penalty_scale, deadline_ns, clock_id,
    z, lam_s, lam_u, penalty,
    x, u, value_gradient, value_hessian, lam_s_out, lam_u_out, cost, violation, status, outer,
    inner, penalty_out,
    chunks, work_floats, work_integers, work_flags,
):  # fmt: skip
    """The batch in ``chunks`` ranges, each a :func:`solve_serial`, in parallel threads; the
    workspace buffers ``work_*`` are (chunks, size), a row per range."""
    B = x0.shape[0]
    size = (B + chunks - 1) // chunks
    for chunk in numba.prange(chunks):
        begin = np.int64(chunk * size)
        end = np.int64(min(B, begin + size))
        if begin < end:
            solve_serial(
                x0, x_ref, u_ref, weight, goal, goal_metric, Q, R, dt,
                normals, offsets, centers, radii, u_max,
                violation_tolerance, stationarity_tolerance, step_tolerance,
                max_outer_iterations, max_inner_iterations, penalty_initial, penalty_scaling,
                penalty_max, value_hessian_penalty, ellipsoid_penalty_scale, deadline_ns,
                clock_id,
                z, lam_s, lam_u, penalty,
                x, u, value_gradient, value_hessian, lam_s_out, lam_u_out, cost, violation,
                status, outer, inner, penalty_out,
                begin, end,
                work_floats[chunk], work_integers[chunk], work_flags[chunk],
            )  # fmt: skip


# =============================================================================================
# 5. Entry points
# =============================================================================================


def solve(
    problems: Problems,
    constraints: ConstraintSet,
    settings: Settings,
    guess: Guess,
    results: Results,
    *,
    chunks: int = 0,
) -> None:
    """Solves every problem of the batch into ``results`` (compiled; arrays C-contiguous float64,
    ``Results.status``/``outer``/``inner`` int64).

    Args:
        chunks: 0 for one thread; else the number of ranges solved in parallel threads.
    """
    sizes = workspace_sizes(
        problems.u_ref.shape[1], len(constraints.offsets) + len(constraints.centers)
    )
    if chunks:
        work = tuple(np.empty((chunks, n), dtype=t) for n, t in zip(sizes, WORK_TYPES, strict=True))
        solve_parallel(*problems, *constraints, *settings, *guess, *results, chunks, *work)
    else:
        work = tuple(np.empty(n, dtype=t) for n, t in zip(sizes, WORK_TYPES, strict=True))
        solve_serial(
            *problems, *constraints, *settings, *guess, *results, 0, len(problems.x0), *work
        )


#: The element types of the three workspace buffers (:func:`workspace_sizes`).
WORK_TYPES = (np.float64, np.int64, np.bool_)


# ---------------------------------------------------------------------------------------------
# The MPC's warm start: the previous solution moved one knot earlier
# ---------------------------------------------------------------------------------------------


@hot
def shift_one_knot(x, u, lam_s, lam_u, z, lam_s_next, lam_u_next, dt, speed_box):
    """``BatchSolution.shifted`` written into a prepared solver's guess (``z`` (B, N, 3),
    ``lam_s_next`` (B, N, S), ``lam_u_next`` (B, N, 6), the latter only with ``speed_box``)
    from a solution's ``x`` (B, N+1, 3), ``u`` (B, N, 3), ``lam_s`` (B, N+1, S) and ``lam_u``
    (B, N, 6): knot k+1 of the guess is knot k+2 of the solution, the last one extrapolated at
    the last control, ``x_N + dt u_{N−1}`` (the same arithmetic, bit for bit); the multipliers
    shifted likewise, the last ones held. One compiled call instead of a dozen array slices."""
    B, N, S = z.shape[0], z.shape[1], lam_s.shape[2]
    for b in range(B):
        for k in range(N - 1):
            for j in range(3):
                z[b, k, j] = x[b, k + 2, j]
            for m in range(S):
                lam_s_next[b, k, m] = lam_s[b, k + 2, m]
        for j in range(3):
            z[b, N - 1, j] = x[b, N, j] + dt * u[b, N - 1, j]
        for m in range(S):
            lam_s_next[b, N - 1, m] = lam_s[b, N, m]
        if speed_box:
            for k in range(N - 1):
                for j in range(6):
                    lam_u_next[b, k, j] = lam_u[b, k + 1, j]
            for j in range(6):
                lam_u_next[b, N - 1, j] = lam_u[b, N - 1, j]
