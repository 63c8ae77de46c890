"""The yaw half of the 4-D MPC solve (issue 14): a scalar LQ problem with a yaw-rate box, solved
exactly, and the 4-D answer assembled from it and AL-iLQR's position answer.

Notation as in :mod:`maples_drake.solver.ocp_yaw`. With the branch fixed (``γ_i``), the yaw problem is

    ``min Σ_{n=0}^{N} ½ h_n ψ_n² − b_n ψ_n + k_n + Σ_{j<N} r (ω_j − ω_{d,j})²``
    ``s.t. ψ_{j+1} = ψ_j + δt ω_j,  −ω_max ≤ ω_j ≤ ω_max``

with ``h_n = 2 (w_n q + (1 − w_n) p)``, ``b_n = 2 (w_n q ψ_{d,n} + (1 − w_n) p γ_n)``: strictly
convex in ω (``r > 0``), with one minimiser. Because nothing couples it with the position
(:mod:`maples_drake.solver.ocp_yaw`), the 4-D problem's solution is AL-iLQR's position solution together
with this one (:func:`solve_pose`); the tests check that pair against the joint 4-D program in
Clarabel.

**Method: Riccati passes over an active set** (a primal active-set method for a box-constrained
strictly convex QP, each equality-constrained subproblem solved by one scalar Riccati pass). The
working set W holds stages whose ω is fixed at a bound. Each iteration solves the LQ problem
with those stages fixed (one backward Riccati pass, one forward rollout: O(N)); if that point is
feasible the iterate moves there and the multipliers of W are read off the gradient
``∂J/∂ω_j = 2r (ω_j − ω_{d,j}) + δt λ_{ψ,j+1}`` (adjoint ``λ_ψ``), and a bound with a negative
multiplier leaves W; otherwise the iterate moves to the first bound on the way, which joins W
(in the first iteration instead, every bound the subproblem's minimiser breaks joins W and the
iterate is that minimiser clipped to the box: a feasible point on W, from which the method goes
on, usually to the answer in the next pass). The cost falls at every step that moves, so the method ends after finitely many iterations (at
most :func:`max_iterations`), at
the exact minimiser: the last Riccati pass is the LQ solution with the optimal active set. The
start is the warm start's ω (clipped to the box) with W its stages of positive multiplier, or
``ω_d`` clipped.

**"Converged" is checked, not inferred** — as AL-iLQR's: at exit the KKT conditions are re-checked
from scratch in the states' coordinates, ``‖∇_z (J + λᵀc)‖_∞ ≤ stationarity_tolerance``
(``z = ψ_1..ψ_N``, ``ω`` eliminated by the dynamics), ``max(c, 0) ≤ violation_tolerance``,
``λ ≥ 0`` and complementarity. Statuses are :class:`~maples_drake.solver.al_ilqr.SolverStatus`:
``converged``, ``max_iterations`` (ran out, or the check failed), ``invalid_input`` (a NaN or
infinity in the data, ``dt ≤ 0``, ``r ≤ 0``, ``ω_max ≤ 0`` or NaN: nothing solved, answers NaN) and
``numerical_failure`` (e.g. a negative ``q`` or ``p`` that makes the problem unbounded).

**What it reports** (the conventions of :mod:`maples_drake.solver.al_ilqr`, so that the 4-D answer is
uniform): ψ*, ω*, the costate ``V_{ψ,j+1} = −∇_ω L_j / δt`` (``L`` the Lagrangian, so
``V_{ψ,0} = ∂ℓ_0/∂ψ(ψ_0) + V_{ψ,1}``), the cost-to-go Hessian ``V_{ψψ}`` of
``J + λ*ᵀc + ½ μ_V Σ_{λ*>0} c²`` (``μ_V = SolverOptions.value_hessian_penalty``) and the
multipliers ``λ`` of ``[ω − ω_max, −ω − ω_max]`` per stage.

The compiled code is in this file only (numba's disk cache is invalidated per source file).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np

from maples_drake.solver import al_ilqr
from maples_drake.solver.ocp import Problem
from maples_drake.solver.ocp_yaw import YawProblem, YawWeights

# =============================================================================================
# Compiled kernels
# =============================================================================================

jit = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy")

#: Status codes, in the order of :class:`maples_drake.solver.al_ilqr.SolverStatus`.
_CONVERGED, _MAX_ITERATIONS, _INVALID_INPUT, _NUMERICAL_FAILURE = 0, 1, 4, 5
#: A working-set multiplier above ``−DROP · (1 + scale of ∂J/∂ω)`` counts as zero (rounding).
_DROP = 1e-12


def max_iterations(horizon: int) -> int:
    """The active-set iterations allowed for a horizon of N steps: 4N + 20 (after the first,
    each iteration adds or drops one bound; cold starts with the box binding on most of the
    horizon took up to ~0.7 N here, warm starts from the shifted solution one or two)."""
    return 4 * int(horizon) + 20


@jit
def _stage_terms(weight, psi_ref, goal, q, p, h, b, k):
    """``½ h ψ² − b ψ + k`` per knot (the yaw state cost of :mod:`maples_drake.solver.ocp_yaw`)."""
    for n in range(h.shape[0]):
        w = weight[n]
        a = w * q
        c = (1.0 - w) * p
        h[n] = 2.0 * (a + c)
        b[n] = 2.0 * (a * psi_ref[n] + c * goal[n])
        k[n] = a * psi_ref[n] * psi_ref[n] + c * goal[n] * goal[n]


@jit
def _rollout(psi0, omega, dt, psi):
    psi[0] = psi0
    for j in range(omega.shape[0]):
        psi[j + 1] = psi[j] + dt * omega[j]


@jit
def _riccati(h, b, omega_ref, r, dt, psi0, side, omega_max, S, v, gain, feed, omega, psi):
    """The LQ solution with the stages of ``side ≠ 0`` fixed at ``side · ω_max``: backward pass
    on ``V_n(ψ) = ½ S_n ψ² + v_n ψ`` (feedback ``ω_j = feed_j + gain_j ψ_j``), forward rollout
    into ``omega``, ``psi``. False if a stage's ``Q_ωω`` is not positive (negative weights)."""
    N = omega_ref.shape[0]
    S[N] = h[N]
    v[N] = -b[N]
    for j in range(N - 1, -1, -1):
        Sn = S[j + 1]
        vn = v[j + 1]
        qxx = h[j] + Sn
        qx = -b[j] + vn
        qxu = dt * Sn
        if side[j] != 0:
            fixed = side[j] * omega_max
            gain[j] = 0.0
            feed[j] = fixed
            S[j] = qxx
            v[j] = qx + qxu * fixed
        else:
            quu = 2.0 * r + dt * dt * Sn
            if not quu > 0.0:
                return False
            qu = -2.0 * r * omega_ref[j] + dt * vn
            gain[j] = -qxu / quu
            feed[j] = -qu / quu
            S[j] = qxx - qxu * qxu / quu
            v[j] = qx - qxu * qu / quu
    psi[0] = psi0
    for j in range(N):
        if side[j] != 0:
            omega[j] = feed[j]
        else:
            omega[j] = feed[j] + gain[j] * psi[j]
        psi[j + 1] = psi[j] + dt * omega[j]
    return True


@jit
def _control_gradient(h, b, psi, omega, omega_ref, r, dt, lam_psi, g):
    """``g_j = ∂J/∂ω_j = 2r (ω_j − ω_{d,j}) + δt λ_{ψ,j+1}`` with the adjoint
    ``λ_{ψ,n} = ∂ℓ_n/∂ψ + λ_{ψ,n+1}``; returns the largest magnitude of its two terms."""
    N = omega.shape[0]
    lam_psi[N] = h[N] * psi[N] - b[N]
    for n in range(N - 1, 0, -1):
        lam_psi[n] = h[n] * psi[n] - b[n] + lam_psi[n + 1]
    scale = 0.0
    for j in range(N):
        own = 2.0 * r * (omega[j] - omega_ref[j])
        later = dt * lam_psi[j + 1]
        g[j] = own + later
        scale = max(scale, abs(own), abs(later))
    return scale


@jit
def _kkt(h, b, psi, omega, omega_ref, r, dt, lam, omega_max, stationarity, violation):
    """The KKT check from scratch (module docstring), in the states' coordinates; every
    comparison fails on NaN."""
    N = omega.shape[0]
    for j in range(N):
        for m in range(2):
            c = (omega[j] if m == 0 else -omega[j]) - omega_max
            multiplier = lam[j, m]
            if not multiplier >= 0.0:
                return False
            if not c <= violation:
                return False
            slack = multiplier if multiplier < -c else -c
            if not abs(slack) <= violation:
                return False
    for j in range(N):  # ∇_{ψ_{j+1}} (J + λᵀc), ω_j = (ψ_{j+1} − ψ_j)/δt
        gu = 2.0 * r * (omega[j] - omega_ref[j]) + lam[j, 0] - lam[j, 1]
        gn = 0.0
        if j + 1 < N:
            gn = 2.0 * r * (omega[j + 1] - omega_ref[j + 1]) + lam[j + 1, 0] - lam[j + 1, 1]
        grad = h[j + 1] * psi[j + 1] - b[j + 1] + (gu - gn) / dt
        if not abs(grad) <= stationarity:
            return False
    return True


@jit
def _finite(a):
    """True when no entry of the (C-contiguous) array is NaN or infinite."""
    for value in a.ravel():
        if not np.isfinite(value):
            return False
    return True


@jit
def _valid(psi0, psi_ref, omega_ref, weight, goal, p):
    """Problem p's data is finite."""
    valid = np.isfinite(psi0[p]) and _finite(psi_ref[p]) and _finite(omega_ref[p])
    return valid and _finite(weight[p]) and _finite(goal[p])


@jit
def solve_kernel(
    psi0, psi_ref, omega_ref, weight, goal, q, p, r, omega_max, dt,
    guess_omega, guess_lam, has_guess,
    stationarity, violation, value_penalty, iteration_limit,
    out_psi, out_omega, out_vx, out_vxx, out_lam, out_cost, out_violation, out_status,
    out_iterations,
):  # fmt: skip
    """Every problem of the batch, one after another (module docstring); arrays C-contiguous
    float64 (``has_guess`` bool, status and iterations int64), ``omega_max`` ``inf`` for no box."""
    B, N = omega_ref.shape
    h, b, k = np.empty(N + 1), np.empty(N + 1), np.empty(N + 1)
    S, v = np.empty(N + 1), np.empty(N + 1)
    psi, psi_hat = np.empty(N + 1), np.empty(N + 1)
    omega, omega_hat = np.empty(N), np.empty(N)
    lam_psi, g = np.empty(N + 1), np.empty(N)
    gain, feed = np.empty(N), np.empty(N)
    side = np.zeros(N, dtype=np.int64)
    lam = np.zeros((N, 2))
    shared = (
        dt > 0.0
        and np.isfinite(dt)
        and np.isfinite(1.0 / (dt * dt))
        and np.isfinite(q)
        and np.isfinite(p)
        and np.isfinite(r)
        and r > 0.0
        and omega_max > 0.0  # False for NaN; inf = no box
    )
    box = omega_max < np.inf
    for prob in range(B):
        if not (shared and _valid(psi0, psi_ref, omega_ref, weight, goal, prob)):
            out_psi[prob] = np.nan
            out_omega[prob] = np.nan
            out_vx[prob] = np.nan
            out_vxx[prob] = np.nan
            out_lam[prob] = 0.0
            out_cost[prob] = np.nan
            out_violation[prob] = np.nan
            out_status[prob] = _INVALID_INPUT
            out_iterations[prob] = 0
            continue
        _stage_terms(weight[prob], psi_ref[prob], goal[prob], q, p, h, b, k)
        reference = omega_ref[prob]
        x0 = psi0[prob]
        # -- the start: the guess (or ω_d) clipped to the box, W its positive multipliers
        usable = has_guess[prob] and _finite(guess_omega[prob]) and _finite(guess_lam[prob])
        if usable:
            for value in guess_lam[prob].ravel():
                usable = usable and value >= 0.0
        for j in range(N):
            value = guess_omega[prob, j] if usable else reference[j]
            side[j] = 0
            if box:
                value = min(max(value, -omega_max), omega_max)
                if usable and guess_lam[prob, j, 0] > 0.0:
                    side[j] = 1
                    value = omega_max
                elif usable and guess_lam[prob, j, 1] > 0.0:
                    side[j] = -1
                    value = -omega_max
            omega[j] = value
        _rollout(x0, omega, dt, psi)
        # -- the active-set iterations
        status = _MAX_ITERATIONS
        iterations = 0
        candidate = False
        while iterations < iteration_limit:
            iterations += 1
            if not _riccati(
                h, b, reference, r, dt, x0, side, omega_max, S, v, gain, feed, omega_hat, psi_hat
            ):
                status = _NUMERICAL_FAILURE
                break
            alpha = 1.0
            block = -1
            block_side = 0
            if box:
                for j in range(N):
                    if side[j] != 0:
                        continue
                    d = omega_hat[j] - omega[j]
                    if omega_hat[j] > omega_max and d > 0.0:
                        a = (omega_max - omega[j]) / d
                        if a < alpha:
                            alpha, block, block_side = a, j, 1
                    elif omega_hat[j] < -omega_max and d < 0.0:
                        a = (-omega_max - omega[j]) / d
                        if a < alpha:
                            alpha, block, block_side = a, j, -1
            if block < 0:  # the subproblem's minimiser is feasible: move there
                omega[:] = omega_hat
                psi[:] = psi_hat
                scale = _control_gradient(h, b, psi, omega, reference, r, dt, lam_psi, g)
                worst = -_DROP * (1.0 + scale)
                drop = -1
                for j in range(N):
                    if side[j] != 0:
                        multiplier = -g[j] if side[j] > 0 else g[j]
                        if multiplier < worst:
                            worst, drop = multiplier, j
                if drop < 0:
                    candidate = True
                    break
                side[drop] = 0
            elif iterations == 1:  # the start's W missed bounds: all that ω̂ breaks join W
                for j in range(N):
                    if side[j] == 0 and omega_hat[j] > omega_max:
                        side[j] = 1
                    elif side[j] == 0 and omega_hat[j] < -omega_max:
                        side[j] = -1
                    omega[j] = min(max(omega_hat[j], -omega_max), omega_max)
                    if side[j] != 0:
                        omega[j] = side[j] * omega_max
                _rollout(x0, omega, dt, psi)
            else:  # step to the first bound on the way; it joins W
                for j in range(N):
                    if side[j] == 0:
                        value = omega[j] + alpha * (omega_hat[j] - omega[j])
                        omega[j] = min(max(value, -omega_max), omega_max)
                omega[block] = block_side * omega_max
                side[block] = block_side
                _rollout(x0, omega, dt, psi)
        # -- multipliers, KKT check, report
        _control_gradient(h, b, psi, omega, reference, r, dt, lam_psi, g)
        for j in range(N):
            lam[j, 0] = max(-g[j], 0.0) if side[j] > 0 else 0.0
            lam[j, 1] = max(g[j], 0.0) if side[j] < 0 else 0.0
        if status != _NUMERICAL_FAILURE:
            ok = _kkt(h, b, psi, omega, reference, r, dt, lam, omega_max, stationarity, violation)
            status = _CONVERGED if (candidate and ok) else _MAX_ITERATIONS
        # costate V_ψ,j+1 = −∇_ω L_j / δt, V_ψ,0 = ∂ℓ_0/∂ψ + V_ψ,1
        for j in range(N):
            gu = 2.0 * r * (omega[j] - reference[j]) + lam[j, 0] - lam[j, 1]
            out_vx[prob, j + 1] = -gu / dt
        out_vx[prob, 0] = h[0] * x0 - b[0] + out_vx[prob, 1]
        # V_ψψ of J + λᵀc + ½ μ_V Σ_{λ>0} c² (Riccati on the curvature alone)
        out_vxx[prob, N] = h[N]
        for j in range(N - 1, -1, -1):
            Sn = out_vxx[prob, j + 1]
            quu = 2.0 * r + dt * dt * Sn
            if lam[j, 0] > 0.0 or lam[j, 1] > 0.0:
                quu += value_penalty
            qxu = dt * Sn
            out_vxx[prob, j] = h[j] + Sn - qxu * qxu / quu
        total = 0.0
        for n in range(N + 1):
            total += 0.5 * h[n] * psi[n] * psi[n] - b[n] * psi[n] + k[n]
        worst_violation = 0.0
        for j in range(N):
            d = omega[j] - reference[j]
            total += r * d * d
            if box:
                worst_violation = max(worst_violation, abs(omega[j]) - omega_max)
        out_psi[prob] = psi
        out_omega[prob] = omega
        out_lam[prob] = lam
        out_cost[prob] = total
        out_violation[prob] = worst_violation
        out_iterations[prob] = iterations
        finite = np.isfinite(total)
        for n in range(N + 1):
            finite = finite and np.isfinite(out_vx[prob, n]) and np.isfinite(out_vxx[prob, n])
            finite = finite and np.isfinite(psi[n])
        out_status[prob] = status if finite else _NUMERICAL_FAILURE


# =============================================================================================
# The yaw problems as a batch, the solutions
# =============================================================================================


@dataclass(frozen=True)
class YawBatch:
    """B yaw problems sharing ``dt`` and the weights (q, p, r, ω_max); the rest may differ.

    Attributes:
        dt: step (s). psi0: (B,). psi_ref: (B, N+1). omega_ref: (B, N). weight: (B, N+1).
        goal: (B, N+1) the branches ``γ_i``. weights: q, p, r, ω_max.
    """

    dt: float
    psi0: np.ndarray
    psi_ref: np.ndarray
    omega_ref: np.ndarray
    weight: np.ndarray
    goal: np.ndarray
    weights: YawWeights

    @property
    def size(self) -> int:
        return len(self.psi0)

    @property
    def horizon(self) -> int:
        return self.omega_ref.shape[1]

    @classmethod
    def from_problems(cls, problems: list[YawProblem]) -> YawBatch:
        """Stacks problems that share ``dt``, N and the weights."""
        first = problems[0]
        if len(problems) == 1:  # views, no copies (the MPC's every step)
            return cls(
                dt=first.dt,
                psi0=np.array([first.psi0], dtype=float),
                psi_ref=np.asarray(first.psi_ref, dtype=float)[None],
                omega_ref=np.asarray(first.omega_ref, dtype=float)[None],
                weight=np.asarray(first.weight, dtype=float)[None],
                goal=np.asarray(first.goal, dtype=float)[None],
                weights=first.weights,
            )
        return cls(
            dt=first.dt,
            psi0=np.array([p.psi0 for p in problems], dtype=float),
            psi_ref=np.stack([p.psi_ref for p in problems]).astype(float),
            omega_ref=np.stack([p.omega_ref for p in problems]).astype(float),
            weight=np.stack([p.weight for p in problems]).astype(float),
            goal=np.stack([p.goal for p in problems]).astype(float),
            weights=first.weights,
        )


@dataclass(frozen=True)
class YawWarmStart:
    """An initial guess: omega (B, N) yaw rates and multipliers (B, N, 2). A problem whose guess
    holds a NaN or infinity, or a negative multiplier, is started cold."""

    omega: np.ndarray
    multipliers: np.ndarray


@dataclass(frozen=True)
class YawSolution:
    """The yaw solve of one problem.

    Attributes:
        psi: (N+1,) ψ* (the solver's coordinate, ``psi[0] = ψ_0``). omega: (N,) ω* (rad/s).
        value_gradient: (N+1,) ``V_ψ``. value_hessian: (N+1,) ``V_ψψ``.
        rate_multipliers: (N, 2) λ of ``[ω − ω_max, −ω − ω_max]``.
        cost: ``J_ψ``. max_violation: largest ``max(c, 0)``. status, iterations (Riccati passes),
        solve_ms.
    """

    psi: np.ndarray
    omega: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    rate_multipliers: np.ndarray
    cost: float
    max_violation: float
    status: al_ilqr.SolverStatus
    iterations: int
    solve_ms: float

    @property
    def converged(self) -> bool:
        return self.status == al_ilqr.SolverStatus.CONVERGED


@dataclass(frozen=True)
class YawBatchSolution:
    """:class:`YawSolution` fields with a leading batch axis (status as (B,) str values);
    ``solve_ms`` is the whole batch's."""

    psi: np.ndarray
    omega: np.ndarray
    value_gradient: np.ndarray
    value_hessian: np.ndarray
    rate_multipliers: np.ndarray
    cost: np.ndarray
    max_violation: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    solve_ms: float

    @property
    def size(self) -> int:
        return len(self.psi)

    def __getitem__(self, b: int) -> YawSolution:
        return YawSolution(
            psi=self.psi[b],
            omega=self.omega[b],
            value_gradient=self.value_gradient[b],
            value_hessian=self.value_hessian[b],
            rate_multipliers=self.rate_multipliers[b],
            cost=float(self.cost[b]),
            max_violation=float(self.max_violation[b]),
            status=al_ilqr.SolverStatus(self.status[b]),
            iterations=int(self.iterations[b]),
            solve_ms=self.solve_ms / self.size,
        )

    def shifted(self) -> YawWarmStart:
        """Warm start for the next MPC step: every stage one step earlier, the last repeated."""
        omega = np.concatenate([self.omega[:, 1:], self.omega[:, -1:]], axis=1)
        lam = np.concatenate([self.rate_multipliers[:, 1:], self.rate_multipliers[:, -1:]], 1)
        return YawWarmStart(omega=omega, multipliers=lam)

    def as_warm_start(self) -> YawWarmStart:
        """This solution itself as the initial guess (same problem solved again)."""
        return YawWarmStart(omega=self.omega, multipliers=self.rate_multipliers)


def solve_yaw_batch(
    batch: YawBatch,
    options: al_ilqr.SolverOptions | None = None,
    warm_start: YawWarmStart | None = None,
) -> YawBatchSolution:
    """Solves B yaw problems (module docstring); the first call compiles the kernel (cached on
    disk for later processes)."""
    if not _WARM:
        _solve(_ONE_STEP_PROBLEM, al_ilqr.SolverOptions(), None)
        _WARM.append(True)
    return _solve(batch, options or al_ilqr.SolverOptions(), warm_start)


def solve_yaw(
    problem: YawProblem,
    options: al_ilqr.SolverOptions | None = None,
    warm_start: YawWarmStart | YawSolution | None = None,
) -> YawSolution:
    """Solves one yaw problem; ``warm_start`` may be a previous :class:`YawSolution` of it."""
    if isinstance(warm_start, YawSolution):
        warm_start = YawWarmStart(warm_start.omega[None], warm_start.rate_multipliers[None])
    elif warm_start is not None and warm_start.omega.ndim == 1:
        warm_start = YawWarmStart(warm_start.omega[None], warm_start.multipliers[None])
    return solve_yaw_batch(YawBatch.from_problems([problem]), options, warm_start)[0]


def _solve(
    batch: YawBatch, options: al_ilqr.SolverOptions, warm_start: YawWarmStart | None
) -> YawBatchSolution:
    start = time.perf_counter()
    B, N = batch.size, batch.horizon
    w = batch.weights
    if warm_start is None:
        guess_omega, guess_lam = np.zeros((B, N)), np.zeros((B, N, 2))
        has_guess = np.zeros(B, dtype=np.bool_)
    else:
        guess_omega = _f(np.asarray(warm_start.omega, dtype=float).reshape(B, N))
        guess_lam = _f(np.asarray(warm_start.multipliers, dtype=float).reshape(B, N, 2))
        has_guess = np.ones(B, dtype=np.bool_)
    psi = np.empty((B, N + 1))
    omega = np.empty((B, N))
    vx, vxx = np.empty((B, N + 1)), np.empty((B, N + 1))
    lam = np.zeros((B, N, 2))
    cost, violation = np.empty(B), np.empty(B)
    status, iterations = np.empty(B, dtype=np.int64), np.empty(B, dtype=np.int64)
    omega_max = math.inf if w.omega_max is None else float(w.omega_max)
    solve_kernel(
        _f(batch.psi0),
        _f(batch.psi_ref),
        _f(batch.omega_ref),
        _f(batch.weight),
        _f(batch.goal),
        float(w.q),
        float(w.p),
        float(w.r),
        omega_max,
        float(batch.dt),
        guess_omega,
        guess_lam,
        has_guess,
        float(options.stationarity_tolerance),
        float(options.violation_tolerance),
        float(options.value_hessian_penalty),
        max_iterations(N),
        psi,
        omega,
        vx,
        vxx,
        lam,
        cost,
        violation,
        status,
        iterations,
    )
    return YawBatchSolution(
        psi=psi,
        omega=omega,
        value_gradient=vx,
        value_hessian=vxx,
        rate_multipliers=lam,
        cost=cost,
        max_violation=violation,
        status=_STATUS_NAMES[status],
        iterations=iterations,
        solve_ms=1e3 * (time.perf_counter() - start),
    )


def _f(a) -> np.ndarray:
    """A C-contiguous, writable float64 array (one compiled signature); the array itself when it
    is one already (as :mod:`maples_drake.solver.al_ilqr` does: ``np.require`` costs ~0.7 µs)."""
    if type(a) is np.ndarray and a.dtype is _FLOAT64:
        flags = a.flags
        if flags.c_contiguous and flags.writeable:
            return a
    return np.require(a, dtype=np.float64, requirements=("C", "W"))


_FLOAT64 = np.dtype(np.float64)


_WARM: list = []
_STATUS_NAMES = np.array([s.value for s in al_ilqr.SolverStatus], dtype=object)
_ONE_STEP_PROBLEM = YawBatch(
    dt=0.1,
    psi0=np.zeros(1),
    psi_ref=np.zeros((1, 2)),
    omega_ref=np.zeros((1, 1)),
    weight=np.ones((1, 2)),
    goal=np.zeros((1, 2)),
    weights=YawWeights(omega_max=1.0),
)


# =============================================================================================
# The 4-D answer
# =============================================================================================


def combined_status(position: str, yaw: str) -> str:
    """The 4-D problem's status from its halves': ``invalid_input`` if either's input was, else
    the position's unless it converged, else the yaw's (:class:`~maples_drake.solver.al_ilqr.SolverStatus`
    values)."""
    invalid = al_ilqr.SolverStatus.INVALID_INPUT.value
    if position == invalid or yaw == invalid:
        return invalid
    if position != al_ilqr.SolverStatus.CONVERGED.value:
        return position
    return yaw


@dataclass(frozen=True)
class PoseSolution:
    """The solution of the 4-D problem (state ``(x, ψ)``, control ``(u, ω)``): the position's
    AL-iLQR solution and the yaw's, and their 4-D arrays.

    Attributes:
        position: the position half (:class:`maples_drake.solver.al_ilqr.Solution`).
        yaw: the yaw half (:class:`YawSolution`).
    """

    position: al_ilqr.Solution
    yaw: YawSolution

    @property
    def x(self) -> np.ndarray:
        """(N+1, 4) ``(x*, ψ*)``."""
        return np.column_stack([self.position.x, self.yaw.psi])

    @property
    def u(self) -> np.ndarray:
        """(N, 4) ``(u*, ω*)``."""
        return np.column_stack([self.position.u, self.yaw.omega])

    @property
    def value_gradient(self) -> np.ndarray:
        """(N+1, 4) costate ``(V_x, V_ψ)``."""
        return np.column_stack([self.position.value_gradient, self.yaw.value_gradient])

    @property
    def value_hessian(self) -> np.ndarray:
        """(N+1, 4, 4) ``diag(V_xx, V_ψψ)`` (block diagonal: nothing couples the halves)."""
        N1 = len(self.yaw.psi)
        out = np.zeros((N1, 4, 4))
        out[:, :3, :3] = self.position.value_hessian
        out[:, 3, 3] = self.yaw.value_hessian
        return out

    @property
    def cost(self) -> float:
        """``J = J_x + J_ψ``."""
        return self.position.cost + self.yaw.cost

    @property
    def max_violation(self) -> float:
        return max(self.position.max_violation, self.yaw.max_violation)

    @property
    def status(self) -> al_ilqr.SolverStatus:
        return al_ilqr.SolverStatus(combined_status(self.position.status, self.yaw.status))

    @property
    def converged(self) -> bool:
        return self.status == al_ilqr.SolverStatus.CONVERGED


def solve_pose(
    problem: Problem,
    yaw: YawProblem,
    options: al_ilqr.SolverOptions | None = None,
) -> PoseSolution:
    """Solves the 4-D problem: the position by :func:`maples_drake.solver.al_ilqr.solve`, the yaw by
    :func:`solve_yaw` (their weights ``w_i`` must be the same: ``yaw.weight`` is the position
    problem's eq. 2 weight)."""
    return PoseSolution(position=al_ilqr.solve(problem, options), yaw=solve_yaw(yaw, options))
