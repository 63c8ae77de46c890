"""Demonstrations: Algorithm 1's set of operator trajectories, synthetic or recorded.

A :class:`Demonstration` is an operator trajectory sampled every control period, with its goal,
the scene's goal set and where the robot starts; the data drivers replay it. Synthetic reaches
(:func:`sample_demonstrations`) and recordings (:func:`load_recordings`,
:func:`recorded_demonstrations`; ``maples-drake train --demos``) go through the same augmentation
(:func:`augment_demonstration`): scaled and rotated about the goal, tilted and translated, the
scene's other goals moved along.

Decisions where the paper and spec are silent:

- Each demonstration reaches for one goal (the paper trains "using only single goal at a time"),
  but its MPC sees the scene's whole goal set, moved with the demonstration by the same scaling,
  rotations and translation (``DemoConfig.goal_set``; ``"own"`` = its goal only), and selects per
  knot the goal nearest the reference (docs/solver.md, 'The problem'), as the MPC does at run time
  (:mod:`~maples_drake.learning.point_mass_driver`).
- Recorded demonstrations (operator CSVs at any sample rate, docs/live.md) are read and checked by
  :func:`load_recordings` before training: a recording's goal is the metrics' intended goal, the
  scenario goal nearest its final position, and one ending more than ``max_goal_distance`` from
  every goal is an error naming the file (not skipped: a silently dropped file is a surprise). It
  is sampled every control period by :func:`demonstration_from_trajectory`, the operator source's
  sampling (linear interpolation of :meth:`OperatorTrajectory.position_at` at ``k·period`` from
  its first sample), and augmented by :func:`augment_demonstration`, the synthetic reaches' own
  augmentation. Recordings are used in turn (round-robin), each use freshly augmented, so every
  file counts equally; a round's synthetic share is drawn first (:func:`draw_demonstrations`).
- **Moving goals** (issue 24): a demonstration's goal set may move at one constant velocity
  (``Demonstration.goal_velocity``; at ``g + t v``, ``t`` from its first sample): a scenario's
  goals with a ``velocity`` (:func:`scenario_goal_velocity`, the operator carried along by
  :func:`move_goals`), a recording with a goals CSV ``NAME.goals.csv`` beside it (the goal-path
  CSV that ``simulate`` writes as goals.csv; the goals at the one velocity fitted to it by least
  squares, :func:`~maples_drake.model.goals.fit_constant_velocity`, within 1 mm), or the
  conditioned policy's draws (:func:`condition_demonstrations`, for goals at rest only). The
  augmentation maps the moving scene as a whole, so the goals move at ``s Rot v``.
- **Yaw mode** (the scenario's ``yaw.enabled``; issue 14): a demonstration also carries the
  operator's yaw per sample (NaN = no yaw input), the robot's start yaw and the goals' grasp
  yaws and symmetries. The augmentation's turn about the vertical turns the grasp yaws and a
  recorded yaw with the scene. A synthetic reach gets a synthetic yaw
  (:func:`add_synthetic_yaw`): the robot starts at a yaw drawn from ``±start_yaw_deg``, and the
  operator, starting there, turns to roughly the goal's grasp yaw nearest that start — off by an
  angle drawn from ``yaw_offset_deg`` (either sign), on a minimum-jerk profile while the hand
  moves — or (a ``yaw_absent_fraction`` of them) gives no yaw input at all. A recording without a
  yaw column gives no yaw input (its start yaw drawn likewise). All yaw draws come after a
  demonstration's position draws, and none are made outside yaw mode, so position-only
  demonstrations are drawn exactly as before.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.base.yaw import nearest_grasp_yaw, unwrap
from maples_drake.model.bags import is_bag
from maples_drake.model.goals import ConstantVelocityGoals
from maples_drake.model.operators import (
    OperatorTrajectory,
    axis_angle_rotation,
    minimum_jerk,
    rotate_about_goal,
    scale_about_goal,
    synthetic_reach,
    translate,
)


@dataclass(frozen=True)
class Demonstration:
    """One operator demonstration as the drivers replay it.

    Attributes:
        positions: (T, 3) operator measurements, one per control period, m.
        goal: (3,) its goal, m. goal_rotation: (3, 3) the goal's ``ᵍR_b``.
        start: (3,) where the robot (point mass) starts, m.
    """

    positions: np.ndarray
    goal: np.ndarray
    goal_rotation: np.ndarray
    start: np.ndarray
    goals: np.ndarray | None = None
    """(G, 3) the scene's goal set the MPC selects from (``goal`` among them), m; None = ``goal``
    alone."""
    goal_rotations: np.ndarray | None = None
    """(G, 3, 3) their ``ᵍR_b`` (with ``goals``)."""
    yaws: np.ndarray | None = None
    """Yaw mode: (T,) the operator's yaw per sample (rad, continuous; NaN = no yaw input);
    None = a position-only demonstration."""
    start_yaw: float = 0.0
    """Yaw mode: the robot's yaw at the start (rad)."""
    goal_yaw: float = 0.0
    """Yaw mode: its goal's grasp yaw ψ_g (rad)."""
    goal_symmetry: int = 1
    """Yaw mode: its goal's n-fold symmetry."""
    goal_yaws: np.ndarray | None = None
    """Yaw mode: (G,) grasp yaws of ``goals`` (rad)."""
    goal_symmetries: np.ndarray | None = None
    """Yaw mode: (G,) their symmetries."""
    goal_velocity: np.ndarray | None = None
    """(3,) the constant velocity of the whole goal set (a conveyor; m/s): the goals are at
    ``g + t v`` at time ``t`` (s) after the first sample; None = static goals."""
    tuning: np.ndarray | None = None
    """The conditioned policy's training: (3,) ``[β/α (m), α (1/m), ρ = P/Q]`` of this
    demonstration's MPC (its P is ρ Q); None = the scenario's weights."""

    @property
    def has_yaw(self) -> bool:
        return self.yaws is not None

    def goal_set(self) -> tuple[np.ndarray, np.ndarray]:
        """(G, 3) goals and (G, 3, 3) rotations the MPC selects from (its own goal if none)."""
        if self.goals is None:
            return self.goal[None], self.goal_rotation[None]
        return np.asarray(self.goals, dtype=float), np.asarray(self.goal_rotations, dtype=float)

    def goal_grasps(self) -> tuple[np.ndarray, np.ndarray]:
        """Yaw mode: (G,) grasp yaws (rad) and (G,) symmetries of :meth:`goal_set`'s goals."""
        if self.goals is None or self.goal_yaws is None:
            return np.array([self.goal_yaw]), np.array([self.goal_symmetry])
        return np.asarray(self.goal_yaws, dtype=float), np.asarray(self.goal_symmetries)


GOAL_SETS = ("all", "own")


@dataclass(frozen=True)
class DemoConfig:
    """How demonstrations are drawn and augmented; ranges are (low, high), drawn uniformly."""

    mean_speed: tuple[float, float] = (0.15, 0.35)
    """Mean hand speed of the synthetic reach before scaling, m/s."""
    stop_distance: tuple[float, float] = (0.0, 0.045)
    """Where the hand stops short of the goal, m (before scaling)."""
    curvature: tuple[float, float] = (0.0, 0.3)
    """Lateral bump of the path as a fraction of its length."""
    max_pauses: int = 1
    """Hesitation pauses per reach, drawn from 0..max_pauses."""
    lead_time: tuple[float, float] = (0.0, 0.4)
    """Rest before the reach, s."""
    hold_time: tuple[float, float] = (1.0, 2.0)
    """Rest at the end of the reach, s."""
    tremor_std: tuple[float, float] = (0.0, 0.002)
    """Hand tremor, m."""
    scale: tuple[float, float] = (0.6, 1.4)
    """Scaling about the goal (distances and speeds)."""
    rotation_deg: float = 180.0
    """Rotation about the vertical through the goal, drawn from ±this, degrees."""
    tilt_deg: float = 20.0
    """Then a tilt about a random horizontal axis through the goal, up to this, degrees."""
    translation: tuple[float, float, float] = (0.1, 0.1, 0.05)
    """Translation of demonstration and goal: x, y from ±these, z from [0, this], m."""
    start_noise_std: float = 0.06
    """Algorithm 1's start noise: the robot starts at the first point plus N(0, σ²I), m."""
    goal_set: str = "all"
    """Goals the demonstration's MPC selects from, per knot the one nearest the reference:
    ``"all"`` = every goal of the scenario, moved with the demonstration (scaled, rotated and
    translated about its goal as the reach is); ``"own"`` = its own goal only."""
    start_yaw_deg: float = 45.0
    """Yaw mode: the robot's start yaw is drawn from ±this, degrees (the operator starts there)."""
    yaw_offset_deg: tuple[float, float] = (0.0, 35.0)
    """Yaw mode: how far the operator's final yaw is off the goal's grasp yaw nearest the start,
    degrees (drawn, either sign)."""
    yaw_absent_fraction: float = 0.25
    """Yaw mode: share of synthetic operators that give no yaw input."""
    yaw_noise_deg: float = 0.5
    """Yaw mode: white noise on the operator's measured yaw, degrees."""


def demonstration_from_trajectory(
    trajectory: OperatorTrajectory,
    *,
    goal: np.ndarray,
    goal_rotation: np.ndarray | None = None,
    start: np.ndarray | None = None,
    period: float,
) -> Demonstration:
    """A trajectory sampled as the diagram's operator source samples it: at ``k·period`` from
    its first sample, k = 0..floor(duration/period). ``start`` defaults to its first point."""
    steps = int(math.floor(trajectory.duration / period + 1e-9))
    times = trajectory.start_time + period * np.arange(steps + 1)
    positions = trajectory.position_at(times)
    return Demonstration(
        positions=positions,
        goal=np.asarray(goal, dtype=float),
        goal_rotation=np.eye(3) if goal_rotation is None else np.asarray(goal_rotation, float),
        start=positions[0].copy() if start is None else np.asarray(start, dtype=float),
        yaws=unwrap(trajectory.yaw_at(times)) if trajectory.has_yaw else None,
    )


def sample_demonstrations(
    scenario: Scenario,
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
) -> list[Demonstration]:
    """``count`` augmented synthetic reaches towards the scenario's goals.

    Each: a goal drawn uniformly; a :func:`~maples_drake.model.operators.synthetic_reach` from the
    scenario's operator start (default the home tool position) with its parameters drawn from
    ``config``; then scaled about the goal, rotated about the vertical through it, tilted, and
    translated together with the goal (and with the other goals, for ``goal_set="all"``); the
    robot starts at the first point plus noise. A scenario whose goals have a ``velocity``
    (:func:`scenario_goal_velocity`) gives demonstrations whose goals move at it (turned and
    scaled with the scene) from the demonstration's start, ``g + t v``, as the diagram moves them
    from the episode's start, with the operator carried along (:func:`move_goals`).
    """
    goals, rotations = arguments.goal_positions(scenario), arguments.goal_rotations(scenario)
    s = scenario.operator.synthetic
    home = (
        np.array(s.start, dtype=float) if s.start else arguments.home_tool_position(scenario.robot)
    )
    c = config
    if c.goal_set not in GOAL_SETS:
        raise ValueError(f"DemoConfig.goal_set must be one of {GOAL_SETS}, got {c.goal_set!r}")
    grasps = scenario_grasps(scenario)
    velocity = scenario_goal_velocity(scenario)
    demos = []
    for _ in range(count):
        j = int(rng.integers(len(goals)))
        goal = goals[j]
        reach = synthetic_reach(
            home,
            goal,
            rng=rng,
            mean_speed=rng.uniform(*c.mean_speed),
            stop_distance=c.stop_distance,
            curvature=c.curvature,
            pauses=int(rng.integers(c.max_pauses + 1)),
            lead_time=rng.uniform(*c.lead_time),
            hold_time=rng.uniform(*c.hold_time),
            tremor_std=rng.uniform(*c.tremor_std),
        )
        demo = augment_demonstration(
            reach,
            j,
            goals,
            rotations,
            rng,
            c,
            period=scenario.control_period,
            grasps=grasps,
            goal_velocity=velocity,
        )
        if velocity is not None:  # the operator reaches where the goal goes, then follows it
            demo = move_goals(demo, demo.goal_velocity, scenario.control_period)
        if grasps is not None:
            demo = add_synthetic_yaw(demo, rng, c)
        demos.append(demo)
    return demos


def scenario_goal_velocity(scenario: Scenario) -> np.ndarray | None:
    """(3,) the velocity (m/s) the scenario's goal set moves at, None when every goal is at rest.

    Raises:
        InputError: for goals along a ``goals_csv`` (the drivers' demonstrations move their goals
            at one constant velocity), or goals with different velocities, naming the field.
    """
    if scenario.goals_csv:
        raise InputError(
            "the data drivers' demonstrations move the goal set at one constant velocity; goals"
            " along a goal-path CSV are not drawn (give the goals a velocity instead)",
            source=scenario.name,
            field="goals_csv",
        )
    if not arguments.goals_move(scenario):
        return None
    velocities = np.array([g.velocity for g in scenario.goals], dtype=float)
    for j in range(1, len(velocities)):
        if not np.array_equal(velocities[j], velocities[0]):
            raise InputError(
                f"is {velocities[j].tolist()} m/s but goals[0].velocity is"
                f" {velocities[0].tolist()} m/s: the data drivers' demonstrations move the goal"
                " set at one constant velocity (a conveyor)",
                source=scenario.name,
                field=f"goals[{j}].velocity",
            )
    return velocities[0]


def scenario_grasps(scenario: Scenario) -> tuple[np.ndarray, np.ndarray] | None:
    """The scenario's (G,) grasp yaws (rad) and (G,) symmetries in yaw mode, else None."""
    if not scenario.yaw.enabled:
        return None
    return arguments.goal_yaws(scenario), arguments.goal_symmetries(scenario)


def add_synthetic_yaw(
    demo: Demonstration, rng: np.random.Generator, config: DemoConfig
) -> Demonstration:
    """A synthetic operator yaw for a demonstration (module docstring; yaw mode). Draws, in this
    order: start yaw, absent, offset, sign, noise (T)."""
    c = config
    start = math.radians(rng.uniform(-c.start_yaw_deg, c.start_yaw_deg))
    absent = rng.uniform() < c.yaw_absent_fraction
    offset = math.radians(rng.uniform(*c.yaw_offset_deg)) * (1.0 if rng.uniform() < 0.5 else -1.0)
    noise = math.radians(c.yaw_noise_deg) * rng.standard_normal(len(demo.positions))
    if absent:
        return dataclasses.replace(demo, yaws=np.full(len(demo.positions), np.nan), start_yaw=start)
    target = float(nearest_grasp_yaw(start, demo.goal_yaw, demo.goal_symmetry)) + offset
    return dataclasses.replace(
        demo, yaws=start + (target - start) * hand_progress(demo.positions) + noise, start_yaw=start
    )


def hand_progress(positions: np.ndarray, still: float = 0.005) -> np.ndarray:
    """(T,) a minimum-jerk progress 0 → 1 over the time the hand moves: from the first sample
    farther than ``still`` (m) from the start to the last one farther than that from the end."""
    moved = np.flatnonzero(np.linalg.norm(positions - positions[0], axis=-1) > still)
    away = np.flatnonzero(np.linalg.norm(positions - positions[-1], axis=-1) > still)
    if len(moved) == 0 or len(away) == 0 or away[-1] <= moved[0]:
        return np.ones(len(positions))
    k = np.arange(len(positions))
    return minimum_jerk((k - moved[0]) / (away[-1] - moved[0]))


def augment_demonstration(
    trajectory: OperatorTrajectory,
    goal_index: int,
    goals: np.ndarray,
    rotations: np.ndarray,
    rng: np.random.Generator,
    config: DemoConfig,
    *,
    period: float,
    grasps: tuple[np.ndarray, np.ndarray] | None = None,
    goal_velocity: np.ndarray | None = None,
) -> Demonstration:
    """Algorithm 1's augmentation of one reach for goal ``goals[goal_index]``, as a demonstration.

    Scaled about the goal, rotated about the vertical through it, tilted about a random horizontal
    axis through it, and translated together with the goal (and with the other goals, for
    ``goal_set="all"``), then sampled every ``period`` (:func:`demonstration_from_trajectory`);
    the robot starts at the first point plus noise. Draws, in this order: scale, angle, heading,
    tilt, offset (3), start noise (3) — synthetic reaches and recordings share it.

    Args:
        trajectory: the reach (synthetic or recorded), m.
        goal_index: index of its goal in ``goals``.
        goals: (G, 3) the scene's goals, m. rotations: (G, 3, 3) their ``ᵍR_b``.
        rng: the generator drawn from. config: the augmentation ranges.
        period: control period, s.
        grasps: yaw mode: the scene's (G,) grasp yaws (rad) and (G,) symmetries; the turn about
            the vertical turns them (and a recorded yaw) too. None: position only.
        goal_velocity: (3,) the goal set's velocity (m/s) in the scene as given, None at rest.
            The augmentation maps the moving scene as a whole, ``x ↦ g + o + s Rot (x − g)`` at
            every time, so the demonstration's goals move at ``s Rot v``
            (``Demonstration.goal_velocity``); the trajectory is taken as it is (a recording
            already follows its goal; a synthetic reach is carried along by :func:`move_goals`).
    """
    c, j = config, goal_index
    goal = goals[j]
    reach = trajectory
    scale = rng.uniform(*c.scale)
    reach = scale_about_goal(reach, goal, scale)
    angle = math.radians(rng.uniform(-c.rotation_deg, c.rotation_deg))
    heading = rng.uniform(0.0, 2.0 * math.pi)
    tilt_axis = np.array([math.cos(heading), math.sin(heading), 0.0])
    tilt = math.radians(rng.uniform(0.0, c.tilt_deg))
    reach = rotate_about_goal(reach, goal, angle)
    reach = rotate_about_goal(reach, goal, tilt, axis=tilt_axis)
    rotation = axis_angle_rotation(tilt_axis, tilt) @ axis_angle_rotation([0, 0, 1], angle)
    tx, ty, tz = c.translation
    offset = np.array([rng.uniform(-tx, tx), rng.uniform(-ty, ty), rng.uniform(0.0, tz)])
    reach = translate(reach, offset)
    demo = demonstration_from_trajectory(
        reach,
        goal=goal + offset,
        goal_rotation=rotations[j] @ rotation.T,  # the goal frame turns with the scene
        period=period,
    )
    start = demo.positions[0] + c.start_noise_std * rng.standard_normal(3)
    demo = dataclasses.replace(demo, start=start)
    if goal_velocity is not None:
        moved_velocity = scale * (rotation @ np.asarray(goal_velocity, dtype=float))
        demo = dataclasses.replace(demo, goal_velocity=moved_velocity)
    if c.goal_set == "all":  # the scene moves as a whole: g + offset + Rot (s (g_i − g))
        moved = goal + offset + (scale * (goals - goal)) @ rotation.T  # (G, 3)
        moved[j] = demo.goal  # exactly the demonstration's goal
        demo = dataclasses.replace(demo, goals=moved, goal_rotations=rotations @ rotation.T)
    if grasps is not None:  # yaw mode: the grasp yaws (and a recorded yaw) turn with the scene
        yaws, symmetries = (np.asarray(a) for a in grasps)
        turned = yaws + angle
        if demo.yaws is not None:
            operator = demo.yaws + angle
        else:
            operator = np.full(len(demo.positions), np.nan)  # no yaw input
        demo = dataclasses.replace(
            demo,
            yaws=operator,
            start_yaw=float(operator[0]) if np.isfinite(operator[0]) else 0.0,
            goal_yaw=float(turned[j]),
            goal_symmetry=int(symmetries[j]),
            goal_yaws=turned if c.goal_set == "all" else None,
            goal_symmetries=symmetries.astype(int) if c.goal_set == "all" else None,
        )
    return demo


def pad_positions(demos: Sequence[Demonstration], period: float = 0.0) -> np.ndarray:
    """(M, T, 3) the demonstrations' positions side by side, T the longest one's length: a shorter
    one holds its last position (the operator rests there), or with moving goals keeps following
    them (``+ j·period·v`` at the j-th padded sample)."""
    T = max(len(d.positions) for d in demos)
    out = np.empty((len(demos), T, 3))
    for m, d in enumerate(demos):
        n = len(d.positions)
        out[m, :n] = d.positions
        out[m, n:] = d.positions[-1]
        if d.goal_velocity is not None and n < T:
            steps = period * np.arange(1, T - n + 1)
            out[m, n:] += steps[:, None] * np.asarray(d.goal_velocity)
    return out


# ---------------------------------------------------------------------------------------------
# Recorded demonstrations (maples-drake train --demos)
# ---------------------------------------------------------------------------------------------

#: The default of ``max_goal_distance`` (m): synthetic reaches stop up to 4.5 cm short of the
#: goal, 6.3 cm after the largest scaling; a recording that ends farther than this from every goal
#: is taken as one that reached for none of the scenario's goals (or for another scene).
MAX_GOAL_DISTANCE_M = 0.10

#: A recording ``NAME.csv`` may come with its goals' paths in ``NAME`` + this (a goal-path CSV,
#: the layout ``simulate`` writes as goals.csv).
GOALS_SUFFIX = ".goals.csv"


def goals_csv_path(recording: Path) -> Path:
    """Where a CSV recording's goals CSV is: ``NAME.goals.csv`` beside ``NAME.csv``."""
    return recording.with_name(recording.name.removesuffix(recording.suffix) + GOALS_SUFFIX)


@dataclass(frozen=True)
class Recording:
    """An operator recording (an operator CSV) as training uses it.

    Attributes:
        path: the file, as given. sha256: hex SHA-256 of its bytes.
        trajectory: its samples (any sample rate).
        goal_index: its intended goal: the scenario goal nearest its final position (docs/evaluation.md, 'Metrics').
        goal_distance: distance of the final position from that goal, m.
    """

    path: Path
    sha256: str
    trajectory: OperatorTrajectory
    goal_index: int
    goal_distance: float
    topic: str = ""
    """The topic it was read from, for a ROS bag; empty for a CSV."""
    goals: ConstantVelocityGoals | None = None
    """The goal set of its goals CSV (:data:`GOALS_SUFFIX`), fitted at one constant velocity
    (:func:`~maples_drake.model.goals.fit_constant_velocity`; positions at t = 0 of the
    recording's clock); None: the scenario's goals, at rest."""
    goals_path: Path | None = None
    """Its goals CSV, when there is one."""
    goals_sha256: str = ""
    """Hex SHA-256 of the goals CSV's bytes (empty without one)."""

    @property
    def goal_velocity(self) -> np.ndarray | None:
        """(3,) its goals' velocity (m/s), None without a goals CSV."""
        return None if self.goals is None else self.goals.velocities[0].copy()

    def goal_set(self, scenario: Scenario) -> np.ndarray:
        """(G, 3) its goals at its first sample (m): the goals CSV's, else the scenario's."""
        if self.goals is None:
            return arguments.goal_positions(scenario)
        return self.goals.at(self.trajectory.start_time)[0]

    @property
    def rows(self) -> int:
        """Samples (CSV rows) in the file."""
        return len(self.trajectory.t)

    def steps(self, period: float) -> int:
        """Samples after resampling every ``period`` s (:func:`demonstration_from_trajectory`)."""
        return int(math.floor(self.trajectory.duration / period + 1e-9)) + 1

    def describe(self, period: float) -> dict[str, Any]:
        """The card's entry: name, path, sha256, rows, duration, steps, intended goal."""
        return {
            "name": self.path.name,
            "path": str(self.path),
            "sha256": self.sha256,
            "rows": self.rows,
            "duration_s": self.trajectory.duration,
            "steps": self.steps(period),
            "goal": self.goal_index,
            "goal_distance_m": self.goal_distance,
            **({"topic": self.topic} if self.topic else {}),
            **(
                {
                    "goals_csv": str(self.goals_path),
                    "goals_sha256": self.goals_sha256,
                    "goal_velocity_m_per_s": self.goal_velocity.tolist(),
                }
                if self.goals is not None
                else {}
            ),
        }


def recording_paths(paths: Sequence[str | Path]) -> list[Path]:
    """The recordings named by ``paths``: each a file or a ROS 2 bag folder, or a folder meaning
    its ``*.csv`` and bags (``*.bag``, ``*.db3``, ``*.mcap`` and ROS 2 bag folders; sorted, not
    recursive), in the order given.

    Raises:
        InputError: naming the path for a missing path, a folder without CSV files, no paths at
            all, or a file named twice.
    """
    if not paths:
        raise InputError("no recordings given", source="--demos")
    files: list[Path] = []
    for given in map(Path, paths):
        if given.is_dir() and is_bag(given):  # a ROS 2 bag folder is one recording
            files.append(given)
        elif given.is_dir():
            found = sorted(
                p
                for p in given.iterdir()
                if (p.is_file() and p.suffix == ".csv" and not p.name.endswith(GOALS_SUFFIX))
                or is_bag(p)
            )
            if not found:
                raise InputError("the folder holds no *.csv recordings or bags", source=given)
            files.extend(found)
        elif given.is_file() and given.name.endswith(GOALS_SUFFIX):
            raise InputError(
                f"a goals CSV is read beside its recording (NAME{GOALS_SUFFIX} with NAME.csv),"
                " not given as one",
                source=given,
            )
        elif given.is_file():
            files.append(given)
        else:
            raise InputError("no such file or folder", source=given)
    seen: dict[Path, Path] = {}
    for file in files:
        key = file.resolve()
        if key in seen:
            raise InputError(f"named twice (also as {seen[key]})", source=file)
        seen[key] = file
    return files


def load_recordings(
    paths: Sequence[str | Path],
    scenario: Scenario,
    *,
    max_goal_distance: float = MAX_GOAL_DISTANCE_M,
    topic: str | None = None,
    child_frame: str | None = None,
) -> list[Recording]:
    """Read and check every recording before anything is trained or written.

    Each CSV file is read by :func:`~maples_drake.model.operators.read_operator_csv`, each ROS
    bag by :func:`~maples_drake.assembly.diagram.read_scenario_bag` (``topic`` and
    ``child_frame``, in the scenario's recording frame; their checks and messages). Each must span
    at least one control period and end within ``max_goal_distance`` (m) of a scenario goal; the
    nearest is its intended goal (docs/evaluation.md, 'Metrics'). A CSV recording ``NAME.csv``
    with a ``NAME.goals.csv`` beside it (:func:`goals_csv_path`; read by
    :func:`~maples_drake.model.goals.read_goals_csv` with the scenario's goal count) has its goals
    moving at the one constant velocity fitted to that file
    (:func:`~maples_drake.model.goals.fit_constant_velocity`, within 1 mm); its intended goal is
    then the one nearest its final position at its final time.

    Args:
        paths: files or folders (:func:`recording_paths`).
        scenario: the scenario trained on (goals, control period).
        max_goal_distance: the largest distance of a recording's end from its goal, m.
        topic: the operator pose's topic in the bags (default: the scenario's
            ``operator.topic``). child_frame: the operator's frame on a TFMessage topic.

    Raises:
        InputError: naming the file (and line and field, from the CSV reader) of the first bad one.
    """
    import hashlib

    from maples_drake.model.goals import fit_constant_velocity, read_goals_csv
    from maples_drake.model.operators import read_operator_csv

    scenario_goals = arguments.goal_positions(scenario)
    period = scenario.control_period
    recordings = []
    for path in recording_paths(paths):
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        sha = hashlib.sha256()
        try:
            for file in files:  # a ROS 2 bag folder: its files in order
                sha.update(file.read_bytes())
        except OSError as error:
            raise InputError(f"cannot read the file: {error}", source=path) from None
        digest = sha.hexdigest()
        bag = is_bag(path)
        if bag:
            from maples_drake.assembly.diagram import read_scenario_bag

            trajectory = read_scenario_bag(scenario, path, topic=topic, child_frame=child_frame)
        else:
            trajectory = read_operator_csv(path)
        goal_set, goals_path, goals_digest = None, goals_csv_path(path), ""
        if not bag and goals_path.is_file():
            try:
                goals_digest = hashlib.sha256(goals_path.read_bytes()).hexdigest()
            except OSError as error:
                raise InputError(f"cannot read the file: {error}", source=goals_path) from None
            paths = read_goals_csv(goals_path, num_goals=len(scenario_goals))
            goal_set = fit_constant_velocity(paths, source=goals_path)
        goals = scenario_goals if goal_set is None else goal_set.at(trajectory.end_time)[0]
        if trajectory.duration < period - 1e-9:
            raise InputError(
                f"spans {trajectory.duration:g} s, less than one control period ({period:g} s)",
                source=path,
                field="t",
            )
        distances = np.linalg.norm(goals - trajectory.positions[-1], axis=-1)  # (G,)
        j = int(np.argmin(distances))
        if distances[j] > max_goal_distance:
            end = ", ".join(f"{v:.3f}" for v in trajectory.positions[-1])
            raise InputError(
                f"the recording ends at ({end}) m, {distances[j]:.3f} m from the nearest goal "
                f"{j} ({', '.join(f'{v:.3f}' for v in goals[j])}), farther than "
                f"max_goal_distance = {max_goal_distance:g} m: it reached for none of the "
                "scenario's goals",
                source=path,
            )
        used_topic = (topic or scenario.operator.topic) if bag else ""
        recordings.append(
            Recording(
                path,
                digest,
                trajectory,
                j,
                float(distances[j]),
                topic=used_topic,
                goals=goal_set,
                goals_path=goals_path if goal_set is not None else None,
                goals_sha256=goals_digest,
            )
        )
    return recordings


def recording_demonstration(recording: Recording, scenario: Scenario) -> Demonstration:
    """A recording as it is, without augmentation: sampled every control period as the operator
    source samples it (:func:`demonstration_from_trajectory`), for its intended goal, the MPC
    selecting among all the scenario's goals (its goals CSV's, at its first sample and moving
    with them); the robot starts at its first point."""
    goals, rotations = recording.goal_set(scenario), arguments.goal_rotations(scenario)
    j = recording.goal_index
    demo = demonstration_from_trajectory(
        recording.trajectory,
        goal=goals[j],
        goal_rotation=rotations[j],
        period=scenario.control_period,
    )
    return dataclasses.replace(
        demo, goals=goals, goal_rotations=rotations, goal_velocity=recording.goal_velocity
    )


def recorded_demonstrations(
    scenario: Scenario,
    recordings: Sequence[Recording],
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
    *,
    first: int = 0,
) -> list[Demonstration]:
    """``count`` augmented demonstrations from recordings, taken in turn (round-robin from the
    ``first``-th use on), each with fresh augmentation (:func:`augment_demonstration`, the same
    as the synthetic reaches')."""
    rotations = arguments.goal_rotations(scenario)
    if config.goal_set not in GOAL_SETS:
        raise ValueError(f"DemoConfig.goal_set must be one of {GOAL_SETS}, got {config.goal_set!r}")
    grasps = scenario_grasps(scenario)
    demos = []
    for k in range(count):
        recording = recordings[(first + k) % len(recordings)]
        demo = augment_demonstration(
            recording.trajectory,
            recording.goal_index,
            recording.goal_set(scenario),
            rotations,
            rng,
            config,
            period=scenario.control_period,
            grasps=grasps,
            goal_velocity=recording.goal_velocity,
        )
        if grasps is not None and not recording.trajectory.has_yaw:  # no yaw input
            start = math.radians(rng.uniform(-config.start_yaw_deg, config.start_yaw_deg))
            demo = dataclasses.replace(demo, start_yaw=start)
        demos.append(demo)
    return demos


@dataclass(frozen=True)
class Conditioning:
    """How the conditioned policy's demonstrations are drawn beyond :class:`DemoConfig`
    (issues 24 and 25): goals moving at a constant velocity, and the tuning of the MPC.

    The goal speed is drawn uniformly from ``goal_speed`` (a ``static_fraction`` of the synthetic
    demonstrations keep their goals at rest), its direction with a heading uniform in the table
    plane and an elevation of 0 (in the plane, a conveyor) for a ``planar_fraction`` of them,
    else uniform in [0°, 90°] (up, never into the table). The takeover distance ``β/α`` and the
    sharpness ``α`` are drawn uniformly, the goal pull ``ρ = P/Q`` log-uniformly (a ratio)."""

    goal_speed: tuple[float, float] = (0.0, 0.12)
    """m/s."""
    static_fraction: float = 0.25
    planar_fraction: float = 0.5
    takeover_distance: tuple[float, float] = (0.05, 0.20)
    """β/α, m."""
    sharpness: tuple[float, float] = (20.0, 100.0)
    """α, 1/m."""
    goal_pull: tuple[float, float] = (0.5, 5.0)
    """ρ = P/Q."""

    def validate(self) -> None:
        """Raises ValueError unless every range is ``0 < low <= high`` (the goal speed
        ``0 <= low <= high``)."""
        for name in ("goal_speed", "takeover_distance", "sharpness", "goal_pull"):
            low, high = getattr(self, name)
            if not (0.0 <= low <= high and (name == "goal_speed" or low > 0.0)):
                raise ValueError(
                    f"conditioning.{name} (--{name.replace('_', '-')}) must be 0 < low <= high"
                    f" (goal_speed: 0 <= low), got {low}, {high}"
                )

    def ranges(self) -> dict[str, tuple[float, float]]:
        """The tuning ranges as the card's ``trained_for.ranges`` names them."""
        return {
            "takeover_distance": tuple(self.takeover_distance),
            "alpha": tuple(self.sharpness),
            "goal_pull": tuple(self.goal_pull),
        }


def draw_tuning(rng: np.random.Generator, conditioning: Conditioning) -> np.ndarray:
    """One tuning ``[β/α, α, ρ]`` (3,) drawn as :class:`Conditioning` says (3 draws)."""
    c = conditioning
    distance = rng.uniform(*c.takeover_distance)
    alpha = rng.uniform(*c.sharpness)
    low, high = np.log(c.goal_pull[0]), np.log(c.goal_pull[1])
    return np.array([distance, alpha, float(np.exp(rng.uniform(low, high)))])


def draw_goal_velocity(rng: np.random.Generator, conditioning: Conditioning) -> np.ndarray:
    """One goal velocity (3,) m/s drawn as :class:`Conditioning` says (5 draws)."""
    c = conditioning
    static = rng.uniform() < c.static_fraction
    speed = rng.uniform(*c.goal_speed)
    heading = rng.uniform(0.0, 2.0 * math.pi)
    planar = rng.uniform() < c.planar_fraction
    elevation = 0.0 if planar else rng.uniform(0.0, 0.5 * math.pi)
    if static:
        return np.zeros(3)
    return speed * np.array(
        [
            math.cos(elevation) * math.cos(heading),
            math.cos(elevation) * math.sin(heading),
            math.sin(elevation),
        ]
    )


def move_goals(demo: Demonstration, velocity: np.ndarray, period: float) -> Demonstration:
    """The demonstration with its goal set moving at ``velocity`` (3,) m/s and the operator
    following it: ``o_k = r_k + s_k (k · period) v`` with ``r`` the static reach and ``s`` its
    minimum-jerk progress (:func:`hand_progress`), as
    :func:`maples_drake.model.operators.carry_with_goal` carries a reach along with a goal: the
    hand rests at the start, reaches where the goal goes, and then follows it."""
    velocity = np.asarray(velocity, dtype=float).reshape(3)
    t = period * np.arange(len(demo.positions))
    progress = hand_progress(demo.positions)
    positions = demo.positions + (progress * t)[:, None] * velocity
    return dataclasses.replace(demo, positions=positions, goal_velocity=velocity)


def condition_demonstrations(
    demos: Sequence[Demonstration],
    rng: np.random.Generator,
    conditioning: Conditioning,
    *,
    period: float,
    synthetic: int | None = None,
) -> list[Demonstration]:
    """The conditioned policy's demonstrations: each gets a tuning (:func:`draw_tuning`); the
    first ``synthetic`` (default all) also a goal velocity (:func:`draw_goal_velocity`,
    :func:`move_goals`) unless their goals already move (the scenario's ``velocity``).
    Recordings (the rest) keep their goals as recorded: at rest, or moving as their goals CSV
    says. Draws per demonstration: tuning (3), then for a synthetic one with goals at rest
    velocity (5)."""
    synthetic = len(demos) if synthetic is None else synthetic
    out = []
    for k, demo in enumerate(demos):
        demo = dataclasses.replace(demo, tuning=draw_tuning(rng, conditioning))
        if k < synthetic and demo.goal_velocity is None:
            velocity = draw_goal_velocity(rng, conditioning)
            if np.any(velocity != 0.0):
                demo = move_goals(demo, velocity, period)
        out.append(demo)
    return out


def in_moving_frame(demos: Sequence[Demonstration]) -> list[Demonstration]:
    """The demonstrations with a goal velocity each (zero for goals at rest), so that a batch's
    samples all carry ``goal_velocity0`` (the moving frame; the same samples otherwise)."""
    return [
        d if d.goal_velocity is not None else dataclasses.replace(d, goal_velocity=np.zeros(3))
        for d in demos
    ]


def goals_at(demo: Demonstration, t: float) -> np.ndarray:
    """(3,) the demonstration's goal at time ``t`` (s) after its first sample."""
    if demo.goal_velocity is None:
        return demo.goal
    return demo.goal + t * demo.goal_velocity


def synthetic_count(count: int, synthetic_fraction: float) -> int:
    """How many of ``count`` demonstrations are synthetic: ``synthetic_fraction · count``
    rounded to the nearest integer (halves up)."""
    return int(math.floor(synthetic_fraction * count + 0.5))


def draw_demonstrations(
    scenario: Scenario,
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
    *,
    recordings: Sequence[Recording] = (),
    synthetic_fraction: float = 1.0,
    first_recorded: int = 0,
) -> tuple[list[Demonstration], int]:
    """One round's demonstrations: :func:`synthetic_count` synthetic reaches
    (:func:`sample_demonstrations`) first, then augmented recordings
    (:func:`recorded_demonstrations`, from their ``first_recorded``-th use on).

    With no recordings (``synthetic_fraction = 1``) this is exactly
    ``sample_demonstrations(scenario, count, rng, config)``, draw for draw.

    Returns:
        (demonstrations, number of recorded ones).
    """
    synthetic = synthetic_count(count, synthetic_fraction)
    if synthetic < count and not recordings:
        raise ValueError("draw_demonstrations: synthetic_fraction < 1 needs recordings")
    demos = sample_demonstrations(scenario, synthetic, rng, config) if synthetic else []
    recorded = count - synthetic
    if recorded:
        demos += recorded_demonstrations(
            scenario, recordings, recorded, rng, config, first=first_recorded
        )
    return demos, recorded
