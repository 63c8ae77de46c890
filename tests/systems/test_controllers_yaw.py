"""The yaw versions of direct teleop and linear blending, and the controller contract's yaw ports
(controller_registry.check_block), against the laws written out here."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import controller_registry
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from maples_drake.systems.controllers.linear_blending import LinearBlending
from tests.support import PICK

N = 4
K, K_PSI, K_G = 10.0, 6.0, 4.0
OMEGA_MAX = 1.5
YAW_INPUTS = [
    "tool_yaw",
    "reference_yaws",
    "reference_yaw_rates",
    "nearest_goal_yaw",
    "nearest_goal_symmetry",
]


def update(dut, values):
    """Fixes ``values`` (port name -> array), runs the update at t = 0 in a Simulator; returns the
    (u, ω) held after it."""
    context = dut.CreateDefaultContext()
    for name, value in values.items():
        if dut.HasInputPort(name):
            dut.GetInputPort(name).FixValue(context, np.atleast_1d(np.asarray(value, float)))
    Simulator(dut, context).AdvanceTo(0.01)  # the update at t = 0 (period 0.02 s)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    if not dut.HasOutputPort("tool_yaw_rate_command"):
        return u, None
    return u, dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]


def inputs(rng, psi, psi_ref0, omega_ref0, goal_yaw, symmetry, goal_distance=0.05):
    x = np.array([0.45, 0.0, 0.2])
    x_ref = np.tile(x + rng.normal(0, 0.01, 3), (N + 1, 1))
    goal = x_ref[0] + np.array([goal_distance, 0.0, 0.0])
    return {
        "tool_position": x,
        "reference_positions": x_ref.ravel(),
        "reference_velocities": rng.normal(0, 0.05, 3 * N),
        "weight": np.full(N + 1, 0.5),
        "nearest_goal": np.tile(goal, N + 1),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
        "tool_yaw": [psi],
        "reference_yaws": np.full(N + 1, psi_ref0),
        "reference_yaw_rates": np.full(N, omega_ref0),
        "nearest_goal_yaw": np.full(N + 1, goal_yaw),
        "nearest_goal_symmetry": np.full(N + 1, float(symmetry)),
    }


def nearest_branch_difference(psi, psi_g, n):
    """ψ − (ψ_g + 2πk/n) of smallest magnitude, by brute force over k."""
    candidates = [psi - (psi_g + 2 * math.pi * k / n) for k in range(-4 * n, 4 * n + 1)]
    return min(candidates, key=abs)


angle = st.floats(-math.pi, math.pi)


@settings(max_examples=40, deadline=None)
@given(angle, st.floats(-8.0, 8.0), st.floats(-1.0, 1.0), st.integers(0, 2**31))
def test_teleop_yaw_rate_is_feedforward_plus_wrapped_feedback(psi, psi_ref, omega_ref, seed):
    """ω = ω_d0 + k_ψ wrap(ψ_d0 − ψ), clipped to ±ω_max; the position law is unchanged (the
    position-only block's command)."""
    values = inputs(np.random.default_rng(seed), psi, psi_ref, omega_ref, 0.0, 1)
    dut = DirectTeleop(horizon=N, gain=K, u_max=0.5, yaw_gain=K_PSI, omega_max=OMEGA_MAX)
    u, omega = update(dut, values)
    difference = math.remainder(psi_ref - psi, 2 * math.pi)  # in [−π, π]
    expected = float(np.clip(omega_ref + K_PSI * difference, -OMEGA_MAX, OMEGA_MAX))
    assert omega == pytest.approx(expected, abs=1e-12) or abs(abs(difference) - math.pi) < 1e-9
    plain = DirectTeleop(horizon=N, gain=K, u_max=0.5)
    u_plain, _ = update(plain, values)
    np.testing.assert_array_equal(u, u_plain)
    # The lean update and the generic command agree.
    generic, _ = dut.command(dut_inputs(dut, values), None)
    assert dut.limit_yaw_rate(float(generic[3])) == pytest.approx(omega, abs=1e-12)


def dut_inputs(dut, values):
    context = dut.CreateDefaultContext()
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, np.atleast_1d(np.asarray(value, float)))
    return dut.read_inputs(context)


@settings(max_examples=40, deadline=None)
@given(angle, angle, st.floats(-8.0, 8.0), st.integers(1, 6), st.floats(0.0, 0.3))
def test_blending_mixes_teleop_and_the_turn_to_the_nearest_grasp_yaw(
    psi, psi_ref, goal_yaw, symmetry, distance
):
    values = inputs(np.random.default_rng(0), psi, psi_ref, 0.2, goal_yaw, symmetry, distance)
    dut = LinearBlending(
        horizon=N,
        teleop_gain=K,
        goal_gain=K_G,
        confidence_distance=0.15,
        max_confidence=0.9,
        u_max=0.5,
        yaw_teleop_gain=K_PSI,
        omega_max=OMEGA_MAX,
    )
    _, omega = update(dut, values)
    c = 0.9 * min(max(1.0 - distance / 0.15, 0.0), 1.0)
    teleop = 0.2 + K_PSI * math.remainder(psi_ref - psi, 2 * math.pi)
    goal = float(np.clip(-K_G * nearest_branch_difference(psi, goal_yaw, symmetry), -1.5, 1.5))
    expected = float(np.clip((1 - c) * teleop + c * goal, -OMEGA_MAX, OMEGA_MAX))
    assert omega == pytest.approx(expected, abs=1e-9)


def test_yaw_blocks_declare_the_yaw_ports_and_position_only_blocks_do_not():
    yaw_block = DirectTeleop(horizon=N, gain=K, yaw_gain=K_PSI)
    names = [yaw_block.get_input_port(i).get_name() for i in range(yaw_block.num_input_ports())]
    assert names[-5:] == YAW_INPUTS
    assert yaw_block.HasOutputPort("tool_yaw_rate_command")
    plain = DirectTeleop(horizon=N, gain=K)
    assert plain.num_input_ports() == 6 and not plain.HasOutputPort("tool_yaw_rate_command")
    controller_registry.check_block(yaw_block, N, yaw=True)
    with pytest.raises(InputError, match="'tool_yaw' is provided only in yaw mode"):
        controller_registry.check_block(yaw_block, N)
    controller_registry.check_block(plain, N, yaw=True)  # a yaw scenario takes it as it is


def test_the_registry_builds_yaw_teleop_and_blending_in_yaw_mode():
    scenario = load_scenario(PICK)
    for name in ("teleop", "blend"):
        assert not controller_registry.build_controller(scenario, name).HasOutputPort(
            "tool_yaw_rate_command"
        )
    scenario.yaw.enabled = True
    for name in ("teleop", "blend"):
        block = controller_registry.build_controller(scenario, name)
        assert block.HasOutputPort("tool_yaw_rate_command") and block.omega_max == 2.0
    # The MPC is the 4-D one in yaw mode (systems/yaw_mpc; tests/systems/test_yaw_controllers.py).
    assert controller_registry.build_controller(scenario, "mpc").HasOutputPort(
        "tool_yaw_rate_command"
    )


def test_a_yaw_port_of_the_wrong_size_is_named():
    from pydrake.systems.framework import LeafSystem

    dut = LeafSystem()
    dut.DeclareVectorInputPort("reference_yaws", N)  # N+1 expected
    dut.DeclareVectorOutputPort("tool_velocity_command", 3, lambda context, out: None)
    with pytest.raises(InputError, match=r"'reference_yaws' has size 4; expected .* N\+1 = 5"):
        controller_registry.check_block(dut, N, yaw=True)
    other = LeafSystem()
    other.DeclareVectorOutputPort("tool_velocity_command", 3, lambda context, out: None)
    other.DeclareVectorOutputPort("tool_yaw_rate_command", 2, lambda context, out: None)
    with pytest.raises(InputError, match="'tool_yaw_rate_command' has size 2"):
        controller_registry.check_block(other, N, yaw=True)
