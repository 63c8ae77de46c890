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
from maples_drake.model.gripper import Gripper, load_gripper
from maples_drake.model.robot import (
    Arm,
    block_centres,
    drop_box_inside,
    drop_box_position,
    load_arm,
    pick_goals,
    table_plane,
    with_tool_point,
)
from maples_drake.policy.network import PolicyWeights, load_policy, shipped_policy_path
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
    gripper (:func:`maples_drake.model.robot.with_tool_point`), else the arm itself."""
    loaded = gripper(scenario.gripper)
    the_arm = arm(scenario.robot)
    return the_arm if loaded is None else with_tool_point(the_arm, loaded.X_AC)


def home_tool_position(robot: RobotConfig) -> np.ndarray:
    """(3,) the tool position at the home pose in W (m)."""
    return arm(robot).p_WT_home.copy()


def servo_gains(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """(stiffness (n,) N m/rad, damping (n,) N m s/rad): the given ones or the defaults derived
    from the model at ``robot.servo_frequency``."""
    default_kp, default_kd = arm(robot).default_gains(robot.servo_frequency)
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
    the drop box's inside for the default place goal; else a 0.18 m square column under the
    first place goal, from the table up to 5 cm above it."""
    offset = arm(scenario.robot).scene_offset
    if not scenario.place_goals:
        return drop_box_inside(offset)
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
    ``mpc.time_budget_ms``; the solver's defaults otherwise)."""
    return al_ilqr.SolverOptions(
        violation_tolerance=scenario.mpc.violation_tolerance,
        max_outer_iterations=scenario.mpc.max_outer_iterations,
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
    """``policy.path``, or the shipped policy (the yaw policy with ``yaw``)."""
    return Path(policy.path) if policy.path else shipped_policy_path(yaw)


def policy_weights(policy: Policy, yaw: bool = False) -> PolicyWeights:
    """The weights of :func:`policy_file` (:func:`maples_drake.policy.network.load_policy`).

    Args:
        policy: the scenario's ``policy:`` section.
        yaw: the scenario is in yaw mode (``yaw.enabled``).

    Raises:
        InputError: the file is missing (naming ``policy.path`` when it was given) or invalid
            (naming the file and array), or a yaw policy is given for a position-only scenario.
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
    if weights.yaw and not yaw:
        raise InputError(
            "a yaw policy (12 inputs, 4 outputs) needs yaw mode (yaw.enabled: true); this"
            " scenario is position-only",
            source=path,
            field=field_name,
        )
    return weights
