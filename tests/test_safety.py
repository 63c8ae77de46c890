"""SafetyStage alone, against closed-form answers."""

from __future__ import annotations

import numpy as np
import pytest

from maples_drake.systems.safety import (
    ACCELERATION,
    NONFINITE,
    PLANE,
    SPEED,
    SafetyStage,
    safe_command,
)

TABLE_N = np.array([[0.0, 0.0, 1.0]])
TABLE_D = np.array([0.0])
SETTINGS = dict(
    u_max=0.5,
    plane_normals=TABLE_N,
    plane_offsets=TABLE_D,
    approach_time=0.1,
    max_acceleration=5.0,
    period=0.02,
)


def test_a_command_within_every_limit_passes_unchanged() -> None:
    u, acted = safe_command(
        np.array([0.05, -0.02, 0.01]),
        np.array([0.05, -0.02, 0.0]),
        np.array([0.4, 0, 0.2]),
        **SETTINGS,
    )
    np.testing.assert_array_equal(u, [0.05, -0.02, 0.01])
    assert not acted.any()


def test_speed_is_clipped_per_axis() -> None:
    u_prev = np.array([0.5, -0.5, 0.0])
    u, acted = safe_command(np.array([2.0, -3.0, 0.0]), u_prev, np.array([0.4, 0, 0.3]), **SETTINGS)
    np.testing.assert_allclose(u, [0.5, -0.5, 0.0])
    assert acted[SPEED] == 1.0


def test_approach_to_the_table_is_limited_to_clearance_over_tau() -> None:
    x = np.array([0.4, 0.0, 0.01])  # 1 cm above the table: at most 0.1 m/s downwards
    u, acted = safe_command(np.array([0.1, 0.0, -0.3]), np.array([0.1, 0.0, -0.3]), x, **SETTINGS)
    np.testing.assert_allclose(u, [0.1, 0.0, -0.01 / 0.1])
    assert acted[PLANE] == 1.0


def test_below_the_table_the_tool_may_only_move_out() -> None:
    x = np.array([0.4, 0.0, -0.002])
    u, _ = safe_command(np.array([0.0, 0.0, -0.2]), np.zeros(3), x, **SETTINGS)
    assert u[2] >= 0.0


def test_non_finite_command_decelerates_at_the_acceleration_limit() -> None:
    u_prev = np.array([0.3, 0.0, 0.0])
    u, acted = safe_command(
        np.array([np.nan, 0.0, 0.0]), u_prev, np.array([0.4, 0, 0.2]), **SETTINGS
    )
    np.testing.assert_allclose(u, [0.3 - 5.0 * 0.02, 0.0, 0.0])
    assert acted[NONFINITE] == 1.0 and acted[ACCELERATION] == 1.0


def test_the_stage_in_a_closed_loop_never_crosses_the_table() -> None:
    """A point mass driven straight down at 0.5 m/s through the stage stops above z = 0."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    builder = DiagramBuilder()
    dut = builder.AddSystem(
        SafetyStage(period=0.02, **{k: v for k, v in SETTINGS.items() if k != "period"})
    )
    command = builder.AddSystem(ConstantVectorSource([0.0, 0.0, -0.5]))
    mass = builder.AddSystem(Integrator(3))
    builder.Connect(command.get_output_port(), dut.GetInputPort("tool_velocity_command"))
    builder.Connect(dut.GetOutputPort("safe_velocity_command"), mass.get_input_port())
    builder.Connect(mass.get_output_port(), dut.GetInputPort("tool_position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    mass.set_integral_value(mass.GetMyMutableContextFromRoot(context), [0.4, 0.0, 0.1])
    lowest = np.inf
    for k in range(1, 151):
        simulator.AdvanceTo(0.02 * k)
        lowest = min(lowest, mass.get_output_port().Eval(mass.GetMyContextFromRoot(context))[2])
    assert 0.0 < lowest < 0.01
    counts = dut.GetOutputPort("safety_counts").Eval(dut.GetMyContextFromRoot(context))
    assert counts[PLANE] > 0


@pytest.mark.parametrize("u_max", [None, 0.2])
def test_the_output_never_exceeds_the_limits_on_random_inputs(u_max) -> None:
    rng = np.random.default_rng(1)
    settings = dict(SETTINGS, u_max=u_max)
    u_prev = np.zeros(3)
    for _ in range(500):
        x = rng.uniform([-0.5, -0.5, -0.01], [0.8, 0.5, 0.5])
        u_cmd = rng.normal(scale=1.0, size=3)
        if rng.random() < 0.05:
            u_cmd[rng.integers(3)] = np.nan
        u, _ = safe_command(u_cmd, u_prev, x, **settings)
        assert np.all(np.isfinite(u))
        if u_max is not None:
            assert np.all(np.abs(u) <= u_max + 1e-12)
        assert u[2] >= -max(x[2], 0.0) / 0.1 - 1e-12
        assert (
            np.linalg.norm(u - u_prev) <= 5.0 * 0.02 + 1e-9 or abs(u[2] + max(x[2], 0) / 0.1) < 1e-9
        )
        u_prev = u
