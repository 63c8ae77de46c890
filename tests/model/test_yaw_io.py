"""Yaw in the files and streams: operator CSVs with and without yaw, the UDP pose formats (JSON
``"yaw"``, 40-byte ``<d4d``) and the UDP source's ``operator_yaw``, send-poses with a yaw CSV,
trajectory.csv's yaw columns, and the yaw metrics — against values worked out here."""

import math
import socket
import struct
import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from maples_drake.apps.send_poses import send_poses
from maples_drake.base.errors import InputError
from maples_drake.model import metrics
from maples_drake.model.episode import (
    TRAJECTORY_HEADER,
    YAW_COLUMNS,
    EpisodeLog,
    read_trajectory_csv,
    write_trajectory_csv,
)
from maples_drake.model.operators import OperatorTrajectory, read_operator_csv, write_operator_csv
from maples_drake.model.pose_stream import (
    BadDatagram,
    PoseStream,
    check,
    decode,
    decode_sample,
    encode_binary,
    encode_json,
)
from maples_drake.systems.udp_operator import UdpOperatorSource

H = 0.02
P = np.array([0.45, -0.1, 0.3])

# ---------------------------------------------------------------------------------------------
# Operator CSV
# ---------------------------------------------------------------------------------------------


def test_csv_with_yaw_round_trips_and_without_yaw_means_no_yaw_input(tmp_path):
    t = np.arange(5) * 0.1
    positions = np.column_stack([0.4 + 0.01 * t, np.zeros(5), np.full(5, 0.2)])
    yaw = np.array([3.0, 3.1, -3.1, -3.0, 2.9])  # crosses ±π, then back
    path = tmp_path / "with_yaw.csv"
    write_operator_csv(path, OperatorTrajectory(t=t, positions=positions, yaw=yaw))
    assert path.read_text().splitlines()[0] == "t,x,y,z,yaw"
    back = read_operator_csv(path)
    np.testing.assert_array_equal(back.yaw, yaw)
    np.testing.assert_array_equal(back.positions, positions)
    plain = tmp_path / "plain.csv"
    write_operator_csv(plain, OperatorTrajectory(t=t, positions=positions))
    assert plain.read_text().splitlines()[0] == "t,x,y,z"
    no_yaw = read_operator_csv(plain)
    assert not no_yaw.has_yaw and math.isnan(no_yaw.yaw_at(0.15))
    assert np.isnan(no_yaw.yaw_at(np.array([0.0, 0.1]))).all()


def test_yaw_is_interpolated_the_short_way_round():
    trajectory = OperatorTrajectory(
        t=[0.0, 1.0, 2.0], positions=np.zeros((3, 3)), yaw=[3.0, -3.0, -3.0 + 2 * math.pi]
    )
    gap = 2 * math.pi - 6.0  # from 3.0 to −3.0 the short way is +0.283 rad through π
    assert trajectory.yaw_at(0.5) == pytest.approx(math.remainder(3.0 + 0.5 * gap, 2 * math.pi))
    assert trajectory.yaw_at(1.5) == pytest.approx(-3.0)  # the same angle: no turn at all
    assert trajectory.yaw_at(-1.0) == pytest.approx(3.0)  # held outside the samples
    values = trajectory.yaw_at(np.linspace(0, 2, 41))
    assert np.all((values > -math.pi) & (values <= math.pi))


@pytest.mark.parametrize(
    ("text", "field", "message"),
    [
        ("t,x,y,z,psi\n0,0,0,0,0\n1,0,0,0,0\n", "header", "t,x,y,z,yaw"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0\n", None, "line 3: expected 5 values"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,nan\n", "yaw", "line 3: not a finite number"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,east\n", "yaw", "not a number"),
    ],
)
def test_bad_yaw_csvs_name_the_field(tmp_path, text, field, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as error:
        read_operator_csv(path)
    assert error.value.field == field


# ---------------------------------------------------------------------------------------------
# The UDP pose formats
# ---------------------------------------------------------------------------------------------


def test_both_formats_carry_an_optional_yaw():
    for encode in (encode_json, encode_binary):
        t, p, yaw = decode_sample(encode(1.5, P, 0.7))
        assert (t, yaw) == (1.5, 0.7) and np.array_equal(p, P)
        t, p, yaw = decode_sample(encode(1.5, P))
        assert t == 1.5 and math.isnan(yaw) and np.array_equal(p, P)
        assert decode(encode(1.5, P, 0.7))[0] == 1.5  # the position-only decoder drops it
    assert encode_binary(1.5, P, 0.7) == struct.pack("<5d", 1.5, *P, 0.7)  # 40 bytes
    assert len(encode_binary(1.5, P)) == 32
    assert math.isnan(decode_sample(b'{"t": 1, "p": [0, 0, 0], "yaw": null}')[2])


@pytest.mark.parametrize(
    "datagram",
    [
        b'{"t": 1, "p": [0, 0, 0], "yaw": "north"}',
        b'{"t": 1, "p": [0, 0, 0], "yaw": true}',
        b'{"t": 1, "p": [0, 0, 0], "yaw": [1]}',
        b"\x00" * 36,
        b"\x00" * 44,
        b"\x00" * 56,  # (48 bytes is the sample with a grip)
    ],
)
def test_malformed_yaw_datagrams_are_bad(datagram):
    with pytest.raises(BadDatagram):
        decode_sample(datagram)


def test_an_infinite_yaw_is_garbage_and_a_missing_one_is_not():
    rules = dict(config=PoseStream(), now=0.0, last_t=-math.inf, last_good_time=-math.inf)
    assert check(0.0, P, yaw=math.inf, **rules) == "yaw not finite"
    assert check(0.0, P, yaw=math.nan, **rules) is None
    assert check(0.0, P, yaw=1.0, **rules) is None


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
        assert send_and_step(1, encode_json(1 * H, P, 0.25)) == 0.25
        assert send_and_step(2, encode_binary(2 * H, P, -2.5)) == -2.5
        assert math.isnan(send_and_step(3, encode_binary(3 * H, P)))  # no yaw in this one
        assert send_and_step(4, encode_json(4 * H, P, 1.0)) == 1.0
        assert send_and_step(5, encode_binary(5 * H, P, math.inf)) == 1.0  # garbage: held
        count = dut.GetOutputPort("garbage_count").Eval(simulator.get_context())[0]
        assert count == 1.0
    finally:
        tx.close()
        dut.close()


def test_send_poses_sends_the_yaw_of_a_yaw_csv():
    n = 11
    trajectory = OperatorTrajectory(
        t=H * np.arange(n), positions=np.tile(P, (n, 1)), yaw=np.linspace(2.8, 3.6, n)
    )
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    try:
        for fmt in ("json", "binary"):
            send_poses(trajectory, port=rx.getsockname()[1], rate=50.0, fmt=fmt,
                       sleep=lambda s: None, clock=lambda: 0.0)  # fmt: skip
            got = [decode_sample(rx.recv(65536)) for _ in range(n)]
            expected = np.remainder(np.linspace(2.8, 3.6, n) + math.pi, 2 * math.pi) - math.pi
            np.testing.assert_allclose([yaw for _, _, yaw in got], expected, atol=1e-12)
    finally:
        rx.close()


# ---------------------------------------------------------------------------------------------
# trajectory.csv and the yaw metrics
# ---------------------------------------------------------------------------------------------

GOALS = np.array([[0.5, 0.0, 0.05], [0.4, 0.2, 0.05]])


def yaw_log(robot_yaw, *, operator_yaw=None, final=(0.5, 0.0, 0.05)):
    T = len(robot_yaw)
    t = H * np.arange(T)
    robot = np.linspace([0.45, 0.0, 0.3], final, T)
    return EpisodeLog(
        t=t,
        operator=robot + 0.002,
        reference=robot,
        robot=robot,
        command=np.zeros((T, 3)),
        weight=np.ones(T),
        goals=GOALS,
        dt=H,
        controller="teleop",
        operator_yaw=np.full(T, np.nan) if operator_yaw is None else operator_yaw,
        reference_yaw=np.asarray(robot_yaw),
        robot_yaw=np.asarray(robot_yaw),
        yaw_rate_command=np.gradient(robot_yaw, H),
        goal_yaws=np.radians([30.0, 0.0]),
        goal_symmetry=np.array([4, 1]),
    )


def test_trajectory_csv_gains_the_yaw_columns_and_reads_back(tmp_path):
    log = yaw_log(np.linspace(0.0, math.radians(-58.0), 50))
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == [*TRAJECTORY_HEADER, "op_yaw", "ref_yaw", "robot_yaw", "omega"]
    assert YAW_COLUMNS == ("op_yaw", "ref_yaw", "robot_yaw", "omega")
    back = read_trajectory_csv(path, goals=GOALS, goal_yaws=log.goal_yaws,
                               goal_symmetry=log.goal_symmetry)  # fmt: skip
    assert np.isnan(back.operator_yaw).all()  # no yaw input, written as nan
    for name in ("robot_yaw", "reference_yaw", "yaw_rate_command", "robot"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    plain = EpisodeLog(
        t=log.t, operator=log.operator, reference=log.reference, robot=log.robot,
        command=log.command, weight=log.weight, goals=GOALS, dt=H,
    )  # fmt: skip
    plain_path = write_trajectory_csv(plain, tmp_path / "plain.csv")
    assert plain_path.read_text().splitlines()[0] == ",".join(TRAJECTORY_HEADER)
    assert read_trajectory_csv(plain_path, goals=GOALS).robot_yaw is None


def test_a_nan_outside_op_yaw_is_still_rejected(tmp_path):
    log = yaw_log(np.zeros(5))
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    lines = path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[16] = "nan"  # robot_yaw
    lines[2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="NaN or infinity"):
        read_trajectory_csv(path, goals=GOALS)


def test_yaw_metrics_use_the_nearest_grasp_yaw_of_the_intended_goal():
    # Goal 0 (4-fold, 30°): ending at −58° is 2° from its grasp yaw −60°.
    log = yaw_log(np.concatenate([np.zeros(30), np.full(20, math.radians(-58.0))]))
    result = metrics.episode_metrics(log, align_tolerance_deg=5.0)
    assert result["intended_goal"] == 0 and result["success"]
    assert result["final_yaw_error_deg"] == pytest.approx(2.0, abs=1e-9)
    assert result["grasp_success"] is True
    inside = np.flatnonzero(np.linalg.norm(log.robot - GOALS[0], axis=1) <= 0.01)[0]
    assert result["time_to_grasp_s"] == pytest.approx(log.t[max(30, inside)] - log.t[0])
    strict = metrics.episode_metrics(log, align_tolerance_deg=1.5)
    assert strict["grasp_success"] is False and strict["time_to_grasp_s"] is None
    assert strict["parameters"]["align_tolerance_deg"] == 1.5
    # The position metrics are the position-only log's.
    plain = EpisodeLog(
        t=log.t, operator=log.operator, reference=log.reference, robot=log.robot,
        command=log.command, weight=log.weight, goals=GOALS, dt=H, controller="teleop",
    )  # fmt: skip
    expected = metrics.episode_metrics(plain)
    assert "grasp_success" not in expected
    assert {k: v for k, v in result.items() if k in expected and k != "parameters"} == {
        k: v for k, v in expected.items() if k != "parameters"
    }
