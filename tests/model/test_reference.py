"""The operator-reference math (docs/solver.md, 'The operator reference'), against closed forms."""

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

from maples_drake.model.reference import (
    filter_positions,
    initial_covariance,
    inverse_3x3,
    make_operator_filter,
    measurement_matrix,
    process_noise,
    propagate_reference,
    transition_matrix,
)

P = np.array([0.4, -0.2, 0.3])
V = np.array([0.3, 0.1, -0.25])
A = np.array([-0.8, 0.5, 1.2])


def quadratic(t):
    """(K, 3) closed-form constant-acceleration motion ``P + V t + ½ A t²``."""
    t = np.asarray(t, dtype=float)[:, None]
    return P + V * t + 0.5 * A * t**2


def test_constant_acceleration_reference_is_the_closed_form():
    N, dt = 25, 0.04
    x_ref, u_ref = propagate_reference(P, V, A, N, dt)
    t = np.arange(N + 1) * dt
    assert x_ref.shape == (N + 1, 3) and u_ref.shape == (N, 3)
    np.testing.assert_allclose(x_ref, quadratic(t), rtol=0, atol=1e-14)
    np.testing.assert_allclose(u_ref, V + A * t[:N, None], rtol=0, atol=1e-14)


def test_constant_velocity_reference_ignores_acceleration():
    N, dt = 10, 0.05
    x_ref, u_ref = propagate_reference(P, V, A, N, dt, model="constant_velocity")
    t = np.arange(N + 1)[:, None] * dt
    np.testing.assert_allclose(x_ref, P + V * t, rtol=0, atol=1e-14)
    np.testing.assert_allclose(u_ref, np.tile(V, (N, 1)), rtol=0, atol=0)


def test_constant_position_reference_holds_the_operator_still():
    x_ref, u_ref = propagate_reference(P, V, A, 7, 0.05, model="constant_position")
    np.testing.assert_array_equal(x_ref, np.tile(P, (8, 1)))
    np.testing.assert_array_equal(u_ref, np.zeros((7, 3)))


def test_unknown_reference_model_is_rejected():
    with pytest.raises(ValueError, match="constant_jerk"):
        propagate_reference(P, V, A, 5, 0.05, model="constant_jerk")


def test_transition_is_constant_acceleration_motion():
    dt = 0.02
    state = np.concatenate([P, V, A])
    expected = np.concatenate([P + V * dt + 0.5 * A * dt**2, V + A * dt, A])
    np.testing.assert_allclose(transition_matrix(dt) @ state, expected, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(measurement_matrix() @ state, P)


def test_process_noise_is_the_integral_of_white_jerk():
    """``Q = q ∫₀^Δt e^{Aτ} G Gᵀ e^{Aᵀτ} dτ`` per axis, integrated numerically; no cross-axis terms."""
    dt, q = 0.02, 7.0
    A_axis = np.diag([1.0, 1.0], k=1)  # d/dt [p, v, a] = [v, a, jerk]
    G = np.array([[0.0], [0.0], [1.0]])

    def integrand(tau):
        Phi = scipy.linalg.expm(A_axis * tau)
        return q * Phi @ G @ G.T @ Phi.T

    Q_axis, _ = scipy.integrate.quad_vec(integrand, 0.0, dt, epsabs=1e-16, epsrel=1e-12)
    expected = np.kron(Q_axis, np.eye(3))  # state ordered [p_xyz, v_xyz, a_xyz]
    np.testing.assert_allclose(process_noise(dt, q), expected, rtol=1e-9, atol=1e-18)


def test_filter_matrices_and_units():
    kf = make_operator_filter(0.02, jerk_psd=3.0, measurement_std=0.002)
    np.testing.assert_array_equal(kf.F, transition_matrix(0.02))
    np.testing.assert_allclose(kf.R, np.eye(3) * 4e-6, rtol=1e-15)
    np.testing.assert_allclose(kf.Q, process_noise(0.02, 3.0), rtol=1e-15)
    np.testing.assert_allclose(
        np.diag(initial_covariance(0.002, 0.5, 5.0)), np.repeat([4e-6, 0.25, 25.0], 3), rtol=1e-15
    )


def test_inverse_3x3_matches_lapack():
    rng = np.random.default_rng(3)
    M = rng.standard_normal((3, 3))
    S = M @ M.T + 1e-3 * np.eye(3)
    np.testing.assert_allclose(inverse_3x3(S) @ S, np.eye(3), atol=1e-10)
    np.testing.assert_allclose(inverse_3x3(S), np.linalg.inv(S), rtol=1e-9)


def test_filter_converges_to_noiseless_quadratic_motion():
    dt = 0.02
    t = np.arange(400) * dt  # 8 s
    states = filter_positions(quadratic(t), dt)
    exact = np.concatenate([quadratic(t[-1:])[0], V + A * t[-1], A])
    np.testing.assert_allclose(states[-1], exact, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(states[0], np.concatenate([P, np.zeros(6)]))


def test_filter_predicts_through_lost_measurements():
    dt = 0.02
    t = np.arange(400) * dt
    z = quadratic(t)
    z[-5:] = np.nan  # tracking lost for the last 5 samples
    states = filter_positions(z, dt)
    # Converged on exact CA motion, prediction alone continues the same quadratic.
    np.testing.assert_allclose(states[-1, :3], quadratic(t[-1:])[0], rtol=0, atol=1e-9)
