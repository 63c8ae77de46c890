"""UdpOperatorSource and CommandGate alone: datagrams sent over loopback, outputs read after each
control update and compared with the documented rules (maples_drake.model.pose_stream), worked out by
hand here; in yaw mode, ``operator_yaw`` holds the yaw of the newest sample."""

import math
import socket
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from maples_drake.model.pose_stream import (
    PoseStream,
    encode_binary,
    encode_json,
)
from maples_drake.systems.udp_operator import CommandGate, UdpOperatorSource

H = 0.02  # control period, s
START = np.array([0.45, 0.0, 0.30])


def path(t: float) -> np.ndarray:
    """A made-up operator motion, m."""
    return START + np.array([0.1 * t, -0.05 * t, 0.02 * np.sin(t)])


class Rig:
    """The source under test in its own simulator, plus a loopback sender."""

    def __init__(self, **config):
        config.setdefault("port", 0)
        self.dut = UdpOperatorSource(config=PoseStream(**config), period=H, initial_position=START)
        self.simulator = Simulator(self.dut)
        self.simulator.Initialize()
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def close(self):
        self.tx.close()
        self.dut.close()

    def send(self, *datagrams: bytes) -> None:
        for datagram in datagrams:
            self.tx.sendto(datagram, ("127.0.0.1", self.dut.port))
        time.sleep(0.002)  # loopback delivery is synchronous; this is only a margin

    def after_update(self, k: int) -> None:
        """Advances past the control update at ``k · H`` (updates at the final time of AdvanceTo
        would wait for the next step)."""
        self.simulator.AdvanceTo((k + 0.5) * H)

    def out(self, name: str) -> np.ndarray:
        return self.dut.GetOutputPort(name).Eval(self.simulator.get_context())

    def scalar(self, name: str) -> float:
        return float(self.out(name)[0])


@pytest.fixture
def rig_factory():
    rigs = []

    def make(**config):
        rigs.append(Rig(**config))
        return rigs[-1]

    yield make
    for rig in rigs:
        rig.close()


def test_ports_and_start(rig_factory):
    rig = rig_factory()
    assert [rig.dut.get_output_port(i).get_name() for i in range(rig.dut.num_output_ports())] == [
        "operator_position",
        "stream_ok",
        "command_scale",
        "garbage_count",
        "sample_count",
        "grip_command",
    ]
    assert rig.dut.num_input_ports() == 0
    assert rig.dut.port > 0
    rig.after_update(3)  # no sample yet: hold the start, robot stopped
    np.testing.assert_array_equal(rig.out("operator_position"), START)
    assert rig.scalar("stream_ok") == 0.0
    assert rig.scalar("command_scale") == 0.0
    assert rig.scalar("grip_command") == 0.0  # open until a sample says otherwise


def test_timestamp_mode_applies_each_sample_at_its_time(rig_factory):
    rig = rig_factory(timing="timestamp")
    # Everything for the first 0.2 s sent ahead of time, alternating the two encodings.
    times = np.round(np.arange(11) * H, 12)
    rig.send(*[(encode_json, encode_binary)[i % 2](t, path(t)) for i, t in enumerate(times)])
    for k in range(11):
        rig.after_update(k)
        np.testing.assert_array_equal(rig.out("operator_position"), path(times[k]))
        assert rig.scalar("sample_count") == k + 1
        assert rig.scalar("stream_ok") == 1.0
        r = min(1.0, (k + 1) * H / 0.5)  # resume ramp: +H/resume_time per update
        assert rig.scalar("command_scale") == pytest.approx(3 * r**2 - 2 * r**3, abs=1e-12)
    assert rig.scalar("garbage_count") == 0.0


def test_garbage_is_counted_and_ignored(rig_factory):
    rig = rig_factory(timing="arrival")
    rig.send(encode_json(10.0, path(0.0)))
    rig.after_update(0)
    good = path(0.0)
    garbage = [
        b"hello",
        b'{"t": 10.1, "p": [0.4, NaN, 0.3]}',  # Python's json reads NaN: caught as not finite
        encode_binary(10.1, np.array([np.inf, 0.0, 0.3])),
        encode_json(10.1, np.array([3.0, 0.0, 0.3])),  # outside the workspace box
        encode_json(10.0, path(1.0)),  # t not increasing
        encode_json(9.0, path(1.0)),
        encode_json(100.0, path(1.0)),  # t jumps 90 s ahead in 0.02 s
        bytes(7),
    ]
    rig.send(*garbage)
    rig.after_update(1)
    assert rig.scalar("garbage_count") == len(garbage)
    np.testing.assert_array_equal(rig.out("operator_position"), good)
    assert rig.scalar("sample_count") == 1.0
    # A good sample after the garbage is taken; the newest of several wins.
    rig.send(encode_json(10.02, path(0.5)), encode_binary(10.04, path(0.6)))
    rig.after_update(2)
    np.testing.assert_array_equal(rig.out("operator_position"), path(0.6))
    assert rig.scalar("sample_count") == 3.0
    assert rig.scalar("garbage_count") == len(garbage)


def test_dropout_ramps_the_command_to_zero_in_the_documented_time_and_recovers(rig_factory):
    timeout, stop_time, resume_time = 0.1, 0.5, 0.3
    rig = rig_factory(
        timing="timestamp", timeout=timeout, stop_time=stop_time, resume_time=resume_time
    )
    last_good = 30  # samples at updates 0..30, then silence
    rig.send(*[encode_json(k * H, path(k * H)) for k in range(last_good + 1)])
    for k in range(last_good + 1):
        rig.after_update(k)
    assert rig.scalar("command_scale") == 1.0
    t_g = last_good * H
    # Lost at the first update more than `timeout` after t_g: update last_good + 6 (0.12 s).
    first_lost = last_good + 6
    for k in range(last_good + 1, first_lost + 40):
        rig.after_update(k)
        if k < first_lost:
            assert rig.scalar("stream_ok") == 1.0
            assert rig.scalar("command_scale") == 1.0
        else:
            assert rig.scalar("stream_ok") == 0.0
            r = max(0.0, 1.0 - (k - first_lost + 1) * H / stop_time)
            assert rig.scalar("command_scale") == pytest.approx(3 * r**2 - 2 * r**3, abs=1e-12)
        np.testing.assert_array_equal(rig.out("operator_position"), path(t_g))  # held
        if k * H >= t_g + timeout + stop_time - 1e-9:
            assert rig.scalar("command_scale") == 0.0  # the documented deadline
        elif k >= first_lost:
            assert rig.scalar("command_scale") > 0.0  # smooth: not cut at once
    # Recovery: samples on the simulation clock again.
    k0 = first_lost + 40
    rig.send(*[encode_json(k * H, path(k * H)) for k in range(k0, k0 + 20)])
    for k in range(k0, k0 + 20):
        rig.after_update(k)
        assert rig.scalar("stream_ok") == 1.0
        r = min(1.0, (k - k0 + 1) * H / resume_time)
        assert rig.scalar("command_scale") == pytest.approx(3 * r**2 - 2 * r**3, abs=1e-12)
        np.testing.assert_array_equal(rig.out("operator_position"), path(k * H))
    assert rig.scalar("command_scale") == 1.0
    assert rig.scalar("garbage_count") == 0.0


def test_arrival_mode_accepts_a_restarted_clock_after_a_timeout(rig_factory):
    rig = rig_factory(timing="arrival", timeout=0.1)
    rig.send(encode_json(50.0, path(0.0)))
    rig.after_update(0)
    rig.send(encode_json(0.0, path(1.0)))  # the sender restarted its clock: garbage while ok
    rig.after_update(1)
    assert rig.scalar("garbage_count") == 1.0
    for k in range(2, 10):  # 0.16 s of silence: lost
        rig.after_update(k)
    assert rig.scalar("stream_ok") == 0.0
    rig.send(encode_json(0.02, path(2.0)))
    rig.after_update(10)
    assert rig.scalar("stream_ok") == 1.0
    np.testing.assert_array_equal(rig.out("operator_position"), path(2.0))
    assert rig.scalar("garbage_count") == 1.0


def test_grip_follows_the_samples_that_carry_one_and_holds_through_a_dropout(rig_factory):
    rig = rig_factory(timing="arrival", timeout=0.1)
    p = path(0.0)
    rig.send(encode_json(1.00, p))  # a stream without grip: open
    rig.after_update(0)
    assert (rig.scalar("sample_count"), rig.scalar("grip_command")) == (1.0, 0.0)
    rig.send(encode_json(1.02, p, grip=0.8))
    rig.after_update(1)
    assert rig.scalar("grip_command") == 0.8
    rig.send(encode_binary(1.04, p, grip=1.0))  # the 48-byte sample, no yaw
    rig.after_update(2)
    assert rig.scalar("grip_command") == 1.0
    rig.send(encode_binary(1.06, path(0.5)), encode_json(1.08, p, yaw=0.3))  # no grip: held
    rig.after_update(3)
    assert rig.scalar("sample_count") == 5.0
    assert rig.scalar("grip_command") == 1.0
    # A grip outside [0, 1] makes the whole sample garbage: neither its grip nor its position.
    rig.send(encode_json(1.10, path(1.0), grip=1.5), encode_binary(1.12, path(1.0), grip=-0.1))
    rig.after_update(4)
    assert rig.scalar("garbage_count") == 2.0
    assert rig.scalar("grip_command") == 1.0
    np.testing.assert_array_equal(rig.out("operator_position"), p)
    # The stream stops: lost after `timeout`, the command ramps down, the grip is held closed.
    for k in range(5, 40):
        rig.after_update(k)
    assert rig.scalar("stream_ok") == 0.0
    assert rig.scalar("command_scale") == 0.0
    assert rig.scalar("grip_command") == 1.0
    # It returns (a restarted clock is fine after the timeout) and opens the gripper.
    rig.send(encode_json(0.5, p, grip=0.0))
    rig.after_update(40)
    assert rig.scalar("stream_ok") == 1.0
    assert rig.scalar("grip_command") == 0.0


def test_timestamp_mode_applies_each_grip_at_its_sample_time(rig_factory):
    rig = rig_factory(timing="timestamp")
    rig.send(
        encode_json(2 * H, path(0.0), grip=0.25),
        encode_binary(3 * H, path(0.0)),  # no grip: 0.25 held
        encode_binary(5 * H, path(0.0), yaw=0.1, grip=1.0),
    )
    expected = [0.0, 0.0, 0.25, 0.25, 0.25, 1.0, 1.0]  # after updates 0..6
    for k, grip in enumerate(expected):
        rig.after_update(k)
        assert rig.scalar("grip_command") == grip, k
    assert rig.scalar("sample_count") == 3.0


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="timeout"):
        UdpOperatorSource(config=PoseStream(port=0, timeout=0.0))


def test_command_gate_scales_and_clips():
    dut = CommandGate()
    context = dut.CreateDefaultContext()
    u = np.array([0.2, -0.1, 0.05])
    dut.GetInputPort("tool_velocity_command").FixValue(context, u)
    for scale, expected in ((1.0, u), (0.25, 0.25 * u), (0.0, 0 * u), (1.5, u), (-0.5, 0 * u)):
        dut.GetInputPort("command_scale").FixValue(context, [scale])
        np.testing.assert_array_equal(
            dut.GetOutputPort("tool_velocity_command").Eval(context), expected
        )


def test_timestamp_samples_waiting_in_a_cloned_context_are_applied_there_too(rig_factory):
    # Samples received ahead of their time wait in the Context: a clone holds them too, and both
    # apply each one at its own time (the pending queue is state, not a list in the system).
    rig = rig_factory(timing="timestamp")
    times = [2 * H, 3 * H, 5 * H]
    rig.send(*(encode_json(t, path(t)) for t in times))
    rig.after_update(1)  # received at t = H, none due yet
    assert rig.scalar("sample_count") == 0.0
    clone = Simulator(rig.dut, rig.simulator.get_context().Clone())
    clone.Initialize()
    for k in (2, 3, 4, 5):
        rig.after_update(k)
        clone.AdvanceTo((k + 0.5) * H)
        due = [t for t in times if t <= k * H + 1e-12]
        for context in (rig.simulator.get_context(), clone.get_context()):
            np.testing.assert_array_equal(
                rig.dut.GetOutputPort("operator_position").Eval(context), path(due[-1])
            )
            assert rig.dut.GetOutputPort("sample_count").Eval(context)[0] == len(due)


# ---------------------------------------------------------------------------------------------
# Yaw mode
# ---------------------------------------------------------------------------------------------


P_OPERATOR = np.array([0.45, -0.1, 0.3])


@pytest.mark.parametrize("timing", ["arrival", "timestamp"])
def test_the_udp_source_holds_the_yaw_of_the_newest_sample(timing):
    dut = UdpOperatorSource(config=PoseStream(port=0, timing=timing), period=H, yaw=True)
    simulator = Simulator(dut)
    simulator.Initialize()
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:

        def send_and_step(k, datagram):
            tx.sendto(datagram, ("127.0.0.1", dut.port))
            time.sleep(0.002)
            simulator.AdvanceTo((k + 0.5) * H)
            return float(dut.GetOutputPort("operator_yaw").Eval(simulator.get_context())[0])

        assert math.isnan(dut.GetOutputPort("operator_yaw").Eval(simulator.get_context())[0])
        assert send_and_step(1, encode_json(1 * H, P_OPERATOR, 0.25)) == 0.25
        assert send_and_step(2, encode_binary(2 * H, P_OPERATOR, -2.5)) == -2.5
        assert math.isnan(send_and_step(3, encode_binary(3 * H, P_OPERATOR)))  # no yaw in this one
        assert send_and_step(4, encode_json(4 * H, P_OPERATOR, 1.0)) == 1.0
        assert send_and_step(5, encode_binary(5 * H, P_OPERATOR, math.inf)) == 1.0  # garbage: held
        count = dut.GetOutputPort("garbage_count").Eval(simulator.get_context())[0]
        assert count == 1.0
    finally:
        tx.close()
        dut.close()
