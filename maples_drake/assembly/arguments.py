"""A scenario's numbers as the blocks' and the solver's arguments: the one door.

:mod:`~maples_drake.assembly.scenario` holds the schema (plain dataclasses, every field with its
unit) and its checks; nothing there loads a file or builds a solver object. Everything a scenario
becomes on its way into the diagram is made here, once: the arm (:func:`arm`, loading the model),
the servo gains, the goal set and its motion (:func:`goal_motion`, reading ``goals_csv``), the cost
matrices, the constraints in the solver's form (:func:`mpc_constraints`), the command limit
(:func:`command_limit`), the solver's options, the yaw weights, the policy file and weights
(:func:`policy_weights`) and the MPC's keyword arguments (:func:`mpc_arguments`). The controller
registry, the diagram builder, the learning drivers and the evaluation all come through here, so
a scenario number reaches a block by one road.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import numpy as np

from maples_drake.assembly.schema import (
    GripperConfig,
    Policy,
    RecordingFrame,
    RobotConfig,
    Scenario,
)
from maples_drake.base.errors import InputError
from maples_drake.model.bags import FrameTransform
from maples_drake.model.goals import ConstantVelocityGoals, GoalMotion, read_goals_csv
from maples_drake.model.gripper import Gripper, carried_joint_inertias, load_gripper, with_gripper
from maples_drake.model.robot import (
    Arm,
    block_centres,
    drop_box_inside,
    drop_box_position,
    load_arm,
    pick_goals,
    table_plane,
)
from maples_drake.policy.network import (
    FORMATS,
    PolicyWeights,
    load_policy,
    read_card,
    shipped_policy_path,
    tuning_features,
)
from maples_drake.solver import al_ilqr
from maples_drake.solver.ocp import Constraints
from maples_drake.solver.ocp_yaw import YawWeights

# ---------------------------------------------------------------------------------------------
# The robot
# ---------------------------------------------------------------------------------------------


def recording_frame(frame: RecordingFrame) -> FrameTransform:
    """``operator.frame`` as the bag reader's :class:`~maples_drake.model.bags.FrameTransform`
    (its rotation from ``quaternion_xyzw`` when given, else from ``rpy_deg``)."""
    if frame.quaternion_xyzw:
        return FrameTransform.from_quaternion(
            frame.translation, frame.quaternion_xyzw, frame.frame_id
        )
    return FrameTransform.from_rpy(frame.translation, np.radians(frame.rpy_deg), frame.frame_id)


def arm(robot: RobotConfig) -> Arm:
    """The loaded and checked arm of a ``robot:`` section (cached per model settings).

    Raises:
        InputError: naming the ``robot.*`` field (see :func:`maples_drake.model.robot.load_arm`).
    """
    return load_arm(
        robot.model,
        packages=robot.packages,
        base_frame=robot.base_frame,
        tool_frame=robot.tool_frame,
        home_positions=robot.home_positions,
    )


def gripper(config: GripperConfig | None) -> Gripper | None:
    """The loaded and checked gripper of a ``gripper:`` section, or None without one.

    Raises:
        InputError: naming the ``gripper.*`` field (see
            :func:`maples_drake.model.gripper.load_gripper`).
    """
    if config is None:
        return None
    return load_gripper(
        config.model,
        packages=config.packages,
        attach_frame=config.attach_frame,
        tcp_frame=config.tcp_frame,
        max_width=config.max_width,
        max_force=config.max_force,
        speed=config.speed,
    )


def tool_arm(scenario: Scenario) -> Arm:
    """The arm as the controllers see it: its tool point the gripper's TCP when the scenario has a
    gripper, mounted square to the blocks (:func:`maples_drake.model.gripper.with_gripper`), else
    the arm itself."""
    loaded = gripper(scenario.gripper)
    the_arm = arm(scenario.robot)
    return the_arm if loaded is None else with_gripper(the_arm, loaded)


def home_tool_position(robot: RobotConfig) -> np.ndarray:
    """(3,) the tool position at the home pose in W (m)."""
    return arm(robot).p_WT_home.copy()


def servo_gains(
    robot: RobotConfig, gripper_config: GripperConfig | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(stiffness (n,) N m/rad, damping (n,) N m s/rad): the given ones or the defaults derived
    from the model at ``robot.servo_frequency``, for the inertias the joints see at home with
    the gripper of ``gripper_config`` on the flange
    (:func:`~maples_drake.model.gripper.carried_joint_inertias`; the shipped UR5 keeps its
    tuned gains)."""
    the_arm = arm(robot)
    carried = gripper(gripper_config)
    inertias = None if carried is None else carried_joint_inertias(the_arm, carried)
    default_kp, default_kd = the_arm.default_gains(robot.servo_frequency, inertias)
    kp = np.array(robot.stiffness, dtype=float) if robot.stiffness else default_kp
    kd = np.array(robot.damping, dtype=float) if robot.damping else default_kd
    return kp, kd


# ---------------------------------------------------------------------------------------------
# The goals
# ---------------------------------------------------------------------------------------------


def goal_motion(scenario: Scenario) -> GoalMotion:
    """How the goals move: the paths of ``goals_csv``, else the goals' constant velocities
    (static goals when every velocity is zero). See :mod:`maples_drake.model.goals`."""
    if scenario.goals_csv:
        return read_goals_csv(scenario.goals_csv, num_goals=len(scenario.goals) or None)
    positions = goal_positions(scenario)
    if not scenario.goals:
        return ConstantVelocityGoals.static(positions)
    velocities = np.array([g.velocity for g in scenario.goals], float)
    return ConstantVelocityGoals(positions, velocities)


def goal_positions(scenario: Scenario) -> np.ndarray:
    """(G, 3) goal positions (m) at time 0 (a ``goals_csv`` goal: its first sample; no goals:
    the four blocks of the pick scene, where the arm's scene stands)."""
    if scenario.goals_csv:
        return goal_motion(scenario).first_positions()
    if not scenario.goals:
        offset = arm(scenario.robot).scene_offset
        # With a gripper the goals are grasp points: the TCP between the fingertips at a block's
        # centre; without one, the tool touches the block's top face.
        return pick_goals(offset) if scenario.gripper is None else block_centres(offset)
    return np.array([g.position for g in scenario.goals], dtype=float)


def goal_rotations(scenario: Scenario) -> np.ndarray:
    """(G, 3, 3) ``ᵍR_b`` per goal."""
    if not scenario.goals:
        return np.broadcast_to(np.eye(3), (len(goal_positions(scenario)), 3, 3)).copy()
    return np.array([g.rotation() for g in scenario.goals])


def goal_yaws(scenario: Scenario) -> np.ndarray:
    """(G,) grasp yaw ψ_g per goal (rad); 0 for the default goals."""
    if not scenario.goals:
        return np.zeros(len(goal_positions(scenario)))
    return np.radians([float(g.yaw_deg) for g in scenario.goals])


def goal_symmetries(scenario: Scenario) -> np.ndarray:
    """(G,) n-fold grasp symmetry per goal (int); 1 for the default goals."""
    if not scenario.goals:
        return np.ones(len(goal_positions(scenario)), dtype=int)
    return np.array([int(g.symmetry) for g in scenario.goals], dtype=int)


def goals_move(scenario: Scenario) -> bool:
    """Whether the goal set changes over time (moving goals or a goal-path CSV)."""
    return bool(scenario.goals_csv) or any(any(g.velocity) for g in scenario.goals)


def pick_and_place_phases(scenario: Scenario) -> bool:
    """Whether the goal set follows the task's phase: a gripper, free blocks and
    ``pick_and_place.phases``."""
    return (
        scenario.gripper is not None
        and scenario.robot.free_blocks
        and scenario.pick_and_place.phases
    )


def free_block_yaws(scenario: Scenario) -> np.ndarray | None:
    """(B,) how far each free block is turned about the vertical (rad): in yaw mode, its goal's
    grasp yaw (``goals[i].yaw_deg``, the rotated scene of ``diagrams/pick_rotated_blocks.yaml``),
    so that the fingers must line up with the block's faces; None (as the scene file stands
    them) without free blocks, out of yaw mode or with the default goals."""
    if not (scenario.robot.free_blocks and scenario.yaw.enabled and scenario.goals):
        return None
    return goal_yaws(scenario)


#: A place goal's grasp symmetry in yaw mode: a cube goes into the box at any of four yaws.
PLACE_SYMMETRY = 4


#: Default place goal: this far (m) above the drop box opening's centre, so that a held 5 cm
#: block (its centre at the TCP) clears the box's walls.
PLACE_HEIGHT_ABOVE_BOX = 0.05


def place_goals(scenario: Scenario) -> np.ndarray:
    """(P, 3) where a held block goes (m, W): ``place_goals``, or above the drop box opening."""
    if scenario.place_goals:
        return np.array(scenario.place_goals, dtype=float).reshape(-1, 3)
    offset = arm(scenario.robot).scene_offset
    return (drop_box_position(offset) + [0.0, 0.0, PLACE_HEIGHT_ABOVE_BOX])[None]


def place_region(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` corners (m, W) of the box in which a released block counts as placed:
    the drop box's inside for the default place goal and for place goals that are all over the
    box's inside (x and y); else a 0.18 m square column under the first place goal, from the
    table up to 5 cm above it."""
    offset = arm(scenario.robot).scene_offset
    inside = drop_box_inside(offset)
    goals = place_goals(scenario)
    over_box = np.all((goals[:, :2] >= inside[0][:2]) & (goals[:, :2] <= inside[1][:2]))
    if not scenario.place_goals or over_box:
        return inside
    goal = place_goals(scenario)[0]
    half = np.array([0.09, 0.09, 0.0])
    lower, upper = goal - half, goal + half + [0.0, 0.0, 0.05]
    lower[2] = float(offset[2])
    return lower, upper


# ---------------------------------------------------------------------------------------------
# The optimal control problem and its solver
# ---------------------------------------------------------------------------------------------


def cost_matrices(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Q, R, P)``, the 3 × 3 diagonal weight matrices of ``weights.Q``, ``.R``, ``.P``."""
    w = scenario.weights
    return np.diag(w.Q), np.diag(w.R), np.diag(w.P)


def mpc_constraints(scenario: Scenario) -> Constraints:
    """The MPC's constraints in the solver's form: the table plane (raised by
    ``constraints.table_clearance``, and with a gripper by how far its fingertips reach beyond
    the TCP, so that they stay off the table) first when on, then the planes (normalised), the
    ellipsoids and the speed box ``u_max``."""
    c = scenario.constraints
    normals, offsets = [], []
    if c.table:
        n, d = table_plane()
        normals.append(n)
        loaded = gripper(scenario.gripper)
        reach = 0.0 if loaded is None else loaded.fingertip_reach
        offsets.append(d + c.table_clearance + reach)
    for plane in c.planes:
        n = np.asarray(plane.normal, dtype=float)
        norm = np.linalg.norm(n)
        normals.append(n / norm)
        offsets.append(plane.offset / norm)
    return Constraints(
        plane_normals=np.array(normals, dtype=float).reshape(-1, 3),
        plane_offsets=np.array(offsets, dtype=float),
        ellipsoid_centers=np.array([e.center for e in c.ellipsoids], dtype=float).reshape(-1, 3),
        ellipsoid_radii=np.array([e.radii for e in c.ellipsoids], dtype=float).reshape(-1, 3),
        u_max=c.u_max,
    )


def command_limit(scenario: Scenario) -> float | None:
    """The per-axis speed limit of every command (m/s; None = none): the MPC's speed box, which
    the baselines and the safety stage apply too."""
    return mpc_constraints(scenario).u_max


def solver_options(scenario: Scenario) -> al_ilqr.SolverOptions:
    """The MPC's AL-iLQR settings (``mpc.violation_tolerance``, ``mpc.max_outer_iterations``,
    ``mpc.penalty_scaling``, ``mpc.time_budget_ms``; the solver's defaults otherwise)."""
    return al_ilqr.SolverOptions(
        violation_tolerance=scenario.mpc.violation_tolerance,
        max_outer_iterations=scenario.mpc.max_outer_iterations,
        penalty_scaling=scenario.mpc.penalty_scaling,
        time_budget_ms=scenario.mpc.time_budget_ms,
    )


def yaw_weights(scenario: Scenario) -> YawWeights:
    """The yaw half of the MPC problem (``yaw.q``, ``yaw.p``, ``yaw.r`` and the yaw-rate box
    ``yaw.omega_max``) in the solver's form (:mod:`maples_drake.solver.ocp_yaw`)."""
    y = scenario.yaw
    return YawWeights(q=y.q, p=y.p, r=y.r, omega_max=y.omega_max)


def mpc_arguments(scenario: Scenario) -> dict[str, Any]:
    """The keyword arguments of :class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc` (and of
    the blocks built on it) from ``scenario``: horizon, δt, the weights, the constraints, the
    solver's options and the control period. The one place a scenario becomes an MPC."""
    Q, R, P = cost_matrices(scenario)
    return dict(
        horizon=scenario.mpc.horizon,
        dt=scenario.mpc.dt,
        Q=Q,
        R=R,
        P=P,
        constraints=mpc_constraints(scenario),
        options=solver_options(scenario),
        period=scenario.control_period,
    )


# ---------------------------------------------------------------------------------------------
# The learned policy
# ---------------------------------------------------------------------------------------------


def policy_file(policy: Policy, yaw: bool = False) -> Path:
    """``policy.path``, or the shipped policy of ``policy.format`` (the paper's when empty; the
    yaw policy with ``yaw``)."""
    if policy.path:
        return Path(policy.path)
    return shipped_policy_path(yaw and not policy.format, format=policy.format or None)


def policy_weights(policy: Policy, yaw: bool = False) -> PolicyWeights:
    """The weights of :func:`policy_file` (:func:`maples_drake.policy.network.load_policy`).

    Args:
        policy: the scenario's ``policy:`` section.
        yaw: the scenario is in yaw mode (``yaw.enabled``).

    Raises:
        InputError: the file is missing (naming ``policy.path`` when it was given) or invalid
            (naming the file and array), of another format than ``policy.format``, or a yaw
            policy is given for a position-only scenario.
    """
    path = policy_file(policy, yaw)
    field_name = "policy.path" if policy.path else None
    if not path.is_file():
        raise InputError(
            "policy file not found; train one with `maples-drake train` (docs/learning.md)",
            source=path,
            field=field_name,
        )
    weights = load_policy(path)
    if policy.format and weights.format != policy.format:
        raise InputError(
            f"policy.format is {policy.format!r} ({FORMATS[policy.format][0]} inputs) but the file"
            f" holds a {weights.format!r} policy ({weights.input_size} inputs)",
            source=path,
            field="policy.format",
        )
    if weights.yaw and not yaw:
        raise InputError(
            "a yaw policy (12 inputs, 4 outputs) needs yaw mode (yaw.enabled: true); this"
            " scenario is position-only",
            source=path,
            field=field_name,
        )
    return weights


def policy_tuning(scenario: Scenario) -> np.ndarray:
    """The conditioned policy's tuning inputs ``[β/α, α, ρ = P/Q]`` (3,) of the scenario's
    weights (:func:`maples_drake.policy.network.tuning_features`)."""
    w = scenario.weights
    return tuning_features(w.alpha, w.beta, w.P, w.Q)


# ---------------------------------------------------------------------------------------------
# What a policy was trained for, and whether the scenario asks for the same
# ---------------------------------------------------------------------------------------------

#: Value of the card's ``trained_for.format``.
TRAINED_FOR_FORMAT = "maples-trained-for-1"
#: The card's field recording the problem a policy was trained for (:func:`trained_for`).
TRAINED_FOR_FIELD = "trained_for"
#: The tuning ranges of a conditioned policy: card name → (scenario field, description, unit).
TUNING_RANGES = {
    "takeover_distance": ("weights.beta", "takeover distance beta/alpha", "m"),
    "alpha": ("weights.alpha", "sharpness alpha", "1/m"),
    "goal_pull": ("weights.P", "goal pull P/Q", "x"),
}


class PolicyMismatchWarning(UserWarning):
    """The learned policy was trained for another problem than the scenario's."""


def trained_for(scenario: Scenario, ranges: dict[str, tuple[float, float]] | None = None) -> dict:
    """The card's ``trained_for``: the scenario numbers a policy trained on ``scenario`` learned
    (the weights, α, β, the horizon, δt, the constraint set with ``u_max``), as plain JSON; for a
    tuning-conditioned policy also its ``ranges`` (``takeover_distance`` m, ``alpha`` 1/m,
    ``goal_pull`` P/Q: ``[low, high]`` each), inside which P, α and β are not fixed."""
    w, c = scenario.weights, scenario.constraints
    entry: dict[str, Any] = {
        "format": TRAINED_FOR_FORMAT,
        "weights": {
            "Q": [float(v) for v in w.Q],
            "R": [float(v) for v in w.R],
            "P": [float(v) for v in w.P],
            "alpha": float(w.alpha),
            "beta": float(w.beta),
        },
        "mpc": {"horizon": int(scenario.mpc.horizon), "dt": float(scenario.mpc.dt)},
        "constraints": {
            "table": bool(c.table),
            "table_clearance": float(c.table_clearance),
            "planes": [
                {"normal": [float(v) for v in p.normal], "offset": float(p.offset)}
                for p in c.planes
            ],
            "ellipsoids": [
                {"center": [float(v) for v in e.center], "radii": [float(v) for v in e.radii]}
                for e in c.ellipsoids
            ],
            "u_max": None if c.u_max is None else float(c.u_max),
        },
    }
    if ranges:
        entry["ranges"] = {name: [float(lo), float(hi)] for name, (lo, hi) in ranges.items()}
    return entry


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=1e-9, atol=1e-12))


def _text(value: Any) -> str:
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def policy_mismatches(
    scenario: Scenario, card: dict[str, Any], *, unseen_constraints_guarded: bool = False
) -> list[str]:
    """Where the scenario asks for another problem than the policy card's ``trained_for``: one
    line per field, ``FIELD: trained VALUE -> scenario VALUE`` (a conditioned policy's tuning:
    ``trained LOW..HIGH``). Empty when they agree.

    Args:
        unseen_constraints_guarded: the guarded policy, whose MPC takes over near a plane or
            obstacle the policy never saw: added planes and ellipsoids are then not a mismatch.

    A card without ``trained_for`` (a policy trained before it was recorded) gives one line
    saying so: the match cannot be checked.
    """
    entry = card.get(TRAINED_FOR_FIELD)
    if not isinstance(entry, dict) or entry.get("format") != TRAINED_FOR_FORMAT:
        return ["trained_for: the policy card does not record the problem it was trained for"]
    mine = trained_for(scenario)
    lines: list[str] = []
    ranges = entry.get("ranges") or {}

    def compare(field: str, trained: Any, now: Any) -> None:
        if not _same(trained, now):
            lines.append(f"{field}: trained {_text(trained)} -> scenario {_text(now)}")

    weights = entry.get("weights", {})
    for name in ("Q", "R", "P", "alpha", "beta"):
        if ranges and name in ("P", "alpha", "beta"):
            continue  # conditioned on these: checked against the ranges below
        compare(f"weights.{name}", weights.get(name), mine["weights"][name])
    if ranges:
        w = scenario.weights
        P, Q = np.asarray(w.P, float), np.asarray(w.Q, float)
        ratio = P / Q
        if not np.allclose(ratio, ratio[0], rtol=1e-9):
            lines.append(
                f"weights.P: the conditioned policy takes one goal pull P/Q for the three axes;"
                f" scenario P/Q = {_text([float(r) for r in ratio])}"
            )
        values = dict(
            zip(("takeover_distance", "alpha", "goal_pull"), policy_tuning(scenario), strict=True)
        )
        for name, (low, high) in ranges.items():
            field, what, unit = TUNING_RANGES[name]
            value = float(values[name])
            if not low - 1e-12 <= value <= high + 1e-12:
                lines.append(
                    f"{field}: {what} trained {low:g}..{high:g} {unit} -> scenario {value:g} {unit}"
                )
    trained_mpc = entry.get("mpc", {})
    for name in ("horizon", "dt"):
        compare(f"mpc.{name}", trained_mpc.get(name), mine["mpc"][name])
    trained_c = entry.get("constraints", {})
    for name in ("table", "table_clearance", "u_max"):
        compare(f"constraints.{name}", trained_c.get(name), mine["constraints"][name])
    if not unseen_constraints_guarded:
        for name in ("planes", "ellipsoids"):
            trained, now = trained_c.get(name, []), mine["constraints"][name]
            if trained != now:
                lines.append(
                    f"constraints.{name}: trained {len(trained)} -> scenario {len(now)}"
                    + (" (others)" if len(trained) == len(now) else "")
                )
    return lines


def check_policy_match(
    scenario: Scenario, path: str | Path, *, unseen_constraints_guarded: bool = False
) -> list[str]:
    """Compare the scenario with what the policy at ``path`` was trained for
    (:func:`policy_mismatches` of its card): warn (:class:`PolicyMismatchWarning`, one warning
    naming every field) or, with ``policy.require_match``, raise. Returns the lines.

    Raises:
        InputError: ``policy.require_match`` is true and a field differs (naming
            ``policy.require_match`` and every field).
    """
    lines = policy_mismatches(
        scenario, read_card(path), unseen_constraints_guarded=unseen_constraints_guarded
    )
    if not lines:
        return lines
    if lines[0].startswith(f"{TRAINED_FOR_FIELD}:"):
        text = (
            f"the card of the policy {Path(path).name} does not record the problem it was trained"
            f" for ({TRAINED_FOR_FIELD}): its match with this scenario cannot be checked"
        )
    else:
        text = f"the policy {Path(path).name} was trained for another problem: " + "; ".join(lines)
    if scenario.policy.require_match:
        raise InputError(text, source=path, field="policy.require_match")
    warnings.warn(text, PolicyMismatchWarning, stacklevel=2)
    return lines
