"""KalmanEstimator in yaw mode against a plain filterpy filter on the unwrapped yaw (bit for bit),
numpy's unwrap across ±π, and the position part of the position-only estimator."""

import math

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from maples_drake.model.reference import propagate_yaw_reference
from maples_drake.systems.kalman_estimator import KalmanEstimator

PERIOD = 0.02
N, DT_REF = 10, 0.05
JERK, SIGMA = 3000.0, math.radians(1.0)
RATE_STD, ACCELERATION_STD = 1.0, 10.0


def make(**kwargs):
    return KalmanEstimator(
        horizon=N,
        reference_dt=DT_REF,
        period=PERIOD,
        yaw=True,
        yaw_jerk_psd=JERK,
        yaw_measurement_std=SIGMA,
        initial_yaw_rate_std=RATE_STD,
        initial_yaw_acceleration_std=ACCELERATION_STD,
        **kwargs,
    )


def step(dut, context, position, operator_yaw, tool_yaw=0.0):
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


def test_ports_and_no_feedthrough():
    dut = make()
    assert dut.GetInputPort("operator_yaw").size() == 1
    assert dut.GetInputPort("tool_yaw").size() == 1
    assert dut.GetOutputPort("reference_yaws").size() == N + 1
    assert dut.GetOutputPort("reference_yaw_rates").size() == N
    for i in range(dut.num_input_ports()):
        for k in range(dut.num_output_ports()):
            assert not dut.HasDirectFeedthrough(i, k)
    plain = KalmanEstimator(horizon=N, reference_dt=DT_REF)
    assert plain.num_input_ports() == 1 and not plain.HasOutputPort("reference_yaws")


def test_the_yaw_is_a_plain_filterpy_filter_on_the_unwrapped_yaw_bit_for_bit():
    """300 updates (past the steady-state switch at ~80) of a yaw that crosses ±π many times: the
    state equals filterpy's on ``z + 2π m`` with numpy's unwrap giving the turns m."""
    steps = 300
    z = turning_yaws(steps, seed=1)
    unwrapped = np.unwrap(z)
    turns = np.round((unwrapped - z) / (2 * np.pi))
    assert np.count_nonzero(np.diff(turns)) >= 3  # it really crosses ±π, several times
    measurements = z + (2 * np.pi) * turns
    dut = make()
    context = dut.CreateDefaultContext()
    kf = plain_filter(measurements[0])
    yaw_group = 5  # groups: filter, lost, steady, x_ref, u_ref, yaw filter, ...
    for k in range(steps):
        step(dut, context, [0.4, 0.0, 0.2], z[k])
        if k > 0:
            kf.predict()
            kf.update(measurements[k])
        x = context.get_discrete_state(yaw_group).get_value()[1:4]
        np.testing.assert_array_equal(x, kf.x, err_msg=f"update {k}")
    assert context.get_discrete_state(yaw_group + 1).get_value()[0] == 1.0  # steady gain used
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    expected_psi, expected_omega = propagate_yaw_reference(*kf.x, N, DT_REF)
    np.testing.assert_allclose(psi_ref, expected_psi, rtol=0, atol=1e-12)
    np.testing.assert_allclose(omega_ref, expected_omega, rtol=0, atol=1e-12)
    assert abs(psi_ref[0] - measurements[-1]) < 0.1  # continuous, not wrapped back


def test_constant_turn_across_pi_is_predicted_exactly():
    """Noiseless yaw at a constant rate through +π: the unwrapped reference is the straight line
    continued over the horizon, with no jump of 2π."""
    rate = 1.7  # rad/s
    dut = make()
    context = dut.CreateDefaultContext()
    for k in range(250):
        true = 2.0 + rate * (k + 1) * PERIOD
        step(dut, context, [0.4, 0.0, 0.2], math.remainder(true, 2 * math.pi))
    t_last = 250 * PERIOD
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    expected = 2.0 + rate * (t_last + np.arange(N + 1) * DT_REF)
    offset = psi_ref[0] - expected[0]  # the branch of the first measurement
    assert abs(offset / (2 * math.pi) - round(offset / (2 * math.pi))) < 1e-9
    np.testing.assert_allclose(psi_ref - offset, expected, atol=1e-9)
    np.testing.assert_allclose(omega_ref, rate, atol=1e-9)


def test_the_position_part_is_the_position_only_estimator():
    rng = np.random.default_rng(4)
    with_yaw, plain = make(), KalmanEstimator(horizon=N, reference_dt=DT_REF, period=PERIOD)
    yaw_context, plain_context = with_yaw.CreateDefaultContext(), plain.CreateDefaultContext()
    for k in range(120):
        p = [0.4 + 0.001 * k, 0.01 * rng.standard_normal(), 0.2]
        step(with_yaw, yaw_context, p, rng.uniform(-3, 3))
        plain_context.SetTime(plain_context.get_time() + PERIOD)
        plain.get_input_port().FixValue(plain_context, p)
        plain_context.SetDiscreteState(plain.EvalUniquePeriodicDiscreteUpdate(plain_context))
    for name in ("reference_positions", "reference_velocities", "operator_state"):
        np.testing.assert_array_equal(
            with_yaw.GetOutputPort(name).Eval(yaw_context),
            plain.GetOutputPort(name).Eval(plain_context),
        )


def test_without_yaw_input_the_reference_is_the_robots_yaw_at_rest():
    dut = make()
    context = dut.CreateDefaultContext()
    for k, tool in enumerate(np.linspace(-0.5, 2.0, 30)):
        step(dut, context, [0.4, 0.0, 0.2], math.nan, tool_yaw=tool)
        np.testing.assert_array_equal(
            dut.GetOutputPort("reference_yaws").Eval(context), np.full(N + 1, tool), f"{k}"
        )
        np.testing.assert_array_equal(
            dut.GetOutputPort("reference_yaw_rates").Eval(context), np.zeros(N)
        )


def test_a_yaw_lost_after_it_was_seen_comes_to_rest_where_it_was():
    dut = make(lost_time_constant=0.05)
    context = dut.CreateDefaultContext()
    for k in range(100):
        step(dut, context, [0.4, 0.0, 0.2], 0.5 + 1.0 * (k + 1) * PERIOD, tool_yaw=-1.0)
    last = 0.5 + 100 * PERIOD
    for _ in range(100):  # 2 s without a yaw measurement
        step(dut, context, [0.4, 0.0, 0.2], math.nan, tool_yaw=-1.0)
    psi_ref = dut.GetOutputPort("reference_yaws").Eval(context)
    omega_ref = dut.GetOutputPort("reference_yaw_rates").Eval(context)
    np.testing.assert_allclose(omega_ref, 0.0, atol=1e-12)
    # Coasting from ω = 1 rad/s with the rate decaying at τ = 0.05 s adds about τ·ω.
    assert abs(psi_ref[0] - last) < 0.1 and np.ptp(psi_ref) < 1e-9
