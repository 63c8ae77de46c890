"""The final safety stage: limits that hold whatever the controller commands (issue 7).

It sits between the controller block and the velocity stage, so it applies to every controller
(MPC, policy, teleop, blending, a live operator). Per control period it turns the commanded tool
velocity ``u_cmd`` into the command sent on, in this order:

1. **Faults.** A non-finite command (NaN/inf from a failed solve or a broken policy) is replaced by
   zero, i.e. "stop"; rule 4 then brings the robot to rest smoothly.
2. **Tool speed.** Each axis is clipped to ``±u_max`` (the scenario's speed box, m/s).
3. **Planes.** For each half-space ``nᵀx ≥ d`` (the table), with clearance ``h = nᵀx − d`` of the
   measured tool position, the approach speed is limited to ``nᵀu ≥ −max(h, 0) / τ``: the tool can
   approach the plane only exponentially (time constant ``τ``), so it never crosses it; below the
   plane it may only move out.
4. **Acceleration.** ``‖u − u_prev‖ ≤ a_max · period``: decelerations (to the zero command of a
   fault, or a hold) are smooth. Rule 3 is applied again after this one, so a plane is never
   traded for smoothness.

Joint speed and position limits are enforced after this stage by the differential-IK velocity
stage. Counters of each kind of intervention are on the ``safety_counts`` port, and a log line
(logger ``maples_drake.safety``) reports each fault as it starts and ends.

.. pydrake_system::
    name: SafetyStage
    input_ports:
    - tool_velocity_command
    - tool_position
    output_ports:
    - safe_velocity_command
    - sent_velocity_command
    - safety_counts

``safe_velocity_command`` is direct feedthrough (the velocity stage reads it at its update, no
added delay); ``sent_velocity_command`` holds what was sent at the last update, for logs.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

LOG = logging.getLogger("maples_drake.safety")

#: Indices of ``safety_counts``: steps with a non-finite command, speed clipped, a plane limit
#: active, acceleration limited, and a command out of range (beyond OUT_OF_RANGE_FACTOR times the
#: speed limit: a controller fault rather than an ordinary saturation; clipped like any other).
NONFINITE, SPEED, PLANE, ACCELERATION, OUT_OF_RANGE = range(5)
OUT_OF_RANGE_FACTOR = 4.0
COUNT_NAMES = (
    "nonfinite_command",
    "speed_limited",
    "plane_limited",
    "acceleration_limited",
    "out_of_range_command",
)


def safe_command(
    u_cmd: np.ndarray,
    u_prev: np.ndarray,
    x: np.ndarray,
    *,
    u_max: float | None,
    plane_normals: np.ndarray,
    plane_offsets: np.ndarray,
    approach_time: float,
    max_acceleration: float,
    period: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The rules of the module docstring as a pure function.

    Args:
        u_cmd: (3,) commanded tool velocity (m/s). u_prev: (3,) command sent last period.
        x: (3,) measured tool position (m). plane_normals: (K, 3) unit normals. plane_offsets: (K,).
        u_max: per-axis speed limit (m/s) or None. approach_time: τ (s). max_acceleration: a_max
            (m/s²). period: control period (s).

    Returns:
        The safe command (3,) and which rules acted, an array of 0/1 in ``COUNT_NAMES`` order.
    """
    u, acted = _safe_command(
        np.asarray(u_cmd, dtype=float).tolist(),
        np.asarray(u_prev, dtype=float).tolist(),
        np.asarray(x, dtype=float).tolist(),
        u_max,
        _planes(plane_normals, plane_offsets),
        float(approach_time),
        float(max_acceleration) * float(period),
    )
    return np.array(u), np.array(acted)


def _planes(normals: np.ndarray, offsets: np.ndarray) -> list[tuple[list[float], float]]:
    """``[(n, d), ...]`` as Python floats."""
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    offsets = np.asarray(offsets, dtype=float).reshape(-1)
    return [(n, d) for n, d in zip(normals.tolist(), offsets.tolist(), strict=True)]


def _safe_command(
    u: list[float],
    previous: list[float],
    x: list[float],
    u_max: float | None,
    planes: list[tuple[list[float], float]],
    approach_time: float,
    step_limit: float,
) -> tuple[list[float], list[float]]:
    """:func:`safe_command` on Python floats (a handful of 3-vectors, where numpy's per-call cost
    dominates); ``step_limit`` is ``a_max · period``. ``u`` is not modified."""
    acted = [0.0] * len(COUNT_NAMES)
    if not all(math.isfinite(v) for v in u):
        u = [0.0, 0.0, 0.0]
        acted[NONFINITE] = 1.0
    elif u_max is not None and max(abs(v) for v in u) > OUT_OF_RANGE_FACTOR * u_max:
        acted[OUT_OF_RANGE] = 1.0
    if u_max is not None:
        # Counted only beyond the solvers' tolerance: an MPC converged to 1e-6 still "acts".
        acted[SPEED] = float(max(abs(v) for v in u) > u_max + 1e-6)
        u = [min(max(v, -u_max), u_max) for v in u]
    else:
        u = list(u)
    acted[PLANE] = _limit_planes(u, x, planes, approach_time)
    step = [a - b for a, b in zip(u, previous, strict=True)]
    norm = math.sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2])
    if norm > step_limit:
        u = [p + v * (step_limit / norm) for p, v in zip(previous, step, strict=True)]
        acted[ACCELERATION] = 1.0
        acted[PLANE] = max(acted[PLANE], _limit_planes(u, x, planes, approach_time))
        if u_max is not None:
            u = [min(max(v, -u_max), u_max) for v in u]
    return u, acted


def _limit_planes(u: list[float], x: list[float], planes: list, tau: float) -> float:
    """Raises ``nᵀu`` to ``−max(nᵀx − d, 0)/τ`` for each plane, in place; 1.0 if any acted."""
    acted = 0.0
    for n, d in planes:
        clearance = n[0] * x[0] + n[1] * x[1] + n[2] * x[2] - d
        bound = -max(clearance, 0.0) / tau  # least allowed nᵀu
        speed = n[0] * u[0] + n[1] * u[1] + n[2] * u[2]
        if speed < bound:
            for k in range(3):
                u[k] += (bound - speed) * n[k]
            acted = 1.0
    return acted


class SafetyStage(LeafSystem):
    """See the module docstring. Direct feedthrough from the command (no added delay); the last
    sent command lives in the discrete state for the acceleration limit."""

    def __init__(
        self,
        *,
        period: float,
        u_max: float | None,
        plane_normals: np.ndarray,
        plane_offsets: np.ndarray,
        approach_time: float = 0.1,
        max_acceleration: float = 5.0,
    ):
        """
        Args:
            period: control period (s). u_max: per-axis tool speed limit (m/s) or None.
            plane_normals: (K, 3) unit normals of the half-spaces ``nᵀx ≥ d``; plane_offsets: (K,).
            approach_time: τ of the exponential approach to a plane (s).
            max_acceleration: a_max of the commanded tool velocity (m/s²).
        """
        super().__init__()
        self._u_max = None if u_max is None else float(u_max)
        self._planes = _planes(plane_normals, plane_offsets)
        self._approach_time = float(approach_time)
        self._step_limit = float(max_acceleration) * float(period)
        # The output and the update at one instant see the same inputs; the rules run once for
        # both (a pure function of the inputs, so the memo cannot mix contexts up).
        self._memo_key: tuple | None = None
        self._memo: tuple[list[float], list[float]] = ([], [])
        self._command = self.DeclareVectorInputPort("tool_velocity_command", 3)
        self._position = self.DeclareVectorInputPort("tool_position", 3)
        C = len(COUNT_NAMES)
        self._sent = self.DeclareDiscreteState(3)  # the command sent this period
        self._counts = self.DeclareDiscreteState(C)
        self._flags = self.DeclareDiscreteState(2)  # a fault going on: [non-finite, out of range]
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort("safe_velocity_command", 3, self._calc_command)
        self.DeclareStateOutputPort("sent_velocity_command", self._sent)
        self.DeclareStateOutputPort("safety_counts", self._counts)

    def _apply(self, context: Context) -> tuple[list[float], list[float]]:
        key = (
            tuple(self._command.Eval(context).tolist()),
            tuple(context.get_discrete_state(self._sent).get_value().tolist()),
            tuple(self._position.Eval(context).tolist()),
        )
        if key != self._memo_key:
            u_cmd, u_prev, x = key
            self._memo = _safe_command(
                list(u_cmd),
                list(u_prev),
                list(x),
                self._u_max,
                self._planes,
                self._approach_time,
                self._step_limit,
            )
            self._memo_key = key
        return self._memo

    def _calc_command(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._apply(context)[0])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        """Records the command that the velocity stage takes at this same instant (both see the
        pre-update state), with the interventions it needed."""
        u, acted = self._apply(context)
        faults = (acted[NONFINITE], acted[OUT_OF_RANGE])
        was = context.get_discrete_state(self._flags).get_value().tolist()
        if faults[0] != was[0] or faults[1] != was[1]:
            t = context.get_time()
            for kind, now, before in zip(("non-finite", "out-of-range"), faults, was, strict=True):
                if now and not before:
                    LOG.warning("t = %.2f s: %s command; limiting it", t, kind)
                elif before and not now:
                    LOG.warning("t = %.2f s: %s command ended; resuming", t, kind)
            discrete_state.set_value(self._flags, faults)
        discrete_state.set_value(self._sent, u)
        if any(acted):
            counts = context.get_discrete_state(self._counts).get_value()
            discrete_state.set_value(self._counts, counts + acted)
