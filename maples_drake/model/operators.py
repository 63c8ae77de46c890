"""Operator trajectories: the CSV format (docs/live.md, 'Operator recordings'), synthetic demonstrations, augmentation.

An operator trajectory is the operator's measured hand position over time, ``t: (T,)`` seconds,
strictly increasing, and ``positions: (T, 3)`` metres in the world frame W, optionally with the
hand's yaw ``yaw: (T,)`` in radians about W z (:mod:`maples_drake.base.yaw`), and optionally the
grip command ``grip: (T,)``, 0 open … 1 closed, for an arm with a gripper. On disk it is a CSV file
with the header ``t,x,y,z`` (no yaw input), ``t,x,y,z,yaw``, ``t,x,y,z,grip`` or
``t,x,y,z,yaw,grip`` and one row per sample.

Synthetic demonstrations imitate a person reaching for a goal in VR: a minimum-jerk reach along a
gently curved path that stops 1-4 cm short of the goal (people stop near, not on, the target and
let the assistance finish the job), optional hesitation pauses and a little tremor. They stand in
for recorded demonstrations in tests, simulations and training data (Algorithm 1, docs/learning.md),
which also uses the augmentation helpers at the end of this module (scaling and rotating about the
goal, translating). :func:`synthetic_pick_and_place` chains such reaches into a pick and place,
with the grip command: approach, descend, dwell and close, lift, carry, lower, open, retreat.

Pure numpy; nothing here imports Drake.
"""

from __future__ import annotations

import bisect
import csv
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.signal

from maples_drake.base import yaw as yaw_math
from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text

#: The exact CSV header (docs/live.md, 'Operator recordings').
CSV_HEADER = ("t", "x", "y", "z")
#: The header of a recording that carries the operator's yaw too (radians, any branch).
CSV_HEADER_YAW = ("t", "x", "y", "z", "yaw")
#: The headers of a recording with the grip command (0 open … 1 closed), after the yaw if any.
CSV_HEADER_GRIP = ("t", "x", "y", "z", "grip")
CSV_HEADER_YAW_GRIP = ("t", "x", "y", "z", "yaw", "grip")
CSV_HEADERS = (CSV_HEADER, CSV_HEADER_YAW, CSV_HEADER_GRIP, CSV_HEADER_YAW_GRIP)

#: Fewest samples a trajectory may have (linear interpolation needs two).
MIN_SAMPLES = 2

#: A coordinate beyond this many metres from the world origin is taken as a units mistake: a UR5
#: reaches about 0.85 m, so 5 m means the file is almost certainly in millimetres.
MAX_ABS_COORDINATE_M = 5.0


# ---------------------------------------------------------------------------------------------
# The trajectory
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OperatorTrajectory:
    """Operator positions sampled over time; immutable, validated on construction.

    Attributes:
        t: (T,) sample times in seconds, strictly increasing, ``T ≥ 2``.
        positions: (T, 3) operator positions in metres, world frame W.
        yaw: (T,) the operator's yaw about W z in radians (any branch: a recording may wrap at
            ±π), or ``None``: no yaw input (:meth:`yaw_at` is then NaN).
        grip: (T,) the grip command, each in [0, 1] (0 open … 1 closed), or ``None``: no grip
            input (:meth:`grip_at` is then NaN).

    Raises:
        InputError: naming the field (``t``, ``positions``, ``yaw`` or ``grip``) when the data is
            malformed.
    """

    t: np.ndarray
    positions: np.ndarray
    yaw: np.ndarray | None = None
    grip: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=float)
        positions = np.array(self.positions, dtype=float)
        _check_samples(t, positions, source=None)
        t.setflags(write=False)
        positions.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "positions", positions)
        # The times as a list too, for position_at's scalar path (bisect on floats, no numpy).
        object.__setattr__(self, "_times", t.tolist())
        if self.yaw is not None:
            yaw = np.array(self.yaw, dtype=float)
            _check_yaw(yaw, len(t), source=None)
            yaw.setflags(write=False)
            object.__setattr__(self, "yaw", yaw)
            # Interpolation runs on the unwrapped samples: between two samples the yaw turns
            # the short way round, also across ±π.
            unwrapped = yaw_math.unwrap(yaw)
            unwrapped.setflags(write=False)
            object.__setattr__(self, "_unwrapped_yaw", unwrapped)
        if self.grip is not None:
            grip = np.array(self.grip, dtype=float)
            _check_grip(grip, len(t), source=None)
            grip.setflags(write=False)
            object.__setattr__(self, "grip", grip)

    @property
    def has_yaw(self) -> bool:
        """Whether the trajectory carries the operator's yaw."""
        return self.yaw is not None

    @property
    def has_grip(self) -> bool:
        """Whether the trajectory carries the grip command."""
        return self.grip is not None

    @property
    def start_time(self) -> float:
        """Time of the first sample, seconds."""
        return float(self.t[0])

    @property
    def end_time(self) -> float:
        """Time of the last sample, seconds."""
        return float(self.t[-1])

    @property
    def duration(self) -> float:
        """``end_time - start_time`` in seconds."""
        return float(self.t[-1] - self.t[0])

    def position_at(self, t: float | np.ndarray) -> np.ndarray:
        """Position at time(s) ``t`` by linear interpolation between samples.

        Before the first sample the first position is held, after the last sample the last one.

        Args:
            t: scalar or (K,) times in seconds (the trajectory's own clock).

        Returns:
            (3,) for a scalar ``t``, else (K, 3), metres.
        """
        if np.ndim(t) == 0:
            return self._position_at_scalar(float(t))
        times = self.t
        clipped = np.clip(t, times[0], times[-1])
        k = np.searchsorted(times, clipped, side="right") - 1
        k = np.clip(k, 0, len(times) - 2)
        fraction = (clipped - times[k]) / (times[k + 1] - times[k])
        before, after = self.positions[k], self.positions[k + 1]
        return before + np.asarray(fraction)[..., None] * (after - before)

    def _position_at_scalar(self, t: float) -> np.ndarray:
        """:meth:`position_at` of one time, in Python floats: the same arithmetic (so the same
        bits) as the array path, in a few microseconds instead of tens."""
        times = self._times
        first, last = times[0], times[-1]
        clipped = first if t < first else last if t > last else t
        k = min(max(bisect.bisect_right(times, clipped) - 1, 0), len(times) - 2)
        fraction = (clipped - times[k]) / (times[k + 1] - times[k])
        before, after = self.positions[k], self.positions[k + 1]
        return before + fraction * (after - before)

    def yaw_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """The operator's yaw at time(s) ``t`` (rad, in (−π, π]): linear interpolation of the
        unwrapped samples (the short way round between two samples), wrapped; the end samples
        are held outside the trajectory. NaN (or all NaN) when the trajectory has no yaw.

        Args:
            t: scalar or (K,) times in seconds (the trajectory's own clock).
        """
        if self.yaw is None:
            return math.nan if np.ndim(t) == 0 else np.full(np.shape(t), np.nan)
        return yaw_math.wrap(np.interp(t, self.t, self._unwrapped_yaw))

    def grip_at(self, t: float | np.ndarray) -> float | np.ndarray:
        """The grip command at time(s) ``t`` (0 open … 1 closed): the latest sample at or before
        ``t`` (a command holds until the next one, as a button's state does; no blend between a
        release and a press), the first sample before the trajectory. NaN (or all NaN) when the
        trajectory has no grip.

        Args:
            t: scalar or (K,) times in seconds (the trajectory's own clock).
        """
        if self.grip is None:
            return math.nan if np.ndim(t) == 0 else np.full(np.shape(t), np.nan)
        k = np.clip(np.searchsorted(self.t, t, side="right") - 1, 0, len(self.t) - 1)
        return float(self.grip[k]) if np.ndim(t) == 0 else self.grip[k]

    def with_positions(self, positions: np.ndarray) -> OperatorTrajectory:
        """The same sample times (and yaw and grip) with new (T, 3) positions."""
        return OperatorTrajectory(t=self.t, positions=positions, yaw=self.yaw, grip=self.grip)

    def with_yaw(self, yaw: np.ndarray | None) -> OperatorTrajectory:
        """The same samples with a new (T,) yaw (rad), or none (``None``)."""
        return OperatorTrajectory(t=self.t, positions=self.positions, yaw=yaw, grip=self.grip)

    def with_grip(self, grip: np.ndarray | None) -> OperatorTrajectory:
        """The same samples with a new (T,) grip command, or none (``None``)."""
        return OperatorTrajectory(t=self.t, positions=self.positions, yaw=self.yaw, grip=grip)


def check_samples(
    t: np.ndarray,
    positions: np.ndarray,
    *,
    yaw: np.ndarray | None = None,
    source: str | Path | None = None,
) -> None:
    """The checks of a trajectory's samples, for readers of other formats (ROS bags): ``t`` (T,)
    strictly increasing and finite, ``positions`` (T, 3) finite metres (not millimetres),
    ``T ≥ 2``, and ``yaw`` (T,) finite, if given.

    Raises:
        InputError: naming ``source``, the field and the first bad sample.
    """
    t = np.asarray(t, dtype=float)
    _check_samples(t, np.asarray(positions, dtype=float), source=source)
    if yaw is not None:
        _check_yaw(np.asarray(yaw, dtype=float), len(t), source=source)


def _check_yaw(yaw: np.ndarray, count: int, source: str | Path | None) -> None:
    """Raise :class:`InputError` unless ``yaw`` is (count,) finite radians."""
    if yaw.shape != (count,):
        raise InputError(
            f"must have shape ({count},) to match t, got {yaw.shape}", source=source, field="yaw"
        )
    if not np.all(np.isfinite(yaw)):
        row = _first(~np.isfinite(yaw))
        raise InputError(
            f"sample {row} is not finite ({float(yaw[row])})", source=source, field="yaw"
        )


def _check_grip(grip: np.ndarray, count: int, source: str | Path | None) -> None:
    """Raise :class:`InputError` unless ``grip`` is (count,) finite values in [0, 1]."""
    if grip.shape != (count,):
        raise InputError(
            f"must have shape ({count},) to match t, got {grip.shape}", source=source, field="grip"
        )
    bad = ~(np.isfinite(grip) & (grip >= 0.0) & (grip <= 1.0))
    if np.any(bad):
        row = _first(bad)
        raise InputError(
            f"sample {row} = {float(grip[row])} is outside [0, 1] (0 open … 1 closed)",
            source=source,
            field="grip",
        )


def _check_samples(t: np.ndarray, positions: np.ndarray, source: str | Path | None) -> None:
    """Raise :class:`InputError` unless ``t`` (T,) and ``positions`` (T, 3) form a trajectory."""
    if t.ndim != 1:
        raise InputError(
            f"must be a 1-D array of times, got shape {t.shape}", source=source, field="t"
        )
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) != len(t):
        raise InputError(
            f"must have shape ({len(t)}, 3) to match t, got {positions.shape}",
            source=source,
            field="positions",
        )
    if len(t) < MIN_SAMPLES:
        raise InputError(
            f"needs at least {MIN_SAMPLES} samples, got {len(t)}", source=source, field="t"
        )
    if not np.all(np.isfinite(t)):
        raise InputError(
            f"sample {_first(~np.isfinite(t))} is not finite", source=source, field="t"
        )
    if not np.all(np.isfinite(positions)):
        row, axis = np.argwhere(~np.isfinite(positions))[0]
        raise InputError(
            f"sample {row} is not finite ({float(positions[row, axis])})",
            source=source,
            field=CSV_HEADER[1 + axis],
        )
    steps = np.diff(t)
    if np.any(steps <= 0.0):
        k = _first(steps <= 0.0) + 1
        raise InputError(
            f"sample {k}: t = {float(t[k])!r} s is not greater than the previous "
            f"t = {float(t[k - 1])!r} s (times must be strictly increasing)",
            source=source,
            field="t",
        )
    too_far = np.abs(positions) > MAX_ABS_COORDINATE_M
    if np.any(too_far):
        row, axis = np.argwhere(too_far)[0]
        raise InputError(
            f"sample {row}: |{CSV_HEADER[1 + axis]}| = {abs(positions[row, axis]):g} > "
            f"{MAX_ABS_COORDINATE_M:g} m; positions look like millimetres, they must be metres",
            source=source,
            field=CSV_HEADER[1 + axis],
        )


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


# ---------------------------------------------------------------------------------------------
# CSV files (docs/live.md, 'Operator recordings')
# ---------------------------------------------------------------------------------------------


def read_operator_csv(path: str | Path) -> OperatorTrajectory:
    """Read an operator trajectory CSV: header ``t,x,y,z`` (seconds and metres; no yaw input) or
    ``t,x,y,z,yaw`` (the operator's yaw about W z in radians, any branch), each optionally with a
    last column ``grip`` (the grip command, 0 open … 1 closed).

    Blank lines are skipped; whitespace around a value (or a UTF-8 byte-order mark) is ignored.
    Line numbers in error messages count the header as line 1.

    Raises:
        InputError: naming the file and the field (and line) for an unreadable or empty file, a
            wrong header, a row without 4 (5, 6) values, a non-numeric or non-finite value, times
            that do not strictly increase, fewer than 2 rows, coordinates beyond 5 m
            (millimetres), or a grip outside [0, 1].
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read the file: {error}", source=path) from None
    rows = [(number, row) for number, row in enumerate(csv.reader(text.splitlines()), 1) if row]
    if not rows:
        raise InputError(
            f"the file is empty; expected the header '{','.join(CSV_HEADER)}' and at least "
            f"{MIN_SAMPLES} rows",
            source=path,
        )
    number, header = rows[0]
    names = tuple(name.strip() for name in header)
    if names not in CSV_HEADERS:
        choices = [f"'{','.join(h)}'" for h in CSV_HEADERS]
        raise InputError(
            f"line {number}: the header must be exactly {', '.join(choices[:-1])} or "
            f"{choices[-1]}, got '{','.join(header)}'",
            source=path,
            field="header",
        )
    data = np.empty((len(rows) - 1, len(names)))
    for k, (number, row) in enumerate(rows[1:]):
        if len(row) != len(names):
            raise InputError(
                f"line {number}: expected {len(names)} values ({','.join(names)}), got {len(row)}",
                source=path,
            )
        for j, (name, cell) in enumerate(zip(names, row, strict=True)):
            try:
                value = float(cell)
            except ValueError:
                raise InputError(
                    f"line {number}: not a number: {cell.strip()!r}", source=path, field=name
                ) from None
            if not math.isfinite(value):
                raise InputError(
                    f"line {number}: not a finite number: {cell.strip()!r}", source=path, field=name
                )
            data[k, j] = value
    if len(data) < MIN_SAMPLES:
        raise InputError(
            f"needs at least {MIN_SAMPLES} rows of samples, got {len(data)}", source=path, field="t"
        )
    line_numbers = [number for number, _ in rows[1:]]
    steps = np.diff(data[:, 0])
    if np.any(steps <= 0.0):
        k = _first(steps <= 0.0) + 1
        raise InputError(
            f"line {line_numbers[k]}: t = {float(data[k, 0])!r} s is not greater than the previous "
            f"t = {float(data[k - 1, 0])!r} s (times must be strictly increasing)",
            source=path,
            field="t",
        )
    too_far = np.abs(data[:, 1:4]) > MAX_ABS_COORDINATE_M
    if np.any(too_far):
        k, axis = np.argwhere(too_far)[0]
        name = CSV_HEADER[1 + axis]
        raise InputError(
            f"line {line_numbers[k]}: |{name}| = {abs(data[k, 1 + axis]):g} > "
            f"{MAX_ABS_COORDINATE_M:g} m; the file looks like it is in millimetres, positions "
            "must be in metres",
            source=path,
            field=name,
        )
    yaw = data[:, names.index("yaw")] if "yaw" in names else None
    grip = None
    if "grip" in names:
        grip = data[:, names.index("grip")]
        outside = ~((grip >= 0.0) & (grip <= 1.0))
        if np.any(outside):
            k = _first(outside)
            raise InputError(
                f"line {line_numbers[k]}: grip = {float(grip[k])!r} is outside [0, 1] "
                "(0 open … 1 closed)",
                source=path,
                field="grip",
            )
    return OperatorTrajectory(t=data[:, 0], positions=data[:, 1:4], yaw=yaw, grip=grip)


def write_operator_csv(path: str | Path, trajectory: OperatorTrajectory) -> None:
    """Write ``trajectory`` as an operator CSV (with a ``yaw`` column when it has a yaw, then a
    ``grip`` column when it has a grip), atomically.

    The rows go to a temporary file beside ``path`` that replaces ``path`` only once complete, so
    a failure leaves any previous file untouched and no partial file behind. Values are written
    with the shortest repr that reads back to the same float (an exact round trip).
    """
    path = Path(path)
    _check_samples(trajectory.t, trajectory.positions, source=path)
    columns = [trajectory.t, trajectory.positions]
    header = CSV_HEADER
    if trajectory.has_yaw:
        columns.append(trajectory.yaw)
        header = CSV_HEADER_YAW
    if trajectory.has_grip:
        columns.append(trajectory.grip)
        header = (*header, "grip")
    lines = [",".join(header)]
    data = np.column_stack(columns).tolist()
    lines.extend(",".join(map(repr, row)) for row in data)
    atomic_write_text(path, "\n".join(lines) + "\n")


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile ``s = 10τ³ − 15τ⁴ + 6τ⁵`` on ``τ ∈ [0, 1]`` (clipped outside).

    ``s``, ``ds/dτ`` and ``d²s/dτ²`` are 0 at ``τ = 0`` and (1, 0, 0) at ``τ = 1``; the peak of
    ``ds/dτ`` is 15/8 at ``τ = ½`` (Flash and Hogan, 1985).
    """
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))


def synthetic_reach(
    start: np.ndarray,
    goal: np.ndarray,
    *,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    duration: float | None = None,
    mean_speed: float = 0.25,
    sample_rate: float = 90.0,
    stop_distance: tuple[float, float] = (0.01, 0.04),
    curvature: tuple[float, float] = (0.0, 0.25),
    pauses: int = 0,
    pause_duration: tuple[float, float] = (0.15, 0.5),
    lead_time: float = 0.0,
    hold_time: float = 0.5,
    tremor_std: float = 0.001,
    tremor_time_constant: float = 0.05,
    start_time: float = 0.0,
    horizontal_bump: bool = False,
) -> OperatorTrajectory:
    """A seeded, human-like reach from ``start`` towards ``goal`` (positions in metres, W).

    The hand rests at ``start`` for ``lead_time``, then moves along a curved path to a stop point
    ``goal + d·n`` (``d`` drawn from ``stop_distance``, ``n`` a random unit vector on the side of
    the goal facing the start: the hand stops short), and rests there for ``hold_time``. The path is
    the straight segment plus a lateral bump ``4 h s (1 − s)`` perpendicular to it, of peak height
    ``h`` = (a draw from ``curvature``) × the straight distance, in a random direction. Progress
    ``s`` along the path follows a minimum-jerk profile, split into ``pauses + 1`` sub-movements
    with a rest between them, so velocity and acceleration are zero at the start, at each pause
    and at the stop. Tremor is Gaussian white noise passed twice through a first-order low-pass,
    starting from zero (so the first sample is exactly ``start``).

    Exactly one of ``seed`` and ``rng`` must be given; the same seed gives the same trajectory.

    Args:
        start: (3,) start position, m.
        goal: (3,) goal position, m.
        seed: integer seed of a fresh ``numpy.random.default_rng``.
        rng: a generator to draw from instead (advanced by the call).
        duration: time of the reaching movement itself in s, pauses and rests excluded; ``None``
            derives it from ``mean_speed``.
        mean_speed: path length / movement time in m/s when ``duration`` is ``None`` (the peak
            speed of a straight minimum-jerk reach is 1.875 times this).
        sample_rate: samples per second, Hz.
        stop_distance: (low, high) range of the stop point's distance from the goal, m.
        curvature: (low, high) range of the bump height as a fraction of the straight distance.
        pauses: number of hesitation pauses during the reach.
        pause_duration: (low, high) range of each pause, s.
        lead_time: rest at ``start`` before moving, s.
        hold_time: rest at the stop point after arriving, s.
        tremor_std: stationary standard deviation of the tremor per axis, m (0 disables it).
        tremor_time_constant: time constant of each low-pass stage, s.
        start_time: time of the first sample, s.
        horizontal_bump: the bump's direction is horizontal (perpendicular to the chord and to W
            z; the same draws, so the same seed gives the same timing), for a hand that carries
            something over an obstacle; a vertical chord keeps the random direction.

    Returns:
        The sampled trajectory, ``lead_time + duration + pauses + hold_time`` long.
    """
    if (seed is None) == (rng is None):
        raise ValueError("synthetic_reach: give exactly one of seed= and rng=")
    checks = {
        "sample_rate > 0": sample_rate > 0.0,
        "mean_speed > 0": duration is not None or mean_speed > 0.0,
        "duration > 0": duration is None or duration > 0.0,
        "0 <= stop_distance[0] <= stop_distance[1]": 0.0 <= stop_distance[0] <= stop_distance[1],
        "0 <= curvature[0] <= curvature[1]": 0.0 <= curvature[0] <= curvature[1],
        "pauses >= 0": pauses >= 0,
        "0 <= pause_duration[0] <= pause_duration[1]": 0.0
        <= pause_duration[0]
        <= pause_duration[1],
        "lead_time >= 0 and hold_time >= 0": lead_time >= 0.0 and hold_time >= 0.0,
        "tremor_std >= 0 and tremor_time_constant > 0": tremor_std >= 0.0
        and tremor_time_constant > 0.0,
    }
    failed = [condition for condition, ok in checks.items() if not ok]
    if failed:
        raise ValueError(f"synthetic_reach: need {', '.join(failed)}")
    rng = np.random.default_rng(seed) if rng is None else rng
    start = np.asarray(start, dtype=float).reshape(3)
    goal = np.asarray(goal, dtype=float).reshape(3)

    # Stop point: short of the goal, on the side facing the start.
    offset = _random_unit_vector(rng)
    towards_start = start - goal
    if offset @ towards_start < 0.0:
        offset = -offset
    stop = goal + rng.uniform(*stop_distance) * offset

    # Curved path p(s) = start + s (stop - start) + 4 h s (1 - s) n, with n ⟂ (stop - start).
    chord = stop - start
    distance = float(np.linalg.norm(chord))
    lateral = _random_unit_vector(rng)
    if distance > 0.0:
        direction = chord / distance
        lateral = lateral - (lateral @ direction) * direction
        lateral /= np.linalg.norm(lateral)
        across = np.cross(direction, [0.0, 0.0, 1.0])  # horizontal, ⟂ the chord
        if horizontal_bump and np.linalg.norm(across) > 1e-6:
            across /= np.linalg.norm(across)
            lateral = across if lateral @ across >= 0.0 else -across
    bump = rng.uniform(*curvature) * distance * lateral  # (3,) h n

    def path(s: np.ndarray) -> np.ndarray:  # (K,) -> (K, 3)
        return start + np.outer(s, chord) + np.outer(4.0 * s * (1.0 - s), bump)

    if duration is None:
        fine = path(np.linspace(0.0, 1.0, 257))
        length = float(np.linalg.norm(np.diff(fine, axis=0), axis=1).sum())
        duration = length / mean_speed
    duration = max(duration, 1.0 / sample_rate)  # start == stop: a token movement of one sample

    # Sub-movements: split points in s, each sub-movement timed by its share of s.
    splits = np.sort(rng.uniform(0.2, 0.8, size=pauses))
    s_knots = np.concatenate([[0.0], splits, [1.0]])
    move_times = duration * np.diff(s_knots)
    rests = rng.uniform(*pause_duration, size=pauses)
    begin = lead_time + np.concatenate([[0.0], np.cumsum(move_times[:-1] + rests)])
    total = begin[-1] + move_times[-1] + hold_time

    times = np.arange(int(math.floor(total * sample_rate + 1e-9)) + 1) / sample_rate  # (T,)
    s = np.zeros_like(times)
    for t0, T, ds in zip(begin, move_times, np.diff(s_knots), strict=True):
        s += ds * minimum_jerk((times - t0) / T)
    tremor = _tremor(rng, len(times), tremor_std, tremor_time_constant * sample_rate)
    positions = path(s) + tremor
    return OperatorTrajectory(t=start_time + times, positions=positions)


def synthetic_pick_and_place(
    start: np.ndarray,
    blocks: np.ndarray,
    places: np.ndarray,
    *,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    mean_speed: float = 0.25,
    sample_rate: float = 90.0,
    stop_distance: tuple[float, float] = (0.01, 0.04),
    curvature: tuple[float, float] = (0.0, 0.25),
    carry_curvature: tuple[float, float] = (0.0, 0.1),
    pauses: int = 0,
    pause_duration: tuple[float, float] = (0.15, 0.5),
    tremor_std: float = 0.001,
    tremor_time_constant: float = 0.05,
    lead_time: float = 0.3,
    approach_height: float = 0.12,
    dwell_time: tuple[float, float] = (0.3, 0.6),
    grip_ramp: float = 0.0,
    grasp_time: tuple[float, float] = (0.7, 1.0),
    lift_height: float = 0.10,
    carry_height: float = 0.0,
    release_dwell: tuple[float, float] = (0.2, 0.5),
    release_time: tuple[float, float] = (0.5, 0.8),
    retreat_height: float = 0.08,
    hold_time: float = 0.5,
    yaws: np.ndarray | None = None,
    overshoot: tuple[float, float] | None = None,
    overshoot_return_speed: float = 0.08,
    start_time: float = 0.0,
) -> OperatorTrajectory:
    """A seeded, human-like pick and place of ``blocks`` (N, 3) into ``places`` (N, 3), one block
    after another, from ``start`` (3,): positions in metres, W; ``blocks`` are the grasp points
    (the blocks' centres) and one (3,) block or place is taken as N = 1. The trajectory carries the
    grip command (0 open … 1 closed), and the yaw too when ``yaws`` is given.

    Each block is a chain of :func:`synthetic_reach` legs, each starting where the last ended (so
    its imprecision, tremor and curvature are those of the reach operators):

    1. *approach*: to ``approach_height`` above the block (skipped when 0), stopping a
       ``stop_distance`` off that point, as a reach does, along a path whose bump is horizontal
       (a hand coming down on a block from the side would push it with the open fingers);
    2. *descend*: to the block, stopping a ``stop_distance`` off it on the side it came from;
       the hand rests there for a ``dwell_time``, then the grip closes (a step, or a linear ramp of
       ``grip_ramp`` s), and the hand keeps still for a ``grasp_time`` (the fingers travel and
       settle) after it is fully closed;
    3. *lift*: straight up (the stop exact, curvature at most 5 %) to ``lift_height`` above the
       grasp, or to the place goal's height or ``carry_height`` (m, W z) if higher;
    4. *carry*: to the place goal, stopping a ``stop_distance`` off it, along a path whose bump
       (a draw from ``carry_curvature``) is horizontal, so that the block is not carried down
       into the box's wall (with a ``carry_height`` above the place goal: to the point that high
       above it, the stop exact, then down to the place goal, stopping a ``stop_distance`` off
       it, as a hand lowers a block into a box); the hand rests for a ``release_dwell``, the grip
       opens (step or ramp) and the hand keeps still for a ``release_time`` after it is fully
       open;
    5. *retreat*: straight up by ``retreat_height`` (the stop exact).

    After the last block the hand rests for ``hold_time``. Rests and stops are drawn uniformly
    from their (low, high) ranges. With ``yaws`` (N,) rad the operator's yaw starts at 0 and
    turns to ``yaws[i]`` during block i's first leg (a minimum-jerk profile over the leg's
    movement) and holds it until the next block's first leg. With ``overshoot`` (low, high) m the
    approach and the carry legs first go that far past their goal (horizontally, as the
    ``overshooting`` surrogate does) and come back at ``overshoot_return_speed``; the descent to
    the block never overshoots (it would knock the block over).

    Exactly one of ``seed`` and ``rng`` must be given; the same seed gives the same trajectory.
    ``mean_speed``, ``sample_rate``, ``pauses`` (per approach, descent and carry leg),
    ``pause_duration``, ``tremor_std``, ``tremor_time_constant``, ``lead_time`` and ``start_time``
    are as in :func:`synthetic_reach` (the lead time only before the first block).

    Returns:
        The sampled trajectory, with the grip (and yaw) channel; the first sample is ``start``.
    """
    if (seed is None) == (rng is None):
        raise ValueError("synthetic_pick_and_place: give exactly one of seed= and rng=")
    blocks = np.asarray(blocks, dtype=float).reshape(-1, 3)
    places = np.asarray(places, dtype=float).reshape(-1, 3)
    if len(places) == 1:
        places = np.repeat(places, len(blocks), axis=0)
    ranges = dict(
        dwell_time=dwell_time,
        grasp_time=grasp_time,
        release_dwell=release_dwell,
        release_time=release_time,
        carry_curvature=carry_curvature,
    )
    checks = {
        "at least one block": len(blocks) >= 1,
        "one place per block (or one place)": len(places) == len(blocks),
        "grip_ramp >= 0": grip_ramp >= 0.0,
        "approach_height, lift_height, carry_height, retreat_height >= 0": min(
            approach_height, lift_height, carry_height, retreat_height
        )
        >= 0.0,
        "yaws of shape (N,)": yaws is None or np.shape(yaws) == (len(blocks),),
        **{f"0 <= {name}[0] <= {name}[1]": 0.0 <= r[0] <= r[1] for name, r in ranges.items()},
    }
    failed = [condition for condition, ok in checks.items() if not ok]
    if failed:
        raise ValueError(f"synthetic_pick_and_place: need {', '.join(failed)}")
    rng = np.random.default_rng(seed) if rng is None else rng
    step = 1.0 / sample_rate
    common = dict(
        mean_speed=mean_speed,
        sample_rate=sample_rate,
        tremor_std=tremor_std,
        tremor_time_constant=tremor_time_constant,
    )
    straight = (0.0, min(curvature[1], 0.05))
    legs: list[OperatorTrajectory] = []
    closes: list[float] = []  # when the grip starts to close (s), one per block
    opens: list[float] = []
    turns: list[tuple[float, float, float]] = []  # (begin, end, target) of each yaw turn

    def leg(goal: np.ndarray, hold: float, **options) -> OperatorTrajectory:
        position = np.asarray(start, dtype=float).reshape(3) if not legs else legs[-1].positions[-1]
        begin = start_time if not legs else legs[-1].end_time + step
        options = {**common, "stop_distance": stop_distance, "curvature": curvature, **options}
        lead = options.pop("lead_time", 0.0)
        bounce = options.pop("overshoot", None)
        if bounce is not None:
            horizontal = (goal - position) * [1.0, 1.0, 0.0]
            norm = float(np.linalg.norm(horizontal))
            horizontal = horizontal / norm if norm > 1e-6 else np.array([1.0, 0.0, 0.0])
            beyond = goal + rng.uniform(*bounce) * horizontal
            out = synthetic_reach(
                position,
                beyond,
                rng=rng,
                start_time=begin,
                lead_time=lead,
                hold_time=0.2,
                **{**options, "stop_distance": (0.0, 0.0)},
            )
            legs.append(out)
            position, begin, lead = out.positions[-1], out.end_time + step, 0.0
            options = {**options, "mean_speed": overshoot_return_speed, "curvature": straight}
        piece = synthetic_reach(
            position, goal, rng=rng, start_time=begin, lead_time=lead, hold_time=hold, **options
        )
        legs.append(piece)
        return piece

    for i, (block, place) in enumerate(zip(blocks, places, strict=True)):
        first_leg_begin = start_time if not legs else legs[-1].end_time + step
        lead = lead_time if i == 0 else 0.0
        approach_options = dict(pauses=pauses, pause_duration=pause_duration, overshoot=overshoot)
        if approach_height > 0.0:
            leg(
                block + [0.0, 0.0, approach_height],
                0.0,
                lead_time=lead,
                horizontal_bump=True,
                **approach_options,
            )
            lead = 0.0
            first_leg_end = legs[-1].end_time
        dwell = rng.uniform(*dwell_time)
        grasp = rng.uniform(*grasp_time)
        descent = leg(
            block,
            dwell + grip_ramp + grasp + step,
            lead_time=lead,
            pauses=pauses,
            pause_duration=pause_duration,
        )
        if approach_height == 0.0:
            first_leg_end = descent.end_time - (dwell + grip_ramp + grasp + step)
        closes.append(descent.end_time - grip_ramp - grasp)
        if yaws is not None:
            turns.append((first_leg_begin + (lead_time if i == 0 else 0.0), first_leg_end, yaws[i]))
        grasped = descent.positions[-1]
        carry_z = max(grasped[2] + lift_height, place[2], carry_height)
        leg(
            np.array([grasped[0], grasped[1], carry_z]),
            0.0,
            stop_distance=(0.0, 0.0),
            curvature=straight,
        )
        release = rng.uniform(*release_dwell)
        wait = rng.uniform(*release_time)
        carry_options = dict(
            curvature=carry_curvature,
            horizontal_bump=True,
            pauses=pauses,
            pause_duration=pause_duration,
            overshoot=overshoot,
        )
        if carry_height > place[2]:  # over the place goal at the carry height, then down to it
            over = np.array([place[0], place[1], carry_z])
            leg(over, 0.0, stop_distance=(0.0, 0.0), **carry_options)
            carry_options = dict(curvature=straight, pauses=pauses, pause_duration=pause_duration)
        carry = leg(place, release + grip_ramp + wait + step, **carry_options)
        opens.append(carry.end_time - grip_ramp - wait)
        released = carry.positions[-1]
        last = i == len(blocks) - 1
        leg(
            released + [0.0, 0.0, retreat_height],
            hold_time if last else 0.0,
            stop_distance=(0.0, 0.0),
            curvature=straight,
        )

    t = np.concatenate([piece.t for piece in legs])
    positions = np.concatenate([piece.positions for piece in legs])
    grip = np.zeros_like(t)
    for close, open_ in zip(closes, opens, strict=True):
        grip += _ramp(t, close, grip_ramp) - _ramp(t, open_, grip_ramp)
    trajectory = OperatorTrajectory(t=t, positions=positions, grip=np.clip(grip, 0.0, 1.0))
    if yaws is None:
        return trajectory
    yaw = np.zeros_like(t)
    previous = 0.0
    for begin, end, target in turns:
        progress = minimum_jerk((t - begin) / max(end - begin, step))
        yaw = np.where(t >= begin, previous + progress * (target - previous), yaw)
        previous = float(target)
    return trajectory.with_yaw(yaw)


def _ramp(t: np.ndarray, begin: float, duration: float) -> np.ndarray:
    """(T,) 0 before ``begin``, 1 from ``begin + duration`` on, linear between (a step at ``begin``
    when ``duration`` is 0)."""
    if duration <= 0.0:
        return (t >= begin - 1e-9).astype(float)
    return np.clip((t - begin) / duration, 0.0, 1.0)


def carry_with_goal(
    reach: OperatorTrajectory,
    goal_position: Callable[[np.ndarray], np.ndarray],
    *,
    lead_time: float,
    hold_time: float,
) -> OperatorTrajectory:
    """A reach for a moving goal: ``reach`` (towards the goal where it is at the reach's first
    sample, as :func:`synthetic_reach` builds it) carried along with the goal's motion.

    ``o(t) = r(t) + s(t) (g(t) − g(t_0))`` with ``r`` the static reach, ``g`` the goal's path and
    ``s = minimum_jerk((t − t_0 − lead_time) / T)`` the progress of the movement (``T`` the
    reach's duration less ``lead_time`` and ``hold_time``, pauses included): the hand rests at the
    start during the lead time, moves to where the goal goes, arrives at rest relative to the goal
    at the same stop offset and follows it through the hold. Velocity and acceleration stay
    continuous (``s`` is a minimum-jerk profile); a goal at rest gives ``reach`` itself.

    Args:
        reach: the static reach (its tremor is kept).
        goal_position: times (K,) in s -> goal positions (K, 3) in m (the goal's path).
        lead_time, hold_time: the reach's rest before and after the movement, s.
    """
    t = reach.t
    moving = reach.duration - lead_time - hold_time
    if not moving > 0.0:
        raise ValueError("carry_with_goal: the reach must move for longer than zero seconds")
    progress = minimum_jerk((t - t[0] - lead_time) / moving)  # (T,)
    goal = np.asarray(goal_position(t), dtype=float).reshape(len(t), 3)  # (T, 3)
    return reach.with_positions(reach.positions + progress[:, None] * (goal - goal[0]))


def _random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    while True:
        v = rng.standard_normal(3)
        norm = np.linalg.norm(v)
        if norm > 1e-6:
            return v / norm


def _tremor(rng: np.random.Generator, count: int, std: float, steps_per_tau: float) -> np.ndarray:
    """(count, 3) coloured noise: white noise through two first-order low-passes, from rest.

    Each stage is ``y_k = φ y_{k−1} + e_k`` with ``φ = exp(−1/(τ f_s))`` (``steps_per_tau = τ f_s``).
    The impulse response of the two in series is ``(k + 1) φ^k``, so the stationary variance is
    ``σ_e² Σ (k+1)² φ^{2k} = σ_e² (1 + φ²)/(1 − φ²)³``; ``σ_e`` is chosen to make the stationary
    std equal ``std``. The first sample's noise is zero (the filters start at rest).
    """
    if std == 0.0 or count == 0:
        return np.zeros((count, 3))
    phi = math.exp(-1.0 / steps_per_tau) if steps_per_tau > 0.0 else 0.0
    gain = math.sqrt((1.0 - phi * phi) ** 3 / (1.0 + phi * phi))
    white = rng.standard_normal((count, 3)) * (std * gain)
    white[0] = 0.0
    low_pass = ([1.0], [1.0, -phi])
    return scipy.signal.lfilter(*low_pass, scipy.signal.lfilter(*low_pass, white, axis=0), axis=0)


# ---------------------------------------------------------------------------------------------
# Augmentation (paper section III-C: "scaling and rotation ... about the goal", and translation)
# ---------------------------------------------------------------------------------------------


def scale_about_goal(
    trajectory: OperatorTrajectory, goal: np.ndarray, scale: float
) -> OperatorTrajectory:
    """Positions ``g + scale (p − g)``; the times are kept, so speeds scale too.

    Args:
        goal: (3,) centre of the scaling, m.
        scale: positive factor (distances to the goal, the stop offset included, are multiplied).
    """
    if not scale > 0.0:
        raise ValueError(f"scale_about_goal: scale must be positive, got {scale}")
    goal = np.asarray(goal, dtype=float).reshape(3)
    return trajectory.with_positions(goal + scale * (trajectory.positions - goal))


def rotate_about_goal(
    trajectory: OperatorTrajectory,
    goal: np.ndarray,
    angle: float,
    *,
    axis: np.ndarray = (0.0, 0.0, 1.0),
) -> OperatorTrajectory:
    """Positions rotated by ``angle`` (radians, right-handed) about the line through ``goal``;
    a yaw turns with them (``yaw + angle`` about +z, ``yaw − angle`` about −z).

    Args:
        goal: (3,) a point on the rotation axis, m.
        angle: rotation angle in radians.
        axis: (3,) axis direction in W (normalised here); vertical by default.

    Raises:
        ValueError: a trajectory with a yaw and an axis that is not vertical (the yaw about W z
            of a hand turned about a tilted axis is not defined by the angle alone).
    """
    goal = np.asarray(goal, dtype=float).reshape(3)
    rotation = axis_angle_rotation(axis, angle)
    rotated = trajectory.with_positions(goal + (trajectory.positions - goal) @ rotation.T)
    if not trajectory.has_yaw:
        return rotated
    direction = np.asarray(axis, dtype=float).reshape(3)
    direction = direction / np.linalg.norm(direction)
    if abs(abs(direction[2]) - 1.0) > 1e-12:
        raise ValueError("rotate_about_goal: a trajectory with a yaw turns about a vertical axis")
    return rotated.with_yaw(trajectory.yaw + (angle if direction[2] > 0.0 else -angle))


def translate(trajectory: OperatorTrajectory, offset: np.ndarray) -> OperatorTrajectory:
    """Positions ``p + offset``; ``offset`` (3,) in metres."""
    return trajectory.with_positions(
        trajectory.positions + np.asarray(offset, dtype=float).reshape(3)
    )


def axis_angle_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """(3, 3) rotation matrix of ``angle`` radians about ``axis`` (Rodrigues' formula)."""
    axis = np.asarray(axis, dtype=float).reshape(3)
    norm = np.linalg.norm(axis)
    if norm == 0.0:
        raise ValueError("axis_angle_rotation: the axis must be non-zero")
    kx, ky, kz = axis / norm
    K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)
