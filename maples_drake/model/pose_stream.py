"""The external operator pose stream: its datagram format and its supervision rules.

A VR, haptic or motion-capture bridge sends the operator's hand position as UDP datagrams, one
sample per datagram, to ``127.0.0.1:5005`` by default. Two encodings are accepted, told apart by
their first byte:

- **JSON** (UTF-8 text starting with ``{``): ``{"t": 12.34, "p": [0.45, 0.0, 0.30]}``, optionally
  with the hand's yaw, ``{"t": 12.34, "p": [0.45, 0.0, 0.30], "yaw": 0.52}``. ``t`` is the
  sample time in seconds, ``p`` the position in metres in the world frame W (= the UR5 base
  frame), ``yaw`` the yaw about W z in radians (:mod:`maples_drake.base.yaw`; any branch), and
  for an arm with a gripper optionally ``"grip": 0.8``, the grip command (0 open … 1 closed). Other
  keys are ignored; ``"yaw": null`` (``"grip": null``) is the same as no yaw (no grip).
- **binary**: exactly 32 bytes, four little-endian IEEE-754 doubles ``t, x, y, z`` (``struct``
  format ``<d3d``), exactly 40 bytes, ``t, x, y, z, yaw`` (``<d4d``), or exactly 48 bytes,
  ``t, x, y, z, yaw, grip`` (``<d5d``; a NaN yaw there means no yaw). A valid binary sample
  never starts with ``{`` *and* ends with ``}``, since that last byte would make ``z`` (``yaw``,
  ``grip``) larger than 1e290.

A sample without a yaw means "no yaw input" (so does a NaN yaw); in yaw mode the operator's yaw is
then NaN until a sample carries one. A sample without a grip (or with a NaN grip) leaves the grip
command as it was (open until a sample carries one). A sample is **garbage** (counted and
ignored) when it does not decode, when ``t`` or ``p`` is not finite or ``yaw`` is infinite, when
``grip`` is infinite or outside [0, 1], when ``p`` lies outside the
workspace box, or when its time breaks the order rule of the timing mode (see
:class:`PoseStream`).

Supervision (what the robot does when the stream stops): the stream is *ok* while the newest good
sample is at most ``timeout`` seconds old. A ramp ``r ∈ [0, 1]`` moves linearly towards 1 at rate
``1/resume_time`` while the stream is ok and towards 0 at rate ``1/stop_time`` while it is not,
and the robot's velocity command is multiplied by ``s = r² (3 − 2 r)`` (smoothstep: the speed
falls and rises with zero slope at both ends). So after the last good sample at ``t_g`` the
command is exactly zero from ``t_g + timeout + stop_time`` on (control updates on a grid of the
control period ``h`` detect the loss up to ``h`` late and the ramp needs whole updates; the
velocity stage takes the gated command at the next update, one more ``h``: hence "the command
sent to the robot is zero no later than ``t_g + timeout + stop_time + 2h``"); the robot then holds
still. The ramp starts at
0, so the robot waits for the stream's first sample.

Pure Python and numpy; the Drake adapter is :mod:`maples_drake.systems.udp_operator`.
"""

import json
import math
import struct
from dataclasses import dataclass, field

import numpy as np

BINARY_FORMAT = struct.Struct("<d3d")
"""The binary datagram: little-endian doubles ``t, x, y, z`` (32 bytes)."""
BINARY_FORMAT_YAW = struct.Struct("<d4d")
"""The binary datagram with a yaw: little-endian doubles ``t, x, y, z, yaw`` (40 bytes)."""
BINARY_FORMAT_GRIP = struct.Struct("<d5d")
"""The binary datagram with a grip: little-endian doubles ``t, x, y, z, yaw, grip`` (48 bytes;
``yaw`` NaN for none)."""

TIMING_MODES = ("arrival", "timestamp")

DEFAULT_PORT = 5005
LOOPBACK = "127.0.0.1"


@dataclass
class PoseStream:
    """The UDP operator pose stream (scenario section ``pose_stream``)."""

    host: str = LOOPBACK
    """Address the receiver binds to; loopback by default (a bridge on the same machine)."""
    port: int = DEFAULT_PORT
    """UDP port; 0 lets the operating system pick a free one."""
    timing: str = "arrival"
    """``arrival``: each control update applies the newest good sample that has arrived (live
    bridges; ``t`` must increase within a stream, and a stream that timed out may restart its
    clock). ``timestamp``: ``t`` is simulation time; a sample is applied at the first control
    update at or after ``t`` (lock-step replays and tests: deterministic)."""
    timeout: float = 0.1
    """The stream is lost when its newest good sample is older than this (s)."""
    stop_time: float = 0.5
    """Time over which the command ramps down to zero once the stream is lost (s)."""
    resume_time: float = 0.5
    """Time over which the command ramps back up once good samples return (s)."""
    max_lead: float = 1.0
    """How far a sample's time may run ahead: in ``timestamp`` mode of the simulation time, in
    ``arrival`` mode of the elapsed simulation time since the last good sample (s). Protects the
    order rule against one wild timestamp."""
    workspace_min: list[float] = field(default_factory=lambda: [-1.0, -1.0, -0.1])
    """(3) lower corner of the box a position must lie in (m, W)."""
    workspace_max: list[float] = field(default_factory=lambda: [1.0, 1.0, 1.2])
    """(3) upper corner of that box (m, W)."""

    def validate(self) -> list[tuple[str, str]]:
        """Problems as ``(field, message)`` pairs; empty when the configuration is usable."""
        problems = []
        if self.timing not in TIMING_MODES:
            problems.append(
                ("timing", f"unknown timing {self.timing!r}; use one of {TIMING_MODES}")
            )
        if not 0 <= self.port <= 65535:
            problems.append(("port", f"must be in 0..65535, got {self.port}"))
        for name in ("timeout", "stop_time", "resume_time", "max_lead"):
            if not getattr(self, name) > 0.0:
                problems.append((name, f"must be positive, got {getattr(self, name)}"))
        for name in ("workspace_min", "workspace_max"):
            if len(getattr(self, name)) != 3:
                problems.append((name, f"expected 3 numbers, got {len(getattr(self, name))}"))
        if not problems and not np.all(np.less(self.workspace_min, self.workspace_max)):
            problems.append(("workspace_max", "must exceed workspace_min on every axis"))
        return problems


# ---------------------------------------------------------------------------------------------
# The datagram format
# ---------------------------------------------------------------------------------------------


class BadDatagram(ValueError):
    """A datagram that is not a pose sample."""


def encode_json(
    t: float, p: np.ndarray, yaw: float | None = None, grip: float | None = None
) -> bytes:
    """One JSON datagram for the sample ``(t, p)``, with ``"yaw"`` when ``yaw`` (rad) is given and
    ``"grip"`` when ``grip`` (0 open … 1 closed) is."""
    sample = {"t": float(t), "p": [float(v) for v in p]}
    if yaw is not None:
        sample["yaw"] = float(yaw)
    if grip is not None:
        sample["grip"] = float(grip)
    return json.dumps(sample).encode()


def encode_binary(
    t: float, p: np.ndarray, yaw: float | None = None, grip: float | None = None
) -> bytes:
    """One binary datagram for the sample ``(t, p)``: 32 bytes, 40 with ``yaw`` (rad), 48 with
    ``grip`` (and the yaw, NaN when none)."""
    if grip is not None:
        yaw = math.nan if yaw is None else float(yaw)
        return BINARY_FORMAT_GRIP.pack(float(t), *(float(v) for v in p), yaw, float(grip))
    if yaw is None:
        return BINARY_FORMAT.pack(float(t), *(float(v) for v in p))
    return BINARY_FORMAT_YAW.pack(float(t), *(float(v) for v in p), float(yaw))


def decode(datagram: bytes) -> tuple[float, np.ndarray]:
    """``(t, p)`` of a datagram in either encoding (a yaw is decoded and dropped; see
    :func:`decode_sample`); raises :class:`BadDatagram`."""
    t, p, _ = decode_sample(datagram)
    return t, p


def decode_sample(datagram: bytes) -> tuple[float, np.ndarray, float]:
    """``(t, p, yaw)`` of a datagram in either encoding, ``yaw`` NaN when the sample has none (a
    grip is decoded and dropped; see :func:`decode_command`); raises :class:`BadDatagram`.

    Only the encoding is checked here (not finiteness or ranges; see :func:`check`).
    """
    t, p, yaw, _ = decode_command(datagram)
    return t, p, yaw


def decode_command(datagram: bytes) -> tuple[float, np.ndarray, float, float]:
    """``(t, p, yaw, grip)`` of a datagram in either encoding, ``yaw`` and ``grip`` NaN when the
    sample has none; raises :class:`BadDatagram`.

    Only the encoding is checked here (not finiteness or ranges; see :func:`check`).
    """
    text = datagram.strip()
    if text.startswith(b"{") and text.endswith(b"}"):
        try:
            data = json.loads(text)
            t, p, yaw, grip = data["t"], data["p"], data.get("yaw"), data.get("grip")
            if isinstance(t, bool) or not isinstance(t, int | float):
                raise TypeError("t")
            if not isinstance(p, list) or len(p) != 3:
                raise TypeError("p")
            if any(isinstance(v, bool) or not isinstance(v, int | float) for v in p):
                raise TypeError("p")
            if yaw is not None and (isinstance(yaw, bool) or not isinstance(yaw, int | float)):
                raise TypeError("yaw")
            if grip is not None and (isinstance(grip, bool) or not isinstance(grip, int | float)):
                raise TypeError("grip")
        except (ValueError, KeyError, TypeError, AttributeError) as error:
            raise BadDatagram(f"bad JSON sample: {error}") from None
        yaw = math.nan if yaw is None else float(yaw)
        return float(t), np.array(p, dtype=float), yaw, math.nan if grip is None else float(grip)
    if len(datagram) == BINARY_FORMAT.size:
        t, x, y, z = BINARY_FORMAT.unpack(datagram)
        return t, np.array([x, y, z]), math.nan, math.nan
    if len(datagram) == BINARY_FORMAT_YAW.size:
        t, x, y, z, yaw = BINARY_FORMAT_YAW.unpack(datagram)
        return t, np.array([x, y, z]), yaw, math.nan
    if len(datagram) == BINARY_FORMAT_GRIP.size:
        t, x, y, z, yaw, grip = BINARY_FORMAT_GRIP.unpack(datagram)
        return t, np.array([x, y, z]), yaw, grip
    raise BadDatagram(
        f"neither a JSON sample nor {BINARY_FORMAT.size}, {BINARY_FORMAT_YAW.size} or "
        f"{BINARY_FORMAT_GRIP.size} binary bytes"
    )


def check(
    t: float,
    p: np.ndarray,
    *,
    config: PoseStream,
    now: float,
    last_t: float,
    last_good_time: float,
    yaw: float = math.nan,
    grip: float = math.nan,
) -> str | None:
    """Why the decoded sample ``(t, p[, yaw, grip])`` is garbage, or None when it is good.

    Args:
        t, p: the sample. config: the stream's rules. now: simulation time (s).
        last_t: time of the last accepted sample (``-inf`` when none, or when the order rule was
            reset). last_good_time: simulation time when the last good sample applied.
        yaw: the sample's yaw (rad), NaN for none.
        grip: the sample's grip command, NaN for none.
    """
    if not math.isfinite(t):
        return "t not finite"
    if not np.all(np.isfinite(p)):
        return "p not finite"
    if math.isinf(yaw):
        return "yaw not finite"
    if not math.isnan(grip) and not 0.0 <= grip <= 1.0:
        return "grip outside [0, 1]"
    if np.any(p < config.workspace_min) or np.any(p > config.workspace_max):
        return "p outside the workspace"
    if not t > last_t:
        return "t not increasing"
    if config.timing == "timestamp":
        if t > now + config.max_lead:
            return "t too far ahead of the simulation time"
    elif math.isfinite(last_t) and t - last_t > (now - last_good_time) + config.max_lead:
        return "t jumps ahead of the elapsed time"
    return None


def smoothstep(r: float) -> float:
    """``r² (3 − 2r)`` for ``r`` clipped to [0, 1]: the command scale of a ramp value."""
    r = min(1.0, max(0.0, r))
    return r * r * (3.0 - 2.0 * r)


def ramp_step(r: float, ok: bool, *, period: float, config: PoseStream) -> float:
    """The ramp one control ``period`` later: towards 1 while ``ok``, towards 0 otherwise.

    Snaps to exactly 0 or 1 within 1e-9, so that a whole number of updates ends the ramp.
    """
    if ok:
        r += period / config.resume_time
    else:
        r -= period / config.stop_time
    if r < 1e-9:
        return 0.0
    if r > 1.0 - 1e-9:
        return 1.0
    return r


def stop_deadline(config: PoseStream, period: float) -> float:
    """Longest time (s) from the last good sample to an exactly zero gated command: the documented
    ``timeout + stop_time + period`` (see the module docstring; the robot's velocity stage takes
    it one period later)."""
    return config.timeout + config.stop_time + period
