"""KalmanEstimator: the Drake system (docs/solver.md, 'The operator reference'), against closed
forms and a least-squares fit; in yaw mode, against a plain filterpy filter on the unwrapped yaw
(bit for bit), numpy's unwrap across ±π, and the position part of the position-only estimator."""

import math

import numpy as np
import pytest
import scipy.linalg
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from pydrake.systems.analysis import Simulator

from maples_drake.model.reference import propagate_reference, propagate_yaw_reference
from maples_drake.systems.kalman_estimator import KalmanEstimator

PERIOD = 0.02
N, DT_REF = 20, 0.05
P0 = np.array([0.45, -0.25, 0.30])
V0 = np.array([0.20, 0.35, -0.15])
A0 = np.array([-0.60, 0.40, 0.90])
STEADY_GROUP = 2  # discrete state group [steady flag, gain]


def quadratic(t):
    """(K, 3) operator positions of constant-acceleration motion, and (K, 3) velocities."""
    t = np.atleast_1d(np.asarray(t, dtype=float))[:, None]
    return P0 + V0 * t + 0.5 * A0 * t**2, V0 + A0 * t


def step(dut, context, measurement):
    """Advance one control period: the periodic update reads ``measurement`` at the new time."""
    context.SetTime(context.get_time() + PERIOD)
    dut.get_input_port().FixValue(context, measurement)
    update = dut.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(update)


@pytest.mark.parametrize("yaw", [False, True])
def test_ports(yaw):
    dut = yaw_estimator(horizon=N) if yaw else KalmanEstimator(horizon=N, reference_dt=DT_REF)
    inputs = {
        dut.get_input_port(i).get_name(): dut.get_input_port(i).size()
        for i in range(dut.num_input_ports())
    }
    assert inputs == {"operator_position": 3} | ({"operator_yaw": 1, "tool_yaw": 1} if yaw else {})
    sizes = {
        dut.get_output_port(k).get_name(): dut.get_output_port(k).size()
        for k in range(dut.num_output_ports())
    }
    assert sizes == {
        "reference_positions": (N + 1) * 3,
        "reference_velocities": N * 3,
        "operator_state": 9,
        "lost_measurements": 2,
    } | ({"reference_yaws": N + 1, "reference_yaw_rates": N} if yaw else {})
    for i in range(dut.num_input_ports()):
        for k in range(dut.num_output_ports()):
            assert not dut.HasDirectFeedthrough(i, k)  # outputs come from the discrete state
    attribute = dut.GetUniquePeriodicDiscreteUpdateAttribute()
    # Offset 0, as the diagram's other periodic events: one simulator step per period.
    assert attribute.period_sec() == PERIOD and attribute.offset_sec() == 0.0


def test_update_at_time_zero_does_nothing_and_the_first_filter_step_is_one_period_later():
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.get_input_port().FixValue(context, P0)
    simulator.Initialize()
    initialised = context.get_discrete_state(0).CopyToVector()
    update = dut.EvalUniquePeriodicDiscreteUpdate(context)  # the event at t = 0
    np.testing.assert_array_equal(update.get_vector(0).CopyToVector(), initialised)
    dut.get_input_port().FixValue(context, P0 + 0.01)
    simulator.AdvanceTo(1.5 * PERIOD)  # handles the events at 0 and at PERIOD
    assert not np.array_equal(context.get_discrete_state(0).CopyToVector(), initialised)


def test_noiseless_quadratic_motion_predicts_the_horizon_exactly():
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF, period=PERIOD)
    context = dut.CreateDefaultContext()
    for k in range(200):  # 4 s; the first update initialises the filter at rest
        step(dut, context, quadratic((k + 1) * PERIOD)[0][0])
    t_now = context.get_time()
    future, velocity = quadratic(t_now + np.arange(N + 1) * DT_REF)
    x_ref = dut.GetOutputPort("reference_positions").Eval(context).reshape(N + 1, 3)
    u_ref = dut.GetOutputPort("reference_velocities").Eval(context).reshape(N, 3)
    np.testing.assert_allclose(x_ref, future, rtol=0, atol=1e-9)
    np.testing.assert_allclose(u_ref, velocity[:N], rtol=0, atol=1e-9)
    state = dut.GetOutputPort("operator_state").Eval(context)
    np.testing.assert_allclose(state, np.concatenate([future[0], velocity[0], A0]), atol=1e-9)


def steady_state_error_std(period, jerk_psd, measurement_std):
    """Per-axis std of the steady-state filter's error on motion with zero jerk, (3,) for p, v, a.

    Independent of the code: the optimal gain from the discrete Riccati equation of the per-axis
    model, then the error covariance it really has when the true jerk is zero,
    ``Σ = (I − KH)F Σ ((I − KH)F)ᵀ + K R Kᵀ``.
    """
    h = period
    F = np.array([[1.0, h, h * h / 2], [0.0, 1.0, h], [0.0, 0.0, 1.0]])
    Q = jerk_psd * np.array(
        [[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2], [h**3 / 6, h**2 / 2, h]]
    )
    H = np.array([[1.0, 0.0, 0.0]])
    R = np.array([[measurement_std**2]])
    prior = scipy.linalg.solve_discrete_are(F.T, H.T, Q, R)
    K = prior @ H.T @ np.linalg.inv(H @ prior @ H.T + R)
    closed_loop = (np.eye(3) - K @ H) @ F
    sigma = scipy.linalg.solve_discrete_lyapunov(closed_loop, K @ R @ K.T)
    return np.sqrt(np.diag(sigma))


def test_noisy_motion_agrees_with_a_least_squares_fit():
    """Estimate vs an independent quadratic least-squares fit of the last second of samples.

    Both are unbiased estimates of the true quadratic from the same noisy samples, so their
    difference has a std of at most σ_KF + σ_LS (errors positively correlated or not); we allow
    five times that, per component, with σ_KF from the steady-state filter above and
    σ_LS = σ √diag((XᵀX)⁻¹) from the fit's design matrix X. A smooth filter (q = 0.1 m²/s⁵,
    memory ~1 s, like the fit's window) keeps the bound tight: 5 mm, 0.05 m/s, 0.27 m/s².
    (Over 300 seeds the filter's empirical error std matched σ_KF within 5 %.)
    """
    noise_std, jerk_psd = 0.001, 0.1
    dut = KalmanEstimator(
        horizon=N, reference_dt=DT_REF, jerk_psd=jerk_psd, measurement_std=noise_std
    )
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(7)
    steps = 200  # 4 s: converged
    times = np.arange(1, steps + 1) * PERIOD
    truth, _ = quadratic(times)
    measured = truth + noise_std * rng.standard_normal(truth.shape)
    for z in measured:
        step(dut, context, z)
    estimate = dut.GetOutputPort("operator_state").Eval(context).reshape(3, 3)  # rows p, v, a

    window = 50  # the last second
    tau = times[-window:] - times[-1]
    X = np.column_stack([np.ones(window), tau, 0.5 * tau**2])  # [p, v, a] at the last sample
    coefficients, *_ = np.linalg.lstsq(X, measured[-window:], rcond=None)  # (3, 3) rows p, v, a
    sigma_ls = noise_std * np.sqrt(np.diag(np.linalg.inv(X.T @ X)))
    sigma_kf = steady_state_error_std(PERIOD, jerk_psd, noise_std)
    tolerance = 5.0 * (sigma_kf + sigma_ls)[:, None]  # (3, 1): p, v, a
    assert np.all(np.abs(estimate - coefficients) <= tolerance), (estimate, coefficients, tolerance)
    # And the fit itself is near the truth, so the agreement is not a shared mistake.
    exact = np.stack([truth[-1], V0 + A0 * times[-1], A0])
    assert np.all(np.abs(coefficients - exact) <= 5.0 * sigma_ls[:, None])


def test_lost_measurement_predicts_with_decaying_velocity():
    """A lost (NaN) measurement: the constant-acceleration prediction, then v and a scaled by
    exp(−period/τ) so that the reference comes to rest."""
    tau = 0.05
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF, lost_time_constant=tau)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(1)
    for _ in range(30):
        step(dut, context, P0 + 0.01 * rng.standard_normal(3))
    p, v, a = dut.GetOutputPort("operator_state").Eval(context).reshape(3, 3).copy()
    step(dut, context, np.full(3, np.nan))
    decay = np.exp(-PERIOD / tau)
    expected = np.concatenate(
        [p + v * PERIOD + 0.5 * a * PERIOD**2, decay * (v + a * PERIOD), decay * a]
    )
    np.testing.assert_allclose(
        dut.GetOutputPort("operator_state").Eval(context), expected, rtol=0, atol=1e-15
    )
    np.testing.assert_array_equal(dut.GetOutputPort("lost_measurements").Eval(context), [1, 1])


def test_a_long_dropout_brings_the_reference_to_rest_and_it_recovers():
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF)
    context = dut.CreateDefaultContext()
    for k in range(40):  # moving at 0.2 m/s along x
        step(dut, context, P0 + np.array([0.2 * PERIOD * k, 0.0, 0.0]))
    last_seen = P0 + np.array([0.2 * PERIOD * 39, 0.0, 0.0])
    for _ in range(50):  # one second without measurements
        step(dut, context, np.full(3, np.nan))
    p, v, a = dut.GetOutputPort("operator_state").Eval(context).reshape(3, 3)
    assert np.linalg.norm(v) < 1e-6 and np.linalg.norm(a) < 1e-6
    assert np.linalg.norm(p - last_seen) < 0.02  # stops within the distance of a short glide
    u_ref = dut.GetOutputPort("reference_velocities").Eval(context)
    assert np.abs(u_ref).max() < 1e-6
    np.testing.assert_array_equal(dut.GetOutputPort("lost_measurements").Eval(context), [1, 50])
    step(dut, context, last_seen)  # measurements return
    assert dut.GetOutputPort("lost_measurements").Eval(context)[0] == 0.0


@pytest.mark.parametrize("model", ["constant_acceleration", "constant_velocity"])
def test_reference_outputs_are_the_propagated_estimate_after_every_update(model):
    """The reference is kept in the state; it is propagate_reference of the estimate (computed as
    one linear map, so to rounding)."""
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF, reference_model=model)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(5)
    for k in range(30):
        lost = k == 12
        step(dut, context, np.full(3, np.nan) if lost else P0 + 0.01 * rng.standard_normal(3))
        x = dut.GetOutputPort("operator_state").Eval(context)
        x_ref, u_ref = propagate_reference(x[:3], x[3:6], x[6:], N, DT_REF, model=model)
        np.testing.assert_allclose(
            dut.GetOutputPort("reference_positions").Eval(context), x_ref.ravel(), atol=1e-15
        )
        np.testing.assert_allclose(
            dut.GetOutputPort("reference_velocities").Eval(context), u_ref.ravel(), atol=1e-15
        )


def test_simulator_initialises_from_the_first_measurement():
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF)
    simulator = Simulator(dut)
    context = simulator.get_mutable_context()
    dut.get_input_port().FixValue(context, P0)
    default = dut.GetOutputPort("operator_state").Eval(context)
    np.testing.assert_array_equal(default, np.zeros(9))
    simulator.Initialize()
    np.testing.assert_array_equal(
        dut.GetOutputPort("operator_state").Eval(context), np.concatenate([P0, np.zeros(6)])
    )
    np.testing.assert_array_equal(
        dut.GetOutputPort("reference_positions").Eval(context), np.tile(P0, N + 1)
    )


def test_contexts_are_independent_and_simulation_repeatable():
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF)

    def simulate():
        simulator = Simulator(dut)
        context = simulator.get_mutable_context()
        dut.get_input_port().FixValue(context, P0)
        simulator.Initialize()
        dut.get_input_port().FixValue(context, P0 + np.array([0.05, 0.0, 0.0]))  # a step
        simulator.AdvanceTo(1.0)
        return context.get_discrete_state(0).CopyToVector()

    untouched = dut.CreateDefaultContext()
    first, second = simulate(), simulate()
    np.testing.assert_array_equal(first, second)
    assert first[1] != P0[0]  # the step moved the estimate
    np.testing.assert_array_equal(untouched.get_discrete_state(0).CopyToVector(), 0.0)


def test_outputs_of_two_contexts_do_not_mix():
    """The filter is linear: negated measurements give the negated reference, context by context."""
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF)
    here, there = dut.CreateDefaultContext(), dut.CreateDefaultContext()
    for k in range(5):
        step(dut, here, P0 + 0.01 * k)
        step(dut, there, -(P0 + 0.01 * k))
    positions = dut.GetOutputPort("reference_positions")
    velocities = dut.GetOutputPort("reference_velocities")
    # Interleaved first evaluations: each computes while the other context was computed last.
    x_here, x_there = positions.Eval(here), positions.Eval(there)
    u_here, u_there = velocities.Eval(here), velocities.Eval(there)
    assert np.all(u_here > 0.1)
    np.testing.assert_allclose(x_there, -x_here, rtol=1e-14)
    np.testing.assert_allclose(u_there, -u_here, rtol=1e-14)


@pytest.mark.parametrize("model", ["constant_velocity", "constant_position"])
def test_reference_model_option(model):
    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF, reference_model=model)
    context = dut.CreateDefaultContext()
    for k in range(200):
        step(dut, context, quadratic((k + 1) * PERIOD)[0][0])
    p, v = quadratic(context.get_time())
    t = np.arange(N + 1)[:, None] * DT_REF
    x_ref = dut.GetOutputPort("reference_positions").Eval(context).reshape(N + 1, 3)
    expected = p + v * t if model == "constant_velocity" else np.tile(p, (N + 1, 1))
    np.testing.assert_allclose(x_ref, expected, rtol=0, atol=1e-9)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="horizon"):
        KalmanEstimator(horizon=0, reference_dt=DT_REF)
    with pytest.raises(ValueError, match="reference_model"):
        KalmanEstimator(horizon=N, reference_dt=DT_REF, reference_model="jerk")


@pytest.mark.parametrize(("period", "steady_before"), [(0.02, 100), (0.002, 600)])
def test_once_the_covariance_converges_the_estimate_is_still_plain_filterpys(period, steady_before):
    """Once P reaches its fixed point (~80 updates at 50 Hz) or, at 500 Hz, a rounding cycle of
    two values (~490 updates), the estimator switches to filterpy's steady-state predict/update
    with the final gain(s); the estimate stays bit for bit that of a plain filterpy filter doing
    the full predict/update every step, and a dropout returns it to the full update."""
    from maples_drake.model.reference import initial_covariance, make_operator_filter

    dut = KalmanEstimator(horizon=N, reference_dt=DT_REF, period=period)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(3)
    t = period * np.arange(steady_before + 300)
    z = quadratic(t)[0] + rng.normal(scale=1e-3, size=(len(t), 3))
    reference = make_operator_filter(period)  # the same defaults, never steady
    reference.x = np.concatenate([z[0], np.zeros(6)])
    reference.P = initial_covariance()

    def advance(measurement):
        context.SetTime(context.get_time() + period)
        dut.get_input_port().FixValue(context, measurement)
        context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))

    context.SetTime(0.0)
    dut.get_input_port().FixValue(context, z[0])
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))  # t = 0: no-op
    advance(z[0])  # the first update initialises from the measurement
    steady_from = None
    for k in range(1, len(t)):
        advance(z[k])
        reference.predict()
        reference.update(z[k])
        estimate = dut.GetOutputPort("operator_state").Eval(context)
        np.testing.assert_array_equal(estimate, reference.x)
        if steady_from is None and context.get_discrete_state(STEADY_GROUP).get_value()[0]:
            steady_from = k
    assert steady_from is not None and steady_from < steady_before, steady_from
    advance(np.full(3, np.nan))  # a lost measurement changes P: full updates again
    assert context.get_discrete_state(STEADY_GROUP).get_value()[0] == 0.0


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw filter
# ---------------------------------------------------------------------------------------------


YAW_N = 10  # knots of the yaw tests' horizon (PERIOD and DT_REF as above)
JERK, SIGMA = 3000.0, math.radians(1.0)
RATE_STD, ACCELERATION_STD = 1.0, 10.0


def yaw_estimator(horizon=YAW_N, **kwargs):
    """The estimator in yaw mode, with this section's yaw filter settings."""
    return KalmanEstimator(
        horizon=horizon,
        reference_dt=DT_REF,
        period=PERIOD,
        yaw=True,
        yaw_jerk_psd=JERK,
        yaw_measurement_std=SIGMA,
        initial_yaw_rate_std=RATE_STD,
        initial_yaw_acceleration_std=ACCELERATION_STD,
        **kwargs,
    )


def yaw_step(dut, context, position, operator_yaw, tool_yaw=0.0):
    context.SetTime(context.get_time() + PERIOD)
    dut.GetInputPort("operator_position").FixValue(context, position)
    dut.GetInputPort("operator_yaw").FixValue(context, [operator_yaw])
    dut.GetInputPort("tool_yaw").FixValue(context, [tool_yaw])
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))


def plain_filter(first):
    """filterpy's filter of the constant-acceleration model on one axis, built here."""
    kf = KalmanFilter(dim_x=3, dim_z=1)
    kf.F = np.array([[1.0, PERIOD, 0.5 * PERIOD * PERIOD], [0.0, 1.0, PERIOD], [0.0, 0.0, 1.0]])
    kf.H = np.array([[1.0, 0.0, 0.0]])
    kf.Q = Q_continuous_white_noise(dim=3, dt=PERIOD, spectral_density=JERK)
    h = PERIOD  # the model's process noise in closed form (white jerk of density q)
    closed_form = JERK * np.array(
        [[h**5 / 20, h**4 / 8, h**3 / 6], [h**4 / 8, h**3 / 3, h**2 / 2], [h**3 / 6, h**2 / 2, h]]
    )
    np.testing.assert_allclose(kf.Q, closed_form, rtol=1e-14)
    kf.R = np.array([[SIGMA**2]])
    kf.x = np.array([first, 0.0, 0.0])
    kf.P = np.diag([SIGMA**2, RATE_STD**2, ACCELERATION_STD**2])
    return kf


def turning_yaws(steps, seed):
    """A hand turning back and forth through ±π several times, with 1° noise, wrapped."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) * PERIOD
    true = np.pi + 0.6 * np.sin(3.0 * t) + 0.1 * t
    return np.remainder(true + SIGMA * rng.standard_normal(steps) + np.pi, 2 * np.pi) - np.pi


def test_the_yaw_is_a_plain_filterpy_filter_on_the_unwrapped_yaw_bit_for_bit():
    """300 updates (past the steady-state switch at ~80) of a yaw that crosses ±π many times: the
    state equals filterpy's on ``z + 2π m`` with numpy's unwrap giving the turns m."""
    steps = 300
    z = turning_yaws(steps, seed=1)
    unwrapped = np.unwrap(z)
    turns = np.round((unwrapped - z) / (2 * np.pi))
    assert np.count_nonzero(np.diff(turns)) >= 3  # it really crosses ±π, several times
    measurements = z + (2 * np.pi) * turns
    dut = yaw_estimator()
    context = dut.CreateDefaultContext()
    kf = plain_filter(measurements[0])
    yaw_group = 5  # groups: filter, lost, steady, x_ref, u_ref, yaw filter, ...
    for k in range(steps):
        yaw_step(dut, context, [0.4, 0.0, 0.2], z[k])
        if k > 0:
            kf.predict()
            kf.update(measurements[k])
        x = context.get_discrete_state(yaw_group).get_value()[1:4]
        np.testing.assert_array_equal(x, kf.x, err_msg=f"update {k}")
    assert context.get_discrete_state(yaw_group + 1).get_value()[0] == 1.0  # steady gain used
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    expected_psi, expected_omega = propagate_yaw_reference(*kf.x, YAW_N, DT_REF)
    np.testing.assert_allclose(psi_ref, expected_psi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(omega_ref, expected_omega, rtol=0, atol=1e-12)
    assert abs(psi_ref[0] - measurements[-1]) < 0.1  # continuous, not wrapped back


def test_constant_turn_across_pi_is_predicted_exactly():
    """Noiseless yaw at a constant rate through +π: the unwrapped reference is the straight line
    continued over the horizon, with no jump of 2π."""
    rate = 1.7  # rad/s
    dut = yaw_estimator()
    context = dut.CreateDefaultContext()
    for k in range(250):
        true = 2.0 + rate * (k + 1) * PERIOD
        yaw_step(dut, context, [0.4, 0.0, 0.2], math.remainder(true, 2 * math.pi))
    t_last = 250 * PERIOD
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    expected = 2.0 + rate * (t_last + np.arange(YAW_N + 1) * DT_REF)
    offset = psi_ref[0] - expected[0]  # the branch of the first measurement
    assert abs(offset / (2 * math.pi) - round(offset / (2 * math.pi))) < 1e-9
    np.testing.assert_allclose(psi_ref - offset, expected, atol=1e-9)
    np.testing.assert_allclose(omega_ref, rate, atol=1e-9)


def test_the_position_part_is_the_position_only_estimator():
    rng = np.random.default_rng(4)
    with_yaw, plain = (
        yaw_estimator(),
        KalmanEstimator(horizon=YAW_N, reference_dt=DT_REF, period=PERIOD),
    )
    yaw_context, plain_context = with_yaw.CreateDefaultContext(), plain.CreateDefaultContext()
    for k in range(120):
        p = [0.4 + 0.001 * k, 0.01 * rng.standard_normal(), 0.2]
        yaw_step(with_yaw, yaw_context, p, rng.uniform(-3, 3))
        plain_context.SetTime(plain_context.get_time() + PERIOD)
        plain.get_input_port().FixValue(plain_context, p)
        plain_context.SetDiscreteState(plain.EvalUniquePeriodicDiscreteUpdate(plain_context))
    for name in ("reference_positions", "reference_velocities", "operator_state"):
        np.testing.assert_array_equal(
            with_yaw.GetOutputPort(name).Eval(yaw_context),
            plain.GetOutputPort(name).Eval(plain_context),
        )


def test_without_yaw_input_the_reference_is_the_robots_yaw_at_rest():
    dut = yaw_estimator()
    context = dut.CreateDefaultContext()
    for k, tool in enumerate(np.linspace(-0.5, 2.0, 30)):
        yaw_step(dut, context, [0.4, 0.0, 0.2], math.nan, tool_yaw=tool)
        np.testing.assert_array_equal(
            dut.GetOutputPort("reference_yaws").Eval(context), np.full(YAW_N + 1, tool), f"{k}"
        )
        np.testing.assert_array_equal(
            dut.GetOutputPort("reference_yaw_rates").Eval(context), np.zeros(YAW_N)
        )


def test_a_yaw_lost_after_it_was_seen_comes_to_rest_where_it_was():
    dut = yaw_estimator(lost_time_constant=0.05)
    context = dut.CreateDefaultContext()
    for k in range(100):
        yaw_step(dut, context, [0.4, 0.0, 0.2], 0.5 + 1.0 * (k + 1) * PERIOD, tool_yaw=-1.0)
    last = 0.5 + 100 * PERIOD
    for _ in range(100):  # 2 s without a yaw measurement
        yaw_step(dut, context, [0.4, 0.0, 0.2], math.nan, tool_yaw=-1.0)
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    np.testing.assert_allclose(omega_ref, 0.0, atol=1e-12)
    # Coasting from ω = 1 rad/s with the rate decaying at τ = 0.05 s adds about τ·ω.
    assert abs(psi_ref[0] - last) < 0.1 and np.ptp(psi_ref) < 1e-9
