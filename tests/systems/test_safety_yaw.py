"""The safety stage's yaw-rate rule (yaw mode): properties of the pure function over generated
commands against the closed-form projection onto the feasible interval, and the system's ports,
counts and smooth stop."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from maples_drake.systems.safety import YAW_COUNT_NAMES, SafetyStage, safe_yaw_rate

PERIOD = 0.02
OMEGA_MAX, ANGULAR_ACCELERATION = 2.0, 15.0
STEP = ANGULAR_ACCELERATION * PERIOD  # 0.3 rad/s per step


@given(
    st.floats(-20.0, 20.0) | st.sampled_from([math.nan, math.inf, -math.inf]),
    st.floats(-OMEGA_MAX, OMEGA_MAX),
    st.floats(0.01, 5.0),
    st.floats(0.01, 3.0),
)
def test_the_rule_is_the_closest_rate_within_the_box_and_the_acceleration_limit(
    command, previous, omega_max, step
):
    previous = max(-omega_max, min(omega_max, previous))  # a rate sent before is in the box
    omega, acted = safe_yaw_rate(command, previous, omega_max=omega_max, step_limit=step)
    assert abs(omega) <= omega_max + 1e-15
    assert abs(omega - previous) <= step + 1e-12
    target = command if math.isfinite(command) else 0.0  # non-finite: stop (smoothly)
    lower, upper = max(-omega_max, previous - step), min(omega_max, previous + step)
    # Closest point of the interval [lower, upper]: no point of it is nearer the target.
    assert abs(omega - target) <= min(abs(lower - target), abs(upper - target)) + 1e-12
    if lower <= target <= upper:
        assert omega == target
    assert acted[0] == (0.0 if math.isfinite(command) else 1.0)
    box_bound = abs(target) > omega_max and (omega == math.copysign(omega_max, target))
    assert acted[1] == (1.0 if box_bound and abs(abs(target) - omega_max) > 1e-6 else 0.0)


def make_stage():
    return SafetyStage(
        period=PERIOD,
        u_max=0.5,
        plane_normals=np.array([[0.0, 0.0, 1.0]]),
        plane_offsets=np.array([0.0]),
        omega_max=OMEGA_MAX,
        max_angular_acceleration=ANGULAR_ACCELERATION,
    )


def test_ports_feedthrough_and_the_position_only_stage():
    dut = make_stage()
    assert dut.GetInputPort("tool_yaw_rate_command").size() == 1
    safe = dut.GetOutputPort("safe_yaw_rate_command")
    assert dut.HasDirectFeedthrough(dut.GetInputPort("tool_yaw_rate_command").get_index(),
                                    safe.get_index())  # fmt: skip
    assert dut.GetOutputPort("yaw_safety_counts").size() == len(YAW_COUNT_NAMES)
    plain = SafetyStage(
        period=PERIOD, u_max=0.5, plane_normals=np.zeros((0, 3)), plane_offsets=np.zeros(0)
    )
    assert [plain.get_input_port(i).get_name() for i in range(plain.num_input_ports())] == [
        "tool_velocity_command",
        "tool_position",
    ]
    assert [plain.get_output_port(i).get_name() for i in range(plain.num_output_ports())] == [
        "safe_velocity_command",
        "sent_velocity_command",
        "safety_counts",
    ]


def run(dut, commands):
    """Updates the stage once per command (yaw rates); returns the rates sent and the counts."""
    context = dut.CreateDefaultContext()
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.GetInputPort("tool_position").FixValue(context, [0.4, 0.0, 0.2])
    sent = []
    for k, command in enumerate(commands):
        context.SetTime(k * PERIOD)
        dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [command])
        context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
        sent.append(dut.GetOutputPort("sent_yaw_rate_command").Eval(context)[0])
    return np.array(sent), dut.GetOutputPort("yaw_safety_counts").Eval(context)


def test_a_step_command_ramps_up_at_the_acceleration_limit_and_is_clipped_to_the_box():
    sent, counts = run(make_stage(), [5.0] * 10)
    np.testing.assert_allclose(sent[:6], STEP * np.arange(1, 7), atol=1e-12)  # 0.3 .. 1.8
    np.testing.assert_allclose(sent[6:], OMEGA_MAX)
    assert counts.tolist() == [0.0, 4.0, 6.0]  # acceleration during the ramp, then the box


def test_a_non_finite_command_stops_the_turn_smoothly_and_is_counted():
    sent, counts = run(make_stage(), [0.9] * 3 + [math.nan] * 6 + [0.9] * 3)
    np.testing.assert_allclose(sent[:3], [0.3, 0.6, 0.9], atol=1e-12)
    np.testing.assert_allclose(sent[3:9], [0.6, 0.3, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert counts[0] == 6.0
    np.testing.assert_allclose(sent[9:], [0.3, 0.6, 0.9], atol=1e-12)
    assert np.all(np.abs(np.diff(sent)) <= STEP + 1e-12)


def test_the_output_is_what_the_update_sends():
    dut = make_stage()
    context = dut.CreateDefaultContext()
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.GetInputPort("tool_position").FixValue(context, [0.4, 0.0, 0.2])
    dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [-3.0])
    safe = dut.GetOutputPort("safe_yaw_rate_command").Eval(context)[0]
    assert safe == pytest.approx(-STEP)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    assert dut.GetOutputPort("sent_yaw_rate_command").Eval(context)[0] == safe
