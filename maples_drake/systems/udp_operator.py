"""The operator from an external pose stream (UDP datagrams), and the command gate it drives.

Format, garbage rules and the stop/resume ramp are documented in :mod:`maples_drake.model.pose_stream`.
"""

from __future__ import annotations

import math
import socket

import numpy as np
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiagramBuilder,
    DiscreteValues,
    LeafSystem,
    OutputPort,
)

from maples_drake.model.pose_stream import (
    BadDatagram,
    PoseStream,
    check,
    decode_command,
    ramp_step,
    smoothstep,
)

# Layout of the one discrete state group.
_P = slice(0, 3)  # held operator position (m)
_LAST_T = 3  # time of the last accepted sample (stream clock), -inf for none
_LAST_GOOD = 4  # simulation time of the last good sample applied, -inf for none
_RAMP = 5  # stop/resume ramp r in [0, 1]
_OK = 6  # 1.0 while the stream is ok
_GARBAGE = 7  # datagrams counted as garbage
_GOOD = 8  # good samples applied
_GRIP = 9  # held grip command, 0 open … 1 closed
_STATE_SIZE = 10

#: Most datagrams read per control update (a flood cannot stall the simulation).
MAX_DATAGRAMS_PER_UPDATE = 10_000

MAX_PENDING_SAMPLES = 1024
"""In ``timestamp`` mode, samples received ahead of their time wait in the Context, at most this
many (a stream may run at most ``max_lead`` ahead); one more is counted as garbage."""


class UdpOperatorSource(LeafSystem):
    """The operator's position read from UDP pose datagrams, polled every control period.

    The constructor binds a non-blocking UDP socket (``config.host``, ``config.port``; see
    :attr:`port` for the port actually bound). Every ``period`` seconds, from ``t = 0``, a discrete
    update reads every datagram waiting on the socket, counts the garbage, applies the good
    samples (newest wins) and advances the stop/resume ramp. Between good samples, and while the
    stream is lost, the last good position is held; before the first one it is
    ``initial_position``.

    All outputs come from the state (the estimator sees the stream one control period late, like
    any sampled tracker):

    - ``operator_position`` (3): the held operator position, m,
    - ``stream_ok`` (1): 1 while the newest good sample is at most ``timeout`` old, else 0,
    - ``command_scale`` (1): ``smoothstep(r)``, the factor for the robot's velocity command
      (wire it to a :class:`CommandGate`),
    - ``garbage_count`` (1): datagrams counted as garbage so far,
    - ``sample_count`` (1): good samples applied so far,
    - ``grip_command`` (1): the grip (0 open … 1 closed) of the newest good sample applied that
      carried one; 0 (open) before the first such sample, so a stream without grip keeps the
      gripper open. A good sample without a grip leaves it as it was, and a lost or stopped
      stream **holds** it (the robot stops with a grasped object still held; it opens only when
      a sample says so),
    - ``operator_yaw`` (1, yaw mode, ``yaw=True``): the yaw of the newest good sample applied
      (rad, as sent; NaN when that sample had none, and before the first: no yaw input).

    Everything the source remembers is in the Context: the held sample, the counters, the ramp,
    and in ``timestamp`` mode the samples received ahead of their time (a second discrete state
    group, ``[count, t, x, y, z, t, x, y, z, ...]``, at most :data:`MAX_PENDING_SAMPLES`). The
    socket is the outside world, shared by all contexts: a datagram is read once, by whichever
    context updates next, so run one simulation at a time per source. :meth:`close` releases the
    port. The pending samples' grips are a third group; in yaw mode the held yaw and the pending
    samples' yaws are two more.

    .. pydrake_system::
        name: UdpOperatorSource
        output_ports:
        - operator_position
        - stream_ok
        - command_scale
        - garbage_count
        - sample_count
        - grip_command
        - operator_yaw (yaw mode)
    """

    def __init__(
        self,
        *,
        config: PoseStream | None = None,
        period: float = 0.02,
        initial_position: np.ndarray | None = None,
        yaw: bool = False,
    ):
        """
        Args:
            config: the stream's address, timing mode, timeouts and workspace box.
            period: polling period in seconds (the control period).
            initial_position: (3) position held until the first good sample, m (default: the
                robot's home tool position).
            yaw: yaw mode: the ``operator_yaw`` output.
        """
        super().__init__()
        config = config or PoseStream()
        problems = config.validate()
        if problems:
            name, message = problems[0]
            raise ValueError(f"UdpOperatorSource: {name}: {message}")
        if not period > 0.0:
            raise ValueError(f"UdpOperatorSource: period must be positive, got {period}")
        if initial_position is None:
            from maples_drake.model.robot import p_WT_HOME

            initial_position = p_WT_HOME
        self._config = config
        self._period = float(period)
        self._socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._socket.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self._socket.bind((config.host, config.port))
        except OSError:
            self._socket.close()
            raise
        self._socket.setblocking(False)

        initial = np.zeros(_STATE_SIZE)
        initial[_P] = np.asarray(initial_position, dtype=float)
        initial[_LAST_T] = -math.inf
        initial[_LAST_GOOD] = -math.inf
        self._state_index = self.DeclareDiscreteState(initial)
        self._pending_index = self.DeclareDiscreteState(1 + 4 * MAX_PENDING_SAMPLES)
        self._pending_grip_index = self.DeclareDiscreteState(MAX_PENDING_SAMPLES)  # NaN: none
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update
        )
        state_only = {self.xd_ticket()}
        self.DeclareVectorOutputPort(
            "operator_position", 3, self._calc_position, prerequisites_of_calc=state_only
        )
        for name, calc in (
            ("stream_ok", lambda x: x[_OK]),
            ("command_scale", lambda x: smoothstep(x[_RAMP])),
            ("garbage_count", lambda x: x[_GARBAGE]),
            ("sample_count", lambda x: x[_GOOD]),
            ("grip_command", lambda x: x[_GRIP]),
        ):
            self.DeclareVectorOutputPort(
                name, 1, self._scalar_calc(calc), prerequisites_of_calc=state_only
            )
        self._yaw = bool(yaw)
        if self._yaw:
            self._yaw_index = self.DeclareDiscreteState([math.nan])  # held yaw, rad
            self._pending_yaw_index = self.DeclareDiscreteState(MAX_PENDING_SAMPLES)
            self.DeclareStateOutputPort("operator_yaw", self._yaw_index)

    # --- the socket ---------------------------------------------------------------------------

    @property
    def port(self) -> int:
        """The UDP port bound (useful with ``config.port = 0``)."""
        return self._socket.getsockname()[1]

    @property
    def config(self) -> PoseStream:
        return self._config

    @property
    def period(self) -> float:
        return self._period

    def close(self) -> None:
        """Closes the socket (the source reads nothing afterwards)."""
        self._socket.close()

    def __enter__(self) -> UdpOperatorSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _receive(self) -> list[bytes]:
        datagrams = []
        if self._socket.fileno() < 0:
            return datagrams
        while len(datagrams) < MAX_DATAGRAMS_PER_UPDATE:
            try:
                datagrams.append(self._socket.recv(65536))
            except (BlockingIOError, InterruptedError):
                break
        return datagrams

    # --- the update ---------------------------------------------------------------------------

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = discrete_state.get_mutable_value(self._state_index)  # pre-filled with the state
        config, now = self._config, context.get_time()
        arrival = config.timing == "arrival"
        pending = discrete_state.get_mutable_value(self._pending_index)  # [count, (t, p)...]
        count = int(pending[0])
        pending_grip = discrete_state.get_mutable_value(self._pending_grip_index)
        if self._yaw:
            held_yaw = discrete_state.get_mutable_value(self._yaw_index)
            pending_yaw = discrete_state.get_mutable_value(self._pending_yaw_index)
        if arrival and now - x[_LAST_GOOD] > config.timeout:
            x[_LAST_T] = -math.inf  # a lost stream may restart its clock
        for datagram in self._receive():
            try:
                t, p, yaw, grip = decode_command(datagram)
            except BadDatagram:
                x[_GARBAGE] += 1
                continue
            reason = check(
                t,
                p,
                config=config,
                now=now,
                last_t=x[_LAST_T],
                last_good_time=x[_LAST_GOOD],
                yaw=yaw,
                grip=grip,
            )
            if reason is not None or (not arrival and count == MAX_PENDING_SAMPLES):
                x[_GARBAGE] += 1
                continue
            x[_LAST_T] = t
            if arrival:
                x[_P], x[_LAST_GOOD], x[_GOOD] = p, now, x[_GOOD] + 1
                if not math.isnan(grip):
                    x[_GRIP] = grip
                if self._yaw:
                    held_yaw[0] = yaw
            else:
                pending[1 + 4 * count] = t
                pending[2 + 4 * count : 5 + 4 * count] = p
                pending_grip[count] = grip
                if self._yaw:
                    pending_yaw[count] = yaw
                count += 1
        applied = 0
        while applied < count and pending[1 + 4 * applied] <= now + 1e-9:
            row = 1 + 4 * applied
            x[_P], x[_LAST_GOOD], x[_GOOD] = pending[row + 1 : row + 4], pending[row], x[_GOOD] + 1
            if not math.isnan(pending_grip[applied]):
                x[_GRIP] = pending_grip[applied]
            if self._yaw:
                held_yaw[0] = pending_yaw[applied]
            applied += 1
        if applied:
            pending[1 : 1 + 4 * (count - applied)] = pending[1 + 4 * applied : 1 + 4 * count]
            pending_grip[: count - applied] = pending_grip[applied:count].copy()
            if self._yaw:
                pending_yaw[: count - applied] = pending_yaw[applied:count].copy()
            count -= applied
        pending[0] = count
        ok = now - x[_LAST_GOOD] <= config.timeout + 1e-9
        x[_OK] = float(ok)
        x[_RAMP] = ramp_step(x[_RAMP], ok, period=self._period, config=config)

    # --- outputs ------------------------------------------------------------------------------

    def _state(self, context: Context) -> np.ndarray:
        return context.get_discrete_state(self._state_index).get_value()

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._state(context)[_P])

    def _scalar_calc(self, value):
        def calc(context: Context, output: BasicVector) -> None:
            output.SetAtIndex(0, float(value(self._state(context))))

        return calc


class CommandGate(LeafSystem):
    """Scales the robot's velocity command by a factor in [0, 1] (direct feedthrough).

    ``tool_velocity_command_out = command_scale · tool_velocity_command``; with the
    :class:`UdpOperatorSource`'s ``command_scale`` it stops the robot smoothly when the pose
    stream is lost and restarts it when the stream returns. In yaw mode a second gate (``size``
    1, ``port_name`` ``tool_yaw_rate_command``) stops the turn with it.

    .. pydrake_system::
        name: CommandGate
        input_ports:
        - tool_velocity_command
        - command_scale
        output_ports:
        - tool_velocity_command
    """

    def __init__(self, *, size: int = 3, port_name: str = "tool_velocity_command") -> None:
        """size: the command's size; port_name: the name of its input and output port."""
        super().__init__()
        self._command = self.DeclareVectorInputPort(port_name, size)
        self._scale = self.DeclareVectorInputPort("command_scale", 1)
        self.DeclareVectorOutputPort(port_name, size, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        scale = min(1.0, max(0.0, float(self._scale.Eval(context)[0])))
        output.SetFromVector(scale * self._command.Eval(context))


def add_command_gate(
    builder: DiagramBuilder,
    command: OutputPort,
    scale: OutputPort,
    *,
    name: str = "command_gate",
    port_name: str = "tool_velocity_command",
) -> OutputPort:
    """Adds a :class:`CommandGate` between ``command`` and its consumer; returns the gated port."""
    gate = builder.AddNamedSystem(name, CommandGate(size=command.size(), port_name=port_name))
    builder.Connect(command, gate.GetInputPort(port_name))
    builder.Connect(scale, gate.GetInputPort("command_scale"))
    return gate.GetOutputPort(port_name)
