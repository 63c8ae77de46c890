"""The operator-reference estimator (docs/solver.md, 'The operator reference'): Kalman filter plus horizon propagation."""

from __future__ import annotations

import logging
import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from maples_drake.base.yaw import TWO_PI, unwrap_turns
from maples_drake.model.reference import (
    DEFAULT_INITIAL_ACCELERATION_STD,
    DEFAULT_INITIAL_VELOCITY_STD,
    DEFAULT_INITIAL_YAW_ACCELERATION_STD,
    DEFAULT_INITIAL_YAW_RATE_STD,
    DEFAULT_JERK_PSD,
    DEFAULT_MEASUREMENT_STD,
    REFERENCE_MODELS,
    STATE_SIZE,
    YAW_STATE_SIZE,
    ReferenceModel,
    initial_covariance,
    initial_yaw_covariance,
    make_operator_filter,
    make_yaw_filter,
    propagate_reference,
    propagate_yaw_reference,
)
from maples_drake.systems.scratch import declare_scratch

# Layout of discrete state group 0 (the filter): [initialised flag, x (9), P (9×9 row-major)].
_FLAG = 0
_X = slice(1, 1 + STATE_SIZE)
_P = slice(1 + STATE_SIZE, 1 + STATE_SIZE + STATE_SIZE * STATE_SIZE)
_STATE_SIZE = 1 + STATE_SIZE + STATE_SIZE * STATE_SIZE
#: Discrete state group 2: [steady flag, K_next (9×3 row-major), K_after (9×3)], the gains once
#: P has converged: the next update uses K_next, then the two swap (equal at a fixed point).
_GAIN_SIZE = STATE_SIZE * 3
_GAIN = slice(1, 1 + _GAIN_SIZE)
_GAIN_AFTER = slice(1 + _GAIN_SIZE, 1 + 2 * _GAIN_SIZE)
#: The last discrete state group (5, or 9 in yaw mode): [valid flag, P before the last full
#: update (9×9), K of it (9×3)].
_HISTORY_P = slice(1, 1 + STATE_SIZE * STATE_SIZE)
_HISTORY_K = slice(1 + STATE_SIZE * STATE_SIZE, 1 + STATE_SIZE * STATE_SIZE + _GAIN_SIZE)
_HISTORY_SIZE = 1 + STATE_SIZE * STATE_SIZE + _GAIN_SIZE
# Yaw mode, the yaw filter's group: [initialised flag, x_ψ (3), P_ψ (3×3), last unwrapped
# measurement (rad), lost now, updates with no yaw measurement]; its steady group [steady, K (3)].
_YAW_X = slice(1, 1 + YAW_STATE_SIZE)
_YAW_P = slice(1 + YAW_STATE_SIZE, 1 + YAW_STATE_SIZE + YAW_STATE_SIZE**2)
_YAW_LAST = 1 + YAW_STATE_SIZE + YAW_STATE_SIZE**2
_YAW_LOST = _YAW_LAST + 1
_YAW_LOST_COUNT = _YAW_LAST + 2
_YAW_STATE_SIZE = _YAW_LAST + 3
_YAW_GAIN = slice(1, 1 + YAW_STATE_SIZE)


LOG = logging.getLogger("maples_drake.estimator")


class KalmanEstimator(LeafSystem):
    """Estimates the operator's ``[p, v, a]`` and propagates the reference over the horizon.

    Every ``period`` seconds (first at ``t = period``; the event at ``t = 0`` does nothing) a
    discrete update runs filterpy's constant-acceleration Kalman filter
    (:func:`maples_drake.model.reference.make_operator_filter`): predict over ``period``, then update with the ``operator_position`` measurement (predict only
    when the measurement is not finite, e.g. tracking lost). The filter's mean and covariance live
    in the discrete state, so contexts are independent and simulations repeatable.

    The filter is initialised from the first measurement (at rest there, covariance
    :func:`maples_drake.model.reference.initial_covariance`): by an initialization event when a
    Simulator initialises the context, otherwise by the first periodic update. Before that the
    state is zero (the reference sits at the origin).

    With a fixed period and noise model the covariance converges whatever the measurements: at
    the defaults to its floating-point fixed point in ~80 updates at 50 Hz, and at 500 Hz
    (``period`` 2 ms) in ~490 updates to a rounding cycle of two values. Once an update leaves
    ``P`` exactly unchanged, or equal to ``P`` two updates before, every further update would
    compute the same gain ``K`` (at a fixed point) or alternate between the last two gains (in
    the cycle): they are kept in the state and the updates use filterpy's
    ``predict_steadystate``/``update_steadystate`` with them in turn, the same arithmetic on
    ``x`` (bit for bit) without the covariance algebra, until a lost measurement changes ``P``
    again.

    Outputs depend on the discrete state only (no direct feedthrough), so a system that updates
    at the same instant sees the estimate of the previous period. The reference outputs are
    discrete state too (groups 3 and 4, recomputed from the estimate by every update and by
    initialization; group 0 is ``[initialised flag, x (9), P (9×9 row-major)]``, group 1
    ``[lost now, updates with no measurement]``, group 2 ``[steady flag, K_next (9×3), K_after
    (9×3)]``, and the last group (5; 9 in yaw mode) ``[valid flag, P before the last full update
    (9×9), its gain K (9×3)]``):

    - ``reference_positions`` ((N+1)·3): ``x_{d,0..N}`` flattened row-major (m),
    - ``reference_velocities`` (N·3): ``u_{d,0..N−1}`` flattened row-major (m/s),
    - ``operator_state`` (9): the estimate ``[p, v, a]`` (m, m/s, m/s²).

    **Yaw mode** (``yaw=True``; conventions in :mod:`maples_drake.base.yaw`). Inputs
    ``operator_yaw`` (1, rad, any branch; NaN = no yaw input) and ``tool_yaw`` (1, rad, the
    robot's measured yaw); outputs ``reference_yaws`` (N+1, ``ψ_{d,0..N}``, rad) and
    ``reference_yaw_rates`` (N, ``ω_{d,0..N−1}``, rad/s), discrete state like the position's.
    Each update unwraps the measured yaw against the last unwrapped one
    (``z + 2π m``, :func:`maples_drake.base.yaw.unwrap_turns`; the last unwrapped value lives in the
    Context) and runs a second filterpy filter on it, the same constant-acceleration model on one
    axis (:func:`maples_drake.model.reference.make_yaw_filter`, with its own ``yaw_jerk_psd`` and
    ``yaw_measurement_std``; initialised at rest at the first finite yaw, steady-state gain once
    its covariance has converged, exactly as the position's), propagated over the horizon like
    the position (:func:`maples_drake.model.reference.propagate_yaw_reference`). The reference yaws are
    unwrapped (continuous; controllers take wrapped differences). Until the first finite yaw —
    with a 4-column CSV, always — there is no yaw input, and the yaw reference is the robot's
    yaw at rest: ``ψ_{d,i}`` = ``tool_yaw`` read at the update, ``ω_{d,i} = 0``. A yaw lost
    after it was seen (NaN) is predicted only, rate and acceleration decaying to rest with
    ``lost_time_constant``, as a lost position is. The position part is the same with or
    without yaw. Without ``yaw`` the system has none of these ports or states.

    .. pydrake_system::
        name: KalmanEstimator
        input_ports:
        - operator_position
        - operator_yaw (yaw mode)
        - tool_yaw (yaw mode)
        output_ports:
        - reference_positions
        - reference_velocities
        - operator_state
        - lost_measurements
        - reference_yaws (yaw mode)
        - reference_yaw_rates (yaw mode)
    """

    def __init__(
        self,
        *,
        horizon: int,
        reference_dt: float,
        period: float = 0.02,
        jerk_psd: float = DEFAULT_JERK_PSD,
        measurement_std: float = DEFAULT_MEASUREMENT_STD,
        initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
        initial_acceleration_std: float = DEFAULT_INITIAL_ACCELERATION_STD,
        reference_model: ReferenceModel = "constant_acceleration",
        lost_time_constant: float = 0.05,
        yaw: bool = False,
        yaw_jerk_psd: float = 3000.0,
        yaw_measurement_std: float = math.radians(1.0),
        initial_yaw_rate_std: float = DEFAULT_INITIAL_YAW_RATE_STD,
        initial_yaw_acceleration_std: float = DEFAULT_INITIAL_YAW_ACCELERATION_STD,
    ):
        """
        Args:
            horizon: number of reference steps ``N ≥ 1``.
            reference_dt: reference step ``δt`` in seconds (the MPC step).
            period: filter and update period in seconds (the control period).
            jerk_psd: process noise, spectral density of the operator's jerk, m²/s⁵.
            measurement_std: measurement noise per axis, m.
            initial_velocity_std: prior velocity std at initialisation, m/s.
            initial_acceleration_std: prior acceleration std at initialisation, m/s².
            reference_model: how the horizon is propagated (see ``reference.ReferenceModel``).
            lost_time_constant: while measurements are lost (not finite), the estimated velocity
                and acceleration decay to zero with this time constant (s), so the reference
                comes to rest where the operator was last seen and the robot holds there.
            yaw: yaw mode (see above): the yaw ports and the yaw filter.
            yaw_jerk_psd: spectral density of the operator's yaw jerk, rad²/s⁵.
            yaw_measurement_std: noise of the measured yaw, rad.
            initial_yaw_rate_std: prior yaw-rate std at initialisation, rad/s.
            initial_yaw_acceleration_std: prior yaw-acceleration std at initialisation, rad/s².
        """
        super().__init__()
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"KalmanEstimator: horizon must be an integer >= 1, got {horizon}")
        if not reference_dt > 0.0:
            raise ValueError(f"KalmanEstimator: reference_dt must be positive, got {reference_dt}")
        if reference_model not in REFERENCE_MODELS:
            raise ValueError(
                f"KalmanEstimator: unknown reference_model {reference_model!r}; "
                f"use one of {REFERENCE_MODELS}"
            )
        self._horizon = int(horizon)
        self._reference_dt = float(reference_dt)
        self._period = float(period)
        self._model = reference_model
        # filterpy's filter is working memory (x and P are loaded from the state at each update):
        # one per context (systems/scratch).
        self._filters = declare_scratch(
            self,
            lambda: make_operator_filter(
                self._period, jerk_psd=jerk_psd, measurement_std=measurement_std
            ),
            "filterpy's filter",
        )
        self._initial_covariance = initial_covariance(
            measurement_std, initial_velocity_std, initial_acceleration_std
        ).ravel()
        self._lost_decay = float(np.exp(-self._period / lost_time_constant))
        self._state_index = self.DeclareDiscreteState(_STATE_SIZE)
        self._lost_index = self.DeclareDiscreteState(2)  # [lost now, updates with no measurement]
        self._steady_index = self.DeclareDiscreteState(1 + 2 * _GAIN_SIZE)  # [steady, K, K]
        # The horizon reference of the estimate, kept beside it (propagated once per update, and
        # output by Drake from the state, with no Python call per evaluation).
        # The propagation is linear in the estimate: [x_ref; u_ref] = M x, one product per update.
        self._reference_map = np.column_stack(
            [np.concatenate([r.ravel() for r in self._propagate(e)]) for e in np.eye(STATE_SIZE)]
        )
        self._x_ref_size = (self._horizon + 1) * 3
        x_ref, u_ref = self._propagate(np.zeros(STATE_SIZE))
        self._x_ref_index = self.DeclareDiscreteState(x_ref.ravel())
        self._u_ref_index = self.DeclareDiscreteState(u_ref.ravel())
        self._measurement = self.DeclareVectorInputPort(name="operator_position", size=3)
        # Offset 0 like every other periodic event of the diagram, so that the simulator takes
        # one step per period: Drake computes event times as offset + k·period, and an offset of
        # one period lands an ulp away from k·period now and then (an extra step each time). The
        # update at t = 0 does nothing (see _update), so the first filter step is at t = period.
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update
        )
        self.DeclareInitializationDiscreteUpdateEvent(update=self._initialize)
        self.DeclareStateOutputPort("reference_positions", self._x_ref_index)
        self.DeclareStateOutputPort("reference_velocities", self._u_ref_index)
        self.DeclareStateOutputPort("lost_measurements", self._lost_index)
        self.DeclareVectorOutputPort(
            name="operator_state",
            size=STATE_SIZE,
            calc=self._calc_operator_state,
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index)},
        )
        self._yaw = bool(yaw)
        if self._yaw:
            self._declare_yaw(
                yaw_jerk_psd,
                yaw_measurement_std,
                initial_yaw_rate_std,
                initial_yaw_acceleration_std,
            )
        # Declared last, so that the other groups keep their numbers: [valid, P, K] before.
        self._history_index = self.DeclareDiscreteState(_HISTORY_SIZE)

    def _declare_yaw(
        self, jerk_psd: float, measurement_std: float, rate_std: float, acceleration_std: float
    ) -> None:
        """The yaw mode's filter, state, ports (class docstring)."""

        def make_filter():
            kf = make_yaw_filter(self._period, jerk_psd=jerk_psd, measurement_std=measurement_std)
            kf.inv = _inverse_1x1
            return kf

        self._yaw_filters = declare_scratch(self, make_filter, "filterpy's yaw filter")
        self._initial_yaw_covariance = initial_yaw_covariance(
            measurement_std, rate_std, acceleration_std
        ).ravel()
        N = self._horizon
        self._yaw_reference_map = np.column_stack(
            [
                np.concatenate(self._propagate_yaw(e))
                for e in np.eye(YAW_STATE_SIZE)  # linear in [ψ, ω, α]
            ]
        )
        self._yaw_state_index = self.DeclareDiscreteState(_YAW_STATE_SIZE)
        self._yaw_steady_index = self.DeclareDiscreteState(1 + YAW_STATE_SIZE)
        self._yaw_ref_index = self.DeclareDiscreteState(N + 1)
        self._yaw_rate_ref_index = self.DeclareDiscreteState(N)
        self._operator_yaw = self.DeclareVectorInputPort(name="operator_yaw", size=1)
        self._tool_yaw = self.DeclareVectorInputPort(name="tool_yaw", size=1)
        self.DeclareStateOutputPort("reference_yaws", self._yaw_ref_index)
        self.DeclareStateOutputPort("reference_yaw_rates", self._yaw_rate_ref_index)

    @property
    def yaw(self) -> bool:
        """Whether the estimator is in yaw mode."""
        return self._yaw

    @property
    def horizon(self) -> int:
        return self._horizon

    @property
    def period(self) -> float:
        return self._period

    # --- events -----------------------------------------------------------------------------

    def _initialize(self, context: Context, discrete_state: DiscreteValues) -> None:
        measurement = self._measurement.Eval(context)
        if np.all(np.isfinite(measurement)):
            self._reset(discrete_state, measurement)
        if self._yaw:
            self._update_yaw(context, discrete_state, initialization=True)

    def _reset(self, discrete_state: DiscreteValues, measurement: np.ndarray) -> None:
        out = discrete_state.get_mutable_value(self._state_index)
        out[_FLAG] = 1.0
        out[_X] = 0.0
        out[1:4] = measurement
        out[_P] = self._initial_covariance
        discrete_state.get_mutable_value(self._steady_index)[0] = 0.0
        discrete_state.get_mutable_value(self._history_index)[0] = 0.0
        self._store_reference(discrete_state, out[_X])

    def _propagate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return propagate_reference(
            x[0:3], x[3:6], x[6:9], self._horizon, self._reference_dt, model=self._model
        )

    def _store_reference(self, discrete_state: DiscreteValues, x: np.ndarray) -> None:
        """``propagate_reference`` of ``x`` (to rounding), as the product ``M x``."""
        reference = self._reference_map @ x
        discrete_state.set_value(self._x_ref_index, reference[: self._x_ref_size])
        discrete_state.set_value(self._u_ref_index, reference[self._x_ref_size :])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        if context.get_time() < 0.5 * self._period:  # the event at t = 0: no filter step yet
            return
        self._update_position(context, discrete_state)
        if self._yaw:
            self._update_yaw(context, discrete_state)

    def _update_position(self, context: Context, discrete_state: DiscreteValues) -> None:
        state = context.get_discrete_state(self._state_index).get_value()  # (91,) read-only view
        measurement = self._measurement.Eval(context)
        finite = all(map(math.isfinite, measurement.tolist()))  # cheaper than numpy for 3
        if state[_FLAG] == 0.0:
            if finite:
                self._reset(discrete_state, measurement)
            return
        kf = self._filters.Eval(context)
        kf.x = state[_X]  # filterpy replaces (never mutates) x and P, so views are safe
        steady = context.get_discrete_state(self._steady_index).get_value()
        if finite and steady[0]:  # P converged: the final gains in turn, no covariance algebra
            kf.K = steady[_GAIN].reshape(STATE_SIZE, 3)
            kf.predict_steadystate()
            kf.update_steadystate(measurement)
            discrete_state.get_mutable_value(self._state_index)[_X] = kf.x
            gains = discrete_state.get_mutable_value(self._steady_index)
            gains[_GAIN], gains[_GAIN_AFTER] = steady[_GAIN_AFTER], steady[_GAIN]
            self._store_reference(discrete_state, kf.x)
            return
        P = state[_P]
        kf.P = P.reshape(STATE_SIZE, STATE_SIZE)
        kf.predict()
        lost = discrete_state.get_mutable_value(self._lost_index)
        if finite:
            kf.update(measurement, H=kf.H)  # passing H skips filterpy's reshape of z
            x = kf.x
            if lost[0]:
                LOG.warning("t = %.2f s: operator measurements back", context.get_time())
                lost[0] = 0.0
            P_new, K_new = kf.P.ravel(), kf.K.ravel()
            history = context.get_discrete_state(self._history_index).get_value()
            if np.array_equal(P_new, P):  # at the fixed point: K is final
                out = discrete_state.get_mutable_value(self._steady_index)
                out[0] = 1.0
                out[_GAIN] = out[_GAIN_AFTER] = K_new
            elif history[0] and np.array_equal(P_new, history[_HISTORY_P]):
                # A rounding cycle of two: the next update would start from the P the last one
                # started from, so compute its gain again, and the one after that this one's.
                out = discrete_state.get_mutable_value(self._steady_index)
                out[0] = 1.0
                out[_GAIN] = history[_HISTORY_K]
                out[_GAIN_AFTER] = K_new
            remembered = discrete_state.get_mutable_value(self._history_index)
            remembered[0] = 1.0
            remembered[_HISTORY_P] = P
            remembered[_HISTORY_K] = K_new
        else:  # tracking lost: predict only, with velocity and acceleration decaying to rest
            discrete_state.get_mutable_value(self._steady_index)[0] = 0.0
            discrete_state.get_mutable_value(self._history_index)[0] = 0.0
            x = kf.x.copy()
            x[3:] *= self._lost_decay
            if not lost[0]:
                LOG.warning(
                    "t = %.2f s: operator measurement not finite; holding", context.get_time()
                )
                lost[0] = 1.0
            lost[1] += 1.0
        out = discrete_state.get_mutable_value(self._state_index)  # (91,) pre-filled with state
        out[_X] = x
        out[_P] = kf.P.ravel()
        self._store_reference(discrete_state, x)

    # --- yaw mode ---------------------------------------------------------------------------

    def _propagate_yaw(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return propagate_yaw_reference(
            x[0], x[1], x[2], self._horizon, self._reference_dt, model=self._model
        )

    def _store_yaw_reference(self, discrete_state: DiscreteValues, x: np.ndarray) -> None:
        """``propagate_yaw_reference`` of ``x`` (to rounding), as the product ``M_ψ x``."""
        reference = self._yaw_reference_map @ x
        discrete_state.set_value(self._yaw_ref_index, reference[: self._horizon + 1])
        discrete_state.set_value(self._yaw_rate_ref_index, reference[self._horizon + 1 :])

    def _update_yaw(
        self, context: Context, discrete_state: DiscreteValues, *, initialization: bool = False
    ) -> None:
        """One step of the yaw filter (class docstring); at initialization only a reset."""
        state = context.get_discrete_state(self._yaw_state_index).get_value()
        z = float(self._operator_yaw.Eval(context)[0])
        finite = math.isfinite(z)
        out = discrete_state.get_mutable_value(self._yaw_state_index)  # pre-filled with state
        if state[0] == 0.0:  # no yaw input yet: the robot's yaw, at rest
            if finite:
                out[0] = 1.0
                out[_YAW_X] = [z, 0.0, 0.0]
                out[_YAW_P] = self._initial_yaw_covariance
                out[_YAW_LAST] = z
                discrete_state.get_mutable_value(self._yaw_steady_index)[0] = 0.0
                self._store_yaw_reference(discrete_state, out[_YAW_X])
            elif self._tool_yaw.HasValue(context):
                psi = float(self._tool_yaw.Eval(context)[0])
                discrete_state.set_value(self._yaw_ref_index, np.full(self._horizon + 1, psi))
                discrete_state.set_value(self._yaw_rate_ref_index, np.zeros(self._horizon))
            return
        if initialization:
            return
        kf = self._yaw_filters.Eval(context)
        kf.x = state[_YAW_X]
        steady = context.get_discrete_state(self._yaw_steady_index).get_value()
        if finite:
            unwrapped = z + TWO_PI * unwrap_turns(z, state[_YAW_LAST])
            out[_YAW_LAST] = unwrapped
            measurement = np.array([unwrapped])
        if finite and steady[0]:  # P converged: the constant gain, no covariance algebra
            kf.K = steady[_YAW_GAIN].reshape(YAW_STATE_SIZE, 1)
            kf.predict_steadystate()
            kf.update_steadystate(measurement)
            out[_YAW_X] = kf.x
            self._store_yaw_reference(discrete_state, kf.x)
            return
        P = state[_YAW_P]
        kf.P = P.reshape(YAW_STATE_SIZE, YAW_STATE_SIZE)
        kf.predict()
        if finite:
            kf.update(measurement, H=kf.H)
            x = kf.x
            if state[_YAW_LOST]:
                LOG.warning("t = %.2f s: operator yaw back", context.get_time())
                out[_YAW_LOST] = 0.0
            P_new = kf.P.ravel()
            if np.array_equal(P_new, P):  # at the fixed point: K is final
                gain = discrete_state.get_mutable_value(self._yaw_steady_index)
                gain[0] = 1.0
                gain[_YAW_GAIN] = kf.K.ravel()
        else:  # yaw lost after it was seen: predict only, rate and acceleration decaying
            discrete_state.get_mutable_value(self._yaw_steady_index)[0] = 0.0
            x = kf.x.copy()
            x[1:] *= self._lost_decay
            if not state[_YAW_LOST]:
                LOG.warning("t = %.2f s: operator yaw not finite; holding", context.get_time())
                out[_YAW_LOST] = 1.0
            out[_YAW_LOST_COUNT] += 1.0
        out[_YAW_X] = x
        out[_YAW_P] = kf.P.ravel()
        self._store_yaw_reference(discrete_state, x)

    # --- outputs ----------------------------------------------------------------------------

    def _calc_operator_state(self, context: Context, output: BasicVector) -> None:
        output.set_value(context.get_discrete_state(self._state_index).get_value()[_X])


def _inverse_1x1(S: np.ndarray) -> np.ndarray:
    """Inverse of the yaw filter's (1, 1) innovation covariance."""
    return np.array([[1.0 / S[0, 0]]])
