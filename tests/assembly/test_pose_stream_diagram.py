"""The full diagram (AL-iLQR MPC) driven by a UDP pose stream over loopback, in lock-step.

A scripted sender plays the pick scenario's synthetic reach as datagrams stamped with simulation
time (``timing: timestamp``); a simulator monitor sends, after every step, each datagram due
within the next 0.1 s, and the source applies each sample at its time. So the run is
deterministic and the diagram sees exactly the trajectory it would see from a CSV.

- a reach over the stream ends within the success radius of the operator's goal;
- a dropout mid-reach: the robot's velocity command is zero from the documented deadline
  (``timeout + stop_time + period`` after the last good sample) on, decays rather than cuts, the
  robot stays put, garbage datagrams (before and during the dropout) are counted and ignored, and
  when the sender resumes the robot finishes the reach.
"""

import dataclasses
import socket

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from maples_drake.assembly.diagram import (
    build_diagram,
    intended_goal_index,
    make_operator_trajectory,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.pose_stream import encode_binary, encode_json, stop_deadline
from maples_drake.model.robot import pick_goals
from maples_drake.systems.udp_operator import UdpOperatorSource
from tests.support import PICK

LOOKAHEAD_S = 0.1
SUCCESS_RADIUS = 0.01  # m, docs/evaluation.md, 'Metrics'


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(PICK)


class LockstepSender:
    """Sends ``(due_time, datagram)`` pairs to ``port`` once the simulation is within
    ``LOOKAHEAD_S`` of their due time; records the source's outputs after every step."""

    def __init__(self, schedule: list[tuple[float, bytes]], port: int):
        self.schedule = sorted(schedule, key=lambda item: item[0])
        self.next = 0
        self.port = port
        self.tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.records: list[tuple[float, float, float]] = []  # (t, stream_ok, command_scale)

    def monitor(self, source: UdpOperatorSource):
        def monitor(root_context):
            now = root_context.get_time()
            while (
                self.next < len(self.schedule) and self.schedule[self.next][0] <= now + LOOKAHEAD_S
            ):
                self.tx.sendto(self.schedule[self.next][1], ("127.0.0.1", self.port))
                self.next += 1
            context = source.GetMyContextFromRoot(root_context)
            self.records.append(
                (
                    now,
                    source.GetOutputPort("stream_ok").Eval(context)[0],
                    source.GetOutputPort("command_scale").Eval(context)[0],
                )
            )
            return EventStatus.Succeeded()

        return monitor


def run(scenario, schedule, duration):
    """Simulates the MPC diagram fed by ``schedule``; returns (logs, source counters, sender)."""
    config = dataclasses.replace(scenario.pose_stream, port=0, timing="timestamp")
    source = UdpOperatorSource(config=config, period=scenario.control_period)
    try:
        maples = build_diagram(scenario, controller="mpc", operator_source=source)
        assert maples.diagram.GetSubsystemByName("command_gate") is not None
        sender = LockstepSender(schedule, source.port)
        simulator = Simulator(maples.diagram)
        simulator.set_monitor(sender.monitor(source))
        simulator.Initialize()
        simulator.AdvanceTo(duration)
        context = simulator.get_context()
        logs = {"t": maples.logs.times(context), **maples.logs.data(context)}
        source_context = source.GetMyContextFromRoot(context)
        counts = {
            name: source.GetOutputPort(name).Eval(source_context)[0]
            for name in ("garbage_count", "sample_count")
        }
        sender.tx.close()
        return logs, counts, sender
    finally:
        source.close()


def samples(trajectory, times, *, delay=0.0):
    """Datagrams for the trajectory at ``times`` (simulation time), alternating encodings."""
    out = []
    for i, t in enumerate(times):
        p = trajectory.position_at(trajectory.start_time + max(0.0, t - delay))
        out.append((t, (encode_json, encode_binary)[i % 2](t, p)))
    return out


def test_reach_over_the_pose_stream(scenario):
    trajectory = make_operator_trajectory(scenario)
    h = scenario.control_period
    times = np.round(np.arange(0.0, trajectory.duration + 1e-9, h), 10)
    logs, counts, _ = run(scenario, samples(trajectory, times), trajectory.duration + 0.5)
    # The source applied every sample at its time: the logged operator is the trajectory, one
    # period late (a sink's publish at t sees the state before the updates at t; the source's
    # update at t applies the sample stamped t).
    t_log = logs["t"]
    operator = logs["operator"]
    inside = t_log <= times[-1] + 1e-9
    k = np.maximum(np.floor(t_log[inside] / h + 1e-9) - 1, 0)
    expected = trajectory.position_at(trajectory.start_time + h * k)
    np.testing.assert_allclose(operator[inside], expected, atol=1e-12)
    assert counts == {"garbage_count": 0.0, "sample_count": len(times)}
    goal = pick_goals()[intended_goal_index(scenario)]
    final = logs["robot"][-1]
    assert np.linalg.norm(final - goal) < SUCCESS_RADIUS


def test_dropout_stops_the_robot_smoothly_and_it_recovers(scenario):
    trajectory = make_operator_trajectory(scenario)
    config = scenario.pose_stream
    h = scenario.control_period
    t_drop, gap = 0.9, 1.5  # last good sample at 0.9 s (mid-reach), silence until 2.4 s
    t_resume = t_drop + gap
    end = trajectory.duration + gap + 0.8
    before = np.round(np.arange(0.0, t_drop + 1e-9, h), 10)
    after = np.round(np.arange(t_resume, end + 1e-9, h), 10)
    # The operator holds still during the dropout and resumes where they were.
    schedule = samples(trajectory, before) + samples(trajectory, after, delay=gap)
    garbage = [
        (0.5, b"not a pose"),  # while the stream is fine
        (0.5, encode_json(0.3, trajectory.positions[0])),  # t not increasing
        (1.2, b'{"t": 1.2, "p": [0.4, NaN, 0.3]}'),  # during the dropout
        (1.4, encode_binary(1.4, np.array([0.4, 0.0, 5.0]))),  # out of range
        (1.6, b"\x00" * 31),
        (2.0, b"{}"),
    ]
    logs, counts, sender = run(scenario, schedule + garbage, end)
    assert counts["garbage_count"] == len(garbage)
    assert counts["sample_count"] == len(before) + len(after)

    t = logs["t"]
    speed = np.linalg.norm(logs["command"], axis=1)
    robot = logs["robot"]
    # The log holds the command sent to the velocity stage, which takes the gated command at its
    # next update: one period after the gate's own deadline.
    deadline = t_drop + stop_deadline(config, h) + h
    moving = speed[(t > t_drop - 0.2) & (t <= t_drop)]
    assert moving.min() > 0.05  # mid-reach the robot was moving (m/s)
    stopped = (t >= deadline - 1e-9) & (t < t_resume)
    assert np.all(speed[stopped] == 0.0)
    # It decays, not cuts: while the ramp runs the command is still non-zero part of the way.
    ramp = (t > t_drop + config.timeout + h) & (
        t < t_drop + config.timeout + 0.5 * config.stop_time
    )
    assert np.all(speed[ramp] > 0.0)
    ok_t, ok, scale = np.array(sender.records).T
    assert np.all(ok[(ok_t > t_drop + config.timeout + h) & (ok_t < t_resume)] == 0.0)
    # The robot stays put (the arm settles within a period of the last motion command).
    hold = (t >= deadline + 2 * h) & (t < t_resume)
    assert np.max(np.linalg.norm(robot[hold] - robot[hold][0], axis=1)) < 1e-3
    # Recovery: the stream is ok again, the ramp back at 1, the reach completed.
    assert ok[-1] == 1.0 and scale[-1] == 1.0
    assert speed[(t > t_resume + config.resume_time) & (t < t_resume + 1.0)].max() > 0.01
    goal = pick_goals()[intended_goal_index(scenario)]
    assert np.linalg.norm(robot[-1] - goal) < SUCCESS_RADIUS
