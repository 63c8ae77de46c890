"""``maples-drake send-poses``: a CSV goes out as one pose datagram per sample, paced in time (with
its yaw, for a yaw CSV)."""

import math
import socket

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.apps.send_poses import check_loopback, send_poses
from maples_drake.base.errors import InputError
from maples_drake.model.operators import OperatorTrajectory, write_operator_csv
from maples_drake.model.pose_stream import decode, decode_command, decode_sample

H = 0.02


@pytest.fixture
def receiver():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    yield rx
    rx.close()


def trajectory(n: int = 26) -> OperatorTrajectory:
    t = 5.0 + H * np.arange(n)  # the CSV's clock starts at 5 s
    positions = np.column_stack([0.45 + 0.004 * np.arange(n), np.zeros(n), np.full(n, 0.3)])
    return OperatorTrajectory(t=t, positions=positions)


def receive(rx: socket.socket, count: int) -> list[tuple[float, np.ndarray]]:
    return [decode(rx.recv(65536)) for _ in range(count)]


class FakeTime:
    def __init__(self):
        self.now = 100.0
        self.slept = []

    def clock(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_every_sample_is_sent_in_order_and_paced(receiver, fmt):
    traj, fake = trajectory(), FakeTime()
    port = receiver.getsockname()[1]
    count = send_poses(
        traj, port=port, rate=50.0, speed=2.0, t0=1.0, fmt=fmt, sleep=fake.sleep, clock=fake.clock
    )
    assert count == len(traj.t)
    got = receive(receiver, count)
    np.testing.assert_allclose([t for t, _ in got], 1.0 + traj.t - traj.t[0], atol=1e-12)
    np.testing.assert_allclose([p for _, p in got], traj.positions, atol=1e-12)
    # Paced at twice real time: the last sample leaves (0.5 s of trajectory) / 2 after the first.
    assert fake.now - 100.0 == pytest.approx(0.5 / 2.0)


def test_only_loopback_destinations():
    assert check_loopback("localhost").startswith("127.")
    assert check_loopback("127.0.0.1") == "127.0.0.1"
    with pytest.raises(InputError, match="loopback"):
        check_loopback("8.8.8.8")
    with pytest.raises(InputError, match="rate"):
        send_poses(trajectory(), rate=0.0)


def test_command_line(receiver, tmp_path, capsys):
    csv = tmp_path / "reach.csv"
    write_operator_csv(csv, trajectory())
    port = receiver.getsockname()[1]
    assert main(["send-poses", str(csv), "--port", str(port), "--speed", "50"]) == 0
    assert len(receive(receiver, 26)) == 26
    assert f"sent 26 poses to 127.0.0.1:{port}" in capsys.readouterr().out
    assert main(["send-poses", str(csv), "--host", "8.8.8.8"]) == 2


@pytest.mark.parametrize("fmt", ["json", "binary"])
def test_a_csv_with_a_grip_sends_the_grip(receiver, fmt, tmp_path):
    n = 6
    grip = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 0.5])
    sent = trajectory(n).with_grip(grip)
    fake = FakeTime()
    port = receiver.getsockname()[1]
    count = send_poses(sent, port=port, fmt=fmt, sleep=fake.sleep, clock=fake.clock)
    assert count == n
    samples = [decode_command(receiver.recv(65536)) for _ in range(n)]
    np.testing.assert_array_equal([s[3] for s in samples], grip)
    assert all(np.isnan(s[2]) for s in samples)  # no yaw in, none out


# ---------------------------------------------------------------------------------------------
# Yaw mode
# ---------------------------------------------------------------------------------------------


P_OPERATOR = np.array([0.45, -0.1, 0.3])


def test_send_poses_sends_the_yaw_of_a_yaw_csv():
    n = 11
    trajectory = OperatorTrajectory(
        t=H * np.arange(n), positions=np.tile(P_OPERATOR, (n, 1)), yaw=np.linspace(2.8, 3.6, n)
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
