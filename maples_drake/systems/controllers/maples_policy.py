"""The learned MAPLES policy as a controller block.

:class:`MaplesPolicy`: ``u = π_θ([x − x_{d,0}, u_{d,0}, x − g*_0])`` with the numpy forward of
:mod:`maples_drake.policy.network` (torch is not needed to simulate), on the common controller
ports of :mod:`maples_drake.systems.controllers.base`. The block is given the weights; reading a policy
file (and saying what is wrong with it) is the scenario's and learning's job
(:func:`maples_drake.assembly.arguments.policy_weights`, :func:`maples_drake.policy.network.load_policy`).
:class:`MaplesYawPolicy` is the yaw policy (12 → 128 → 4, yaw mode). Algorithm 1's mixing block,
the MPC mixed with the policy for generating data, is learning's:
:class:`maples_drake.learning.diagram_driver.BehaviourController`.
"""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.framework import Context, State

from maples_drake.base.yaw import grasp_yaw_error, wrap
from maples_drake.policy.network import NumpyPolicy, PolicyWeights, knot_goal_velocity
from maples_drake.systems.controllers.base import Controller, ControllerInputs
from maples_drake.systems.scratch import declare_scratch


class MaplesPolicy(Controller):
    """The learned MAPLES policy (docs/learning.md, 'The policy'): a 9 → 128 → 3 network of the errors
    ``[x − x_{d,0}, u_{d,0}, x − g*_0]``, evaluated in numpy; the command is clipped to ``u_max``.

    Given the knot spacing ``dt`` of the ``nearest_goal`` input (the goals as the goal weight
    predicts them), the policy runs in the selected goal's moving frame, ``u = v̂ + π(x − x_{d,0},
    u_{d,0} − v̂, x − g*_0)``, ``v̂`` the goal's velocity from knots 0 to 2
    (:func:`~maples_drake.policy.network.goal_velocity_feature`; 0 for goals at rest, where this
    is the paper's policy bit for bit). The conditioned policy (format
    ``maples-policy-conditioned-2``, 18 inputs) also takes the goal selected at the horizon's
    last knot (``nearest_goal``'s last row, shifted back by ``N dt v̂``), ``v̂`` and the
    scenario's tuning ``[β/α, α, P/Q]``, given once (``tuning``).

    .. pydrake_system::
        name: MaplesPolicy
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        output_ports:
        - tool_velocity_command
    """

    def __init__(
        self,
        *,
        weights: PolicyWeights,
        horizon: int,
        period: float = 0.02,
        u_max: float | None = None,
        tuning: np.ndarray | None = None,
        dt: float | None = None,
    ):
        """
        Args:
            weights: the network (:func:`maples_drake.policy.network.load_policy`), a
                position-only policy (9 inputs) or the conditioned one (15).
            tuning: the conditioned policy's ``[β/α (m), α (1/m), P/Q]``
                (:func:`maples_drake.policy.network.tuning_features`); None for the paper's.
            dt: the knot spacing of ``nearest_goal`` (s, the MPC's δt), for the goal's velocity;
                None: the goals are taken to be at rest (required for the conditioned policy).
        """
        if weights.yaw:
            raise ValueError("MaplesPolicy: the weights are a yaw policy; use MaplesYawPolicy")
        if weights.conditioned and (tuning is None or dt is None or not dt > 0.0):
            raise ValueError(
                "MaplesPolicy: a conditioned policy needs its tuning [beta/alpha, alpha, P/Q]"
                " and the knot spacing dt > 0"
            )
        if not weights.conditioned and tuning is not None:
            raise ValueError("MaplesPolicy: the paper's policy (9 inputs) takes no tuning")
        super().__init__(horizon=horizon, period=period, u_max=u_max)
        if dt is not None and not dt > 0.0:
            raise ValueError(f"MaplesPolicy: dt must be positive, got {dt}")
        self._dt = None if dt is None else float(dt)
        self.network = NumpyPolicy(weights, tuning)
        """The forward of :meth:`command` (:class:`~maples_drake.policy.network.NumpyPolicy`);
        in a simulation each context evaluates its own copy (:mod:`maples_drake.systems.scratch`)."""
        self._networks = declare_scratch(self, lambda: NumpyPolicy(weights, tuning), "the forward")

    @property
    def weights(self) -> PolicyWeights:
        return self.network.weights

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        goals = inputs.goal.reshape(-1)
        u = self.network.command_knots(inputs.x, inputs.x_ref[0], inputs.u_ref[0], goals, self._dt)
        return u.copy(), None

    def _update(self, context: Context, state: State) -> float:
        """The base update, lean: only the first knots of the inputs are read and there is no
        memory to carry (the step timer gets the forward's wall time, as the base measures it)."""
        x = self._x.Eval(context)
        x_ref0 = self._x_ref.Eval(context)[:3]
        u_ref0 = self._u_ref.Eval(context)[:3]
        network = self._networks.Eval(context)
        goals = self._goal.Eval(context)
        start = time.perf_counter()
        u = self.limit(network.command_knots(x, x_ref0, u_ref0, goals, self._dt))
        elapsed = 1e3 * (time.perf_counter() - start)
        state.get_mutable_discrete_state(self._command_index).SetFromVector(u)
        return elapsed


class MaplesYawPolicy(Controller):
    """The yaw policy (yaw mode, issue 14): a 12 → 128 → 4 network of
    ``[x − x_{d,0}, u_{d,0}, x − g*_0, wrap(ψ − ψ_{d,0}), ω_{d,0}, ψ ⊖ ψ_{g*,0}]``
    (:mod:`maples_drake.policy.network`), evaluated in numpy; the commands ``(u, ω)`` are
    clipped to ``u_max`` and ``omega_max`` when given. Given ``dt``, its position part runs in the
    selected goal's moving frame as :class:`MaplesPolicy`'s.

    .. pydrake_system::
        name: MaplesYawPolicy
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        - tool_yaw
        - reference_yaws
        - reference_yaw_rates
        - nearest_goal_yaw
        - nearest_goal_symmetry
        output_ports:
        - tool_velocity_command
        - tool_yaw_rate_command
    """

    def __init__(
        self,
        *,
        weights: PolicyWeights,
        horizon: int,
        period: float = 0.02,
        u_max: float | None = None,
        omega_max: float | None = None,
        dt: float | None = None,
    ):
        """weights: the yaw network (:attr:`PolicyWeights.yaw`). dt: the knot spacing of
        ``nearest_goal`` (s), for the goal's velocity (None: goals at rest)."""
        if not weights.yaw:
            raise ValueError("MaplesYawPolicy: the weights are a position-only policy (9 inputs)")
        if dt is not None and not dt > 0.0:
            raise ValueError(f"MaplesYawPolicy: dt must be positive, got {dt}")
        super().__init__(horizon=horizon, period=period, u_max=u_max, yaw=True, omega_max=omega_max)
        self._dt = None if dt is None else float(dt)
        self.network = NumpyPolicy(weights)
        """The forward of :meth:`command` (:class:`~maples_drake.policy.network.NumpyPolicy`);
        in a simulation each context evaluates its own copy (:mod:`maples_drake.systems.scratch`)."""
        self._networks = declare_scratch(self, lambda: NumpyPolicy(weights), "the forward")

    @property
    def weights(self) -> PolicyWeights:
        return self.network.weights

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        return self._control(self.network, inputs), None

    def command_in_context(
        self, context: Context, inputs: ControllerInputs, memory: object
    ) -> tuple[np.ndarray, object]:
        return self._control(self._networks.Eval(context), inputs), None

    def _control(self, network: NumpyPolicy, inputs: ControllerInputs) -> np.ndarray:
        """(4,) ``(u, ω)`` of ``network`` at these inputs (a copy)."""
        psi = inputs.psi
        goal = inputs.goal
        v = None if self._dt is None else knot_goal_velocity(goal.reshape(-1), self._dt)
        control = network.command_yaw(
            inputs.x,
            inputs.x_ref[0],
            inputs.u_ref[0],
            inputs.goal[0],
            wrap(psi - float(inputs.psi_ref[0])),
            float(inputs.omega_ref[0]),
            grasp_yaw_error(psi, float(inputs.goal_yaw[0]), float(inputs.goal_symmetry[0])),
            v,
        )
        return control.copy()
