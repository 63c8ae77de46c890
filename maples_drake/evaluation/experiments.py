"""The experiments of the paper's section IV, each run with every controller on the same operators.

An experiment is a list of :class:`EpisodeSpec`: one operator trajectory (and scenario, and robot
start) per *operator index*, repeated for every controller, so that the controllers are compared
on exactly the same inputs. :func:`run_episode` simulates one spec in the full diagram and returns
its metrics (docs/evaluation.md, 'Metrics'), its log and its safety check; it is what the runner's worker processes call.

========== ============================================================================ ===========
experiment  operators                                                                    paper
========== ============================================================================ ===========
tracking    the scenario's own synthetic operator, one seed per episode                  Fig. 2–4
noise       noisy surrogates to each goal, scaled 0.8–1.2 and rotated ±30° about the      Fig. 5–6
            goal (so they also start elsewhere)
novel       the scenario's operator scaled by 1.2 about the goal plus a random bias of     Fig. 7
            up to 2 cm per axis (never seen in training: training scales by 0.6–1.4
            without bias, from other seeds)
rotated     goals, operator and robot rotated together about the vertical axis through    invariance
            the robot base (the robot's start pose turned by the same angle, see
            :func:`rotated_home`)
surrogates  each surrogate of :mod:`~maples_drake.evaluation.surrogates`                  —
packed      ``diagrams/packed_goals.yaml``: three goals 5 cm apart, the operator passes   Fig. 8–9
            one goal on the way to another
obstacle    ``diagrams/obstacle.yaml``: a 5 cm sphere on the way to block 1; only         issue 12
            operators whose hand passes through it (the final safety stage keeps every
            controller's tool out; :func:`safety_check` counts the steps inside)
yaw         ``diagrams/pick_rotated_blocks.yaml`` (yaw mode): the scenario's operator,     issue 14
            with a yaw input that is imprecise — it turns to the intended block's grasp
            yaw nearest the start but stops 10–30° past it or short of it — or absent
            (:func:`yaw_operator`); a grasp succeeds within 1 cm and 5° of a grasp pose
pick_and_   ``diagrams/pick_and_place.yaml`` (a gripper, free blocks, the goal set        issue 22
place       following the task's phase): each surrogate of
            :func:`~maples_drake.evaluation.surrogates.surrogate_pick_and_place` picks a
            block and opens over the drop box; :func:`pick_and_place_metrics` per episode
pick_and_   ``diagrams/pick_and_place_rotated.yaml`` (yaw mode, the blocks turned): the    issue 22
place_yaw   surrogates in turn with a yaw input that is imprecise (10–30° past or short
            of the grasp yaw) or absent, as in ``yaw``
========== ============================================================================ ===========

The computation-time figure (Fig. 10) needs no episodes of its own: it pools the per-step
``controller_ms`` of all the episodes above.

Another arm (``maples-drake evaluate --scenario S``, :func:`default_scenarios`): the experiments
run on S's robot, goals and operator; ``packed`` runs ``diagrams/packed_goals.yaml``'s goals and
operator on S's robot (its ``robot:`` section copied over), and fails with an
:class:`~maples_drake.base.errors.InputError` naming that file if the arm cannot reach them. ``rotated``
turns the arm's start pose as :func:`rotated_home` says, and leaves out the angles at which the arm
cannot start (its base joint cannot turn that far: the Panda's ±180°).

Besides the metrics of docs/evaluation.md, each episode records ``wrong_goal`` (a goal reached, but not the intended
one), ``closed_loop_cost`` (eq. 1's stage cost ``w‖x − x_d‖²_Q + (1 − w)‖x − g*‖²_P̃ +
‖u − u_d‖²_R`` summed over the episode's control steps, with ``x`` the measured tool, ``x_d`` and
``u_d`` the Kalman reference, ``u`` the command: :mod:`maples_drake.solver.ocp`'s functions),
``final_robot_position_m`` (the measured tool at the end, W) and the safety check of
:func:`safety_check`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import Goal, Scenario
from maples_drake.base.errors import InputError
from maples_drake.base.yaw import nearest_grasp_yaw
from maples_drake.evaluation.surrogates import (
    SURROGATE_KINDS,
    surrogate_operator,
    surrogate_pick_and_place,
)
from maples_drake.model.episode import EpisodeLog
from maples_drake.model.operators import (
    OperatorTrajectory,
    axis_angle_rotation,
    rotate_about_goal,
    scale_about_goal,
    translate,
)
from maples_drake.solver import ocp

if TYPE_CHECKING:
    from pydrake.geometry import Meshcat

EXPERIMENTS = (
    "tracking",
    "noise",
    "novel",
    "rotated",
    "surrogates",
    "packed",
    "obstacle",
    "yaw",
    "moving",
    "tuning",
    "pick_and_place",
    "pick_and_place_yaw",
    "computation",
)
"""Every experiment, in report order (``computation`` pools the others' timings)."""

TITLES = {
    "tracking": "Tracking the operator (Fig. 2–4)",
    "noise": "Robustness to noise: noisy operators scaled and rotated about the goal (Fig. 5–6)",
    "novel": "Novel trajectories: scaled by 1.2 with a random bias (Fig. 7)",
    "rotated": "Rotated scenarios: goals, operator and robot turned about the base axis",
    "surrogates": "Surrogate operators: smooth, noisy, laggy, hesitant, overshooting, tremor",
    "packed": "Closely packed goals (Fig. 8–9)",
    "obstacle": "Obstacle on the operator's path: a 5 cm sphere that every controller must avoid",
    "yaw": "Rotated blocks: position and yaw, the operator's yaw imprecise or absent",
    "moving": "Moving goals: blocks on a conveyor and goals moving in x, y and z, the operator"
    " following the block after reaching it",
    "tuning": "Tunings: the assistance tuned in the scenario (beta/alpha, alpha, P/Q), each"
    " controller against the MPC of the same tuning",
    "pick_and_place": "Pick and place: a gripper, free blocks, surrogate operators",
    "pick_and_place_yaw": "Pick and place in the rotated scene: the operator's yaw imprecise or absent",
    "computation": "Computation time per control step (Fig. 10)",
}
"""Section title of each experiment in the report."""

NOISE_SCALE = (0.8, 1.2)
"""``noise``: range of the scale about the goal."""
NOISE_ROTATION_DEG = 30.0
"""``noise``: rotations about the vertical through the goal are drawn from ±this, degrees."""
NOVEL_SCALE = 1.2
"""``novel``: scale about the goal (paper section IV-D)."""
NOVEL_BIAS_M = 0.02
"""``novel``: the bias is uniform in ±this per horizontal axis and [0, this] upwards, m."""

TOOL_SPEED_TOLERANCE = 0.15
"""Safety check: the measured tool speed may exceed the per-axis limit ``u_max`` by this fraction.
The joint servos' step response overshoots a speed step (measured, with the safety stage's
acceleration limit): by up to 8 % over the full evaluation at the default 20 ms plant step, and by
up to 10.4 % (0.552 m/s) in the quick evaluation of ``diagrams/pick_500hz.yaml``, whose 2 ms plant
step resolves the PD servos' dynamics that a 20 ms implicit step partly damps away (the same
scenario at 50 Hz control with a 2 ms plant step: 0.549 m/s). 15 % covers both with a margin;
the command sent to the robot itself is checked against the limit exactly."""
TOOL_SPEED_WINDOW_S = 0.02
"""Safety check: the measured tool speed is the tool's displacement over this time (s) divided by
it, between logged control steps this far apart (the nearest whole number of control periods, at
least one): one step at 50 Hz, ten at 500 Hz. The tolerance above was measured over 20 ms; over
one 2 ms step the servos' vibration adds speed that the arm does not have over any span a tool
could hurt anything in."""
CONSTRAINT_TOLERANCE_M = 1e-6
"""Safety check: largest state-constraint violation (table plane) counted as none, m."""
OBSTACLE_SEED_TRIES = 20
"""``obstacle``: seeds tried per wanted operator (most of the scenario's reaches cross it)."""
YAW_OFFSET_DEG = (10.0, 30.0)
"""``yaw``: the operator's final yaw is off the grasp yaw by an angle drawn from this range,
degrees (past it for the "over" operators, short of it for the "under" ones)."""
YAW_INPUTS = ("no yaw input", "over", "under")
"""``yaw``: the operators' kinds of yaw input, in turn."""
GOAL_MOTIONS: tuple[tuple[str, tuple[float, float, float], int], ...] = (
    ("conveyor y 5 cm/s", (0.0, 0.05, 0.0), 3),
    ("conveyor y 10 cm/s", (0.0, 0.10, 0.0), 2),
    ("x 5 cm/s", (-0.05, 0.0, 0.0), 3),
    ("z 5 cm/s", (0.0, 0.0, 0.05), 3),
)
"""``moving``: the goal motions of ``diagrams/conveyor.yaml``'s three blocks (every block at the
velocity, m/s) and how many of its blocks the operators reach for in turn (at 10 cm/s the last
block would leave the arm's reach during the episode). x moves towards the base, z up."""
TUNING_RANGE = {"takeover_distance": (0.05, 0.20), "alpha": (20.0, 100.0), "goal_pull": (0.5, 5.0)}
"""``tuning``: β/α (m) and α (1/m) drawn uniformly, P/Q log-uniformly (Q, R the scenario's)."""
OUTSIDE_TUNINGS: tuple[tuple[float, float, float], ...] = (
    (0.10, 60.0, 0.1),  # P = 10 against Q = 100: a weak pull
    (0.10, 150.0, 2.0),  # a sharp switch
    (0.25, 40.0, 2.0),  # an early takeover
)
"""``tuning``: tunings ``(β/α, α, P/Q)`` outside :data:`TUNING_RANGE`."""


@dataclass(frozen=True)
class Sizes:
    """How many operators each experiment runs (each with every controller)."""

    tracking: int = 8
    noise: int = 64
    novel: int = 32
    rotated_seeds: int = 4
    """Operators of the rotated experiment, each at every angle of ``rotation_deg``."""
    rotation_deg: tuple[float, ...] = (0.0, 45.0, 90.0, -45.0, -90.0, -180.0)
    """Angles about the vertical axis through the robot base; 0 is each operator's reference."""
    surrogate_seeds: int = 8
    """Operators per surrogate kind."""
    packed: int = 24
    obstacle: int = 8
    """Operators of the obstacle experiment (each passing through the obstacle)."""
    yaw: int = 24
    """Operators of the yaw experiment (the kinds of :data:`YAW_INPUTS` in turn)."""
    moving: int = 4
    """Operators per goal motion of :data:`GOAL_MOTIONS`."""
    tuning: int = 20
    """Tunings drawn inside :data:`TUNING_RANGE` (one operator each)."""
    tuning_outside: int = 3
    """Tunings outside it (the first of :data:`OUTSIDE_TUNINGS`)."""
    pick_and_place_seeds: int = 4
    """Operators per surrogate kind in the pick-and-place experiment."""
    pick_and_place_yaw: int = 12
    """Operators of the rotated-scene pick and place (the kinds of :data:`YAW_INPUTS` in turn)."""


FULL = Sizes()
"""The default evaluation: 200 operators, about 4 minutes with 3 controllers on 2 cores."""
QUICK = Sizes(
    tracking=1,
    noise=4,
    novel=2,
    rotated_seeds=1,
    rotation_deg=(0.0, 90.0, -180.0),
    surrogate_seeds=1,
    packed=3,
    obstacle=2,
    yaw=3,
    moving=1,
    tuning=3,
    tuning_outside=1,
    pick_and_place_seeds=1,
    pick_and_place_yaw=3,
)
"""``--quick``: every experiment and controller with few episodes (CI)."""


@dataclass(frozen=True)
class EpisodeSpec:
    """One episode: a controller on one operator of one experiment."""

    experiment: str
    controller: str
    operator_index: int
    """Index of the operator within the experiment; the same for every controller."""
    scenario: Scenario
    operator: OperatorTrajectory
    target_goal: int
    """The goal the operator was made to reach (for checking the metrics' ``intended_goal``)."""
    group: str = ""
    """Sub-group within the experiment: surrogate kind, rotation angle, intended goal."""
    rotation_deg: float = 0.0
    """``rotated``: the angle the scene is turned by about the base axis, degrees."""
    robot_positions: tuple[float, ...] | None = None
    """(n,) initial joint positions of the arm (rad); home when None."""
    twin_index: int | None = None
    """``rotated``: the operator index of the same operator unrotated (angle 0), if any."""
    original: OperatorTrajectory | None = field(default=None, compare=False)
    """``novel``: the trajectory before scaling and bias (drawn faintly in Fig. 7)."""

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.experiment, self.controller, self.operator_index)


@dataclass
class EpisodeResult:
    """What :func:`run_episode` returns."""

    spec: EpisodeSpec
    metrics: dict[str, Any]
    """The metrics (docs/evaluation.md, 'Metrics') plus ``wrong_goal``, ``closed_loop_cost``, ``target_goal`` and the tags."""
    log: EpisodeLog
    safety: dict[str, Any]
    wall_time_s: float
    realtime_factor: float
    safety_counts: np.ndarray | None = None
    """(T, C) the safety stage's intervention counts so far per step (``systems.safety``'s
    ``COUNT_NAMES``), kept only when asked (``evaluate --replay ... --mcap``); else None."""


# ---------------------------------------------------------------------------------------------
# Scenario helpers
# ---------------------------------------------------------------------------------------------


def repository_diagrams() -> Path:
    """The ``diagrams/`` folder of the source checkout (the scenarios the paper's tasks use)."""
    return Path(__file__).resolve().parents[2] / "diagrams"


def default_scenarios(scenario: str | Path | None = None) -> tuple[Scenario, Scenario]:
    """The evaluation's two scenarios: the pick task (``scenario``, default
    ``diagrams/pick_four_blocks.yaml``) and the packed-goals scenario of ``diagrams/`` on the pick
    task's robot.

    Raises:
        InputError: when a scenario file is missing or invalid, or the pick task's arm cannot
            reach the packed goals.
    """
    folder = repository_diagrams()
    pick = load_scenario(scenario or folder / "pick_four_blocks.yaml")
    packed_path = folder / "packed_goals.yaml"
    return pick, on_robot(load_scenario(packed_path), pick, packed_path)


def on_robot(task: Scenario, pick: Scenario, path: str | Path) -> Scenario:
    """``task`` (read from ``path``) run on the robot and the control loop of ``pick``: its
    ``robot:`` section, ``control_period`` and ``mpc:`` section (so that ``evaluate --scenario
    diagrams/pick_500hz.yaml`` runs every experiment at 500 Hz with that scenario's MPC); a
    checked copy when any of them differ (its goals must be reachable by that arm), ``task``
    itself otherwise.

    Raises:
        InputError: the arm cannot reach ``task``'s goals.
    """
    same_loop = task.control_period == pick.control_period and task.mpc == pick.mpc
    if task.robot == pick.robot and same_loop:
        return task
    from maples_drake.assembly.scenario import validate_scenario

    task = copy.deepcopy(task)
    task.robot = copy.deepcopy(pick.robot)
    task.control_period = pick.control_period
    task.mpc = copy.deepcopy(pick.mpc)
    validate_scenario(task, source=f"{path} (on the robot and control loop of the pick task)")
    return task


def default_yaw_scenario(pick: Scenario | None = None) -> Scenario:
    """The yaw experiment's scenario: ``pick`` itself when it is in yaw mode, else
    ``diagrams/pick_rotated_blocks.yaml`` (on ``pick``'s robot when given).

    Raises:
        InputError: when the file is missing or invalid, or the arm cannot reach its goals.
    """
    if pick is not None and pick.yaw.enabled:
        return pick
    path = repository_diagrams() / "pick_rotated_blocks.yaml"
    task = load_scenario(path)
    return task if pick is None else on_robot(task, pick, path)


def default_obstacle_scenario() -> Scenario:
    """``diagrams/obstacle.yaml``: the pick task with a 5 cm sphere on the operator's path.

    Raises:
        InputError: when the file is missing or invalid.
    """
    return load_scenario(repository_diagrams() / "obstacle.yaml")


def obstacle_depths(scenario: Scenario, positions: np.ndarray) -> np.ndarray:
    """(T,) how deep each of the positions (T, 3) is inside the scenario's ellipsoid obstacles, m:
    the largest over the obstacles of ``(1 − s) · min(r)``, with ``s = ‖diag(1/r)(x − o)‖``.
    Positive inside (a lower bound on the depth), negative outside (minus a lower bound on the
    clearance from the surface); both exact for spheres. ``−inf`` without obstacles."""
    depth = np.full(len(positions), -np.inf)
    for e in scenario.constraints.ellipsoids:
        radii = np.asarray(e.radii, dtype=float)
        scaled = np.linalg.norm((positions - np.asarray(e.center, dtype=float)) / radii, axis=-1)
        depth = np.maximum(depth, (1.0 - scaled) * radii.min())
    return depth


def with_operator(scenario: Scenario, *, seed: int, goal: int | None = None) -> Scenario:
    """A copy of ``scenario`` whose synthetic operator uses ``seed`` (and ``goal``, if given)."""
    changed = copy.deepcopy(scenario)
    changed.seed = seed
    if goal is not None:
        changed.operator.synthetic.goal = goal
    return changed


def home_start(scenario: Scenario) -> np.ndarray:
    """(3,) where the scenario's synthetic operator starts, m."""
    start = scenario.operator.synthetic.start
    return np.array(start, dtype=float) if start else arguments.home_tool_position(scenario.robot)


def rotated_scenario(scenario: Scenario, angle_deg: float) -> Scenario:
    """``scenario`` with its goals (positions and frames) turned by ``angle_deg`` about W's z axis
    through the robot base; the synthetic operator's explicit start turns too, and so do the
    goals' grasp yaws (yaw mode; their symmetries are kept)."""
    rotation = axis_angle_rotation([0.0, 0.0, 1.0], math.radians(angle_deg))
    turned = copy.deepcopy(scenario)
    positions = arguments.goal_positions(scenario)
    rpys = [g.rpy_deg for g in scenario.goals] or [[0.0, 0.0, 0.0]] * len(positions)
    grasps = zip(
        np.degrees(arguments.goal_yaws(scenario)), arguments.goal_symmetries(scenario), strict=True
    )
    turned.goals = [
        Goal(
            position=[float(v) for v in rotation @ p],
            rpy_deg=[r, p_, y + angle_deg],
            yaw_deg=float(grasp + angle_deg),
            symmetry=int(n),
        )
        for p, (r, p_, y), (grasp, n) in zip(positions, rpys, grasps, strict=True)
    ]
    if scenario.operator.synthetic.start:
        turned.operator.synthetic.start = list(rotation @ home_start(scenario))
    return turned


def rotated_home(angle_deg: float, scenario: Scenario | None = None) -> tuple[float, ...] | None:
    """(n,) joint positions of the scenario's arm (default: the UR5) with its tool at the home
    pose turned by ``angle_deg`` about W's vertical axis: position ``Rz(θ) p_WT_home``, orientation
    ``R_WT_home`` (the one the velocity stage holds, not turned); None when the arm cannot start
    there.

    - When the first joint turns the arm about W's z axis (:meth:`~maples_drake.model.robot.Arm.
      base_yaw_joint`, the UR5's shoulder pan, the Panda's joint 1): it turns by θ; if that is
      beyond its limits (the Panda's base turns ±166°, so not by 180°), None. If the last joint
      turns the tool about the vertical through its origin (:meth:`~maples_drake.model.robot.Arm.
      tool_axis_joint`, the UR5's wrist 3, the Panda's joint 7) it turns back by θ, which restores
      the home orientation exactly (for the UR5 ``q1 + θ``, ``q6 + θ``); else, or if that is
      beyond its limits, the inverse kinematics of the turned pose from there.
    - Otherwise, the inverse kinematics of the turned pose (:meth:`~maples_drake.model.robot.Arm.
      solve_ik`); None when it finds no solution within the limits.
    """
    arm = arguments.arm((scenario or Scenario()).robot)
    theta = math.radians(angle_deg)
    q = arm.home_positions.copy()
    yaw, tool = arm.base_yaw_joint(), arm.tool_axis_joint()
    lower, upper = arm.position_lower, arm.position_upper
    if yaw is not None:
        q[yaw] += theta
        if not lower[yaw] <= q[yaw] <= upper[yaw]:
            return None
        if tool is not None:
            last, sign = tool
            if sign < 0:
                q[last] += theta
            else:
                q[last] -= theta
            if np.all(lower <= q) and np.all(q <= upper):
                return tuple(float(v) for v in q)
    target = axis_angle_rotation([0.0, 0.0, 1.0], theta) @ arm.p_WT_home
    solution = arm.solve_ik(target, starts=[np.clip(q, lower, upper)])
    return None if solution is None else tuple(float(v) for v in solution)


# ---------------------------------------------------------------------------------------------
# The experiments
# ---------------------------------------------------------------------------------------------


def _operator(scenario: Scenario) -> tuple[OperatorTrajectory, int]:
    from maples_drake.assembly.diagram import intended_goal_index, make_operator_trajectory

    return make_operator_trajectory(scenario), intended_goal_index(scenario)


def _specs(
    experiment: str,
    controllers: tuple[str, ...],
    operators: list[dict[str, Any]],
) -> list[EpisodeSpec]:
    return [
        EpisodeSpec(experiment=experiment, controller=c, operator_index=i, **entry)
        for i, entry in enumerate(operators)
        for c in controllers
    ]


def tracking(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """The scenario's synthetic operator with seeds ``seed, seed + 1, …``."""
    operators = []
    for i in range(count):
        changed = with_operator(scenario, seed=seed + i)
        trajectory, goal = _operator(changed)
        operators.append(dict(scenario=changed, operator=trajectory, target_goal=goal))
    return _specs("tracking", controllers, operators)


def noise(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """Noisy surrogates to goal ``i mod G``, scaled and rotated about the goal (paper IV-D)."""
    goals = arguments.goal_positions(scenario)
    start = home_start(scenario)
    operators = []
    for i in range(count):
        j = i % len(goals)
        rng = np.random.default_rng([seed, 1, i])
        reach = surrogate_operator("noisy", start, goals[j], seed=10_000 * (seed + 1) + i)
        reach = scale_about_goal(reach, goals[j], rng.uniform(*NOISE_SCALE))
        angle = math.radians(rng.uniform(-NOISE_ROTATION_DEG, NOISE_ROTATION_DEG))
        reach = rotate_about_goal(reach, goals[j], angle)
        operators.append(
            dict(scenario=with_operator(scenario, seed=seed + i), operator=reach, target_goal=j)
        )
    return _specs("noise", controllers, operators)


def novel(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """The scenario's operator to goal ``i mod G`` scaled by 1.2 about the goal plus a bias."""
    goals = arguments.goal_positions(scenario)
    operators = []
    for i in range(count):
        j = i % len(goals)
        changed = with_operator(scenario, seed=20_000 + seed + i, goal=j)
        original, _ = _operator(changed)
        rng = np.random.default_rng([seed, 2, i])
        bias = rng.uniform([-NOVEL_BIAS_M, -NOVEL_BIAS_M, 0.0], NOVEL_BIAS_M)
        moved = translate(scale_about_goal(original, goals[j], NOVEL_SCALE), bias)
        operators.append(dict(scenario=changed, operator=moved, target_goal=j, original=original))
    return _specs("novel", controllers, operators)


def rotated(
    scenario: Scenario,
    controllers: tuple[str, ...],
    count: int,
    angles_deg: tuple[float, ...],
    seed: int,
):
    """Each of ``count`` operators with the whole scene turned by each angle about the base; angles
    at which the arm cannot start (:func:`rotated_home` is None) are left out."""
    starts = {angle: rotated_home(angle, scenario) for angle in angles_deg}
    angles_deg = tuple(angle for angle in angles_deg if starts[angle] is not None)
    operators = []
    for k in range(count):
        base = with_operator(scenario, seed=30_000 + seed + k)
        trajectory, goal = _operator(base)
        twin = len(operators) + list(angles_deg).index(0.0) if 0.0 in angles_deg else None
        for angle in angles_deg:
            rotation = math.radians(angle)
            operators.append(
                dict(
                    scenario=rotated_scenario(base, angle),
                    operator=rotate_about_goal(trajectory, np.zeros(3), rotation),
                    target_goal=goal,
                    group=f"{angle:+.0f}°",
                    rotation_deg=float(angle),
                    robot_positions=starts[angle],
                    twin_index=twin,
                )
            )
    return _specs("rotated", controllers, operators)


def surrogates(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """``count`` operators of every surrogate kind, to goals in turn."""
    goals = arguments.goal_positions(scenario)
    start = home_start(scenario)
    operators = []
    for n, kind in enumerate(SURROGATE_KINDS):
        for s in range(count):
            j = (n + s) % len(goals)
            trajectory = surrogate_operator(kind, start, goals[j], seed=40_000 + seed + s)
            operators.append(
                dict(
                    scenario=with_operator(scenario, seed=seed + s),
                    operator=trajectory,
                    target_goal=j,
                    group=kind,
                )
            )
    return _specs("surrogates", controllers, operators)


def packed(scenario: Scenario, controllers: tuple[str, ...], count: int):
    """The packed-goals scenario's operator, intended goal cycling from the scenario's own (the
    paper's case, the first episode) through the others, seeds from the scenario's."""
    goals = arguments.goal_positions(scenario)
    own = scenario.operator.synthetic.goal if scenario.operator.synthetic.goal >= 0 else 0
    operators = []
    for i in range(count):
        j = (own + i) % len(goals)
        changed = with_operator(scenario, seed=scenario.seed + i, goal=j)
        trajectory, goal = _operator(changed)
        operators.append(
            dict(scenario=changed, operator=trajectory, target_goal=goal, group=f"g{goal}")
        )
    return _specs("packed", controllers, operators)


def obstacle(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """The obstacle scenario's synthetic operator with seeds from ``50 000 + seed``, keeping the
    first ``count`` whose hand passes through an obstacle (of at most
    :data:`OBSTACLE_SEED_TRIES` × ``count`` seeds).

    Raises:
        InputError: when fewer operators than ``count`` cross an obstacle.
    """
    operators = []
    for k in range(OBSTACLE_SEED_TRIES * count):
        if len(operators) == count:
            break
        changed = with_operator(scenario, seed=50_000 + seed + k)
        trajectory, goal = _operator(changed)
        if np.any(obstacle_depths(scenario, trajectory.positions) > 0.0):
            operators.append(dict(scenario=changed, operator=trajectory, target_goal=goal))
    if len(operators) < count:
        raise InputError(
            f"only {len(operators)} of {OBSTACLE_SEED_TRIES * count} operators of scenario "
            f"{scenario.name!r} pass through an obstacle; {count} needed",
            field="constraints.ellipsoids",
        )
    return _specs("obstacle", controllers, operators)


def yaw_operator(
    scenario: Scenario, goal: int, kind: str, rng: np.random.Generator
) -> OperatorTrajectory:
    """The scenario's synthetic reach for ``goal`` (its seed as set) with the yaw input of
    ``kind`` (:data:`YAW_INPUTS`): none; or a yaw that starts at the robot's (home, 0) and turns,
    while the hand moves (a minimum-jerk progress,
    :func:`~maples_drake.learning.demonstrations.hand_progress`), to the goal's grasp yaw
    nearest home plus (``over``) or minus (``under``) an angle drawn from
    :data:`YAW_OFFSET_DEG`. "Over" turns past the grasp yaw, "under" stops short of it (the
    sign of the offset follows the turn; no turn: past counter-clockwise)."""
    from maples_drake.learning.demonstrations import hand_progress

    reach, _ = _operator(scenario)
    offset = math.radians(rng.uniform(*YAW_OFFSET_DEG))
    if kind == "no yaw input":
        return reach
    grasp = float(
        nearest_grasp_yaw(
            0.0, arguments.goal_yaws(scenario)[goal], arguments.goal_symmetries(scenario)[goal]
        )
    )
    direction = 1.0 if grasp >= 0.0 else -1.0
    end = grasp + (direction if kind == "over" else -direction) * offset
    return reach.with_yaw(end * hand_progress(reach.positions))


def yaw(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """``count`` operators of the yaw scenario (:func:`default_yaw_scenario`) to goal ``i mod G``,
    with the yaw inputs of :data:`YAW_INPUTS` in turn (:func:`yaw_operator`), seeds from
    ``60 000 + seed``. Controllers that do not build in yaw mode
    (:func:`~maples_drake.assembly.controller_registry.runs_in_yaw_mode`: the guarded policy) are left out."""
    controllers = tuple(c for c in controllers if controller_registry.runs_in_yaw_mode(c))
    goals = arguments.goal_positions(scenario)
    operators = []
    for i in range(count):
        j = i % len(goals)
        kind = YAW_INPUTS[i % len(YAW_INPUTS)]
        changed = with_operator(scenario, seed=60_000 + seed + i, goal=j)
        trajectory = yaw_operator(changed, j, kind, np.random.default_rng([seed, 6, i]))
        operators.append(dict(scenario=changed, operator=trajectory, target_goal=j, group=kind))
    return _specs("yaw", controllers, operators)


def on_arm_of(scenario: Scenario, pick: Scenario | None, name: str) -> Scenario:
    """``scenario`` (an experiment's own file) with the arm of ``pick`` when ``pick`` has another
    model: its ``robot:`` section, with the file's free blocks, plant step and tracking-error
    limit (a gripper's contact needs them), checked again. The file's own goal and place-goal
    positions (written in W for the file's arm) move with the pick scene: by the difference of
    the two arms' scene offsets (:attr:`~maples_drake.model.robot.Arm.scene_offset`)."""
    if pick is None or pick.robot.model == scenario.robot.model:
        return scenario
    from maples_drake.assembly.scenario import validate_scenario

    robot = scenario.robot
    shift = arguments.arm(pick.robot).scene_offset - arguments.arm(robot).scene_offset
    scenario.robot = dataclasses.replace(
        pick.robot,
        free_blocks=robot.free_blocks,
        plant_time_step=robot.plant_time_step,
        max_tracking_error=robot.max_tracking_error,
    )
    if np.any(shift != 0.0):
        scenario.goals = [
            dataclasses.replace(g, position=[float(v) for v in np.add(g.position, shift)])
            if g.position
            else g
            for g in scenario.goals
        ]
        scenario.place_goals = [[float(v) for v in np.add(p, shift)] for p in scenario.place_goals]
    validate_scenario(scenario, source=f"{name} on {pick.name}'s robot")
    return scenario


def moving(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """``count`` operators per goal motion of :data:`GOAL_MOTIONS` on the conveyor scenario
    (``scenario``: ``diagrams/conveyor.yaml``): its blocks at that velocity, its synthetic
    operator (carried along with its block after the reach) to the blocks in turn, seeds from
    ``70 000 + seed``. The final error is to the block where it is at the final time."""
    operators = []
    for name, velocity, blocks in GOAL_MOTIONS:
        goals = [dataclasses.replace(g, velocity=list(velocity)) for g in scenario.goals]
        moved = dataclasses.replace(scenario, goals=goals)
        for s in range(count):
            changed = with_operator(moved, seed=70_000 + seed + s, goal=s % blocks)
            trajectory, goal = _operator(changed)
            operators.append(
                dict(scenario=changed, operator=trajectory, target_goal=goal, group=name)
            )
    return _specs("moving", controllers, operators)


def tuned_scenario(scenario: Scenario, tuning: Sequence[float]) -> Scenario:
    """``scenario`` with the tuning ``(β/α, α, P/Q)``: α, β = (β/α) α and P = (P/Q) Q."""
    distance, alpha, pull = (float(v) for v in tuning)
    w = scenario.weights
    weights = dataclasses.replace(w, alpha=alpha, beta=distance * alpha, P=[pull * q for q in w.Q])
    return dataclasses.replace(scenario, weights=weights)


def draw_tunings(count: int, seed: int) -> list[tuple[float, float, float]]:
    """``count`` tunings ``(β/α, α, P/Q)`` inside :data:`TUNING_RANGE` (its own random stream)."""
    rng = np.random.default_rng([seed, 8])
    tunings = []
    for _ in range(count):
        distance = rng.uniform(*TUNING_RANGE["takeover_distance"])
        alpha = rng.uniform(*TUNING_RANGE["alpha"])
        low, high = np.log(TUNING_RANGE["goal_pull"])
        tunings.append((float(distance), float(alpha), float(np.exp(rng.uniform(low, high)))))
    return tunings


def tuning(scenario: Scenario, controllers: tuple[str, ...], inside: int, outside: int, seed: int):
    """``inside`` tunings drawn in :data:`TUNING_RANGE` (group ``inside``) and the first
    ``outside`` of :data:`OUTSIDE_TUNINGS` (group ``outside``), one operator each (the pick
    scenario's synthetic operator, seeds from ``80 000 + seed``); every controller runs with the
    tuning, and the closed-loop cost is eq. 1 of that tuning, against the MPC of the same tuning."""
    operators = []
    cases = [("inside", t) for t in draw_tunings(inside, seed)]
    cases += [("outside", t) for t in OUTSIDE_TUNINGS[:outside]]
    for i, (group, values) in enumerate(cases):
        changed = with_operator(tuned_scenario(scenario, values), seed=80_000 + seed + i)
        trajectory, goal = _operator(changed)
        operators.append(dict(scenario=changed, operator=trajectory, target_goal=goal, group=group))
    return _specs("tuning", controllers, operators)


def default_conveyor_scenario(pick: Scenario | None = None) -> Scenario:
    """``diagrams/conveyor.yaml``: three blocks on a conveyor (the moving-goals experiment), on
    ``pick``'s arm (the UR5 without ``pick``)."""
    name = "conveyor.yaml"
    return on_arm_of(load_scenario(repository_diagrams() / name), pick, name)


def default_pick_and_place_scenario(pick: Scenario | None = None) -> Scenario:
    """The pick-and-place experiment's scenario: ``pick`` itself when it has a gripper and free
    blocks with the phases on, else ``diagrams/pick_and_place.yaml`` (the 2F-85) on ``pick``'s
    arm (the UR5 without ``pick``).

    Raises:
        InputError: when the file is missing or invalid.
    """
    if pick is not None and arguments.pick_and_place_phases(pick):
        return pick
    name = "pick_and_place.yaml"
    return on_arm_of(load_scenario(repository_diagrams() / name), pick, name)


def pick_and_place(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """``count`` operators of every surrogate kind
    (:func:`~maples_drake.evaluation.surrogates.surrogate_pick_and_place`), each picking block
    ``(kind index + s) mod B`` and opening at the scenario's first place goal (carried at the
    scenario operator's ``carry_height``), seeds from ``70 000 + seed``; the episode lasts as
    long as its operator."""
    blocks = arguments.goal_positions(scenario)
    place = arguments.place_goals(scenario)[0]
    start = home_start(scenario)
    operators = []
    for n, kind in enumerate(SURROGATE_KINDS):
        for s in range(count):
            j = (n + s) % len(blocks)
            trajectory = surrogate_pick_and_place(
                kind,
                start,
                blocks[j],
                place,
                seed=70_000 + seed + s,
                carry_height=scenario.operator.synthetic.carry_height,
            )
            changed = with_operator(scenario, seed=seed + s, goal=j)
            changed.duration = trajectory.duration
            operators.append(dict(scenario=changed, operator=trajectory, target_goal=j, group=kind))
    return _specs("pick_and_place", controllers, operators)


def default_pick_and_place_yaw_scenario(pick: Scenario | None = None) -> Scenario:
    """``diagrams/pick_and_place_rotated.yaml``: pick and place in yaw mode, the blocks turned,
    on ``pick``'s arm (the UR5 without ``pick``).

    Raises:
        InputError: when the file is missing or invalid.
    """
    name = "pick_and_place_rotated.yaml"
    return on_arm_of(load_scenario(repository_diagrams() / name), pick, name)


def pick_and_place_yaw(scenario: Scenario, controllers: tuple[str, ...], count: int, seed: int):
    """``count`` operators of the rotated scene: operator i is the surrogate ``i mod 6``
    (:data:`~maples_drake.evaluation.surrogates.SURROGATE_KINDS`) picking block ``i mod B``
    into the box, with the yaw input ``i mod 3`` of :data:`YAW_INPUTS`: none, or a turn during
    the approach to the block's grasp yaw nearest home (0) plus (``over``) or minus (``under``)
    an angle drawn from :data:`YAW_OFFSET_DEG`; seeds from ``80 000 + seed``. Controllers that
    do not build in yaw mode are left out."""
    controllers = tuple(c for c in controllers if controller_registry.runs_in_yaw_mode(c))
    blocks = arguments.goal_positions(scenario)
    grasp_yaws = arguments.goal_yaws(scenario)
    symmetries = arguments.goal_symmetries(scenario)
    place = arguments.place_goals(scenario)[0]
    start = home_start(scenario)
    operators = []
    for i in range(count):
        j = i % len(blocks)
        kind = YAW_INPUTS[i % len(YAW_INPUTS)]
        rng = np.random.default_rng([seed, 22, i])
        offset = math.radians(rng.uniform(*YAW_OFFSET_DEG))
        yaws = None
        if kind != "no yaw input":
            grasp = float(nearest_grasp_yaw(0.0, grasp_yaws[j], symmetries[j]))
            direction = 1.0 if grasp >= 0.0 else -1.0
            yaws = np.array([grasp + (direction if kind == "over" else -direction) * offset])
        trajectory = surrogate_pick_and_place(
            SURROGATE_KINDS[i % len(SURROGATE_KINDS)],
            start,
            blocks[j],
            place,
            seed=80_000 + seed + i,
            yaws=yaws,
            carry_height=scenario.operator.synthetic.carry_height,
        )
        changed = with_operator(scenario, seed=seed + i, goal=j)
        changed.duration = trajectory.duration
        operators.append(dict(scenario=changed, operator=trajectory, target_goal=j, group=kind))
    return _specs("pick_and_place_yaw", controllers, operators)


def pick_and_place_episode(log: EpisodeLog, scenario: Scenario, target: int) -> dict[str, Any]:
    """The pick-and-place figures of an episode whose operator picks block ``target``:
    :func:`~maples_drake.assembly.diagram.episode_pick_and_place` under ``pick_and_place``, and
    flat for the tables ``picked``, ``placed``, ``dropped`` (of the target block),
    ``time_to_pick_s`` and ``time_to_place_s`` (None unless it was), ``others_moved_m`` (how far
    the block that moved most of the others got from its start: a knock) and the phase block's
    ``phase_grasps``, ``phase_drops`` and ``phase_empty_closes``."""
    from maples_drake.assembly.diagram import episode_pick_and_place

    details = episode_pick_and_place(log, scenario)
    mine = details["objects"][target]
    others = [b for b in range(log.objects.shape[1]) if b != target]
    moved = np.linalg.norm(log.objects[:, others] - log.objects[0, others], axis=2)
    counts = details.get("phase_counts", {})
    return {
        "pick_and_place": details,
        "picked": bool(mine["picked"]),
        "placed": bool(mine["placed"]),
        "dropped": int(mine["dropped"]),
        "time_to_pick_s": mine["time_to_pick"] if mine["picked"] else None,
        "time_to_place_s": mine["time_to_place"] if mine["placed"] else None,
        "others_moved_m": float(moved.max()) if moved.size else 0.0,
        "phase_grasps": counts.get("grasps"),
        "phase_drops": counts.get("drops"),
        "phase_empty_closes": counts.get("empty_closes"),
    }


def plan(
    controllers: tuple[str, ...],
    *,
    sizes: Sizes = FULL,
    seed: int = 0,
    scenario: Scenario | None = None,
    packed_scenario: Scenario | None = None,
    obstacle_scenario: Scenario | None = None,
    yaw_scenario: Scenario | None = None,
    pick_and_place_scenario: Scenario | None = None,
    only: Sequence[str] | None = None,
) -> dict[str, list[EpisodeSpec]]:
    """Every experiment's episodes (``computation`` has none of its own).

    Args:
        controllers: controller names, each run on every operator.
        sizes: how many operators per experiment.
        seed: the evaluation's one seed.
        scenario: the pick task (default ``diagrams/pick_four_blocks.yaml``).
        packed_scenario: default ``diagrams/packed_goals.yaml`` on ``scenario``'s robot.
        obstacle_scenario: default ``diagrams/obstacle.yaml`` (:func:`default_obstacle_scenario`)
            on ``scenario``'s robot.
        yaw_scenario: default :func:`default_yaw_scenario` of ``scenario``.
        pick_and_place_scenario: default :func:`default_pick_and_place_scenario` of ``scenario``.
        only: plan only these experiments (``evaluate --experiment``); default every one.
    """
    if scenario is None or packed_scenario is None:
        default, default_packed = default_scenarios()
        if scenario is not None and packed_scenario is None:
            default_packed = on_robot(
                default_packed, scenario, repository_diagrams() / "packed_goals.yaml"
            )
        scenario = scenario or default
        packed_scenario = packed_scenario or default_packed
    makers = {
        "tracking": lambda: tracking(scenario, controllers, sizes.tracking, seed),
        "noise": lambda: noise(scenario, controllers, sizes.noise, seed),
        "novel": lambda: novel(scenario, controllers, sizes.novel, seed),
        "rotated": lambda: rotated(
            scenario, controllers, sizes.rotated_seeds, sizes.rotation_deg, seed
        ),
        "surrogates": lambda: surrogates(scenario, controllers, sizes.surrogate_seeds, seed),
        "packed": lambda: packed(packed_scenario, controllers, sizes.packed),
        "obstacle": lambda: obstacle(
            obstacle_scenario
            or on_robot(
                default_obstacle_scenario(), scenario, repository_diagrams() / "obstacle.yaml"
            ),
            controllers,
            sizes.obstacle,
            seed,
        ),
        "yaw": lambda: yaw(
            yaw_scenario or default_yaw_scenario(scenario), controllers, sizes.yaw, seed
        ),
        "moving": lambda: moving(
            default_conveyor_scenario(scenario), controllers, sizes.moving, seed
        ),
        "tuning": lambda: tuning(scenario, controllers, sizes.tuning, sizes.tuning_outside, seed),
        "pick_and_place": lambda: pick_and_place(
            pick_and_place_scenario or default_pick_and_place_scenario(scenario),
            controllers,
            sizes.pick_and_place_seeds,
            seed,
        ),
        "pick_and_place_yaw": lambda: pick_and_place_yaw(
            default_pick_and_place_yaw_scenario(scenario),
            controllers,
            sizes.pick_and_place_yaw,
            seed,
        ),
    }
    if only is not None:
        unknown = [name for name in only if name not in makers]
        if unknown:
            raise InputError(
                f"unknown experiment {unknown[0]!r}; use one of {', '.join(makers)}",
                source="arguments",
                field="--experiment",
            )
    return {name: make() for name, make in makers.items() if only is None or name in only}


def available_controllers(
    scenario: Scenario | None = None, requested: Sequence[str] | None = None
) -> tuple[tuple[str, ...], dict]:
    """The controllers that run and why the others cannot.

    Args:
        scenario: the scenario each controller is built from once (default: the pick task).
        requested: the controllers to run (``evaluate --controller``: registered names or
            plug-ins ``MODULE:CALLABLE``), in this order, each once. Default: every controller
            of :mod:`maples_drake.assembly.controller_registry`, in its order.

    Without ``requested``, a controller whose construction raises :class:`InputError` (the
    learned policy before ``models/policy/maples_policy.npz`` is shipped) is left out and its
    message returned in ``{name: reason}``; a requested one that cannot be built is an error.

    Raises:
        InputError: a requested controller is unknown, cannot be loaded or built, or breaks the
            controller contract.
    """
    from maples_drake.assembly.diagram import make_controller

    scenario = scenario or default_scenarios()[0]
    names, missing = [], {}
    for name in dict.fromkeys(requested) if requested else controller_registry.names():
        try:
            make_controller(scenario, name)
        except InputError as error:
            if requested:
                raise InputError(str(error), source="arguments", field="--controller") from None
            missing[name] = str(error)
            continue
        names.append(name)
    return tuple(names), missing


# ---------------------------------------------------------------------------------------------
# One episode (what a worker runs)
# ---------------------------------------------------------------------------------------------


def wrong_goal(metrics: dict[str, Any]) -> bool:
    """Whether an episode's robot ended at a goal (within the success radius) that the operator
    did not intend: :func:`maples_drake.model.metrics.episode_metrics`' ``reached_goal`` is set and
    differs from its ``intended_goal``."""
    return (
        metrics["reached_goal"] is not None and metrics["reached_goal"] != metrics["intended_goal"]
    )


def closed_loop_cost(log: EpisodeLog, scenario: Scenario) -> float | None:
    """Eq. 1's stage cost summed over the episode's control steps (module docstring); ``None``
    without the recorded operator velocity."""
    if log.reference_velocity is None:
        return None
    terms = ocp.stage_terms(
        log.reference,
        arguments.goal_positions(scenario),
        arguments.goal_rotations(scenario),
        arguments.cost_matrices(scenario)[2],
        scenario.weights.alpha,
        scenario.weights.beta,
    )
    state = ocp.state_cost(
        log.robot,
        log.reference,
        terms.weight,
        terms.goal,
        terms.goal_metric,
        arguments.cost_matrices(scenario)[0],
    )
    control = ocp.control_cost(
        log.command, log.reference_velocity, arguments.cost_matrices(scenario)[1]
    )
    return float(np.sum(state) + np.sum(control))


def passes_another_goal(log: EpisodeLog, scenario: Scenario, intended_goal: int) -> bool:
    """Whether the assistance pulls, at some step, towards a goal the operator did not intend:
    the goal nearest the operator's reference ``x_{d,0}`` is another goal while its goal weight
    is below the tracking threshold (0.9, i.e. within ~14 cm of it with α = 60, β = 6). Such
    operators pass another goal on the way to their own; the cost split of the report uses it."""
    from maples_drake.model.metrics import TRACKING_WEIGHT_THRESHOLD

    weights = scenario.weights
    weight, index = ocp.select_goals(
        log.reference, arguments.goal_positions(scenario), weights.alpha, weights.beta
    )[:2]
    pulled = weight < TRACKING_WEIGHT_THRESHOLD
    return bool(np.any(pulled & (index != intended_goal)))


def max_tool_speed(log: EpisodeLog, window_s: float = TOOL_SPEED_WINDOW_S) -> float:
    """Largest per-axis speed of the measured tool (m/s): displacement between logged steps
    ``k = max(1, round(window_s / log.dt))`` apart, over the time between them
    (:data:`TOOL_SPEED_WINDOW_S`); 0 for a log shorter than that."""
    k = max(1, round(window_s / log.dt))
    if len(log.t) <= k:
        return 0.0
    displacement = np.abs(log.robot[k:] - log.robot[:-k])  # (T − k, 3)
    return float(np.max(displacement / (log.t[k:] - log.t[:-k])[:, None]))


def safety_check(log: EpisodeLog, scenario: Scenario) -> dict[str, Any]:
    """The episode's largest state-constraint violation (table plane), its steps with the measured
    tool inside an obstacle, and tool speeds against the scenario's per-axis limit ``u_max``.

    Returns:
        ``max_constraint_violation_m``, ``max_command_speed_mps`` (largest ``|u_i|`` of the
        command sent to the robot, i.e. after the diagram's safety stage),
        ``max_tool_speed_mps`` (largest per-axis speed of the measured tool,
        :func:`max_tool_speed`: by differences over :data:`TOOL_SPEED_WINDOW_S`, one control step
        at 50 Hz), ``u_max_mps`` (None: no limit), and the verdicts
        ``constraint_ok`` (violation ≤ :data:`CONSTRAINT_TOLERANCE_M`), ``command_speed_ok``
        (command ≤ ``u_max`` + the MPC's ``violation_tolerance``, which bounds the AL-iLQR's
        constraint violation) and ``tool_speed_ok`` (measured ≤ ``u_max (1 +``
        :data:`TOOL_SPEED_TOLERANCE` ``)``); and for the scenario's ellipsoid obstacles
        (:func:`obstacle_depths` of the measured tool): ``obstacle_steps_inside`` (control steps
        with the tool inside one), ``max_obstacle_depth_m`` (0 when never inside),
        ``min_obstacle_clearance_m`` (None without obstacles) and ``obstacle_ok`` (never inside).
    """
    violation = 0.0
    if log.constraint_violation is not None:
        violation = float(max(0.0, np.max(log.constraint_violation)))
    command = float(np.max(np.abs(log.command)))
    tool = max_tool_speed(log)
    u_max = arguments.command_limit(scenario)
    depth = obstacle_depths(scenario, log.robot)
    inside = int(np.sum(depth > 0.0))
    deepest = float(np.max(depth)) if len(depth) else -np.inf
    return {
        "max_constraint_violation_m": violation,
        "max_command_speed_mps": command,
        "max_tool_speed_mps": tool,
        "u_max_mps": u_max,
        "constraint_ok": violation <= CONSTRAINT_TOLERANCE_M,
        "command_speed_ok": u_max is None or command <= u_max + scenario.mpc.violation_tolerance,
        "tool_speed_ok": u_max is None or tool <= u_max * (1.0 + TOOL_SPEED_TOLERANCE),
        "obstacle_steps_inside": inside,
        "max_obstacle_depth_m": max(deepest, 0.0),
        "min_obstacle_clearance_m": -deepest if np.isfinite(deepest) else None,
        "obstacle_ok": inside == 0,
    }


def guard_metrics(guard_status: np.ndarray) -> dict[str, Any]:
    """An episode's figures of the guarded policy from its logged ``guard_status`` (T, 6) (one
    row per control step, the first before any update): ``control_steps``, ``fallback_steps``
    (the MPC drove), ``fallback_fraction``, ``fallback_entries`` (times the MPC took over),
    ``flagged_out_of_distribution_steps`` and ``flagged_constraint_steps`` (the monitor's two
    flags; a step may have both, and the fallback lasts ``guard.clear_time`` past them) and
    ``largest_distance_ratio`` (the largest ``d / d_max`` of the policy input)."""
    rows = np.asarray(guard_status, dtype=float)[1:]
    fallback = rows[:, 0] > 0.5
    entries = int(np.count_nonzero(np.diff(fallback.astype(int), prepend=0) == 1))
    return {
        "control_steps": len(rows),
        "fallback_steps": int(fallback.sum()),
        "fallback_fraction": float(fallback.mean()) if len(rows) else 0.0,
        "fallback_entries": entries,
        "flagged_out_of_distribution_steps": int(np.count_nonzero(rows[:, 1] > 0.5)),
        "flagged_constraint_steps": int(np.count_nonzero(rows[:, 2] > 0.5)),
        "largest_distance_ratio": float(np.max(rows[:, 3])) if len(rows) else 0.0,
    }


def run_episode(
    spec: EpisodeSpec, *, meshcat: Meshcat | None = None, keep_safety_counts: bool = False
) -> EpisodeResult:
    """Builds the diagram of ``spec`` (its own, in this process), simulates it and measures it.

    With ``meshcat`` the diagram also draws into it and the episode is recorded as its animation
    (:func:`maples_drake.assembly.recording.simulate_recording`; save it with
    :func:`maples_drake.assembly.recording.write_replay`). The visualisers only publish, so the episode is the
    same as without. ``keep_safety_counts``: keep the safety stage's per-step counts in the
    result (for its ``episode.mcap``).
    """
    from maples_drake.assembly.diagram import build_diagram, simulate
    from maples_drake.model.metrics import episode_metrics

    scenario = spec.scenario
    start = time.perf_counter()
    maples = build_diagram(
        scenario,
        controller=spec.controller,
        operator=spec.operator,
        robot_positions=None if spec.robot_positions is None else np.array(spec.robot_positions),
        meshcat=meshcat,
    )
    if meshcat is None:
        result = simulate(maples)
    else:
        from maples_drake.assembly.recording import simulate_recording

        result = simulate_recording(maples, meshcat)
    log = result.log
    metrics = episode_metrics(
        log,
        success_radius=scenario.success_radius,
        align_tolerance_deg=scenario.yaw.align_tolerance_deg,
    )
    metrics.update(
        experiment=spec.experiment,
        operator_index=spec.operator_index,
        group=spec.group,
        target_goal=spec.target_goal,
        wrong_goal=wrong_goal(metrics),
        closed_loop_cost=closed_loop_cost(log, scenario),
        passes_another_goal=passes_another_goal(log, scenario, metrics["intended_goal"]),
        final_robot_position_m=[float(v) for v in log.robot[-1]],
        realtime_factor=result.realtime_factor,
    )
    if log.objects is not None and log.grip is not None:  # a gripper and free blocks
        metrics.update(pick_and_place_episode(log, scenario, spec.target_goal))
    guard = getattr(result, "controller_logs", {}).get("guard_status")
    if guard is not None:  # the guarded policy (systems/guarded_policy.py)
        metrics.update(guard_metrics(guard))
    safety = safety_check(log, scenario)
    if hasattr(result, "safety_summary"):  # the diagram's final safety stage, when it has one
        safety["safety_stage"] = result.safety_summary()
    return EpisodeResult(
        spec=spec,
        metrics=metrics,
        log=log,
        safety=safety,
        wall_time_s=time.perf_counter() - start,
        realtime_factor=result.realtime_factor,
        safety_counts=result.safety_counts if keep_safety_counts else None,
    )


def warm_up(controllers: tuple[str, ...], scenario: Scenario | None = None) -> None:
    """Builds and briefly simulates each controller once on ``scenario`` (default: the pick task),
    so that the first timed control step of a process does not pay for loading the compiled
    solver."""
    from maples_drake.assembly.diagram import build_diagram, simulate

    scenario = scenario or default_scenarios()[0]
    for name in controllers:
        simulate(build_diagram(scenario, controller=name), duration=0.1)
