"""The gripper's controller: a grip command (0 open … 1 closed) in, finger set points and the
measured width and grip force out.

What a parallel gripper's firmware does, split as Drake's Schunk WSG position controller splits
it: a set point for the width that moves at the gripper's speed towards the commanded width, and
a force-limited servo on each finger that follows it. Here the servo is in the plant: each finger
joint has a Drake PD-controlled actuator with effort limit ``max_force``
(:func:`maples_drake.model.gripper.add_gripper`), which the SAP solver integrates implicitly
(stable for the stiff gains that make the fingers squeeze an object with the full force), so this
block only runs at the control period and nothing of the gripper runs in Python per plant step.

The rule, a pure function (:func:`width_set_point`): the commanded width is
``w* = (1 − clip(grip, 0, 1)) · max_width``; every period the set point ``w_d`` moves towards it
by at most ``speed · period``, and each finger's desired state is ``q_d = w_d / 2`` (midway
through the period's move), ``v_d = ẇ_d / 2``. A closed grip on an object stops the fingers at
its width while ``w_d`` runs on to 0, so the servos push with their limit: the grip force is
``max_force`` (N, on each side).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.model.gripper import Gripper


def width_set_point(
    set_point: float, grip: float, *, max_width: float, speed: float, period: float
) -> tuple[float, float]:
    """One period of the width set point: ``(next set point (m), its rate (m/s))``.

    Args:
        set_point: the width set point now (m).
        grip: the grip command, 0 open … 1 closed (clipped to [0, 1]; NaN holds the set point).
        max_width: the open width (m).
        speed: the set point's largest rate (m/s).
        period: the update period (s).
    """
    if not np.isfinite(grip):
        return set_point, 0.0
    target = (1.0 - min(max(grip, 0.0), 1.0)) * max_width
    step = min(max(target - set_point, -speed * period), speed * period)
    return set_point + step, step / period


class GripperController(LeafSystem):
    """Speed-limited finger set points from a grip command; measured width and grip force.

    .. pydrake_system::

        name: GripperController
        input_ports:
        - grip_command
        - finger_state
        - finger_actuation
        output_ports:
        - finger_desired_state
        - measured_width
        - grip_force

    - ``grip_command`` (1): 0 open … 1 closed.
    - ``finger_state`` (4): the plant's gripper state ``[q₁, q₂, v₁, v₂]`` (m, m/s).
    - ``finger_actuation`` (2): the plant's net actuation of the two finger actuators (N,
      positive opens).
    - ``finger_desired_state`` (4): ``[q_d, q_d, v_d, v_d]`` for the plant's gripper instance.
    - ``measured_width`` (1): ``q₁ + q₂`` (m), the width between the fingertips.
    - ``grip_force`` (1): the squeeze on a held object, ``−(u₁ + u₂)/2`` (N; with the coupled
      fingers, each pad presses with the mean of the two actuator forces), ≤ ``max_force``.

    The set point and its rate are discrete state, updated every ``period``; it starts at
    ``initial_width``.
    """

    def __init__(self, *, gripper: Gripper, period: float, initial_width: float | None = None):
        """
        Args:
            gripper: the loaded gripper (its ``max_width``, ``speed``).
            period: the update period of the set point (s), the control period.
            initial_width: the set point at the start (m); open (``max_width``) when omitted.
        """
        super().__init__()
        self._max_width = gripper.max_width
        self._speed = gripper.speed
        self._period = period
        width = gripper.max_width if initial_width is None else float(initial_width)
        self._grip = self.DeclareVectorInputPort(name="grip_command", size=1)
        self._finger_state = self.DeclareVectorInputPort(name="finger_state", size=4)
        self._actuation = self.DeclareVectorInputPort(name="finger_actuation", size=2)
        self._set_point = self.DeclareDiscreteState(BasicVector([width, 0.0]))  # [w_d, ẇ_d]
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            name="finger_desired_state",
            size=4,
            calc=self._calc_desired_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._set_point)},
        )
        self.DeclareVectorOutputPort(
            name="measured_width",
            size=1,
            calc=self._calc_width,
            prerequisites_of_calc={self._finger_state.ticket()},
        )
        self.DeclareVectorOutputPort(
            name="grip_force",
            size=1,
            calc=self._calc_force,
            prerequisites_of_calc={self._actuation.ticket()},
        )

    def _update(self, context: Context, state) -> None:
        set_point, _ = context.get_discrete_state(self._set_point).value()
        grip = float(self._grip.Eval(context)[0])
        next_set_point, rate = width_set_point(
            set_point, grip, max_width=self._max_width, speed=self._speed, period=self._period
        )
        state.get_mutable_vector(self._set_point).SetFromVector([next_set_point, rate])

    def _calc_desired_state(self, context: Context, output) -> None:
        set_point, rate = context.get_discrete_state(self._set_point).value()
        # The set point midway through this period's move, so the finger's lag averages zero.
        q_d = 0.5 * (set_point - 0.5 * rate * self._period)
        output.SetFromVector([q_d, q_d, 0.5 * rate, 0.5 * rate])

    def _calc_width(self, context: Context, output) -> None:
        q = self._finger_state.Eval(context)
        output.SetAtIndex(0, q[0] + q[1])

    def _calc_force(self, context: Context, output) -> None:
        u = self._actuation.Eval(context)
        output.SetAtIndex(0, -0.5 * (u[0] + u[1]))
