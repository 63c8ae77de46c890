"""The controller block: one set of ports, four controllers (docs/architecture.md, 'The diagram').

Every controller reads the measured tool position and what the estimator and the goal weight
computed, and every ``period`` seconds writes a tool velocity command that it holds until the next
update. A scenario swaps controllers by name (:func:`make_controller`).

Common ports (sizes for horizon N):

- inputs ``tool_position`` (3, m), ``reference_positions`` ((N+1)·3, ``x_d`` row-major, m),
  ``reference_velocities`` (N·3, ``u_d``, m/s), ``weight`` (N+1), ``nearest_goal`` ((N+1)·3, m),
  ``nearest_goal_rotation`` ((N+1)·9, ``R*`` row-major);
- output ``tool_velocity_command`` (3, m/s).

Outputs depend on the state only, so the controller breaks the feedback loop through the plant.
Each command is limited to ``u_max`` per axis when one is given.

**Yaw mode** (``yaw=True``; conventions in :mod:`maples_drake.base.yaw`): the block also declares the
inputs ``tool_yaw`` (1, rad), ``reference_yaws`` (N+1, ``ψ_d``, rad), ``reference_yaw_rates``
(N, ``ω_d``, rad/s), ``nearest_goal_yaw`` (N+1, ψ_g of ``g*_i``, rad) and
``nearest_goal_symmetry`` (N+1, its n) and the output ``tool_yaw_rate_command`` (1, rad/s), held
in its state like the velocity; :meth:`Controller.command` then returns the control ``(u, ω)``
as one (4,) array, and ω is limited to ``±omega_max``. :class:`DirectTeleop` and
:class:`LinearBlending` have yaw versions; without ``yaw`` a block has none of these ports.

The wall time of each update is not simulation state: it goes to the block's :class:`StepTimer`
(``controller.step_timer``), a profiler's log beside the Context, so that two runs of the same
scenario end in bit-identical Contexts and a cloned Context continues exactly as the original.
"""

from __future__ import annotations

import logging
import math
import time
from array import array
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, DiscreteValues, LeafSystem, State

LOG = logging.getLogger("maples_drake.controllers")


@dataclass(frozen=True)
class ControllerInputs:
    """What a controller sees at one update.

    Attributes:
        x: (3,) measured tool position. x_ref: (N+1, 3). u_ref: (N, 3). weight: (N+1,).
        goal: (N+1, 3) nearest goal per knot. goal_rotation: (N+1, 3, 3) its ``ᵍR_b``.
        time: simulation time of the update (s).
        psi, psi_ref, omega_ref, goal_yaw, goal_symmetry: yaw mode only (None otherwise): the
            measured tool yaw ψ (float, rad), the reference yaws ``ψ_d`` (N+1,) rad and rates
            ``ω_d`` (N,) rad/s, and per knot the nearest goal's grasp yaw ψ_g (N+1,) rad and its
            symmetry n (N+1,) (floats holding integers).
    """

    x: np.ndarray
    x_ref: np.ndarray
    u_ref: np.ndarray
    weight: np.ndarray
    goal: np.ndarray
    goal_rotation: np.ndarray
    time: float = 0.0
    psi: float | None = None
    psi_ref: np.ndarray | None = None
    omega_ref: np.ndarray | None = None
    goal_yaw: np.ndarray | None = None
    goal_symmetry: np.ndarray | None = None


class StepTimer:
    """Wall-clock durations of a block's updates: a profiler's log, not simulation state.

    Each update appends the simulation time it ran at and two durations (ms): ``compute``, the
    controller's own work (:meth:`Controller.command`, inputs already read), and ``step``, the
    whole periodic update as the simulator runs it — its inputs evaluated through the diagram
    (upstream calculations included), the command, the limit and the state written — and,
    optionally, ``step_cpu``: the CPU time this thread spent in that whole update
    (``time.thread_time``, ms; NaN when not recorded). A step whose wall time exceeds its CPU
    time by much was not running all along: the operating system ran something else (the
    step-time analysis of ``bench`` tells the two apart with it).

    It lives beside the Context on purpose: timing differs from run to run, and keeping it out of
    the state is what makes two runs of one scenario end in bit-identical Contexts. Updates of
    every Context of the block (several simulators, a cloned Context) land in one log, in the
    order they ran; :meth:`clear` starts a new one.
    """

    def __init__(self) -> None:
        self._times = array("d")
        self._compute = array("d")
        self._step = array("d")
        self._step_cpu = array("d")

    def record(
        self, time_s: float, compute_ms: float, step_ms: float, step_cpu_ms: float = math.nan
    ) -> None:
        self._times.append(time_s)
        self._compute.append(compute_ms)
        self._step.append(step_ms)
        self._step_cpu.append(step_cpu_ms)

    def clear(self) -> None:
        for values in (self._times, self._compute, self._step, self._step_cpu):
            del values[:]

    def __len__(self) -> int:
        return len(self._times)

    @property
    def times(self) -> np.ndarray:
        """(K,) simulation time of each recorded update (s)."""
        return np.array(self._times)

    @property
    def compute_ms(self) -> np.ndarray:
        """(K,) the controller's own work per update (ms)."""
        return np.array(self._compute)

    @property
    def step_ms(self) -> np.ndarray:
        """(K,) the whole update, input evaluation included (ms)."""
        return np.array(self._step)

    @property
    def step_cpu_ms(self) -> np.ndarray:
        """(K,) this thread's CPU time in the whole update (ms); NaN where not recorded."""
        return np.array(self._step_cpu)

    def at(self, times: np.ndarray) -> np.ndarray:
        """(T,) for each of ``times`` (s, increasing), the compute time of the last update
        recorded before it (ms), NaN where there was none: what a log published at those times
        shows (Drake publishes at the end of a step, after that step's updates; the row at the
        start time precedes every update)."""
        recorded = self.times
        index = np.searchsorted(recorded, np.asarray(times, dtype=float) - 1e-9, side="left") - 1
        out = np.full(len(index), np.nan)
        out[index >= 0] = self.compute_ms[index[index >= 0]]
        return out


class _PortInputs(ControllerInputs):
    """:class:`ControllerInputs` for one update: the tool position and the reference are read at
    once, the goal weight's outputs (``weight``, ``goal``, ``goal_rotation``) on first use.

    A controller that does not use the goal weight (direct teleoperation) then costs no
    evaluation of its outputs (Python calculations upstream). Time spent evaluating them is kept
    in ``eval_s`` so the controller's step timer still excludes it. After :meth:`close` (the
    end of the update) the context may have changed, so one not read yet raises instead.
    """

    def __init__(self, controller: Controller, context: Context):  # no dataclass __init__
        read, set_ = controller._read_input, object.__setattr__
        set_(self, "x", read("x", context))
        set_(self, "x_ref", read("x_ref", context))
        set_(self, "u_ref", read("u_ref", context))
        set_(self, "time", context.get_time())
        if controller.yaw:
            set_(self, "psi", float(read("psi", context)[0]))
            set_(self, "psi_ref", read("psi_ref", context))
            set_(self, "omega_ref", read("omega_ref", context))
        set_(self, "_controller", controller)
        set_(self, "_context", context)
        set_(self, "_lazy", {})
        set_(self, "eval_s", 0.0)

    def close(self) -> None:
        object.__setattr__(self, "_context", None)

    def _read(self, name: str) -> np.ndarray:
        lazy = self._lazy
        value = lazy.get(name)
        if value is None:
            if self._context is None:
                raise RuntimeError(f"controller input {name!r} read after the update")
            start = time.perf_counter()
            value = self._controller._read_input(name, self._context)
            object.__setattr__(self, "eval_s", self.eval_s + (time.perf_counter() - start))
            lazy[name] = value
        return value

    weight = property(lambda self: self._read("weight"))
    goal = property(lambda self: self._read("goal"))
    goal_rotation = property(lambda self: self._read("goal_rotation"))
    goal_yaw = property(lambda self: self._read("goal_yaw") if self._controller.yaw else None)
    goal_symmetry = property(
        lambda self: self._read("goal_symmetry") if self._controller.yaw else None
    )


class Controller(LeafSystem):
    """Base of the controllers: the common ports and the periodic update (see module docstring).

    Subclasses implement :meth:`command`; one that reads every input at every update sets
    :attr:`reads_every_input`.

    .. pydrake_system::
        name: Controller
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

    reads_every_input: bool = False
    """Whether :meth:`command` reads every input at every update (the MPC). True: the ports are
    all read before the command's clock starts, which costs less than reading on first use.
    False: the goal weight's outputs (``weight``, ``goal``, ``goal_rotation``, in yaw mode
    ``goal_yaw`` and ``goal_symmetry``) are read on first use (:class:`_PortInputs`), so a
    command that does not use some of them costs no evaluation of those."""

    def __init__(
        self,
        *,
        horizon: int,
        period: float = 0.02,
        u_max: float | None = None,
        yaw: bool = False,
        omega_max: float | None = None,
    ):
        """
        Args:
            horizon: N. period: update period (s). u_max: per-axis speed limit (m/s) or None.
            yaw: yaw mode (module docstring). omega_max: yaw-rate limit (rad/s) or None.
        """
        super().__init__()
        self._N = int(horizon)
        self._period = float(period)
        self._u_max = u_max
        self._yaw = bool(yaw)
        self._omega_max = None if omega_max is None else float(omega_max)
        self.step_timer = StepTimer()
        """Wall time of each update (see :class:`StepTimer`); not simulation state."""
        N = self._N
        self._x = self.DeclareVectorInputPort("tool_position", 3)
        self._x_ref = self.DeclareVectorInputPort("reference_positions", (N + 1) * 3)
        self._u_ref = self.DeclareVectorInputPort("reference_velocities", N * 3)
        self._weight = self.DeclareVectorInputPort("weight", N + 1)
        self._goal = self.DeclareVectorInputPort("nearest_goal", (N + 1) * 3)
        self._rotation = self.DeclareVectorInputPort("nearest_goal_rotation", (N + 1) * 9)
        self._input_fields = {  # ControllerInputs field: (port, shape of the array)
            "x": (self._x, None),
            "x_ref": (self._x_ref, (N + 1, 3)),
            "u_ref": (self._u_ref, (N, 3)),
            "weight": (self._weight, None),
            "goal": (self._goal, (N + 1, 3)),
            "goal_rotation": (self._rotation, (N + 1, 3, 3)),
        }
        self._command_index = self.DeclareDiscreteState(3)
        self._memory_index = self.DeclareAbstractState(AbstractValue.Make(None))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._timed_update)
        self.DeclareStateOutputPort("tool_velocity_command", self._command_index)
        if self._yaw:
            self._psi = self.DeclareVectorInputPort("tool_yaw", 1)
            self._psi_ref = self.DeclareVectorInputPort("reference_yaws", N + 1)
            self._omega_ref = self.DeclareVectorInputPort("reference_yaw_rates", N)
            self._goal_yaw = self.DeclareVectorInputPort("nearest_goal_yaw", N + 1)
            self._goal_symmetry = self.DeclareVectorInputPort("nearest_goal_symmetry", N + 1)
            self._input_fields.update(
                psi=(self._psi, None),
                psi_ref=(self._psi_ref, None),
                omega_ref=(self._omega_ref, None),
                goal_yaw=(self._goal_yaw, None),
                goal_symmetry=(self._goal_symmetry, None),
            )
            self._yaw_rate_index = self.DeclareDiscreteState(1)
            self.DeclareStateOutputPort("tool_yaw_rate_command", self._yaw_rate_index)

    @property
    def horizon(self) -> int:
        return self._N

    @property
    def yaw(self) -> bool:
        """Whether the block is in yaw mode (module docstring)."""
        return self._yaw

    @property
    def omega_max(self) -> float | None:
        """The yaw-rate limit (rad/s), or None."""
        return self._omega_max

    @property
    def period(self) -> float:
        return self._period

    def read_inputs(self, context: Context) -> ControllerInputs:
        """The input ports as arrays."""
        values = {
            name: port.Eval(context) if shape is None else port.Eval(context).reshape(shape)
            for name, (port, shape) in self._input_fields.items()
        }
        values["time"] = context.get_time()
        if self._yaw:
            values["psi"] = float(values["psi"][0])
        inputs = object.__new__(ControllerInputs)  # the fields as read (frozen: no setter)
        vars(inputs).update(values)
        return inputs

    def _read_input(self, name: str, context: Context) -> np.ndarray:
        """One field of :class:`ControllerInputs` from its input port."""
        port, shape = self._input_fields[name]
        value = port.Eval(context)
        return value if shape is None else value.reshape(shape)

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        """The tool velocity command (3,) — in yaw mode the control ``(u, ω)`` (4,), m/s and
        rad/s — and what to remember until the next update."""
        raise NotImplementedError

    def command_in_context(
        self, context: Context, inputs: ControllerInputs, memory: object
    ) -> tuple[np.ndarray, object]:
        """:meth:`command` as the periodic update calls it, in ``context``. A block whose law
        needs working memory keeps it per context (:mod:`maples_drake.systems.scratch`) and
        overrides this to use that context's; the default is :meth:`command`."""
        return self.command(inputs, memory)

    def limit(self, u: np.ndarray) -> np.ndarray:
        """Clips a command to the per-axis speed limit."""
        if self._u_max is None:
            return u
        m = self._u_max  # Python floats: cheaper than np.clip for a 3-vector
        return np.array([min(max(v, -m), m) for v in np.asarray(u, dtype=float).tolist()])

    def limit_yaw_rate(self, omega: float) -> float:
        """Clips a yaw-rate command (rad/s) to ``±omega_max``."""
        m = self._omega_max
        return omega if m is None else min(max(omega, -m), m)

    def _timed_update(self, context: Context, state: State) -> None:
        cpu = time.thread_time()  # each clock read outside the other's interval
        start = time.perf_counter()
        compute_ms = self._update(context, state)
        step_s = time.perf_counter() - start
        step_cpu_s = time.thread_time() - cpu
        self.step_timer.record(context.get_time(), compute_ms, 1e3 * step_s, 1e3 * step_cpu_s)

    def _update(self, context: Context, state: State) -> float:
        """The periodic update; returns the compute time (ms) for the step timer."""
        # The goal weight's outputs are read as the command uses them (see _PortInputs); the
        # compute time leaves the reading out, as when all were read before the clock started.
        lazy = not self.reads_every_input
        inputs = _PortInputs(self, context) if lazy else self.read_inputs(context)
        memory = context.get_abstract_state(self._memory_index).get_value()
        start = time.perf_counter()
        u, memory = self.command_in_context(context, inputs, memory)
        if self._yaw:  # the control (u, ω)
            control = np.asarray(u, dtype=float)
            omega = self.limit_yaw_rate(float(control[3]))
            u = self.limit(control[:3])
        else:
            u = self.limit(np.asarray(u, dtype=float))
        elapsed = 1e3 * (time.perf_counter() - start - (inputs.eval_s if lazy else 0.0))
        if lazy:
            inputs.close()
        discrete = state.get_mutable_discrete_state()
        discrete.set_value(self._command_index, u)
        state.get_mutable_abstract_state(self._memory_index).set_value(memory)
        if self._yaw:
            discrete.get_mutable_vector(self._yaw_rate_index).SetAtIndex(0, omega)
        self._write_state(context, discrete, memory)
        return elapsed

    def _write_state(self, context: Context, discrete: DiscreteValues, memory: object) -> None:
        """Writes a subclass's own discrete state after an update (``discrete``: the update's
        mutable discrete values; ``memory``: what the command remembers, just written); the
        default has none."""
