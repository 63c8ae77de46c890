"""One simulated episode, sampled once per control step, and its ``trajectory.csv`` (docs/evaluation.md, 'Files simulate writes').

Notation: ``T`` control steps of period ``dt`` seconds, ``G`` goals. Positions are in the world
frame W in metres, velocities in m/s. Per step ``k`` the log holds the measured operator position,
the Kalman reference ``x_{d,0}`` and its velocity ``u_{d,0}``, the measured ``tool0`` position, the
commanded tool velocity ``u`` and the goal weight ``w_0`` of paper eq. 2. Goals that move (or
appear) carry their path: the goal positions at every step and which goals were valid (present)
then; every distance to a goal is then to where the goal was at that step, and a goal that is not
valid at a step is infinitely far (never the nearest, never reached).

``trajectory.csv`` carries only the columns of :data:`TRAJECTORY_HEADER`; a log read back from it
has ``reference_velocity``, ``controller_ms`` and ``constraint_violation`` set to ``None`` (not
recorded), and the metrics that need them report ``None``.

In yaw mode (docs/orientation.md, :mod:`maples_drake.base.yaw`) the log also carries, per step,
the operator's measured yaw (NaN: no yaw input), the reference yaw ``ψ_{d,0}``, the robot's
measured tool yaw, all in (−π, π] rad, and the yaw-rate command sent (rad/s), plus each goal's
grasp yaw and symmetry; ``trajectory.csv`` then has the columns :data:`YAW_COLUMNS` after the
others (``op_yaw`` is written ``nan`` where there was no yaw input). A position-only log and its
file are exactly as before.

Every file is written atomically (:func:`maples_drake.base.files.atomic_write`): a failure at any point
leaves the previous file (or no file) and no temporary behind.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write

TRAJECTORY_CSV = "trajectory.csv"
"""File name of the per-step trajectory inside an episode's output directory."""

TRAJECTORY_HEADER = (
    "t",
    "op_x",
    "op_y",
    "op_z",
    "ref_x",
    "ref_y",
    "ref_z",
    "robot_x",
    "robot_y",
    "robot_z",
    "u_x",
    "u_y",
    "u_z",
    "w",
)
"""Columns of ``trajectory.csv``, in order (docs/evaluation.md, 'Files simulate writes')."""

YAW_COLUMNS = ("op_yaw", "ref_yaw", "robot_yaw", "omega")
"""Columns that yaw mode adds after :data:`TRAJECTORY_HEADER` (rad, rad, rad, rad/s)."""

GRIP_COLUMNS = ("grip", "gripper_width")
"""Columns that a gripper adds last (the grip command 0 … 1, the measured finger width in m)."""


# ---------------------------------------------------------------------------------------------
# The episode log
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True, eq=False)
class EpisodeLog:
    """One episode sampled once per control step (``T`` steps, ``G`` goals).

    Arrays are converted to float64 and their shapes checked on construction; a mismatch raises
    :class:`~maples_drake.base.errors.InputError` naming the field.
    """

    t: np.ndarray
    """(T,) time of each control step in seconds, strictly increasing."""
    operator: np.ndarray
    """(T, 3) measured operator position in W, metres."""
    reference: np.ndarray
    """(T, 3) Kalman operator reference ``x_{d,0}`` in W, metres."""
    robot: np.ndarray
    """(T, 3) measured ``tool0`` position in W, metres."""
    command: np.ndarray
    """(T, 3) commanded tool velocity ``u`` in W, m/s."""
    weight: np.ndarray
    """(T,) goal weight ``w_0`` (1 = follow the operator, 0 = go to the goal), dimensionless."""
    goals: np.ndarray
    """(G, 3) goal positions in W, metres (moving goals: where they are at the last step)."""
    dt: float
    """Control period in seconds."""
    controller: str = "unknown"
    """Controller kind that produced the episode: ``policy``, ``mpc``, ``teleop`` or ``blend``."""
    reference_velocity: np.ndarray | None = None
    """(T, 3) Kalman operator velocity ``u_{d,0}`` in W, m/s, or ``None`` if not recorded."""
    controller_ms: np.ndarray | None = None
    """(T,) wall time of each control step in milliseconds (NaN where a step has none recorded,
    e.g. the first row, logged before any update), or ``None`` if not recorded."""
    constraint_violation: np.ndarray | None = None
    """(T,) ``max_j max(c_j, 0)`` over the constraints at each step, metres; ``None`` if not
    recorded."""
    goal_path: np.ndarray | None = None
    """(T, G, 3) goal positions in W at each step, metres, for goals that move; ``None``: the
    goals stood at ``goals`` throughout."""
    goal_valid: np.ndarray | None = None
    """(T, G) bool, whether each goal was valid (present) at each step; ``None``: always (only
    with ``goal_path``)."""
    operator_yaw: np.ndarray | None = None
    """(T,) yaw mode: the operator's measured yaw (rad, (−π, π]; NaN where there was no yaw
    input); ``None`` in position-only mode (as the next five)."""
    reference_yaw: np.ndarray | None = None
    """(T,) the Kalman yaw reference ``ψ_{d,0}`` wrapped to (−π, π], rad."""
    robot_yaw: np.ndarray | None = None
    """(T,) the measured tool yaw ψ, rad, in (−π, π]; its presence marks a yaw-mode log."""
    yaw_rate_command: np.ndarray | None = None
    """(T,) the yaw-rate command ω sent to the robot (after the safety stage), rad/s."""
    goal_yaws: np.ndarray | None = None
    """(G,) each goal's grasp yaw ψ_g, rad (``None``: unknown, no yaw metrics)."""
    goal_symmetry: np.ndarray | None = None
    """(G,) each goal's n-fold grasp symmetry (with ``goal_yaws``; integers ≥ 1)."""
    grip: np.ndarray | None = None
    """(T,) with a gripper: the operator's grip command, 0 open … 1 closed; ``None`` without."""
    gripper_width: np.ndarray | None = None
    """(T,) with a gripper: the measured width between the fingertips, m."""
    objects: np.ndarray | None = None
    """(T, B, 3) with free bodies (the pick-and-place scene): each body's position in W, m."""
    object_yaws: np.ndarray | None = None
    """(T, B) their yaws about W z, rad."""
    object_names: tuple[str, ...] = ()
    """The B free bodies' names (model instance names), for ``objects.csv``."""
    gripper_contact: np.ndarray | None = None
    """(T, B) with a gripper and free bodies: the magnitude of the gripper's contact force on
    each body, N."""
    phase: np.ndarray | None = None
    """(T, 7) with the pick-and-place phase: its ``phase`` output (phase code, held object, and
    the counts of grasps, releases, drops, closes on nothing and objects placed)."""
    joint_positions: np.ndarray | None = None
    """(T, n) the arm's measured joint positions (rad; the plant's position order), or ``None``
    if not recorded. Not written to ``trajectory.csv``; ``episode.mcap`` draws the arm's links
    from them (:mod:`maples_drake.model.episode_mcap`)."""

    def __post_init__(self) -> None:
        t = _as_float(self.t, "t", ndim=1)
        num_steps = len(t)
        if num_steps == 0:
            raise InputError("episode has no control steps", source="EpisodeLog", field="t")
        if np.any(np.diff(t) <= 0.0):
            raise InputError("times must be strictly increasing", source="EpisodeLog", field="t")
        object.__setattr__(self, "t", t)
        for name in ("operator", "reference", "robot", "command"):
            value = _as_float(
                getattr(self, name), name, (num_steps, 3), allow_nan=name == "operator"
            )
            object.__setattr__(self, name, value)
        object.__setattr__(self, "weight", _as_float(self.weight, "weight", (num_steps,)))
        goals = _as_float(self.goals, "goals", ndim=2)
        if goals.shape[1] != 3 or len(goals) == 0:
            raise InputError(
                f"expected shape (G, 3) with G ≥ 1, got {goals.shape}",
                source="EpisodeLog",
                field="goals",
            )
        object.__setattr__(self, "goals", goals)
        if not (np.isfinite(self.dt) and self.dt > 0.0):
            raise InputError(f"must be positive, got {self.dt}", source="EpisodeLog", field="dt")
        object.__setattr__(self, "dt", float(self.dt))
        optional_shapes = {
            "reference_velocity": (num_steps, 3),
            "controller_ms": (num_steps,),
            "constraint_violation": (num_steps,),
        }
        for name, shape in optional_shapes.items():
            value = getattr(self, name)
            if value is not None:
                allow_nan = name == "controller_ms"
                object.__setattr__(self, name, _as_float(value, name, shape, allow_nan=allow_nan))
        if self.goal_path is not None:
            path = _as_float(self.goal_path, "goal_path", (num_steps, *goals.shape))
            object.__setattr__(self, "goal_path", path)
        if self.goal_valid is not None:
            if self.goal_path is None:
                raise InputError("needs goal_path", source="EpisodeLog", field="goal_valid")
            valid = np.array(self.goal_valid, dtype=bool)
            if valid.shape != (num_steps, len(goals)):
                raise InputError(
                    f"expected shape {(num_steps, len(goals))}, got {valid.shape}",
                    source="EpisodeLog",
                    field="goal_valid",
                )
            object.__setattr__(self, "goal_valid", valid)
        self._check_yaw(num_steps, len(goals))
        self._check_pick(num_steps)
        if self.joint_positions is not None:
            joints = _as_float(self.joint_positions, "joint_positions", ndim=2)
            if len(joints) != num_steps:
                raise InputError(
                    f"expected {num_steps} rows, got {joints.shape}",
                    source="EpisodeLog",
                    field="joint_positions",
                )
            object.__setattr__(self, "joint_positions", joints)

    def _check_pick(self, num_steps: int) -> None:
        if (self.grip is None) != (self.gripper_width is None):
            raise InputError(
                "grip and gripper_width go together", source="EpisodeLog", field="grip"
            )
        for name in ("grip", "gripper_width"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _as_float(getattr(self, name), name, (num_steps,)))
        if (self.objects is None) != (self.object_yaws is None):
            raise InputError(
                "objects and object_yaws go together", source="EpisodeLog", field="objects"
            )
        if self.objects is not None:
            objects = _as_float(self.objects, "objects", ndim=3)
            count = objects.shape[1]
            if objects.shape != (num_steps, count, 3) or len(self.object_names) != count:
                raise InputError(
                    f"expected (T, B, 3) with one name per object, got {objects.shape} and"
                    f" {len(self.object_names)} names",
                    source="EpisodeLog",
                    field="objects",
                )
            object.__setattr__(self, "objects", objects)
            yaws = _as_float(self.object_yaws, "object_yaws", (num_steps, count))
            object.__setattr__(self, "object_yaws", yaws)
        if self.phase is not None:
            object.__setattr__(self, "phase", _as_float(self.phase, "phase", (num_steps, 7)))
        if self.gripper_contact is not None:
            shape = (num_steps, len(self.object_names))
            contact = _as_float(self.gripper_contact, "gripper_contact", shape)
            object.__setattr__(self, "gripper_contact", contact)

    def _check_yaw(self, num_steps: int, num_goals: int) -> None:
        yaw_series = ("operator_yaw", "reference_yaw", "robot_yaw", "yaw_rate_command")
        present = [getattr(self, name) is not None for name in yaw_series]
        if any(present) and not all(present):
            missing = [name for name, p in zip(yaw_series, present, strict=True) if not p]
            raise InputError(
                f"a yaw-mode log needs all of {', '.join(yaw_series)}; missing"
                f" {', '.join(missing)}",
                source="EpisodeLog",
                field=missing[0],
            )
        for name in yaw_series:
            if getattr(self, name) is not None:
                value = _as_float(
                    getattr(self, name), name, (num_steps,), allow_nan=name == "operator_yaw"
                )
                object.__setattr__(self, name, value)
        if (self.goal_yaws is None) != (self.goal_symmetry is None):
            raise InputError(
                "goal_yaws and goal_symmetry go together",
                source="EpisodeLog",
                field="goal_symmetry" if self.goal_symmetry is None else "goal_yaws",
            )
        if self.goal_yaws is not None:
            object.__setattr__(
                self, "goal_yaws", _as_float(self.goal_yaws, "goal_yaws", (num_goals,))
            )
            symmetry = _as_float(self.goal_symmetry, "goal_symmetry", (num_goals,))
            if np.any(symmetry < 1.0) or np.any(symmetry != np.round(symmetry)):
                raise InputError(
                    f"must be integers ≥ 1, got {symmetry.tolist()}",
                    source="EpisodeLog",
                    field="goal_symmetry",
                )
            object.__setattr__(self, "goal_symmetry", symmetry)

    @property
    def has_yaw(self) -> bool:
        """Whether this is a yaw-mode log (it carries the yaw series)."""
        return self.robot_yaw is not None

    @property
    def num_steps(self) -> int:
        """Number of control steps ``T``."""
        return len(self.t)

    @property
    def num_goals(self) -> int:
        """Number of goals ``G``."""
        return len(self.goals)

    @property
    def goals_move(self) -> bool:
        """Whether the log carries a goal path (goals that move or appear)."""
        return self.goal_path is not None

    def goal_positions(self) -> np.ndarray:
        """(T, G, 3) goal positions at each step, metres (static goals repeated)."""
        if self.goal_path is None:
            return np.broadcast_to(self.goals, (self.num_steps, *self.goals.shape))
        return self.goal_path

    def robot_goal_distances(self) -> np.ndarray:
        """(T, G) distance from the robot to each goal (where it is at that step) in metres;
        infinite where the goal is not valid."""
        return self._distances(self.robot)

    def operator_goal_distances(self) -> np.ndarray:
        """(T, G) distance from the operator to each goal (where it is at that step) in metres;
        infinite where the goal is not valid."""
        return self._distances(self.operator)

    def _distances(self, points: np.ndarray) -> np.ndarray:
        if self.goal_path is None:
            return np.linalg.norm(points[:, None, :] - self.goals[None, :, :], axis=-1)
        distances = np.linalg.norm(points[:, None, :] - self.goal_path, axis=-1)
        if self.goal_valid is not None:
            distances[~self.goal_valid] = np.inf
        return distances


def _as_float(
    value: object,
    name: str,
    shape: tuple[int, ...] | None = None,
    *,
    ndim: int | None = None,
    allow_nan: bool = False,
) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise InputError(f"not a float array ({error})", source="EpisodeLog", field=name) from None
    if shape is not None and array.shape != shape:
        raise InputError(
            f"expected shape {shape}, got {array.shape}", source="EpisodeLog", field=name
        )
    if ndim is not None and array.ndim != ndim:
        raise InputError(
            f"expected a {ndim}-d array, got shape {array.shape}", source="EpisodeLog", field=name
        )
    if allow_nan:  # NaN marks a lost measurement; infinity is still an error
        if np.any(np.isinf(array)):
            raise InputError("contains infinity", source="EpisodeLog", field=name)
    elif not np.all(np.isfinite(array)):
        raise InputError("contains NaN or infinity", source="EpisodeLog", field=name)
    return array


class EpisodeRecorder:
    """Collects one sample per control step and builds the :class:`EpisodeLog` at the end.

    Example::

        recorder = EpisodeRecorder(goals=goals, dt=0.01, controller="mpc")
        for each control step:
            recorder.append(t=t, operator=p_WO, reference=x_d0, robot=p_WT, command=u,
                            reference_velocity=u_d0, weight=w0, controller_ms=ms,
                            constraint_violation=violation)
        log = recorder.finish()
    """

    _OPTIONAL = ("reference_velocity", "controller_ms", "constraint_violation")

    def __init__(self, *, goals: np.ndarray, dt: float, controller: str = "unknown") -> None:
        """``goals`` (G, 3) in metres, ``dt`` the control period in seconds."""
        self._goals = np.array(goals, dtype=np.float64)
        self._dt = dt
        self._controller = controller
        self._columns: dict[str, list] = {
            name: [] for name in ("t", "operator", "reference", "robot", "command", "weight")
        }
        self._columns.update({name: [] for name in self._OPTIONAL})

    def append(
        self,
        *,
        t: float,
        operator: Sequence[float],
        reference: Sequence[float],
        robot: Sequence[float],
        command: Sequence[float],
        weight: float,
        reference_velocity: Sequence[float] | None = None,
        controller_ms: float | None = None,
        constraint_violation: float | None = None,
    ) -> None:
        """Record one control step (positions (3,) in m, velocities (3,) in m/s)."""
        values = dict(
            t=t,
            operator=operator,
            reference=reference,
            robot=robot,
            command=command,
            weight=weight,
            reference_velocity=reference_velocity,
            controller_ms=controller_ms,
            constraint_violation=constraint_violation,
        )
        for name, value in values.items():
            self._columns[name].append(value)

    def __len__(self) -> int:
        return len(self._columns["t"])

    def finish(self) -> EpisodeLog:
        """The log of the steps recorded so far; an optional field is kept only if every step
        recorded it."""
        optional = {}
        for name in self._OPTIONAL:
            column = self._columns[name]
            recorded = len(column) > 0 and all(value is not None for value in column)
            optional[name] = np.array(column, dtype=np.float64) if recorded else None
        return EpisodeLog(
            t=np.array(self._columns["t"], dtype=np.float64),
            operator=np.array(self._columns["operator"], dtype=np.float64).reshape(-1, 3),
            reference=np.array(self._columns["reference"], dtype=np.float64).reshape(-1, 3),
            robot=np.array(self._columns["robot"], dtype=np.float64).reshape(-1, 3),
            command=np.array(self._columns["command"], dtype=np.float64).reshape(-1, 3),
            weight=np.array(self._columns["weight"], dtype=np.float64),
            goals=self._goals,
            dt=self._dt,
            controller=self._controller,
            **optional,
        )


# ---------------------------------------------------------------------------------------------
# trajectory.csv
# ---------------------------------------------------------------------------------------------


def trajectory_header(log: EpisodeLog) -> tuple[str, ...]:
    """The columns of ``log``'s ``trajectory.csv``: :data:`TRAJECTORY_HEADER`, then in yaw mode
    :data:`YAW_COLUMNS`, then with a gripper :data:`GRIP_COLUMNS`."""
    header = TRAJECTORY_HEADER + YAW_COLUMNS if log.has_yaw else TRAJECTORY_HEADER
    return header + GRIP_COLUMNS if log.grip is not None else header


def trajectory_table(log: EpisodeLog) -> np.ndarray:
    """(T, 14) the columns of :data:`TRAJECTORY_HEADER` for ``log`` ((T, 18) in yaw mode, with
    :data:`YAW_COLUMNS`)."""
    columns = [log.t, log.operator, log.reference, log.robot, log.command, log.weight]
    if log.has_yaw:
        columns += [log.operator_yaw, log.reference_yaw, log.robot_yaw, log.yaw_rate_command]
    if log.grip is not None:
        columns += [log.grip, log.gripper_width]
    return np.column_stack(columns)


def _write_rows(file: TextIO, table: np.ndarray) -> None:
    # %.17g round-trips float64 exactly.
    np.savetxt(file, table, fmt="%.17g", delimiter=",")


def write_trajectory_csv(log: EpisodeLog, path: str | Path) -> Path:
    """Write ``log`` as ``trajectory.csv`` (header :data:`TRAJECTORY_HEADER`, plus
    :data:`YAW_COLUMNS` in yaw mode; one row per control step, float64 exact) atomically.
    ``path`` is the file; its directory must exist. Returns ``path``."""
    table = trajectory_table(log)
    header = trajectory_header(log)

    def write(file: TextIO) -> None:
        file.write(",".join(header) + "\n")
        _write_rows(file, table)

    return atomic_write(path, write)


def read_trajectory_csv(
    path: str | Path,
    *,
    goals: np.ndarray,
    dt: float | None = None,
    controller: str = "unknown",
    goal_yaws: np.ndarray | None = None,
    goal_symmetry: np.ndarray | None = None,
) -> EpisodeLog:
    """Read a ``trajectory.csv`` written by :func:`write_trajectory_csv`.

    Args:
        path: the CSV file; its first line must be exactly :data:`TRAJECTORY_HEADER`, or it
            followed by :data:`YAW_COLUMNS` (a yaw-mode file; ``op_yaw`` may be NaN).
        goals: (G, 3) goal positions in metres (not stored in the CSV).
        dt: control period in seconds; ``None`` takes the median spacing of ``t`` (a one-row file
            then needs it given).
        controller: controller kind to record in the log.
        goal_yaws, goal_symmetry: (G,) grasp yaws (rad) and symmetries of a yaw-mode file's
            goals (not stored in the CSV either), or ``None``.

    Returns:
        The log, with ``reference_velocity``, ``controller_ms`` and ``constraint_violation``
        ``None`` (the CSV does not carry them).

    Raises:
        InputError: unreadable file, wrong header, a malformed or non-finite row, or times not
            strictly increasing; the message names the file and the field.
    """
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as file:
            header = file.readline().rstrip("\r\n")
            body = file.read()
    except OSError as error:
        raise InputError(f"cannot read ({error.strerror})", source=path) from None
    yaw_header = ",".join(TRAJECTORY_HEADER + YAW_COLUMNS)
    allowed = [
        ",".join(columns)
        for base in (TRAJECTORY_HEADER, TRAJECTORY_HEADER + YAW_COLUMNS)
        for columns in (base, base + GRIP_COLUMNS)
    ]
    if header not in allowed:
        raise InputError(
            f"expected {','.join(TRAJECTORY_HEADER)!r} or {yaw_header!r} (each optionally with"
            f" ',{','.join(GRIP_COLUMNS)}'), got {header!r}",
            source=path,
            field="header",
        )
    names = header.split(",")
    may_be_nan = names.index("op_yaw") if "op_yaw" in names else -1  # no yaw input
    rows = []
    for line_number, line in enumerate(body.splitlines(), start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(names):
            raise InputError(
                f"expected {len(names)} values, got {len(cells)}",
                source=path,
                field=f"line {line_number}",
            )
        try:
            row = [float(cell) for cell in cells]
        except ValueError:
            raise InputError("not a number", source=path, field=f"line {line_number}") from None
        finite = np.isfinite(row)
        if may_be_nan >= 0 and np.isnan(row[may_be_nan]):
            finite[may_be_nan] = True
        if not all(finite):
            raise InputError("NaN or infinity", source=path, field=f"line {line_number}")
        rows.append(row)
    if not rows:
        raise InputError("no data rows", source=path)
    table = np.array(rows)  # (T, 14), or (T, 18) in yaw mode
    t = table[:, 0]
    if np.any(np.diff(t) <= 0.0):
        raise InputError("times must be strictly increasing", source=path, field="t")
    if dt is None:
        if len(t) < 2:
            raise InputError("one row: the control period dt must be given", source=path)
        dt = float(np.median(np.diff(t)))
    yaw = {}
    if "grip" in names:
        k = names.index("grip")
        yaw.update(grip=table[:, k], gripper_width=table[:, k + 1])
    if "op_yaw" in names:
        yaw.update(
            operator_yaw=table[:, 14],
            reference_yaw=table[:, 15],
            robot_yaw=table[:, 16],
            yaw_rate_command=table[:, 17],
            goal_yaws=goal_yaws,
            goal_symmetry=goal_symmetry,
        )
    return EpisodeLog(
        t=t,
        operator=table[:, 1:4],
        reference=table[:, 4:7],
        robot=table[:, 7:10],
        command=table[:, 10:13],
        weight=table[:, 13],
        goals=goals,
        dt=dt,
        controller=controller,
        **yaw,
    )
