"""The pose-stream format and rules (maples_drake.model.pose_stream), checked against hand-made bytes and
closed forms, the optional yaw of both formats (JSON ``"yaw"``, 40-byte ``<5d``) included."""

import math
import struct

import numpy as np
import pytest

from maples_drake.model.pose_stream import (
    BadDatagram,
    PoseStream,
    check,
    decode,
    decode_sample,
    encode_binary,
    encode_json,
    ramp_step,
    smoothstep,
    stop_deadline,
)

P = np.array([0.45, -0.1, 0.3])


def test_json_datagram_decodes():
    t, p = decode(b'{"t": 1.25, "p": [0.45, -0.1, 0.3], "frame": "W"}')
    assert t == 1.25
    np.testing.assert_array_equal(p, P)
    t, p = decode(b' {"p": [0, 1, 2], "t": 3} \n')  # integers and whitespace are fine
    assert t == 3.0 and p.tolist() == [0.0, 1.0, 2.0]


def test_binary_datagram_is_four_little_endian_doubles():
    datagram = (
        struct.pack("<d", 2.5)
        + struct.pack("<d", 0.45)
        + struct.pack("<d", -0.1)
        + struct.pack("<d", 0.3)
    )
    assert len(datagram) == 32
    t, p = decode(datagram)
    assert t == 2.5
    np.testing.assert_array_equal(p, P)


def test_encoders_round_trip():
    for encode in (encode_json, encode_binary):
        t, p = decode(encode(0.04, P))
        assert t == 0.04
        np.testing.assert_array_equal(p, P)
    assert encode_binary(0.04, P) == struct.pack("<4d", 0.04, *P)


@pytest.mark.parametrize(
    "datagram",
    [
        b"",
        b"hello",
        b"{not json}",
        b'{"t": 1.0}',
        b'{"t": 1.0, "p": [1, 2]}',
        b'{"t": "1.0", "p": [1, 2, 3]}',
        b'{"t": 1.0, "p": [1, 2, "3"]}',
        b'{"t": true, "p": [1, 2, 3]}',
        b'{"t": 1.0, "p": {"x": 1}}',
        bytes(31),
        bytes(33),
    ],
)
def test_undecodable_datagrams_raise(datagram):
    with pytest.raises(BadDatagram):
        decode(datagram)


def _check(t, p, *, timing="arrival", now=1.0, last_t=-math.inf, last_good=-math.inf):
    return check(
        t,
        np.asarray(p, dtype=float),
        config=PoseStream(timing=timing),
        now=now,
        last_t=last_t,
        last_good_time=last_good,
    )


def test_garbage_rules():
    assert _check(1.0, P) is None
    assert _check(math.nan, P) == "t not finite"
    assert _check(1.0, [0.4, math.nan, 0.3]) == "p not finite"
    assert _check(1.0, [0.4, math.inf, 0.3]) == "p not finite"
    assert _check(1.0, [1.5, 0.0, 0.3]) == "p outside the workspace"  # default box |x| ≤ 1 m
    assert _check(1.0, [0.4, 0.0, -0.2]) == "p outside the workspace"
    assert _check(1.0, P, last_t=1.0) == "t not increasing"
    assert _check(0.9, P, last_t=1.0) == "t not increasing"
    # timestamp mode: t is simulation time, at most max_lead (1 s) ahead of it
    assert _check(1.9, P, timing="timestamp", now=1.0) is None
    assert _check(2.1, P, timing="timestamp", now=1.0) == "t too far ahead of the simulation time"
    # arrival mode: the stream clock may not outrun the elapsed time by more than max_lead
    assert _check(10.5, P, now=1.0, last_t=10.0, last_good=0.98) is None
    assert _check(11.5, P, now=1.0, last_t=10.0, last_good=0.98) == (
        "t jumps ahead of the elapsed time"
    )


def test_smoothstep_closed_form():
    r = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose([smoothstep(v) for v in r], 3 * r**2 - 2 * r**3, atol=1e-15)
    assert smoothstep(-1.0) == 0.0 and smoothstep(2.0) == 1.0


def test_ramp_reaches_zero_after_stop_time_and_one_after_resume_time():
    config = PoseStream(stop_time=0.5, resume_time=0.3)
    period = 0.02
    r, steps = 1.0, 0
    while r > 0.0:
        r = ramp_step(r, False, period=period, config=config)
        steps += 1
    assert steps == 25  # 0.5 s / 0.02 s, despite rounding of 1 - 25 * 0.04
    r, steps = 0.0, 0
    while r < 1.0:
        r = ramp_step(r, True, period=period, config=config)
        steps += 1
    assert steps == 15
    assert stop_deadline(config, period) == pytest.approx(0.1 + 0.5 + 0.02)


def test_config_validation_names_fields():
    assert PoseStream().validate() == []
    fields = [name for name, _ in PoseStream(timeout=0.0, timing="x", port=70000).validate()]
    assert fields == ["timing", "port", "timeout"]
    fields = [name for name, _ in PoseStream(workspace_min=[0, 0, 2]).validate()]
    assert fields == ["workspace_max"]


# ---------------------------------------------------------------------------------------------
# Yaw mode: the optional yaw of both formats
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
