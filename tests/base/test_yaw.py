"""maples_drake.base.yaw, the pure math of yaw mode: properties over generated angles, checked against
brute force over the grasp branches, numpy's unwrap and rotations built from axis and angle."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix

from maples_drake.base import yaw

angles = st.floats(-50.0, 50.0, allow_nan=False)
symmetries = st.integers(1, 8)


@given(angles)
def test_wrap_is_in_the_half_open_interval_and_a_whole_number_of_turns_away(a):
    w = yaw.wrap(a)
    assert -math.pi < w <= math.pi
    turns = (a - w) / (2 * math.pi)
    assert turns == pytest.approx(round(turns), abs=1e-12)
    np.testing.assert_array_equal(yaw.wrap(np.array([a, a])), [w, w])  # array path agrees


def test_wrap_maps_minus_pi_to_pi():
    assert yaw.wrap(-math.pi) == math.pi
    assert yaw.wrap(math.pi) == math.pi
    np.testing.assert_array_equal(yaw.wrap(np.array([-math.pi, 3 * math.pi])), [math.pi] * 2)


@given(angles, angles, symmetries)
def test_grasp_yaw_error_is_the_difference_to_the_nearest_branch(psi, psi_g, n):
    """ψ ⊖ ψ_g ∈ (−π/n, π/n] and equals ψ − (ψ_g + 2πk/n) for the k minimising its magnitude,
    found by brute force over every k that could matter."""
    error = yaw.grasp_yaw_error(psi, psi_g, n)
    assert -math.pi / n - 1e-12 < error <= math.pi / n + 1e-12
    ks = np.arange(-10 * n * 9, 10 * n * 9 + 1)  # |ψ − ψ_g| ≤ 100 rad < 16 turns
    candidates = psi - (psi_g + 2 * math.pi * ks / n)
    best = candidates[np.argmin(np.abs(candidates))]
    assert abs(error) == pytest.approx(abs(best), abs=1e-9)
    if abs(abs(best) - math.pi / n) > 1e-9:  # away from the tie the sign is the nearest one's
        assert error == pytest.approx(best, abs=1e-9)
    nearest = yaw.nearest_grasp_yaw(psi, psi_g, n)
    k = (nearest - psi_g) * n / (2 * math.pi)
    assert k == pytest.approx(round(k), abs=1e-9)  # a grasp yaw


@given(st.lists(angles, min_size=1, max_size=6), angles, symmetries)
def test_grasp_yaw_error_broadcasts_like_its_scalar_form(psis, psi_g, n):
    errors = yaw.grasp_yaw_error(np.array(psis), psi_g, np.full(len(psis), float(n)))
    np.testing.assert_array_equal(errors, [yaw.grasp_yaw_error(p, psi_g, n) for p in psis])


@given(angles, symmetries)
def test_grasp_yaws_are_the_n_distinct_branches(psi_g, n):
    values = yaw.grasp_yaws(psi_g, n)
    assert len(values) == n
    for v in values:
        assert abs(yaw.grasp_yaw_error(v, psi_g, n)) < 1e-9
    gaps = np.diff(np.sort(values))
    np.testing.assert_allclose(gaps, 2 * math.pi / n, atol=1e-9)


@given(st.floats(-math.pi + 1e-6, math.pi), st.floats(-3.0, 3.0), st.floats(-math.pi, math.pi))
def test_yaw_of_rotation_is_the_twist_about_z(psi, tilt, azimuth):
    """The twist of ``R_h(β) R_z(ψ)`` and of ``R_z(ψ) R_h(β)`` about z is ψ for any horizontal
    axis h and |β| < π (swing-twist decomposition), with the rotations built by Drake from axis
    and angle."""
    horizontal = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    swing = RotationMatrix(AngleAxis(tilt, horizontal)).matrix()
    twist = RotationMatrix(AngleAxis(psi, [0.0, 0.0, 1.0])).matrix()
    for R in (swing @ twist, twist @ swing):
        assert yaw.yaw_of_rotation(R) == pytest.approx(psi, abs=1e-9)
    np.testing.assert_allclose(yaw.yaw_rotation(psi), twist, atol=1e-15)


def test_tool_yaw_is_measured_from_the_home_orientation():
    R_home = RotationMatrix(np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    assert yaw.tool_yaw(R_home.matrix(), R_home.matrix()) == 0.0
    turned = RotationMatrix.MakeZRotation(0.7) @ R_home
    assert yaw.tool_yaw(turned.matrix(), R_home.matrix()) == pytest.approx(0.7, abs=1e-15)
    # Turning the tool about its own axis (−W z when pointing down) by δ is a yaw of −δ.
    spun = R_home @ RotationMatrix.MakeZRotation(0.3)
    assert yaw.tool_yaw(spun.matrix(), R_home.matrix()) == pytest.approx(-0.3, abs=1e-15)
    half_turn = RotationMatrix.MakeZRotation(math.pi) @ R_home
    assert yaw.tool_yaw(half_turn.matrix(), R_home.matrix()) == pytest.approx(math.pi)


@given(st.lists(st.floats(-3.0, 3.0), min_size=1, max_size=40), angles)
def test_unwrap_agrees_with_numpy(steps, start):
    """Increments below π (3 rad) are recovered from the wrapped sequence exactly as numpy's
    unwrap does (to rounding)."""
    true = start + np.concatenate([[0.0], np.cumsum(steps)])
    wrapped = yaw.wrap(true)
    np.testing.assert_allclose(yaw.unwrap(wrapped), np.unwrap(wrapped), atol=1e-9)
    np.testing.assert_allclose(np.diff(yaw.unwrap(wrapped)), steps, atol=1e-9)


def test_unwrap_skips_missing_samples():
    np.testing.assert_allclose(
        yaw.unwrap([3.0, np.nan, -3.0]), [3.0, np.nan, 2 * math.pi - 3.0], atol=1e-15
    )
    turns = yaw.unwrap_turns(-3.1, 3.1)
    assert turns == 1.0 and -3.1 + yaw.TWO_PI * turns == pytest.approx(2 * math.pi - 3.1)
