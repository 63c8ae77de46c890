"""Linear blending through its ports (Dragan & Srinivasa 2013):

    ``u = clip((1 − c) u_teleop + c clip(k_g (g*_0 − x)), ±u_max)``,
    ``c = c_max · clip(1 − d / d_c, 0, 1)``, ``d = ‖x_{d,0} − g*_0‖``,
    ``u_teleop = u_{d,0} + k (x_{d,0} − x)``.

The ``dut`` is a :class:`~maples_drake.systems.controllers.linear_blending.LinearBlending` with fixed inputs, its
periodic update run by a Simulator. The confidence is read back from the command at distances on
both sides of the kink ``d = d_c`` and at it (so a change of its slope or of ``d_c`` fails here),
and the whole command is checked against the closed form over many generated inputs. In yaw
mode the yaw rate blends teleop's with the turn to the nearest grasp yaw, the same way.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.systems.controllers.linear_blending import LinearBlending
from tests.support import YAW_BLOCK_HORIZON, yaw_block_inputs, yaw_block_update

PERIOD = 0.02
N = 4
TELEOP_GAIN, GOAL_GAIN = 10.0, 4.0
D_C, C_MAX = 0.15, 0.9


def make_dut(u_max: float | None = None, *, d_c: float = D_C, c_max: float = C_MAX):
    return LinearBlending(
        horizon=N,
        teleop_gain=TELEOP_GAIN,
        goal_gain=GOAL_GAIN,
        confidence_distance=d_c,
        max_confidence=c_max,
        period=PERIOD,
        u_max=u_max,
    )


def inputs(rng, *, x, x_d0, u_d0, goal0) -> dict[str, np.ndarray]:
    """The ports' values: knot 0 as given, the other knots random (they must not matter)."""
    x_ref = rng.uniform(-0.8, 0.8, (N + 1, 3))
    u_ref = rng.uniform(-1.0, 1.0, (N, 3))
    goals = rng.uniform(-0.8, 0.8, (N + 1, 3))
    x_ref[0], u_ref[0], goals[0] = x_d0, u_d0, goal0
    return {
        "tool_position": np.asarray(x, dtype=float),
        "reference_positions": x_ref.ravel(),
        "reference_velocities": u_ref.ravel(),
        "weight": rng.uniform(0.0, 1.0, N + 1),
        "nearest_goal": goals.ravel(),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
    }


def command(dut, values: dict[str, np.ndarray]) -> np.ndarray:
    context = dut.CreateDefaultContext()
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, value)
    Simulator(dut, context).AdvanceTo(0.5 * PERIOD)  # the update at t = 0
    return dut.GetOutputPort("tool_velocity_command").Eval(context)


def closed_form(values, u_max: float | None, *, d_c: float = D_C, c_max: float = C_MAX):
    x = values["tool_position"]
    x_d0, u_d0 = values["reference_positions"][:3], values["reference_velocities"][:3]
    goal0 = values["nearest_goal"][:3]
    d = np.linalg.norm(x_d0 - goal0)
    c = c_max * min(max(1.0 - d / d_c, 0.0), 1.0)
    teleop = u_d0 + TELEOP_GAIN * (x_d0 - x)
    assist = GOAL_GAIN * (goal0 - x)
    if u_max is not None:
        assist = np.clip(assist, -u_max, u_max)
    u = (1.0 - c) * teleop + c * assist
    return u if u_max is None else np.clip(u, -u_max, u_max)


@pytest.mark.parametrize(
    ("fraction", "confidence"),
    [
        (0.0, C_MAX),  # at the goal: full confidence
        (0.25, 0.75 * C_MAX),
        (0.5, 0.5 * C_MAX),
        (0.9, 0.1 * C_MAX),
        (1.0, 0.0),  # the kink: the confidence reaches 0 exactly at d_c
        (1.1, 0.0),
        (3.0, 0.0),
    ],
)
def test_confidence_falls_linearly_to_zero_at_the_confidence_distance(fraction, confidence):
    """c read back from the command: ``u = u_teleop + c (u_goal − u_teleop)`` (no speed limit)."""
    rng = np.random.default_rng(int(100 * fraction))
    goal0 = np.array([0.5, -0.1, 0.05])
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    x_d0 = goal0 + fraction * D_C * direction
    x = x_d0 + rng.uniform(-0.05, 0.05, 3)
    u_d0 = rng.uniform(-0.2, 0.2, 3)
    u = command(make_dut(), inputs(rng, x=x, x_d0=x_d0, u_d0=u_d0, goal0=goal0))
    teleop = u_d0 + TELEOP_GAIN * (x_d0 - x)
    assist = GOAL_GAIN * (goal0 - x)
    c = float((u - teleop) @ (assist - teleop) / ((assist - teleop) @ (assist - teleop)))
    assert c == pytest.approx(confidence, abs=1e-12)
    np.testing.assert_allclose(u, teleop + confidence * (assist - teleop), rtol=0, atol=1e-12)


def test_the_confidence_distance_and_the_largest_confidence_are_the_arguments():
    """Half the distance and a lower c_max: the same operator gets c = 0.4 · (1 − 0.06/0.075)."""
    rng = np.random.default_rng(7)
    goal0 = np.array([0.4, 0.2, 0.1])
    x_d0 = goal0 + np.array([0.0, 0.06, 0.0])
    x, u_d0 = x_d0 + np.array([0.01, 0.0, -0.02]), np.array([0.0, -0.1, 0.0])
    values = inputs(rng, x=x, x_d0=x_d0, u_d0=u_d0, goal0=goal0)
    u = command(make_dut(d_c=0.075, c_max=0.4), values)
    c = 0.4 * (1.0 - 0.06 / 0.075)
    teleop = u_d0 + TELEOP_GAIN * (x_d0 - x)
    np.testing.assert_allclose(u, (1 - c) * teleop + c * GOAL_GAIN * (goal0 - x), atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    distance=st.floats(0.0, 3.0 * D_C),
    u_max=st.one_of(st.none(), st.floats(0.01, 1.0)),
)
def test_command_is_the_blending_law_for_any_inputs(seed, distance, u_max):
    rng = np.random.default_rng(seed)
    goal0 = rng.uniform(-0.6, 0.6, 3)
    direction = rng.normal(size=3)
    x_d0 = goal0 + distance * direction / np.linalg.norm(direction)
    values = inputs(
        rng, x=rng.uniform(-0.6, 0.6, 3), x_d0=x_d0, u_d0=rng.uniform(-1, 1, 3), goal0=goal0
    )
    u = command(make_dut(u_max), values)
    np.testing.assert_allclose(u, closed_form(values, u_max), rtol=1e-12, atol=1e-13)
    if u_max is not None:
        assert np.all(np.abs(u) <= u_max)


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw rate
# ---------------------------------------------------------------------------------------------


YAW_K, YAW_K_PSI, YAW_K_G = 10.0, 6.0, 4.0

YAW_OMEGA_MAX = 1.5


def nearest_branch_difference(psi, psi_g, n):
    """ψ − (ψ_g + 2πk/n) of smallest magnitude, by brute force over k."""
    candidates = [psi - (psi_g + 2 * math.pi * k / n) for k in range(-4 * n, 4 * n + 1)]
    return min(candidates, key=abs)


yaw_angle = st.floats(-math.pi, math.pi)


@settings(max_examples=40, deadline=None)
@given(yaw_angle, yaw_angle, st.floats(-8.0, 8.0), st.integers(1, 6), st.floats(0.0, 0.3))
def test_blending_mixes_teleop_and_the_turn_to_the_nearest_grasp_yaw(
    psi, psi_ref, goal_yaw, symmetry, distance
):
    values = yaw_block_inputs(
        np.random.default_rng(0), psi, psi_ref, 0.2, goal_yaw, symmetry, distance
    )
    dut = LinearBlending(
        horizon=YAW_BLOCK_HORIZON,
        teleop_gain=YAW_K,
        goal_gain=YAW_K_G,
        confidence_distance=0.15,
        max_confidence=0.9,
        u_max=0.5,
        yaw_teleop_gain=YAW_K_PSI,
        omega_max=YAW_OMEGA_MAX,
    )
    _, omega = yaw_block_update(dut, values)
    c = 0.9 * min(max(1.0 - distance / 0.15, 0.0), 1.0)
    teleop_difference = math.remainder(psi_ref - psi, 2 * math.pi)
    goal_difference = nearest_branch_difference(psi, goal_yaw, symmetry)
    teleop = 0.2 + YAW_K_PSI * teleop_difference
    goal = float(np.clip(-YAW_K_G * goal_difference, -1.5, 1.5))
    expected = float(np.clip((1 - c) * teleop + c * goal, -YAW_OMEGA_MAX, YAW_OMEGA_MAX))
    # Half a turn (of the grasp's period) away, both ways round are nearest: rounding decides.
    tie = abs(abs(teleop_difference) - math.pi) < 1e-9 or (
        abs(abs(goal_difference) - math.pi / symmetry) < 1e-9
    )
    assert omega == pytest.approx(expected, abs=1e-9) or tie
