"""Tool-velocity command → joint-space desired state, by Drake's differential inverse kinematics."""

from __future__ import annotations

import functools
import math
import typing

import numba
import numpy as np
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import Context, DiscreteValues, InputPort, LeafSystem, OutputPort

from maples_drake.base import yaw as yaw_math
from maples_drake.model.robot import R_WT_DOWN, TOOL_FRAME, make_ur5_kinematics_plant
from maples_drake.systems.scratch import declare_scratch

_SOLUTION_FOUND = DifferentialInverseKinematicsStatus.kSolutionFound


class DifferentialIkVelocityStage(LeafSystem):
    """Turns a commanded tool linear velocity into a desired joint state for PD actuators.

    Every ``period`` seconds it solves Drake's :func:`DoDifferentialInverseKinematics` at the
    desired positions ``q_d`` for joint velocities ``v`` whose tool spatial velocity is
    ``α V_WT``, ``0 ≤ α ≤ 1``, as close to ``α = 1`` as the joint position limits and the joint
    speed limits (read from the plant, i.e. the model file) allow, with the target
    ``V_WT = [ω; v_cmd]``:

    - linear part ``v_cmd``, the ``tool_velocity_command`` (m/s, in W);
    - angular part ``ω = k_R · vee(R_d R_WTᵀ)``, a feedback term that holds the tool orientation at
      ``R_d`` (default pointing down, :data:`maples_drake.model.robot.R_WT_DOWN`; the arm's home
      orientation in the diagram), gain ``k_R`` in 1/s.

    An arm with n > 6 joints is redundant: Drake's program then also minimises
    ``|P (v − K (q_nominal − q))|²`` over the nullspace of J (P: an orthonormal basis of it), a
    motion towards ``q_nominal`` (the start pose) at gain K = ``joint_centering_gain`` (1/s) that
    does not move the tool.

    Closed form (``use_closed_form``): with no limit active the program's solution is α = 1 and

    - for n = 6 (J square, invertible): ``v = J⁻¹ V_WT``;
    - for n > 6: ``v = w + Jᵀ (J Jᵀ)⁻¹ (V_WT − J w)`` with ``w = K (q_nominal − q)``: the
      least-norm solution of ``J v = V_WT`` plus the projection ``(I − J⁺J) w`` of w on the
      nullspace, which zeroes the nullspace cost (every v with ``J v = V`` is
      ``J⁺V + (I − J⁺J) z``, and P maps it to ``P z``).

    When that v keeps ``q_d + period·v`` and v within the limits it IS the program's solution and
    the QP is skipped (tests/test_velocity_stage.py checks both against Drake's QP); otherwise the
    QP runs.

    **Yaw mode** (``yaw=True``): an input ``tool_yaw_rate_command`` (1, rad/s) ω adds a turn
    about W z, and the orientation held turns with it: the target is
    ``V_WT = [ω e_z + k_R · vee(R_d R_WTᵀ); v_cmd]`` with ``R_d = R_z(ψ_d) R_WT,desired``, where
    the held yaw ψ_d (a discrete state) integrates ``ψ_d ← wrap(ψ_d + α ω · period)`` after each
    update (α the achieved scale below) instead of being held at 0; the roll/pitch part of the
    feedback keeps the tool pointing down as before. ψ_d starts at the measured joints' yaw (at
    initialization, when ``joint_position_measured`` is connected; else 0) and restarts from it
    with ``q_d``. A non-finite ω, or an unconnected yaw-rate input, counts as 0. Without ``yaw`` the stage is exactly the
    position-only stage (no such port or state).

    It then integrates ``q_d ← q_d + v · period``, and holds ``desired_state = [q_d; v]`` for the
    next ``period``: ``q_d`` is where the joints should be at the next update and ``v`` the joint
    velocity feed-forward, so the actuators' PD tracks a reference that moves at ``v``.

    The ``status`` output is ``[scale, stuck]``: ``scale = α``, the ratio of achieved to commanded
    tool speed (1 when nothing had to be scaled, or when nothing was commanded), and ``stuck = 1``
    when Drake reports :attr:`~DifferentialInverseKinematicsStatus.kStuck` (α below its stuck
    threshold) or finds no solution (the joints then hold still), else 0.

    ``joint_position_measured`` is optional. When connected, ``q_d`` starts from it at
    initialization, and whenever the measured joints fall more than ``max_tracking_error`` (rad,
    any joint) behind ``q_d`` (e.g. the arm was blocked), ``q_d`` restarts from the measurement so
    the reference does not run away from the arm.

    A forced discrete update (``ExecuteForcedEvents``) runs one update on demand, as in tests.

    Outputs depend only on the discrete state (no direct feedthrough), so the stage breaks the
    algebraic loop controller → stage → plant → controller.

    .. pydrake_system::

        name: DifferentialIkVelocityStage
        input_ports:
        - tool_velocity_command
        - joint_position_measured (optional)
        - tool_yaw_rate_command (yaw mode)
        output_ports:
        - desired_state
        - status
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant | None = None,
        frame_name: str = TOOL_FRAME,
        period: float = 0.02,
        orientation_gain: float = 5.0,
        R_WT_desired: RotationMatrix = R_WT_DOWN,
        initial_positions: np.ndarray | None = None,
        nominal_positions: np.ndarray | None = None,
        joint_centering_gain: float = 1.0,
        max_tracking_error: float | None = 0.2,
        use_closed_form: bool = True,
        yaw: bool = False,
    ):
        """
        Args:
            plant: a finalized MultibodyPlant whose positions are all robot joints (nq == nv);
                the UR5 alone (:func:`maples_drake.model.robot.make_ur5_kinematics_plant`) when
                omitted. The stage keeps its own Context of it for kinematics. Joint position
                and speed limits are read from the plant.
            frame_name: the tool frame T whose velocity is commanded.
            period: the update period (s); also the differential-IK time step.
            orientation_gain: ``k_R`` (1/s), how fast an orientation error is corrected;
                ``k_R · period`` must stay below 1.
            R_WT_desired: the tool orientation to hold.
            initial_positions: (nq,) ``q_d`` before any measurement; the plant's default
                positions when omitted.
            nominal_positions: (nq,) ``q_nominal``, the pose the nullspace motion of a redundant
                arm (nq > 6) pulls towards; ``initial_positions`` when omitted.
            joint_centering_gain: K (1/s) of that nullspace motion (no effect for nq = 6).
            max_tracking_error: the largest ``|q_d − q_measured|`` (rad) tolerated before ``q_d``
                restarts from the measurement; ``None`` never restarts.
            use_closed_form: skip the QP when the closed-form velocity (see above) already meets
                every limit; it is then exactly the QP's solution. ``False`` always calls
                :func:`DoDifferentialInverseKinematics`.
            yaw: yaw mode: declare the ``tool_yaw_rate_command`` input and the held yaw ψ_d
                (see above).
        """
        super().__init__()
        if plant is None:
            plant, _ = make_ur5_kinematics_plant()
        if plant.num_positions() != plant.num_velocities():
            raise ValueError("DifferentialIkVelocityStage needs a plant with nq == nv")
        if not period > 0.0:
            raise ValueError(f"period must be positive, got {period}")
        if not 0.0 <= orientation_gain * period < 1.0:
            raise ValueError("orientation_gain * period must be in [0, 1)")
        n = plant.num_positions()
        self._n = n
        self._period = period
        self._plant = plant
        # Per-context working memory of the update (systems/scratch): a plant context for the
        # kinematics, the target spatial velocity and the next desired state.
        self._scratch = declare_scratch(
            self,
            lambda: _Scratch(plant.CreateDefaultContext(), np.zeros(6), np.zeros(2 * n)),
            "the update's plant context and buffers",
        )
        self._frame_T = plant.GetFrameByName(frame_name)
        self._frame_W = plant.world_frame()
        self._k_R = float(orientation_gain)
        self._R_WT_desired = R_WT_desired.matrix().copy()
        self._max_tracking_error = max_tracking_error

        params = DifferentialInverseKinematicsParameters(n, n)
        params.set_time_step(period)
        params.set_joint_position_limits(
            (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
        )
        params.set_joint_velocity_limits(
            (plant.GetVelocityLowerLimits(), plant.GetVelocityUpperLimits())
        )
        if not joint_centering_gain >= 0.0:
            raise ValueError(f"joint_centering_gain must be >= 0, got {joint_centering_gain}")
        if n < 6:
            raise ValueError(f"DifferentialIkVelocityStage needs at least 6 joints, got {n}")
        self._params = params
        self._x_lower = np.concatenate(
            (plant.GetPositionLowerLimits(), plant.GetVelocityLowerLimits())
        )
        self._x_upper = np.concatenate(
            (plant.GetPositionUpperLimits(), plant.GetVelocityUpperLimits())
        )
        self._use_closed_form = use_closed_form
        self._status_ok = np.array([1.0, 0.0])
        self._p_TT = np.zeros(3)

        q0 = (
            plant.GetDefaultPositions()
            if initial_positions is None
            else np.asarray(initial_positions, dtype=float)
        )
        if q0.shape != (n,):
            raise ValueError(f"initial_positions must have shape ({n},), got {q0.shape}")
        q_nominal = q0 if nominal_positions is None else np.asarray(nominal_positions, float)
        if q_nominal.shape != (n,):
            raise ValueError(f"nominal_positions must have shape ({n},), got {q_nominal.shape}")
        self._q_nominal = q_nominal.copy()
        self._centering_gain = float(joint_centering_gain)
        if n > 6:  # the nullspace objective of Drake's program (none for a square Jacobian)
            params.set_nominal_joint_position(self._q_nominal)
            params.set_joint_centering_gain(self._centering_gain * np.eye(n))

        self._command = self.DeclareVectorInputPort(name="tool_velocity_command", size=3)
        self._measured = self.DeclareVectorInputPort(name="joint_position_measured", size=n)
        self._desired_state_index = self.DeclareDiscreteState(np.concatenate([q0, np.zeros(n)]))
        self._status_index = self.DeclareDiscreteState(np.array([1.0, 0.0]))
        self._yaw_rate = None
        if yaw:
            self._yaw_rate = self.DeclareVectorInputPort(name="tool_yaw_rate_command", size=1)
            self._yaw_index = self.DeclareDiscreteState(1)  # ψ_d, rad
        self._desired_state = self.DeclareStateOutputPort(
            "desired_state", self._desired_state_index
        )
        self._status = self.DeclareStateOutputPort("status", self._status_index)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period, offset_sec=0.0, update=self._update
        )
        self.DeclareForcedDiscreteUpdateEvent(update=self._update)  # one update, on demand
        self.DeclareInitializationDiscreteUpdateEvent(update=self._initialize)
        if self._use_closed_form:
            _load_kernel()

    # Port accessors, Drake-style.
    def get_tool_velocity_command_input_port(self) -> InputPort:
        return self._command

    def get_joint_position_measured_input_port(self) -> InputPort:
        return self._measured

    def get_tool_yaw_rate_command_input_port(self) -> InputPort:
        """The yaw-rate input (yaw mode only; raises otherwise)."""
        if self._yaw_rate is None:
            raise RuntimeError("DifferentialIkVelocityStage: no yaw-rate input (built with yaw)")
        return self._yaw_rate

    def get_desired_state_output_port(self) -> OutputPort:
        return self._desired_state

    def get_status_output_port(self) -> OutputPort:
        return self._status

    @property
    def period(self) -> float:
        """The update period (s)."""
        return self._period

    def SetDesiredPositions(self, context: Context, q: np.ndarray) -> None:
        """Sets ``q_d`` (and zero joint velocity) in this system's ``context``."""
        q = np.asarray(q, dtype=float)
        context.SetDiscreteState(self._desired_state_index, np.concatenate([q, np.zeros(self._n)]))

    def SetDesiredYaw(self, context: Context, yaw: float) -> None:
        """Sets the held yaw ψ_d (rad) in this system's ``context`` (yaw mode)."""
        context.SetDiscreteState(self._yaw_index, [float(yaw_math.wrap(yaw))])

    def desired_yaw(self, context: Context) -> float:
        """The held yaw ψ_d (rad) in ``context`` (yaw mode)."""
        return float(context.get_discrete_state(self._yaw_index).get_value()[0])

    def _yaw_at(self, context: Context, q: np.ndarray) -> float:
        """The tool's yaw relative to ``R_WT_desired`` at joint positions ``q`` (rad)."""
        plant_context = self._scratch.Eval(context).plant_context
        self._plant.SetPositions(plant_context, q)
        R_WT = self._frame_T.CalcRotationMatrixInWorld(plant_context).matrix()
        return yaw_math.tool_yaw(R_WT, self._R_WT_desired)

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        if self._measured.HasValue(context):
            q = self._measured.Eval(context)
            discrete_state.set_value(
                self._desired_state_index, np.concatenate([q, np.zeros(self._n)])
            )
            if self._yaw_rate is not None:
                discrete_state.set_value(self._yaw_index, [self._yaw_at(context, q)])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        n = self._n
        x = context.get_discrete_state(self._desired_state_index).get_value()
        q, v_last = x[:n], x[n:]
        restarted = False
        if self._max_tracking_error is not None and self._measured.HasValue(context):
            q_measured = self._measured.Eval(context)
            if max(map(abs, (q - q_measured).tolist())) > self._max_tracking_error:
                q = q_measured
                restarted = True
        v_cmd = self._command.Eval(context)

        scratch = self._scratch.Eval(context)
        plant, plant_context = self._plant, scratch.plant_context
        plant.SetPositions(plant_context, q)
        R_WT = self._frame_T.CalcRotationMatrixInWorld(plant_context).matrix()
        R_desired, omega = self._R_WT_desired, 0.0
        if self._yaw_rate is not None:  # yaw mode: R_d turns with the integrated yaw ψ_d
            psi_d = context.get_discrete_state(self._yaw_index).get_value()[0]
            if restarted:
                psi_d = yaw_math.tool_yaw(R_WT, self._R_WT_desired)
            if self._yaw_rate.HasValue(context):  # unconnected: no turn
                omega = float(self._yaw_rate.Eval(context)[0])
            if not math.isfinite(omega):
                omega = 0.0
            R_desired = yaw_math.yaw_rotation(psi_d) @ self._R_WT_desired
        J_WT = plant.CalcJacobianSpatialVelocity(
            plant_context,
            JacobianWrtVariable.kV,
            self._frame_T,
            self._p_TT,
            self._frame_W,
            self._frame_W,
        )
        V_WT, x_next = scratch.V_WT, scratch.x_next
        if n == 6:
            within_limits = _closed_form_step(
                R_desired,
                R_WT,
                self._k_R,
                omega,
                v_cmd,
                J_WT,
                q,
                self._period,
                self._x_lower,
                self._x_upper,
                self._use_closed_form,
                V_WT,
                x_next,
            )
        else:
            within_limits = _redundant_closed_form_step(
                R_desired,
                R_WT,
                self._k_R,
                omega,
                v_cmd,
                J_WT,
                q,
                _Nullspace(self._q_nominal, self._centering_gain),
                self._period,
                self._x_lower,
                self._x_upper,
                self._use_closed_form,
                V_WT,
                x_next,
            )
        scale = 1.0
        if within_limits:
            status = self._status_ok
        else:
            result = DoDifferentialInverseKinematics(q, v_last, V_WT, J_WT, self._params)
            if result.joint_velocities is None:
                v = np.zeros(n)
                scale, stuck = 0.0, 1.0
            else:
                v = result.joint_velocities.reshape(n)
                VV = float(V_WT @ V_WT)
                scale = float((J_WT @ v) @ V_WT / VV) if VV > 1e-24 else 1.0
                scale = min(max(scale, 0.0), 1.0)
                stuck = 0.0 if result.status == _SOLUTION_FOUND else 1.0
            x_next = np.concatenate((q + self._period * v, v))
            status = np.array([scale, stuck])
        discrete_state.set_value(self._desired_state_index, x_next)
        discrete_state.set_value(self._status_index, status)
        if self._yaw_rate is not None:
            discrete_state.set_value(
                self._yaw_index, [yaw_math.wrap(psi_d + scale * omega * self._period)]
            )


class _Scratch(typing.NamedTuple):
    """One context's working memory of the update, each part written before it is read."""

    plant_context: Context
    """The kinematics plant's context at ``q_d``."""
    V_WT: np.ndarray
    """(6,) the target spatial velocity."""
    x_next: np.ndarray
    """(2n,) the next desired state ``[q + period v; v]``."""


class _Nullspace(typing.NamedTuple):
    """The nullspace objective of a redundant arm's step: pull towards ``q_nominal`` (n,) rad at
    gain ``gain`` (1/s)."""

    q_nominal: np.ndarray
    gain: float


@functools.cache
def _load_kernel() -> None:
    """Compiles (or loads from numba's cache) :func:`_closed_form_step` and
    :func:`_redundant_closed_form_step` for the argument types of the update (Drake returns
    rotation and Jacobian in Fortran order, ``q_d`` read-only), once per process, when the first
    stage is built rather than inside the first simulated step."""
    q = np.zeros(6)
    q.setflags(write=False)
    eye = np.asfortranarray(np.eye(6))
    _closed_form_step(
        np.eye(3),
        np.asfortranarray(np.eye(3)),
        1.0,
        0.0,
        np.zeros(3),
        eye,
        q,
        0.02,
        np.full(12, -1.0),
        np.full(12, 1.0),
        True,
        np.zeros(6),
        np.zeros(12),
    )
    q7 = np.zeros(7)
    q7.setflags(write=False)
    _redundant_closed_form_step(
        np.eye(3),
        np.asfortranarray(np.eye(3)),
        1.0,
        0.0,
        np.zeros(3),
        np.asfortranarray(np.eye(6, 7)),
        q7,
        _Nullspace(np.zeros(7), 1.0),
        0.02,
        np.full(14, -1.0),
        np.full(14, 1.0),
        True,
        np.zeros(6),
        np.zeros(14),
    )


@numba.njit(cache=True, nogil=True)
def _target(R_desired, R_WT, k_R, omega_z, v_cmd, V):  # pragma: no cover - compiled
    """Writes the target ``V = [ω e_z + k_R · vee(R_d R_WTᵀ); v_cmd]`` (6,) (``omega_z`` = ω,
    rad/s; 0 in position-only mode, where it is not added at all)."""
    # Orientation error E = R_d R_WTᵀ ≈ I + [θ]× for a small rotation θ.
    E = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            E[i, j] = (
                R_desired[i, 0] * R_WT[j, 0]
                + R_desired[i, 1] * R_WT[j, 1]
                + (R_desired[i, 2] * R_WT[j, 2])
            )
    half = 0.5 * k_R
    V[0] = half * (E[2, 1] - E[1, 2])
    V[1] = half * (E[0, 2] - E[2, 0])
    V[2] = half * (E[1, 0] - E[0, 1])
    if omega_z != 0.0:
        V[2] += omega_z
    V[3] = v_cmd[0]
    V[4] = v_cmd[1]
    V[5] = v_cmd[2]


@numba.njit(cache=True, nogil=True)
def _solve_in_place(A, b):  # pragma: no cover - compiled
    """Solves ``A x = b`` (n×n, LU with partial pivoting), overwriting A and b (b becomes x);
    returns False when A is exactly singular."""
    n = A.shape[0]
    for k in range(n):
        pivot = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > abs(A[pivot, k]):
                pivot = i
        if A[pivot, k] == 0.0:  # exactly singular
            return False
        if pivot != k:
            for j in range(n):
                A[k, j], A[pivot, j] = A[pivot, j], A[k, j]
            b[k], b[pivot] = b[pivot], b[k]
        for i in range(k + 1, n):
            f = A[i, k] / A[k, k]
            for j in range(k, n):
                A[i, j] -= f * A[k, j]
            b[i] -= f * b[k]
    for i in range(n - 1, -1, -1):
        total = b[i]
        for j in range(i + 1, n):
            total -= A[i, j] * b[j]
        b[i] = total / A[i, i]
    return True


@numba.njit(cache=True, nogil=True)
def _within(q, v, period, x_lower, x_upper, x_next):  # pragma: no cover - compiled
    """Writes ``x_next = [q + period·v; v]``; returns whether it is within ``[x_lower, x_upper]``."""
    n = q.shape[0]
    for i in range(n):
        x_next[i] = q[i] + period * v[i]
        x_next[n + i] = v[i]
    for i in range(2 * n):
        if not x_lower[i] <= x_next[i] <= x_upper[i]:  # also False for NaN
            return False
    return True


@numba.njit(cache=True, nogil=True)
def _closed_form_step(
    R_desired, R_WT, k_R, omega_z, v_cmd, J, q, period, x_lower, x_upper, solve, V, x_next
):  # pragma: no cover - compiled
    """The update's arithmetic for a 6-joint arm in one compiled call (numpy's per-call cost
    dominated it).

    Writes the target ``V = [ω e_z + k_R · vee(R_d R_WTᵀ); v_cmd]`` (6,). Then, if ``solve``, solves
    ``J v = V`` (LU with partial pivoting) and writes ``x_next = [q + period·v; v]``; returns
    whether that ``v`` exists and keeps ``x_next`` within ``[x_lower, x_upper]`` (joint position and
    speed limits). For a square, invertible J, ``J v = α V`` fixes ``v = α J⁻¹ V`` and the
    differential-IK program only maximises α ≤ 1 under the limits, so when ``J⁻¹ V`` is within
    them it IS the program's solution (α = 1). Near a singularity ``J⁻¹ V`` is large and breaks
    the speed limits, so the QP takes over; False sends the update to the QP.
    """
    _target(R_desired, R_WT, k_R, omega_z, v_cmd, V)
    if not solve:
        return False
    A = J.copy()
    b = V.copy()
    if not _solve_in_place(A, b):
        return False
    return _within(q, b, period, x_lower, x_upper, x_next)


@numba.njit(cache=True, nogil=True)
def _redundant_closed_form_step(
    R_desired,
    R_WT,
    k_R,
    omega_z,
    v_cmd,
    J,
    q,
    nullspace,
    period,
    x_lower,
    x_upper,
    solve,
    V,
    x_next,
):  # pragma: no cover - compiled
    """The update's arithmetic for an arm with n > 6 joints (J is 6×n).

    Writes the target V (6,) as :func:`_closed_form_step`. Then, if ``solve``, forms
    ``w = K (q_nominal − q)`` and ``v = w + Jᵀ y`` with ``(J Jᵀ) y = V − J w`` (LU), and writes
    ``x_next = [q + period·v; v]``; returns whether it is within the limits (then it is the
    differential-IK program's solution with its nullspace objective, see the class docstring).
    False (also for a rank-deficient J) sends the update to the QP.
    """
    _target(R_desired, R_WT, k_R, omega_z, v_cmd, V)
    if not solve:
        return False
    m, n = J.shape
    w = np.empty(n)
    for j in range(n):
        w[j] = nullspace.gain * (nullspace.q_nominal[j] - q[j])
    A = np.empty((m, m))
    b = np.empty(m)
    for i in range(m):
        total = V[i]
        for j in range(n):
            total -= J[i, j] * w[j]
        b[i] = total
        for k in range(m):
            total = 0.0
            for j in range(n):
                total += J[i, j] * J[k, j]
            A[i, k] = total
    if not _solve_in_place(A, b):
        return False
    v = w.copy()
    for j in range(n):
        for i in range(m):
            v[j] += J[i, j] * b[i]
    return _within(q, v, period, x_lower, x_upper, x_next)
