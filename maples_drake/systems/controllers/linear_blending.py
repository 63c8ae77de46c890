"""Linear policy blending (Dragan & Srinivasa, 2013), the classic shared-autonomy baseline."""

from __future__ import annotations

import numpy as np

from maples_drake.base.yaw import grasp_yaw_error, wrap
from maples_drake.systems.controllers.base import Controller, ControllerInputs


class LinearBlending(Controller):
    """Policy blending in the manner of Dragan & Srinivasa (2013), the classic baseline.

    ``u = (1 − c) u_teleop + c u_goal`` with ``u_teleop`` the :class:`DirectTeleop` command,
    ``u_goal = k_g (g* − x)`` towards the goal nearest to the operator, and the confidence in that
    goal ``c = c_max · clip(1 − d / d_c, 0, 1)`` rising linearly as the operator's distance ``d`` to
    it falls below ``d_c``.

    In yaw mode the yaw rate is blended with the same confidence:
    ``ω = (1 − c) ω_teleop + c ω_goal``, ``ω_teleop`` the :class:`DirectTeleop` yaw rate and
    ``ω_goal = −k_g (ψ ⊖ ψ_g*)`` (limited to ``±omega_max``) towards the nearest grasp yaw of the
    goal nearest the operator, with the same gain ``k_g`` as the position.

    .. pydrake_system::
        name: LinearBlending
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
        teleop_gain: float,
        goal_gain: float,
        confidence_distance: float,
        max_confidence: float,
        period: float = 0.02,
        u_max: float | None = None,
        yaw_teleop_gain: float | None = None,
        omega_max: float | None = None,
    ):
        """teleop_gain, goal_gain in 1/s; confidence_distance d_c in m; max_confidence in [0, 1];
        yaw_teleop_gain: the teleop part's yaw gain k_ψ (1/s), which turns on yaw mode (None:
        position only); omega_max: yaw-rate limit (rad/s) or None."""
        super().__init__(
            horizon=horizon,
            period=period,
            u_max=u_max,
            yaw=yaw_teleop_gain is not None,
            omega_max=omega_max,
        )
        self._yaw_teleop_gain = None if yaw_teleop_gain is None else float(yaw_teleop_gain)
        self._teleop_gain = float(teleop_gain)
        self._goal_gain = float(goal_gain)
        self._distance = float(confidence_distance)
        self._max_confidence = float(max_confidence)

    def confidence(self, inputs: ControllerInputs) -> float:
        distance = np.linalg.norm(inputs.x_ref[0] - inputs.goal[0])
        return self._max_confidence * float(np.clip(1.0 - distance / self._distance, 0.0, 1.0))

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        teleop = inputs.u_ref[0] + self._teleop_gain * (inputs.x_ref[0] - inputs.x)
        assist = self.limit(self._goal_gain * (inputs.goal[0] - inputs.x))
        c = self.confidence(inputs)
        u = (1.0 - c) * teleop + c * assist
        if not self._yaw:
            return u, None
        psi = inputs.psi
        omega_teleop = float(inputs.omega_ref[0]) + self._yaw_teleop_gain * wrap(
            float(inputs.psi_ref[0]) - psi
        )
        error = grasp_yaw_error(psi, float(inputs.goal_yaw[0]), float(inputs.goal_symmetry[0]))
        omega_goal = self.limit_yaw_rate(-self._goal_gain * error)
        return np.append(u, (1.0 - c) * omega_teleop + c * omega_goal), None
