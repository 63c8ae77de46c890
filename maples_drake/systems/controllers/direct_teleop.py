"""Direct teleoperation: the operator tracked with no assistance (the comparison without help)."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import Context, State

from maples_drake.base.yaw import wrap
from maples_drake.systems.controllers.base import Controller, ControllerInputs


class DirectTeleop(Controller):
    """Tracks the operator with no assistance: ``u = u_{d,0} + k (x_{d,0} − x)``; in yaw mode
    also ``ω = ω_{d,0} + k_ψ wrap(ψ_{d,0} − ψ)`` (limited to ``±omega_max``).

    .. pydrake_system::
        name: DirectTeleop
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        - tool_yaw (yaw mode)
        - reference_yaws (yaw mode)
        - reference_yaw_rates (yaw mode)
        - nearest_goal_yaw (yaw mode)
        - nearest_goal_symmetry (yaw mode)
        output_ports:
        - tool_velocity_command
        - tool_yaw_rate_command (yaw mode)
    """

    def __init__(
        self,
        *,
        horizon: int,
        gain: float,
        period: float = 0.02,
        u_max=None,
        yaw_gain: float | None = None,
        omega_max: float | None = None,
    ):
        """gain: position feedback k (1/s). yaw_gain: yaw feedback k_ψ (1/s), which turns on yaw
        mode; None: position only. omega_max: yaw-rate limit (rad/s) or None."""
        super().__init__(
            horizon=horizon,
            period=period,
            u_max=u_max,
            yaw=yaw_gain is not None,
            omega_max=omega_max,
        )
        self._gain = float(gain)
        self._yaw_gain = None if yaw_gain is None else float(yaw_gain)

    def yaw_rate(self, inputs: ControllerInputs) -> float:
        """``ω_{d,0} + k_ψ wrap(ψ_{d,0} − ψ)`` (rad/s, before the limit)."""
        error = wrap(float(inputs.psi_ref[0]) - inputs.psi)
        return float(inputs.omega_ref[0]) + self._yaw_gain * error

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        u = inputs.u_ref[0] + self._gain * (inputs.x_ref[0] - inputs.x)
        if self._yaw:
            return np.append(u, self.yaw_rate(inputs)), None
        return u, None

    def _update(self, context: Context, state: State) -> float:
        """The base update, lean: only knot 0 is read, no memory, Python floats for a 3-vector
        (the same arithmetic as :meth:`command`)."""
        x = self._x.Eval(context).tolist()
        x_ref0 = self._x_ref.Eval(context)[:3].tolist()
        u_ref0 = self._u_ref.Eval(context)[:3].tolist()
        start = time.perf_counter()
        k = self._gain
        u = [u_ref0[i] + k * (x_ref0[i] - x[i]) for i in range(3)]
        m = self._u_max
        if m is not None:
            u = [min(max(v, -m), m) for v in u]
        if self._yaw:  # the same arithmetic as yaw_rate, on Python floats
            psi = float(self._psi.Eval(context)[0])
            psi_ref0 = float(self._psi_ref.Eval(context)[0])
            omega_ref0 = float(self._omega_ref.Eval(context)[0])
            omega = self.limit_yaw_rate(omega_ref0 + self._yaw_gain * wrap(psi_ref0 - psi))
        elapsed = 1e3 * (time.perf_counter() - start)
        state.get_mutable_discrete_state(self._command_index).SetFromVector(u)
        if self._yaw:
            state.get_mutable_discrete_state(self._yaw_rate_index).SetAtIndex(0, omega)
        return elapsed
