"""Goals at run time: goal motions, the goal-path CSV, the ``goals`` port layout, and eq. 2 on
goals predicted over the horizon.

Notation (as :mod:`maples_drake.solver.ocp`): ``G`` goal slots ``j``, positions ``g_j`` (m, world frame W),
velocities ``v_j`` (m/s) and a validity flag ``m_j ∈ {0, 1}`` (a masked goal is not there: it is
never selected). Reference knots ``i = 0..N`` spaced ``δt`` apart, knot 0 at the current time.

- Prediction over the horizon (constant velocity): ``ĝ_{j,i} = g_j + i δt v_j``.
- Eq. 2 on the predicted goals: ``w_i = min_{j: m_j = 1} w(x_{d,i}, ĝ_{j,i})`` and ``g*_i`` the
  predicted goal attaining it. With no valid goal the minimum over the empty set is taken as
  ``w_i = 1`` (the limit far from every goal: pure operator tracking) and ``g*_i = x_{d,i}``
  (so the goal term ``(1 − w_i)‖·‖²`` is zero however it is weighted), goal index −1.

The ``goals`` port (:func:`goals_vector`) carries ``G·7`` numbers, one row of 7 per goal slot,
row-major: ``[g_x, g_y, g_z, v_x, v_y, v_z, m]`` (m, m/s, 1 = valid / 0 = masked).

Goal motions (:class:`ConstantVelocityGoals`, :class:`GoalPaths`) give ``(g, v, m)`` at a time
``t`` (s, simulation time). A static goal is a constant-velocity goal with ``v = 0``.

The goal-path CSV (:func:`read_goals_csv`) has the header ``t,goal,x,y,z`` and one row per sample
of one goal (seconds, goal index 0..G−1, metres); rows of different goals may interleave, each
goal's times must strictly increase. Between its samples a goal moves by linear interpolation
(first-order hold); its velocity is that segment's slope. Before its first sample a goal is
masked (not seen yet); after its last sample it stays at its last position, at rest.

Pure numpy plus one numba kernel; nothing here imports Drake.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numba
import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text

#: Numbers per goal slot on the ``goals`` port: position (3), velocity (3), validity (1).
GOAL_ROW = 7

#: The exact header of a goal-path CSV.
GOALS_CSV_HEADER = ("t", "goal", "x", "y", "z")

#: A coordinate beyond this many metres is taken as a units mistake (as for operator CSVs).
MAX_ABS_COORDINATE_M = 5.0


# ---------------------------------------------------------------------------------------------
# The goals port
# ---------------------------------------------------------------------------------------------


def goals_vector(
    positions: np.ndarray, velocities: np.ndarray | None = None, valid: np.ndarray | None = None
) -> np.ndarray:
    """The ``goals`` port value (G·7,) of goal positions (G, 3) in m, velocities (G, 3) in m/s
    (zero if ``None``) and validity (G,) (all valid if ``None``)."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    count = len(positions)
    rows = np.zeros((count, GOAL_ROW))
    rows[:, :3] = positions
    if velocities is not None:
        rows[:, 3:6] = np.asarray(velocities, dtype=float).reshape(count, 3)
    rows[:, 6] = 1.0 if valid is None else np.asarray(valid, dtype=float).reshape(count)
    return rows.reshape(-1)


def split_goals_vector(vector: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions (G, 3), velocities (G, 3) and validity (G,) bool of a ``goals`` port value."""
    rows = np.asarray(vector, dtype=float).reshape(-1, GOAL_ROW)
    return rows[:, :3].copy(), rows[:, 3:6].copy(), rows[:, 6] > 0.5


def predict_goals(
    positions: np.ndarray, velocities: np.ndarray, knots: int, dt: float
) -> np.ndarray:
    """(K, G, 3) goals predicted at constant velocity at the knots ``i = 0..K−1``:
    ``g_j + i δt v_j``. positions, velocities: (G, 3) in m and m/s; dt in s."""
    steps = dt * np.arange(knots, dtype=float)  # (K,)
    return positions[None] + steps[:, None, None] * velocities[None]


@numba.njit(cache=True, nogil=True)
def select_predicted_goals_into(
    points, goals, dt, alpha, beta, weight, index, goal
):  # pragma: no cover - compiled
    """Eq. 2 per knot on goals predicted at constant velocity (module docstring), compiled.

    Args:
        points: (B, K, 3) reference knots ``x_{d,i}`` (C-contiguous float64), knot i at ``i·dt``.
        goals: (B, G, 7) goal rows ``[g, v, m]`` (the ``goals`` port layout), one set per batch.
        dt: knot spacing ``δt`` in s. alpha (1/m), beta: eq. 2's parameters.
        weight (B, K), index (B, K) int64, goal (B, K, 3): written with ``w_i``, the selected
            slot (−1 if none is valid) and its predicted position ``g*_i`` (``x_{d,i}`` if none).

    With every goal valid and at rest this is ``ocp.select_goals_into`` exactly (``g + 0.0 = g``):
    the same squared distances, the same first-of-equals tie rule, the same tanh form of eq. 2.
    """
    for b in range(points.shape[0]):
        for k in range(points.shape[1]):
            lead = k * dt
            best = np.inf
            arg = -1
            bx = 0.0
            by = 0.0
            bz = 0.0
            for j in range(goals.shape[1]):
                if not goals[b, j, 6] > 0.5:
                    continue
                gx = goals[b, j, 0] + lead * goals[b, j, 3]
                gy = goals[b, j, 1] + lead * goals[b, j, 4]
                gz = goals[b, j, 2] + lead * goals[b, j, 5]
                dx = points[b, k, 0] - gx
                dy = points[b, k, 1] - gy
                dz = points[b, k, 2] - gz
                squared = dx * dx + dy * dy + dz * dz
                if squared < best:
                    best = squared
                    arg = j
                    bx = gx
                    by = gy
                    bz = gz
            index[b, k] = arg
            if arg < 0:  # no valid goal: follow the operator
                weight[b, k] = 1.0
                goal[b, k, 0] = points[b, k, 0]
                goal[b, k, 1] = points[b, k, 1]
                goal[b, k, 2] = points[b, k, 2]
            else:
                weight[b, k] = 0.5 * (1.0 + math.tanh(0.5 * (alpha * math.sqrt(best) - beta)))
                goal[b, k, 0] = bx
                goal[b, k, 1] = by
                goal[b, k, 2] = bz


# ---------------------------------------------------------------------------------------------
# Goal motions
# ---------------------------------------------------------------------------------------------


class GoalMotion(Protocol):
    """What a goal source replays: ``G`` goal slots and their state at a time."""

    @property
    def num_goals(self) -> int: ...

    @property
    def is_static(self) -> bool:
        """True when the goals never move nor change validity (the port value is constant)."""
        ...

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (G, 3) m, velocities (G, 3) m/s and validity (G,) bool at time ``t`` (s)."""
        ...


@dataclass(frozen=True)
class ConstantVelocityGoals:
    """Goals ``g_j(t) = g_j(0) + t v_j``, always valid; static when every ``v_j = 0``.

    Attributes:
        positions: (G, 3) positions at ``t = 0``, m.
        velocities: (G, 3) constant velocities, m/s.
    """

    positions: np.ndarray
    velocities: np.ndarray

    def __post_init__(self) -> None:
        positions = np.array(self.positions, dtype=float).reshape(-1, 3)
        velocities = np.array(self.velocities, dtype=float).reshape(positions.shape)
        if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(velocities))):
            raise ValueError("ConstantVelocityGoals: positions and velocities must be finite")
        positions.setflags(write=False)
        velocities.setflags(write=False)
        object.__setattr__(self, "positions", positions)
        object.__setattr__(self, "velocities", velocities)

    @classmethod
    def static(cls, positions: np.ndarray) -> ConstantVelocityGoals:
        """Goals at rest at ``positions`` (G, 3), m."""
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        return cls(positions, np.zeros_like(positions))

    @property
    def num_goals(self) -> int:
        return len(self.positions)

    @property
    def is_static(self) -> bool:
        return not np.any(self.velocities)

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        positions = self.positions + float(t) * self.velocities
        return positions, self.velocities.copy(), np.ones(self.num_goals, dtype=bool)


@dataclass(frozen=True)
class GoalPaths:
    """Goals moving along sampled paths (the goal-path CSV; module docstring for the rules).

    Attributes:
        times: G arrays (S_j,) of sample times, s, strictly increasing, S_j ≥ 1.
        positions: G arrays (S_j, 3) of positions, m.
    """

    times: tuple[np.ndarray, ...]
    positions: tuple[np.ndarray, ...]

    def __post_init__(self) -> None:
        if len(self.times) == 0 or len(self.times) != len(self.positions):
            raise ValueError("GoalPaths: one (times, positions) pair per goal, at least one goal")
        times, positions = [], []
        for j, (t, p) in enumerate(zip(self.times, self.positions, strict=True)):
            t = np.array(t, dtype=float).reshape(-1)
            p = np.array(p, dtype=float).reshape(-1, 3)
            if len(t) == 0 or len(p) != len(t):
                raise ValueError(f"GoalPaths: goal {j} needs S ≥ 1 times and (S, 3) positions")
            if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
                raise ValueError(f"GoalPaths: goal {j} has a non-finite sample")
            if np.any(np.diff(t) <= 0.0):
                raise ValueError(f"GoalPaths: goal {j}'s times must strictly increase")
            t.setflags(write=False)
            p.setflags(write=False)
            times.append(t)
            positions.append(p)
        object.__setattr__(self, "times", tuple(times))
        object.__setattr__(self, "positions", tuple(positions))

    @property
    def num_goals(self) -> int:
        return len(self.times)

    @property
    def is_static(self) -> bool:
        return False  # goals appear at their first sample time

    def first_positions(self) -> np.ndarray:
        """(G, 3) each goal's first sample, m."""
        return np.array([p[0] for p in self.positions])

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        count = self.num_goals
        positions, velocities = np.zeros((count, 3)), np.zeros((count, 3))
        valid = np.zeros(count, dtype=bool)
        for j, (times, samples) in enumerate(zip(self.times, self.positions, strict=True)):
            if t < times[0]:  # not seen yet: masked, shown where it will appear
                positions[j] = samples[0]
                continue
            valid[j] = True
            if t >= times[-1]:  # after the last sample: at rest there
                positions[j] = samples[-1]
                continue
            k = int(np.searchsorted(times, t, side="right")) - 1  # times[k] <= t < times[k+1]
            span = times[k + 1] - times[k]
            slope = (samples[k + 1] - samples[k]) / span
            positions[j] = samples[k] + (t - times[k]) * slope
            velocities[j] = slope
        return positions, velocities, valid


# ---------------------------------------------------------------------------------------------
# The goal-path CSV
# ---------------------------------------------------------------------------------------------


def read_goals_csv(path: str | Path, *, num_goals: int | None = None) -> GoalPaths:
    """Read a goal-path CSV (header ``t,goal,x,y,z``; module docstring).

    Args:
        path: the file. Blank lines are skipped; line numbers count the header as line 1.
        num_goals: when given, the goal indices must be ``0..num_goals−1`` (each with a row);
            otherwise ``G`` is the largest index + 1 and every index below it needs a row.

    Raises:
        InputError: naming the file, the line and the field, for an unreadable or empty file, a
            wrong header, a row without 5 values, a non-numeric or non-finite value, a goal index
            that is not a whole number in range, a goal's times not strictly increasing, a goal
            without rows, or coordinates beyond 5 m (millimetres).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read the file: {error}", source=path) from None
    rows = [(number, row) for number, row in enumerate(csv.reader(text.splitlines()), 1) if row]
    header = ",".join(GOALS_CSV_HEADER)
    if not rows:
        raise InputError(f"the file is empty; expected the header '{header}'", source=path)
    number, names = rows[0]
    if tuple(name.strip() for name in names) != GOALS_CSV_HEADER:
        raise InputError(
            f"line {number}: the header must be exactly '{header}', got '{','.join(names)}'",
            source=path,
            field="header",
        )
    if len(rows) == 1:
        raise InputError("no rows of samples after the header", source=path)
    samples: dict[int, list[tuple[int, float, list[float]]]] = {}
    for number, row in rows[1:]:
        if len(row) != len(GOALS_CSV_HEADER):
            raise InputError(
                f"line {number}: expected {len(GOALS_CSV_HEADER)} values ({header}), got {len(row)}",
                source=path,
            )
        values = []
        for name, cell in zip(GOALS_CSV_HEADER, row, strict=True):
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
            values.append(value)
        t, goal, *position = values
        if goal != int(goal) or goal < 0 or (num_goals is not None and goal >= num_goals):
            allowed = "≥ 0" if num_goals is None else f"in 0..{num_goals - 1}"
            raise InputError(
                f"line {number}: goal index must be a whole number {allowed}, got "
                f"{row[1].strip()!r}",
                source=path,
                field="goal",
            )
        for name, value in zip("xyz", position, strict=True):
            if abs(value) > MAX_ABS_COORDINATE_M:
                raise InputError(
                    f"line {number}: |{name}| = {abs(value):g} > {MAX_ABS_COORDINATE_M:g} m; the "
                    "file looks like it is in millimetres, positions must be in metres",
                    source=path,
                    field=name,
                )
        previous = samples.setdefault(int(goal), [])
        if previous and t <= previous[-1][1]:
            raise InputError(
                f"line {number}: goal {int(goal)}: t = {t!r} s is not greater than its previous "
                f"t = {previous[-1][1]!r} s on line {previous[-1][0]} (each goal's times must "
                "strictly increase)",
                source=path,
                field="t",
            )
        previous.append((number, t, position))
    count = num_goals if num_goals is not None else max(samples) + 1
    missing = [j for j in range(count) if j not in samples]
    if missing:
        raise InputError(
            f"goal {missing[0]} has no rows (goal indices must run 0..{count - 1})",
            source=path,
            field="goal",
        )
    return GoalPaths(
        times=tuple(np.array([s[1] for s in samples[j]]) for j in range(count)),
        positions=tuple(np.array([s[2] for s in samples[j]]) for j in range(count)),
    )


def goal_rows(times: np.ndarray, positions: np.ndarray, valid: np.ndarray) -> list[list[float]]:
    """The rows ``[t, goal, x, y, z]`` of a goal-path CSV for goals logged at ``times`` (T,):
    positions (T, G, 3) m and validity (T, G); a goal's rows are the steps where it is valid."""
    rows = []
    for k, t in enumerate(np.asarray(times, dtype=float).tolist()):
        for j in np.flatnonzero(valid[k]).tolist():
            rows.append([t, float(j), *positions[k, j].tolist()])
    return rows


def write_goals_csv(
    path: str | Path, times: np.ndarray, positions: np.ndarray, valid: np.ndarray
) -> Path:
    """Write logged goals (see :func:`goal_rows`) as a goal-path CSV, atomically; reading it
    back with :func:`read_goals_csv` gives paths through the same samples. Returns ``path``."""
    lines = [",".join(GOALS_CSV_HEADER)]
    for t, j, x, y, z in goal_rows(times, positions, valid):
        lines.append(f"{t!r},{int(j)},{x!r},{y!r},{z!r}")
    return atomic_write_text(path, "\n".join(lines) + "\n")


# ---------------------------------------------------------------------------------------------
# A goal set at one constant velocity, fitted to sampled paths
# ---------------------------------------------------------------------------------------------

#: The largest distance (m) a goal-path sample may lie from the fitted constant-velocity motion.
CONSTANT_VELOCITY_TOLERANCE_M = 1e-3


def fit_constant_velocity(
    paths: GoalPaths,
    *,
    source: str | Path,
    tolerance: float = CONSTANT_VELOCITY_TOLERANCE_M,
) -> ConstantVelocityGoals:
    """The goal set moving together at one constant velocity that fits ``paths`` best.

    Least squares over every sample ``(t_s, p_s)`` of every goal ``j``: minimise
    ``Σ_j Σ_s ‖a_j + t_s v − p_s‖²`` over the goals' positions ``a_j`` at ``t = 0`` and the one
    velocity ``v``. For a given ``v`` the best ``a_j`` is ``p̄_j − t̄_j v`` (the goal's mean
    sample and time), which leaves ``v = Σ (t_s − t̄_j)(p_s − p̄_j) / Σ (t_s − t̄_j)²`` (the sums
    over all samples of all goals); ``v = 0`` where no goal has two samples at different times.

    Raises:
        InputError: naming ``source``, the field ``goal`` and the goal whose sample lies
            farthest from the fitted motion, when that is farther than ``tolerance`` (m): a goal
            that does not move at a constant velocity, or goals that move at different ones.
    """
    t_bar = [float(np.mean(t)) for t in paths.times]
    p_bar = [np.mean(p, axis=0) for p in paths.positions]
    spread = sum(float(np.sum((t - m) ** 2)) for t, m in zip(paths.times, t_bar, strict=True))
    moment = sum(
        ((t - m)[:, None] * (p - c)).sum(axis=0)
        for t, p, m, c in zip(paths.times, paths.positions, t_bar, p_bar, strict=True)
    )
    velocity = moment / spread if spread > 0.0 else np.zeros(3)
    positions = np.array([c - m * velocity for c, m in zip(p_bar, t_bar, strict=True)])
    offs = [
        np.linalg.norm(positions[j] + t[:, None] * velocity - p, axis=-1)
        for j, (t, p) in enumerate(zip(paths.times, paths.positions, strict=True))
    ]
    j = int(np.argmax([off.max() for off in offs]))  # the goal farthest off the fit
    worst = int(np.argmax(offs[j]))
    if offs[j][worst] > tolerance:
        v = ", ".join(f"{value:.4f}" for value in velocity)
        raise InputError(
            f"goal {j} at t = {paths.times[j][worst]:g} s is {1e3 * offs[j][worst]:.1f} mm from"
            f" the motion at one constant velocity fitted to the file's goals (v = ({v}) m/s, by"
            f" least squares); a recording's goals must move together at a constant velocity,"
            f" within {1e3 * tolerance:g} mm",
            source=source,
            field="goal",
        )
    return ConstantVelocityGoals(positions, np.broadcast_to(velocity, positions.shape))
