"""The operator's grip channel (0 open … 1 closed) in the operator CSV and the pose datagrams."""

import math

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model.operators import (
    OperatorTrajectory,
    read_operator_csv,
    write_operator_csv,
)
from maples_drake.model.pose_stream import (
    BINARY_FORMAT_GRIP,
    PoseStream,
    check,
    decode_command,
    decode_sample,
    encode_binary,
    encode_json,
)

T = np.array([0.0, 0.5, 1.0])
P = np.array([[0.45, 0.0, 0.3], [0.45, 0.05, 0.25], [0.45, 0.1, 0.2]])


@pytest.mark.parametrize("yaw", [None, np.array([0.1, -3.1, 3.1])])
def test_the_grip_column_round_trips_after_the_yaw(tmp_path, yaw):
    grip = np.array([0.0, 0.25, 1.0])
    path = tmp_path / "grip.csv"
    write_operator_csv(path, OperatorTrajectory(t=T, positions=P, yaw=yaw, grip=grip))
    header = path.read_text().splitlines()[0]
    assert header == ("t,x,y,z,grip" if yaw is None else "t,x,y,z,yaw,grip")
    back = read_operator_csv(path)
    np.testing.assert_array_equal(back.grip, grip)
    np.testing.assert_array_equal(back.positions, P)
    assert (back.yaw is None) == (yaw is None)


def test_a_file_without_grip_has_no_grip(tmp_path):
    path = tmp_path / "reach.csv"
    path.write_text("t,x,y,z\n0,0.45,0,0.3\n1,0.45,0.1,0.2\n")
    trajectory = read_operator_csv(path)
    assert not trajectory.has_grip
    assert math.isnan(trajectory.grip_at(0.5))


def test_the_grip_holds_the_latest_sample():
    trajectory = OperatorTrajectory(t=T, positions=P, grip=[0.0, 1.0, 0.5])
    np.testing.assert_array_equal(
        trajectory.grip_at(np.array([-1.0, 0.0, 0.49, 0.5, 0.99, 1.0, 7.0])),
        [0.0, 0.0, 0.0, 1.0, 1.0, 0.5, 0.5],
    )
    assert trajectory.grip_at(0.7) == 1.0
    # Augmentation keeps the grip.
    np.testing.assert_array_equal(trajectory.with_positions(P + 0.01).grip, trajectory.grip)


@pytest.mark.parametrize(
    "cell, message",
    [
        ("1.5", "line 3: grip = 1.5 is outside [0, 1]"),
        ("-0.1", "line 3: grip = -0.1"),
        ("inf", "line 3: not a finite number"),
        ("nan", "line 3: not a finite number"),
    ],
)
def test_a_bad_grip_names_the_file_line_and_column(tmp_path, cell, message):
    path = tmp_path / "bad.csv"
    path.write_text(f"t,x,y,z,grip\n0,0.45,0,0.3,0\n1,0.45,0.1,0.2,{cell}\n")
    with pytest.raises(InputError) as raised:
        read_operator_csv(path)
    text = str(raised.value)
    assert text.startswith(f"{path}: field 'grip': ") and message in text
    assert "\n" not in text


def test_a_trajectory_refuses_a_grip_outside_0_1():
    with pytest.raises(InputError, match="outside") as raised:
        OperatorTrajectory(t=T, positions=P, grip=[0.0, 2.0, 1.0])
    assert raised.value.field == "grip"


@pytest.mark.parametrize("encode", [encode_json, encode_binary])
@pytest.mark.parametrize("yaw", [None, 0.7])
def test_datagrams_carry_the_grip(encode, yaw):
    datagram = encode(1.25, P[1], yaw, 0.8)
    t, p, decoded_yaw, grip = decode_command(datagram)
    assert (t, grip) == (1.25, 0.8)
    np.testing.assert_array_equal(p, P[1])
    assert math.isnan(decoded_yaw) if yaw is None else decoded_yaw == yaw
    # The readers that know no grip see the same sample.
    assert decode_sample(datagram)[0] == 1.25


def test_the_binary_grip_sample_is_48_bytes_and_old_samples_have_no_grip():
    assert len(encode_binary(0.0, P[0], None, 1.0)) == BINARY_FORMAT_GRIP.size == 48
    for datagram in (encode_binary(0.0, P[0]), encode_binary(0.0, P[0], 0.3), encode_json(0, P[0])):
        assert math.isnan(decode_command(datagram)[3])
    assert math.isnan(decode_command(b'{"t": 0, "p": [0, 0, 0], "grip": null}')[3])


@pytest.mark.parametrize("grip", [1.01, -0.5, math.inf])
def test_a_grip_outside_0_1_is_garbage(grip):
    config = PoseStream()
    reason = check(
        0.1, P[0], config=config, now=0.0, last_t=-math.inf, last_good_time=0.0, grip=grip
    )
    assert reason == "grip outside [0, 1]"
    good = check(0.1, P[0], config=config, now=0.0, last_t=-math.inf, last_good_time=0.0, grip=1.0)
    assert good is None
