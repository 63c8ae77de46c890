"""Direct teleoperation through its ports: ``u = clip(u_{d,0} + k (x_{d,0} − x), ±u_max)``.

The ``dut`` is a :class:`~maples_drake.systems.controllers.direct_teleop.DirectTeleop` with fixed inputs, its
periodic update run by a Simulator; the command on ``tool_velocity_command`` is checked against
the closed form written out here, over many generated inputs: it uses knot 0 only, ignores the
goal weight's outputs, and is held between updates. In yaw mode the yaw rate is
``ω = clip(ω_d0 + k_ψ wrap(ψ_d0 − ψ), ±ω_max)`` and the position law is unchanged.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from tests.support import YAW_BLOCK_HORIZON, yaw_block_inputs, yaw_block_update

PERIOD = 0.02
N = 5


def random_inputs(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "tool_position": rng.uniform(-0.8, 0.8, 3),
        "reference_positions": rng.uniform(-0.8, 0.8, (N + 1) * 3),
        "reference_velocities": rng.uniform(-1.0, 1.0, N * 3),
        "weight": rng.uniform(0.0, 1.0, N + 1),
        "nearest_goal": rng.uniform(-0.8, 0.8, (N + 1) * 3),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
    }


def fix(dut, context, values: dict[str, np.ndarray]) -> None:
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, value)


def closed_form(values: dict[str, np.ndarray], gain: float, u_max: float | None) -> np.ndarray:
    x = values["tool_position"]
    x_d0 = values["reference_positions"][:3]
    u_d0 = values["reference_velocities"][:3]
    u = u_d0 + gain * (x_d0 - x)
    return u if u_max is None else np.clip(u, -u_max, u_max)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    gain=st.floats(0.0, 50.0),
    u_max=st.one_of(st.none(), st.floats(0.01, 2.0)),
)
def test_command_is_the_clipped_teleop_law_at_knot_0(seed, gain, u_max):
    rng = np.random.default_rng(seed)
    dut = DirectTeleop(horizon=N, gain=gain, period=PERIOD, u_max=u_max)
    context = dut.CreateDefaultContext()
    values = random_inputs(rng)
    fix(dut, context, values)
    simulator = Simulator(dut, context)
    command = dut.GetOutputPort("tool_velocity_command")
    np.testing.assert_array_equal(command.Eval(context), np.zeros(3))  # nothing before t = 0
    simulator.AdvanceTo(0.5 * PERIOD)  # the update at t = 0
    u = command.Eval(context)
    np.testing.assert_allclose(u, closed_form(values, gain, u_max), rtol=1e-14, atol=1e-15)
    if u_max is not None:
        assert np.all(np.abs(u) <= u_max)

    # Knots 1..N, the goal weight and the goals do not matter; the command is held until the next
    # update, which reads the new inputs.
    changed = dict(values)
    changed["reference_positions"] = values["reference_positions"].copy()
    changed["reference_positions"][3:] = rng.uniform(-0.8, 0.8, N * 3)
    changed["reference_velocities"] = values["reference_velocities"].copy()
    changed["reference_velocities"][3:] = rng.uniform(-1.0, 1.0, (N - 1) * 3)
    changed["weight"] = rng.uniform(0.0, 1.0, N + 1)
    changed["nearest_goal"] = rng.uniform(-0.8, 0.8, (N + 1) * 3)
    changed["tool_position"] = rng.uniform(-0.8, 0.8, 3)
    fix(dut, context, changed)
    simulator.AdvanceTo(0.9 * PERIOD)
    np.testing.assert_array_equal(command.Eval(context), u)  # held
    simulator.AdvanceTo(1.5 * PERIOD)
    np.testing.assert_allclose(
        command.Eval(context), closed_form(changed, gain, u_max), rtol=1e-14, atol=1e-15
    )


def test_the_gain_pulls_towards_the_reference_and_the_speed_limit_clips_each_axis():
    """The sign and the per-axis clip on a hand-made case: the tool 0.1 m below and 0.02 m behind
    the reference, the operator moving at 0.1 m/s along x; k = 10 /s, u_max = 0.5 m/s."""
    dut = DirectTeleop(horizon=N, gain=10.0, period=PERIOD, u_max=0.5)
    context = dut.CreateDefaultContext()
    values = random_inputs(np.random.default_rng(0))
    values["tool_position"] = np.array([0.40, 0.0, 0.10])
    values["reference_positions"][:3] = [0.42, 0.0, 0.20]
    values["reference_velocities"][:3] = [0.10, 0.0, 0.0]
    fix(dut, context, values)
    Simulator(dut, context).AdvanceTo(0.5 * PERIOD)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    np.testing.assert_allclose(u, [0.10 + 10.0 * 0.02, 0.0, 0.5], rtol=0, atol=1e-12)  # z: 1.0


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw rate
# ---------------------------------------------------------------------------------------------


YAW_K, YAW_K_PSI, YAW_K_G = 10.0, 6.0, 4.0

YAW_OMEGA_MAX = 1.5

yaw_angle = st.floats(-math.pi, math.pi)


@settings(max_examples=40, deadline=None)
@given(yaw_angle, st.floats(-8.0, 8.0), st.floats(-1.0, 1.0), st.integers(0, 2**31))
def test_teleop_yaw_rate_is_feedforward_plus_wrapped_feedback(psi, psi_ref, omega_ref, seed):
    """ω = ω_d0 + k_ψ wrap(ψ_d0 − ψ), clipped to ±ω_max; the position law is unchanged (the
    position-only block's command)."""
    values = yaw_block_inputs(np.random.default_rng(seed), psi, psi_ref, omega_ref, 0.0, 1)
    dut = DirectTeleop(
        horizon=YAW_BLOCK_HORIZON,
        gain=YAW_K,
        u_max=0.5,
        yaw_gain=YAW_K_PSI,
        omega_max=YAW_OMEGA_MAX,
    )
    u, omega = yaw_block_update(dut, values)
    difference = math.remainder(psi_ref - psi, 2 * math.pi)  # in [−π, π]
    expected = float(np.clip(omega_ref + YAW_K_PSI * difference, -YAW_OMEGA_MAX, YAW_OMEGA_MAX))
    assert omega == pytest.approx(expected, abs=1e-12) or abs(abs(difference) - math.pi) < 1e-9
    plain = DirectTeleop(horizon=YAW_BLOCK_HORIZON, gain=YAW_K, u_max=0.5)
    u_plain, _ = yaw_block_update(plain, values)
    np.testing.assert_array_equal(u, u_plain)
    # The lean yaw_block_update and the generic command agree.
    generic, _ = dut.command(dut_inputs(dut, values), None)
    assert dut.limit_yaw_rate(float(generic[3])) == pytest.approx(omega, abs=1e-12)


def dut_inputs(dut, values):
    context = dut.CreateDefaultContext()
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, np.atleast_1d(np.asarray(value, float)))
    return dut.read_inputs(context)
