"""Pick and place as data: the objects' poses over an episode (``objects.csv``) and its metrics.

The metrics are computed from what happened to the objects (their positions over time, from the
simulator or a motion-capture log) and from the operator's grip command, never from the
assistance's own phase estimate, so that they can judge it. Per object:

- **picked**: lifted at least ``lift_height`` (3 cm) above where it rested at the start, for at
  least ``lift_time`` (0.5 s) without a break; ``time_to_pick`` is when that lift began (s from
  the episode's start).
- **placed**: it comes to rest inside the place region (an axis-aligned box, the drop box's
  inside) and stays there, at rest (its displacement over ``rest_window`` (0.5 s) — ahead, or
  back at the episode's end — below ``rest_speed`` times that time: a block that chatters a
  millimetre or two on the box's floor at the 20 ms contact step is at rest), until the
  episode ends;
  ``time_to_place`` is when that last stay began.
- **dropped**: after it was picked, it fell back below the lift height outside the place region
  while the grip command was still closed (it slipped out); the count of such falls.
- **peak_contact_force_before_close** (N): the largest gripper–object contact force while the
  grip command was open and had been for at least ``open_time`` (the fingers' travel: a grasp
  being let go is not counted) — the gripper bumping the object before it was told to close
  (clumsiness).

Per episode: ``task_time`` (when the last object was placed; None unless all were; a time
of an object that was not picked or placed is None too, ``null`` in ``metrics.json``) and
``takeover_jump`` (m/s): the largest change of the command between two control steps within
``jump_window`` of a moment the assistance takes over or lets go (the goal weight ``w_0``
crossing ½), beside ``median_jump``, the median change over the whole episode, for scale.

File: ``objects.csv`` with the header :data:`OBJECTS_CSV_HEADER` — one row per object per
trajectory sample (s, the object's model instance name, m, m, m, rad).
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text

OBJECTS_CSV = "objects.csv"
OBJECTS_CSV_HEADER = ("t", "object", "x", "y", "z", "yaw")


@dataclass(frozen=True)
class ObjectLog:
    """The objects' poses at the trajectory's samples.

    Attributes:
        t: (T,) sample times (s). names: the B objects' names (model instance names).
        positions: (T, B, 3) positions in W (m). yaws: (T, B) yaw about W z (rad).
    """

    t: np.ndarray
    names: tuple[str, ...]
    positions: np.ndarray
    yaws: np.ndarray


def write_objects_csv(path: str | Path, log: ObjectLog) -> None:
    """Writes ``objects.csv`` (atomically): rows ordered by time, then object."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(OBJECTS_CSV_HEADER)
    for k, t in enumerate(log.t.tolist()):
        for b, name in enumerate(log.names):
            x, y, z = log.positions[k, b].tolist()
            writer.writerow([repr(t), name, repr(x), repr(y), repr(z), repr(float(log.yaws[k, b]))])
    atomic_write_text(path, out.getvalue())


def read_objects_csv(path: str | Path) -> ObjectLog:
    """Reads an ``objects.csv`` back; an InputError names the file and line of a bad row."""
    path = Path(path)
    try:
        rows = list(csv.reader(path.read_text().splitlines()))
    except OSError as error:
        raise InputError(f"cannot read objects file: {error.strerror}", source=path) from None
    if not rows or tuple(rows[0]) != OBJECTS_CSV_HEADER:
        raise InputError(f"expected the header {','.join(OBJECTS_CSV_HEADER)}", source=path)
    names: list[str] = []
    samples: dict[float, dict[str, list[float]]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(OBJECTS_CSV_HEADER):
            raise InputError(f"line {line}: expected 6 columns, got {len(row)}", source=path)
        try:
            t, x, y, z, yaw = (float(v) for v in (row[0], *row[2:]))
        except ValueError:
            raise InputError(f"line {line}: not a number", source=path) from None
        if not all(math.isfinite(v) for v in (t, x, y, z, yaw)):
            raise InputError(f"line {line}: not finite", source=path)
        if row[1] not in names:
            names.append(row[1])
        samples.setdefault(t, {})[row[1]] = [x, y, z, yaw]
    times = sorted(samples)
    if any(set(samples[t]) != set(names) for t in times):
        raise InputError("every sample time needs one row per object", source=path)
    data = np.array([[samples[t][n] for n in names] for t in times]).reshape(len(times), -1, 4)
    return ObjectLog(np.array(times), tuple(names), data[..., :3].copy(), data[..., 3].copy())


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` index ranges where ``mask`` is True."""
    padded = np.concatenate([[False], mask, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist(), strict=True))


def pick_and_place_metrics(
    objects: ObjectLog,
    *,
    grip: np.ndarray,
    place_region: tuple[np.ndarray, np.ndarray],
    finger_forces: np.ndarray | None = None,
    command: np.ndarray | None = None,
    weight0: np.ndarray | None = None,
    lift_height: float = 0.03,
    lift_time: float = 0.5,
    rest_speed: float = 0.01,
    rest_window: float = 0.5,
    grip_threshold: float = 0.5,
    jump_window: float = 0.1,
    open_time: float = 1.0,
) -> dict:
    """The episode's pick-and-place metrics (the module docstring defines each).

    Args:
        objects: the objects' poses at the T samples.
        grip: (T,) the operator's grip command (0 open … 1 closed).
        place_region: ``(lower, upper)`` corners of the place box (m, W).
        finger_forces: (T, B) finger–object contact force magnitude per object (N), or None.
        command: (T, 3) the velocity command sent (m/s), with ``weight0`` (T,) the goal weight
            at the first knot, for the takeover jump; None to leave it out.
        rest_speed, rest_window: at rest means moving less than ``rest_speed`` (m/s) over
            ``rest_window`` (s).
    """
    t, p = objects.t, objects.positions
    T, B = p.shape[:2]
    lower, upper = (np.asarray(c, dtype=float).reshape(3) for c in place_region)
    closed = np.asarray(grip, dtype=float).reshape(T) >= grip_threshold
    lifted = p[:, :, 2] - p[0, :, 2][None] >= lift_height  # (T, B)
    inside = np.all((p >= lower) & (p <= upper), axis=2)
    speed = np.zeros((T, B))
    if T > 1:
        # Over rest_window: ahead of each sample, back from it where the episode ends sooner.
        m = min(T - 1, max(1, round(rest_window / float(np.median(np.diff(t))))))
        ahead = np.linalg.norm(p[m:] - p[:-m], axis=2) / (t[m:] - t[:-m])[:, None]  # (T−m, B)
        speed[: T - m] = ahead
        speed[T - m :] = ahead[-m:] if T - m >= m else ahead[-1]
    settled_open = ~closed  # open, and not within open_time of the last close
    last_closed = -np.inf
    for k in range(T):
        if closed[k]:
            last_closed = t[k]
        elif t[k] - last_closed < open_time:
            settled_open[k] = False
    per_object = []
    for b in range(B):
        picks = [(s, e) for s, e in _runs(lifted[:, b]) if t[e - 1] - t[s] >= lift_time - 1e-9]
        picked = bool(picks)
        resting_inside = inside[:, b] & (speed[:, b] <= rest_speed)
        runs = _runs(resting_inside)
        placed = bool(runs) and runs[-1][1] == T
        drops = 0
        if picked:
            first = picks[0][0]
            was_up = False
            for k in range(first, T):
                if lifted[k, b]:
                    was_up = True
                elif was_up:
                    was_up = False
                    if closed[k] and not inside[k, b]:
                        drops += 1
        force = None
        if finger_forces is not None:
            open_forces = np.asarray(finger_forces, dtype=float)[settled_open, b]
            force = float(open_forces.max()) if len(open_forces) else 0.0
        per_object.append(
            {
                "object": objects.names[b],
                "picked": picked,
                "placed": placed,
                "dropped": drops,
                "time_to_pick": float(t[picks[0][0]]) if picked else None,
                "time_to_place": float(t[runs[-1][0]]) if placed else None,
                "peak_contact_force_before_close": force,
            }
        )
    result: dict = {
        "objects": per_object,
        "picked": sum(o["picked"] for o in per_object),
        "placed": sum(o["placed"] for o in per_object),
        "dropped": sum(o["dropped"] for o in per_object),
        "task_time": (
            max(o["time_to_place"] for o in per_object)
            if all(o["placed"] for o in per_object)
            else None
        ),
    }
    if command is not None and weight0 is not None and T > 1:
        u = np.asarray(command, dtype=float).reshape(T, -1)
        jumps = np.linalg.norm(np.diff(u, axis=0), axis=1)  # jumps[k]: from sample k to k+1
        w = np.asarray(weight0, dtype=float).reshape(T)
        crossings = np.flatnonzero(np.diff(np.sign(w - 0.5)) != 0)
        near = np.zeros(T - 1, dtype=bool)
        for k in crossings.tolist():
            near |= np.abs(t[:-1] - t[k]) <= jump_window + 1e-12
        result["takeover_jump"] = float(jumps[near].max()) if near.any() else 0.0
        result["median_jump"] = float(np.median(jumps))
    return result
