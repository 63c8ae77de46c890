"""The MPC's warm start advanced by one control period, for any period (issue 15).

A receding-horizon controller solves its problem every control period ``τ`` and starts each solve
from the previous solution moved forward by ``τ``. The MPC's own model has knots ``δt`` apart
(``mpc.dt``), independent of ``τ`` (``control_period``): at 50 Hz with ``δt = τ = 0.02 s`` an
update advances exactly one knot (:meth:`maples_drake.solver.al_ilqr.BatchSolution.shifted`); at 500 Hz
(``τ = 0.002 s``) it advances a tenth of one.

Notation (one problem; a leading batch axis B throughout): the previous solution's states
``x_k`` at knots ``k = 0..N`` (time ``k δt`` after the previous update), its controls ``u_k`` on
the intervals ``[k δt, (k+1) δt]``, its state-constraint multipliers ``λ_k`` at the knots (zero at
``k = 0``) and speed-box multipliers ``ν_k`` per interval. The warm start of the next problem needs
its knots ``i = 1..N`` at times ``s_i = τ + i δt`` and its intervals ``i = 0..N−1`` starting at
``τ + i δt``:

- states: the previous trajectory itself at ``s_i``, ``x(s) = x_k + (s − k δt) u_k`` with
  ``k = ⌊s / δt⌋`` (exact for the point mass: ``x`` is piecewise linear), and past the horizon
  ``x_N + (s − N δt) u_{N−1}`` (extrapolated at the last control, as ``shifted`` does);
- multipliers: linear interpolation between neighbouring knots (intervals) at ``s_i``, the last
  one held past the end.

With ``τ = δt`` this is the one-knot shift, and :class:`WarmStartShift` then calls
``BatchSolution.shifted`` itself so that 50 Hz runs stay bit-identical. The penalty is not
carried (the solver restarts it at ``penalty_initial``, as ``shifted`` does).
"""

from __future__ import annotations

import math

import numpy as np

from maples_drake.solver import al_ilqr_kernels as kernels
from maples_drake.solver.al_ilqr import BatchSolution, PreparedSolver, WarmStart


class WarmStartShift:
    """Advances an MPC solution by ``period`` seconds into a warm start (module docstring).

    Every quantity of the warm start is a fixed linear map of the solution's (the interpolation
    weights depend on ``N``, ``δt`` and ``τ`` only), so the maps are built once here as matrices
    and :meth:`__call__` is four small matrix products per update.
    """

    def __init__(self, *, horizon: int, dt: float, period: float):
        """horizon: N. dt: the MPC's knot spacing δt (s). period: the control period τ (s) by
        which each update advances."""
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"WarmStartShift: horizon must be an integer >= 1, got {horizon}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"WarmStartShift: dt must be positive, got {dt}")
        if not (period > 0.0 and math.isfinite(period)):
            raise ValueError(f"WarmStartShift: period must be positive, got {period}")
        self.horizon, self.dt, self.period = int(horizon), float(dt), float(period)
        self.one_knot = self.period == self.dt
        """Whether an update advances exactly one knot (then ``BatchSolution.shifted`` is used)."""
        N = self.horizon
        s = self.period + self.dt * np.arange(N + 1)  # (N+1,) s_0..s_N after the last update
        # States at s_1..s_N: x_k + (s − k δt) u_k, interval k clamped to N − 1 (past the end:
        # the extrapolation at the last control).
        k = np.minimum(np.floor(s[1:] / self.dt + 1e-12).astype(int), N - 1)
        rows = np.arange(N)
        self._x_from_x = np.zeros((N, N + 1))  # (N, N+1): states from the states
        self._x_from_x[rows, k] = 1.0
        self._x_from_u = np.zeros((N, N))  # (N, N): states from the controls
        self._x_from_u[rows, k] = s[1:] - k * self.dt
        # Knot multipliers (N+1 knots) at s_1..s_N; interval multipliers (N) at s_0..s_{N−1}.
        self._knots = _interpolation_matrix(s[1:] / self.dt, N + 1)  # (N, N+1)
        self._intervals = _interpolation_matrix(s[:-1] / self.dt, N)  # (N, N)

    def __call__(self, solution: BatchSolution) -> WarmStart:
        """The warm start (states at knots 1..N, multipliers) of the problem ``period`` later."""
        if self.one_knot:
            return solution.shifted(self.dt)
        return WarmStart(
            x=self._x_from_x @ solution.x + self._x_from_u @ solution.u,  # (B, N, 3)
            state_multipliers=self._knots @ solution.state_multipliers,  # (B, N, K+E)
            speed_multipliers=self._intervals @ solution.speed_multipliers,  # (B, N, 6)
        )

    def into(self, solution: BatchSolution, solver: PreparedSolver) -> None:
        """:meth:`__call__` written straight into ``solver``'s guess arrays (the same numbers,
        bit for bit, without the intermediate :class:`WarmStart`); the penalty starts at
        ``penalty_initial``. ``solution`` and ``solver`` share the batch size and horizon."""
        if self.one_knot:  # BatchSolution.shifted, in place
            kernels.shift_one_knot(
                solution.x,
                solution.u,
                solution.state_multipliers,
                solution.speed_multipliers,
                solver.z,
                solver.lam_s,
                solver.lam_u,
                self.dt,
                solver.has_speed_box,
            )
        else:
            np.matmul(self._x_from_x, solution.x, out=solver.z)
            solver.z += self._x_from_u @ solution.u
            if solution.state_multipliers.shape[2]:
                np.matmul(self._knots, solution.state_multipliers, out=solver.lam_s)
            if solver.has_speed_box:
                np.matmul(self._intervals, solution.speed_multipliers, out=solver.lam_u)
        if not solver.has_speed_box:
            solver.lam_u.fill(0.0)
        solver.penalty.fill(solver.options.penalty_initial)


def _interpolation_matrix(position: np.ndarray, count: int) -> np.ndarray:
    """(M, count): row m interpolates linearly between entries ``⌊p⌋`` and ``⌊p⌋ + 1`` of
    ``count`` entries at the fractional index ``p = position[m]``, the last entry held beyond the
    end."""
    p = np.minimum(position, float(count - 1))
    left = np.minimum(np.floor(p + 1e-12).astype(int), max(count - 2, 0))
    fraction = np.clip(p - left, 0.0, 1.0) if count > 1 else np.zeros_like(p)
    matrix = np.zeros((len(position), count))
    rows = np.arange(len(position))
    matrix[rows, left] += 1.0 - fraction
    matrix[rows, np.minimum(left + 1, count - 1)] += fraction
    return matrix
