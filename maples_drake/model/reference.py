"""The operator reference ``(x_d, u_d)`` (docs/solver.md, 'The operator reference'), as pure math.

Notation, fixed once for this module:

- The operator's state is ``s = [p, v, a] ∈ R⁹``: position (m), velocity (m/s) and acceleration
  (m/s²) in the world frame W, stacked axis-major within each block (``[p_x, p_y, p_z, v_x, …]``).
- The filter is a constant-acceleration Kalman filter, three independent axes with the same model:
  ``s_{k+1} = F s_k + w_k`` with ``F = [[I, Δt I, ½Δt² I], [0, I, Δt I], [0, 0, I]]`` and
  ``w_k`` the discretised continuous white-noise jerk of spectral density ``q`` (m²/s⁵), and the
  measurement ``z_k = p_k + n_k``, ``n_k ~ N(0, σ² I)``. ``Δt`` is the filter (control) period.
- The reference over a horizon of ``N`` steps of ``δt`` starts at the estimate
  ``x_{d,0}, v_{d,0}, a_{d,0} = p, v, a`` and propagates
  ``x_{d,i+1} = x_{d,i} + v_{d,i} δt + ½ a_{d,i} δt²``, ``v_{d,i+1} = v_{d,i} + a_{d,i} δt``,
  ``u_{d,i} = v_{d,i}``.

- In yaw mode (:mod:`maples_drake.base.yaw`) the operator's yaw ψ (rad, unwrapped: continuous across
  ±π) has the same model on one more, independent axis, ``s_ψ = [ψ, ω, α]`` (rad, rad/s, rad/s²)
  with its own jerk density ``q_ψ`` (rad²/s⁵) and measurement noise ``σ_ψ`` (rad), and the same
  propagation: ``ψ_{d,i+1} = ψ_{d,i} + ω_{d,i} δt + ½ α_{d,0} δt²``, ``ω_{d,i+1} = ω_{d,i} +
  α_{d,0} δt``; its filter is a separate filterpy filter (:func:`make_yaw_filter`), so the
  position filter is the same with or without yaw.

The Kalman filter itself is filterpy's :class:`~filterpy.kalman.KalmanFilter`; this module builds
it. Nothing here imports Drake.
"""

from __future__ import annotations

import functools
from typing import Literal, get_args

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

#: How the horizon is propagated from the estimate (docs/solver.md, 'The operator reference'):
#: ``"constant_acceleration"`` is the default model; ``"constant_velocity"`` holds ``a`` at
#: zero; ``"constant_position"`` holds ``x_{d,i} = p`` and ``u_{d,i} = 0`` (an operator at rest).
ReferenceModel = Literal["constant_acceleration", "constant_velocity", "constant_position"]
REFERENCE_MODELS: tuple[str, ...] = get_args(ReferenceModel)

#: Default spectral density of the operator's jerk, m²/s⁵. Tuned on synthetic reaches (0.25 m/s
#: mean speed, 1 mm tremor, 50 Hz), a compromise: noiseless, q = 10 tracks within ~0.1 mm rms where
#: q = 1 lags 0.4 mm; with 1 mm measurement noise on top, q = 10 predicts 0.2 s ahead within ~30 mm
#: rms where q = 50 and 200 give ~42 and ~62 mm.
DEFAULT_JERK_PSD = 10.0
#: Default standard deviation of the position measurement noise, m (VR tracker plus tremor).
DEFAULT_MEASUREMENT_STD = 0.001
#: Default prior standard deviations of velocity (m/s) and acceleration (m/s²) at initialisation.
DEFAULT_INITIAL_VELOCITY_STD = 0.5
DEFAULT_INITIAL_ACCELERATION_STD = 5.0

STATE_SIZE = 9
MEASUREMENT_SIZE = 3
YAW_STATE_SIZE = 3
"""``[ψ, ω, α]`` of the yaw filter."""

#: Default prior standard deviations of the yaw rate (rad/s) and yaw acceleration (rad/s²) at
#: initialisation (a hand turns up to ~3 rad/s).
DEFAULT_INITIAL_YAW_RATE_STD = 1.0
DEFAULT_INITIAL_YAW_ACCELERATION_STD = 10.0


def transition_matrix(dt: float) -> np.ndarray:
    """(9, 9) constant-acceleration transition ``F`` over ``dt`` seconds."""
    per_axis = np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    return np.kron(per_axis, np.eye(3))


def measurement_matrix() -> np.ndarray:
    """(3, 9) ``H = [I 0 0]``: the measurement is the position."""
    return np.hstack([np.eye(3), np.zeros((3, 6))])


def process_noise(dt: float, jerk_psd: float) -> np.ndarray:
    """(9, 9) process noise of white jerk with spectral density ``jerk_psd`` (m²/s⁵) over ``dt``.

    ``Q = q ∫₀^Δt e^{Aτ} G Gᵀ e^{Aᵀτ} dτ`` per axis, i.e. ``q [[Δt⁵/20, Δt⁴/8, Δt³/6],
    [Δt⁴/8, Δt³/3, Δt²/2], [Δt³/6, Δt²/2, Δt]]`` (filterpy's ``Q_continuous_white_noise``).
    """
    return Q_continuous_white_noise(
        dim=3, dt=dt, spectral_density=jerk_psd, block_size=3, order_by_dim=False
    )


def initial_covariance(
    measurement_std: float = DEFAULT_MEASUREMENT_STD,
    initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
    initial_acceleration_std: float = DEFAULT_INITIAL_ACCELERATION_STD,
) -> np.ndarray:
    """(9, 9) diagonal covariance after initialising from one measurement (position = it)."""
    stds = np.repeat([measurement_std, initial_velocity_std, initial_acceleration_std], 3)
    return np.diag(stds**2)


def make_operator_filter(
    dt: float,
    *,
    jerk_psd: float = DEFAULT_JERK_PSD,
    measurement_std: float = DEFAULT_MEASUREMENT_STD,
) -> KalmanFilter:
    """filterpy's ``KalmanFilter`` for the operator model (9 states, 3 measurements).

    Args:
        dt: filter period ``Δt`` in seconds (one predict+update per measurement).
        jerk_psd: process noise, spectral density of the jerk ``q`` in m²/s⁵.
        measurement_std: measurement noise ``σ`` in metres (per axis).

    Returns:
        A filter with ``F``, ``H``, ``Q`` and ``R`` set; its ``x`` (9,) and ``P`` (9, 9) are the
        caller's to load (see :func:`initial_state`).
    """
    if not dt > 0.0:
        raise ValueError(f"make_operator_filter: dt must be positive, got {dt}")
    if not jerk_psd >= 0.0 or not measurement_std > 0.0:
        raise ValueError(
            "make_operator_filter: need jerk_psd >= 0 and measurement_std > 0, got "
            f"{jerk_psd} and {measurement_std}"
        )
    kf = KalmanFilter(dim_x=STATE_SIZE, dim_z=MEASUREMENT_SIZE)
    kf.F = transition_matrix(dt)
    kf.H = measurement_matrix()
    kf.Q = process_noise(dt, jerk_psd)
    kf.R = np.eye(MEASUREMENT_SIZE) * measurement_std**2
    kf.x = np.zeros(STATE_SIZE)
    kf.inv = inverse_3x3  # S = H P Hᵀ + R is 3×3 and SPD (R ≻ 0); 2× faster than np.linalg.inv
    return kf


def inverse_3x3(S: np.ndarray) -> np.ndarray:
    """Inverse of an invertible (3, 3) matrix by its adjugate (the filter's innovation inverse)."""
    (a, b, c), (d, e, f), (g, h, i) = S.tolist()
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    r = 1.0 / (a * A + b * B + c * C)
    return np.array(
        [
            [A * r, (c * h - b * i) * r, (b * f - c * e) * r],
            [B * r, (a * i - c * g) * r, (c * d - a * f) * r],
            [C * r, (b * g - a * h) * r, (a * e - b * d) * r],
        ]
    )


def axis_transition_matrix(dt: float) -> np.ndarray:
    """(3, 3) constant-acceleration transition of one axis over ``dt`` seconds."""
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def make_yaw_filter(dt: float, *, jerk_psd: float, measurement_std: float) -> KalmanFilter:
    """filterpy's ``KalmanFilter`` for the operator's unwrapped yaw (3 states, 1 measurement):
    the constant-acceleration model of one axis.

    Args:
        dt: filter period ``Δt`` in seconds.
        jerk_psd: spectral density of the yaw jerk ``q_ψ`` in rad²/s⁵.
        measurement_std: measurement noise ``σ_ψ`` in radians.
    """
    if not dt > 0.0:
        raise ValueError(f"make_yaw_filter: dt must be positive, got {dt}")
    if not jerk_psd >= 0.0 or not measurement_std > 0.0:
        raise ValueError(
            "make_yaw_filter: need jerk_psd >= 0 and measurement_std > 0, got "
            f"{jerk_psd} and {measurement_std}"
        )
    kf = KalmanFilter(dim_x=YAW_STATE_SIZE, dim_z=1)
    kf.F = axis_transition_matrix(dt)
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_continuous_white_noise(dim=3, dt=dt, spectral_density=jerk_psd)
    kf.R = np.array([[measurement_std**2]])
    kf.x = np.zeros(YAW_STATE_SIZE)
    return kf


def initial_yaw_covariance(
    measurement_std: float,
    initial_rate_std: float = DEFAULT_INITIAL_YAW_RATE_STD,
    initial_acceleration_std: float = DEFAULT_INITIAL_YAW_ACCELERATION_STD,
) -> np.ndarray:
    """(3, 3) diagonal covariance of the yaw filter after initialising from one measurement."""
    return np.diag(np.array([measurement_std, initial_rate_std, initial_acceleration_std]) ** 2)


def propagate_yaw_reference(
    yaw: float,
    rate: float,
    acceleration: float,
    horizon: int,
    dt: float,
    *,
    model: ReferenceModel = "constant_acceleration",
) -> tuple[np.ndarray, np.ndarray]:
    """The yaw reference over the horizon from the estimate ``ψ, ω, α`` (module docstring).

    Returns:
        psi_ref (N+1,) yaws ``ψ_{d,i}`` (rad) and omega_ref (N,) rates ``ω_{d,i}`` (rad/s).
    """
    if model == "constant_position":
        return np.full(horizon + 1, float(yaw)), np.zeros(horizon)
    if model == "constant_velocity":
        acceleration = 0.0
    elif model != "constant_acceleration":
        raise ValueError(
            f"propagate_yaw_reference: unknown model {model!r}; use one of {REFERENCE_MODELS}"
        )
    rates = rate + np.arange(horizon) * dt * acceleration  # ω_{d,i}
    steps = rates * dt + 0.5 * dt * dt * acceleration
    return float(yaw) + np.concatenate([[0.0], np.cumsum(steps)]), rates


def initial_state(position: np.ndarray) -> np.ndarray:
    """(9,) state at rest at ``position`` (3,): ``[p, 0, 0]``."""
    state = np.zeros(STATE_SIZE)
    state[:3] = position
    return state


def filter_positions(
    positions: np.ndarray,
    dt: float,
    *,
    jerk_psd: float = DEFAULT_JERK_PSD,
    measurement_std: float = DEFAULT_MEASUREMENT_STD,
    initial_velocity_std: float = DEFAULT_INITIAL_VELOCITY_STD,
    initial_acceleration_std: float = DEFAULT_INITIAL_ACCELERATION_STD,
) -> np.ndarray:
    """Run the operator filter along measurements taken every ``dt`` seconds.

    The first measurement initialises the state at rest there (covariance from
    :func:`initial_covariance`); every later one is a predict and an update, as in the
    ``KalmanEstimator`` system. A non-finite measurement row is skipped (predict only).

    Args:
        positions: (T, 3) measured positions, m.

    Returns:
        (T, 9) posterior states ``[p, v, a]`` after each measurement.
    """
    positions = np.asarray(positions, dtype=float)
    kf = make_operator_filter(dt, jerk_psd=jerk_psd, measurement_std=measurement_std)
    kf.x = initial_state(positions[0])
    kf.P = initial_covariance(measurement_std, initial_velocity_std, initial_acceleration_std)
    states = np.empty((len(positions), STATE_SIZE))
    states[0] = kf.x
    H = kf.H
    for k in range(1, len(positions)):
        kf.predict()
        if np.all(np.isfinite(positions[k])):
            kf.update(positions[k], H=H)  # passing H skips filterpy's reshape of z
        states[k] = kf.x
    return states


def propagate_reference(
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    horizon: int,
    dt: float,
    *,
    model: ReferenceModel = "constant_acceleration",
) -> tuple[np.ndarray, np.ndarray]:
    """The horizon reference (docs/solver.md, 'The operator reference') from the estimate ``p, v, a``.

    Args:
        p: (3,) position ``x_{d,0}``, m.
        v: (3,) velocity ``v_{d,0}``, m/s.
        a: (3,) acceleration ``a_{d,0}``, m/s².
        horizon: number of steps ``N ≥ 1``.
        dt: reference step ``δt`` in seconds.
        model: see :data:`ReferenceModel`.

    Returns:
        x_ref (N+1, 3) positions ``x_{d,i}`` and u_ref (N, 3) velocities ``u_{d,i} = v_{d,i}``.
    """
    p, v, a = np.asarray(p, dtype=float), np.asarray(v, dtype=float), np.asarray(a, dtype=float)
    if model == "constant_position":
        return np.broadcast_to(p, (horizon + 1, 3)).copy(), np.zeros((horizon, 3))
    if model == "constant_velocity":
        a = np.zeros(3)
    elif model != "constant_acceleration":
        raise ValueError(
            f"propagate_reference: unknown model {model!r}; use one of {REFERENCE_MODELS}"
        )
    velocities = _step_times(horizon, dt) * a  # (N, 3) i δt a_{d,0}
    velocities += v  # v_{d,i} = v_{d,i-1} + a δt, summed: v_{d,0} + i δt a
    x_ref = np.empty((horizon + 1, 3))
    x_ref[0] = p
    steps = x_ref[1:]
    np.multiply(velocities, dt, out=steps)
    steps += (0.5 * dt * dt) * a  # rows 1..N: the steps v_{d,i} δt + ½ a δt²
    np.add.accumulate(x_ref, axis=0, out=x_ref)  # x_{d,i+1} = x_{d,i} + step i
    return x_ref, velocities


@functools.lru_cache(maxsize=16)
def _step_times(horizon: int, dt: float) -> np.ndarray:
    """(N, 1) read-only column ``i δt``, i = 0..N−1 (the same products as ``arange(N) * dt``)."""
    times = (np.arange(horizon) * dt)[:, None]
    times.setflags(write=False)
    return times
