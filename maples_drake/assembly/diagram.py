"""The one builder of the MAPLES diagram from a :class:`~maples_drake.assembly.schema.Scenario` (docs/architecture.md, 'The diagram').

::

                               GoalSource (goals: static | constant velocity | CSV path)
                                    ▼
    OperatorSource ─▶ KalmanEstimator ─▶ GoalWeight ─▶ controller ─▶ DifferentialIkVelocityStage
                                │                        ▲  (policy | mpc | teleop | blend)   │
                                └────────────────────────┤                                    ▼
                                        tool_position ◀──┴── ToolSensor ◀── MultibodyPlant (arm)

In yaw mode (the scenario's ``yaw.enabled``; docs/orientation.md) the same blocks carry
the yaw too: the operator's yaw into the estimator (with the tool sensor's ``tool_yaw``), the
goal weight's grasp yaws, the controller's yaw inputs and ``tool_yaw_rate_command`` (a constant 0
when the block has none), the safety stage's yaw-rate rule and the velocity stage's turn.

Everything the builder uses comes from the scenario; the controller block is picked by name from
:mod:`maples_drake.assembly.controller_registry`, or is a user's (a plug-in ``MODULE:CALLABLE`` or a ready
block), connected by the names of the input ports it declares.
:func:`simulate` runs one episode and returns its :class:`~maples_drake.model.episode.EpisodeLog`;
:func:`render_diagram_svg` draws the diagram's top level (``python -m maples_drake.assembly.diagram
SCENARIO.yaml OUT.svg``, which needs Graphviz's ``dot``).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import (
    Context,
    Diagram,
    DiagramBuilder,
    LeafSystem,
    OutputPort,
    System,
)
from pydrake.systems.primitives import (
    ConstantVectorSource,
    LogVectorOutput,
    Multiplexer,
    VectorLogSink,
)

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.base.yaw import wrap
from maples_drake.model.episode import EpisodeLog
from maples_drake.model.goals import GOAL_ROW, select_predicted_goals_into, split_goals_vector
from maples_drake.model.operators import (
    OperatorTrajectory,
    carry_with_goal,
    read_operator_csv,
    synthetic_pick_and_place,
    synthetic_reach,
)
from maples_drake.solver.ocp import select_goals
from maples_drake.systems.contact_monitor import GripperContactForces
from maples_drake.systems.controllers.base import StepTimer
from maples_drake.systems.goal_source import GoalSource
from maples_drake.systems.goal_weight import GoalWeight
from maples_drake.systems.kalman_estimator import KalmanEstimator
from maples_drake.systems.operator_source import OperatorSource
from maples_drake.systems.robot_plant import Robot, add_robot
from maples_drake.systems.safety import SafetyStage
from maples_drake.systems.task_phase import ObjectPositionSource, PickPlacePhase


def make_controller(scenario: Scenario, name: str | None = None) -> System:
    """The controller block ``name`` (default: the scenario's) configured from the scenario: a
    controller of :mod:`maples_drake.assembly.controller_registry`, or a plug-in ``MODULE:CALLABLE``.

    Raises:
        InputError: an unknown name, a plug-in that cannot be loaded or breaks the controller
            contract, or a controller that cannot be built (the policy without its file).
    """
    return controller_registry.build_controller(scenario, name)


def make_safety_stage(scenario: Scenario) -> SafetyStage:
    """The final safety stage, always on: the scenario's speed limit, planes (the table) and
    ellipsoid obstacles, with its ``safety`` settings; in yaw mode also the yaw-rate box and its
    acceleration limit (``yaw.omega_max``, ``yaw.max_angular_acceleration``)."""
    constraints = arguments.mpc_constraints(scenario)
    yaw = {}
    if scenario.yaw.enabled:
        yaw = dict(
            omega_max=scenario.yaw.omega_max,
            max_angular_acceleration=scenario.yaw.max_angular_acceleration,
        )
    return SafetyStage(
        period=scenario.control_period,
        u_max=constraints.u_max,
        plane_normals=constraints.plane_normals,
        plane_offsets=constraints.plane_offsets,
        ellipsoid_centers=constraints.ellipsoid_centers,
        ellipsoid_radii=constraints.ellipsoid_radii,
        approach_time=scenario.safety.approach_time,
        max_acceleration=scenario.safety.max_acceleration,
        obstacle_margin=scenario.safety.obstacle_margin,
        **yaw,
    )


def goal_grasps(scenario: Scenario, num_goals: int) -> tuple[np.ndarray, np.ndarray]:
    """(G,) grasp yaws ψ_g (rad) and (G,) symmetries n of ``num_goals`` goal slots: the
    scenario's when it has that many goals; with the pick-and-place phase's slots (the blocks,
    then the place goals) the blocks' and, for each place goal, yaw 0 with
    :data:`~maples_drake.assembly.arguments.PLACE_SYMMETRY`; else 0 and 1 (a goal source of
    another size)."""
    yaws, symmetries = arguments.goal_yaws(scenario), arguments.goal_symmetries(scenario)
    places = num_goals - len(yaws)
    if arguments.pick_and_place_phases(scenario) and places == len(arguments.place_goals(scenario)):
        # The phase's goal slots: the blocks (their grasp yaws), then the place goals (a cube
        # goes in at any of four yaws: no turn back to one of them).
        yaws = np.concatenate([yaws, np.zeros(places)])
        symmetries = np.concatenate(
            [symmetries, np.full(places, arguments.PLACE_SYMMETRY, dtype=int)]
        )
    if len(yaws) != num_goals:
        return np.zeros(num_goals), np.ones(num_goals, dtype=int)
    return yaws, symmetries


def add_scenario_robot(
    builder: DiagramBuilder, scenario: Scenario, *, initial_positions: np.ndarray | None = None
) -> Robot:
    """The scenario's arm (its ``robot:`` section) added by
    :func:`~maples_drake.systems.robot_plant.add_robot`: the plant with its PD servos (the given
    gains, else the defaults derived from the model), the velocity stage at the control period,
    the tool sensor (in yaw mode, ``yaw.enabled``, with their yaw ports).

    Raises:
        InputError: a bad ``robot:`` setting (see :func:`~maples_drake.assembly.arguments.arm`).
    """
    config = scenario.robot
    stiffness, damping = arguments.servo_gains(config, scenario.gripper)
    return add_robot(
        builder,
        arm=arguments.arm(config),
        gripper=arguments.gripper(scenario.gripper),
        free_blocks=config.free_blocks,
        block_yaws=arguments.free_block_yaws(scenario),
        stiffness=stiffness,
        damping=damping,
        control_period=scenario.control_period,
        plant_time_step=config.plant_time_step,
        orientation_gain=config.orientation_gain,
        joint_centering_gain=config.joint_centering_gain,
        max_tracking_error=config.max_tracking_error,
        gravity_compensation=config.gravity_compensation,
        include_scene=config.include_scene,
        initial_positions=initial_positions,
        yaw=scenario.yaw.enabled,
    )


def intended_goal_index(scenario: Scenario) -> int:
    """The synthetic operator's goal: the first block a pick-and-place operator picks
    (``operator.synthetic.blocks``), else the scenario's goal, or one drawn from its seed."""
    synthetic = scenario.operator.synthetic
    if synthetic.task == "pick_and_place" and synthetic.blocks:
        return synthetic.blocks[0]
    goal = synthetic.goal
    if goal >= 0:
        return goal
    rng = np.random.default_rng([scenario.seed, 7])
    return int(rng.integers(len(arguments.goal_positions(scenario))))


def read_scenario_bag(
    scenario: Scenario,
    path: str | Path | None = None,
    *,
    topic: str | None = None,
    child_frame: str | None = None,
) -> OperatorTrajectory:
    """An operator recording from a ROS bag (:func:`maples_drake.model.bags.read_operator_bag`)
    in the scenario's recording frame (``operator.frame``), with the yaw in yaw mode. ``path``,
    ``topic`` and ``child_frame`` default to ``operator.bag``, ``operator.topic`` and
    ``operator.child_frame``.

    Raises:
        InputError: no topic given, or the bag's (naming the file and topic).
    """
    from maples_drake.model.bags import read_operator_bag

    operator = scenario.operator
    topic = topic or operator.topic
    if not topic:
        raise InputError("a bag recording needs the topic of the operator pose", field="--topic")
    return read_operator_bag(
        path or operator.bag,
        topic,
        frame=arguments.recording_frame(operator.frame),
        child_frame=child_frame or operator.child_frame,
        yaw=scenario.yaw.enabled,
    )


def make_operator_trajectory(scenario: Scenario) -> OperatorTrajectory:
    """The scenario's operator: its CSV, its bag (:func:`read_scenario_bag`), or a seeded
    synthetic reach from the home tool position (a synthetic pick and place, with its grip
    channel, for ``operator.synthetic.task: pick_and_place``: the blocks of
    :func:`picked_goals`, each to the place goal of :func:`place_goals_in_turn`).

    With moving goals the synthetic reach is carried along with its goal
    (:func:`~maples_drake.model.operators.carry_with_goal`): the operator reaches for the block, then
    follows it; with static goals it is the static reach itself."""
    if scenario.operator.csv:
        return read_operator_csv(scenario.operator.csv)
    if scenario.operator.bag:
        return read_scenario_bag(scenario)
    s = scenario.operator.synthetic
    start = (
        np.array(s.start, dtype=float) if s.start else arguments.tool_arm(scenario).p_WT_home.copy()
    )
    if s.task == "pick_and_place":
        picked = picked_goals(scenario)
        return synthetic_pick_and_place(
            start,
            arguments.goal_positions(scenario)[picked],
            place_goals_in_turn(scenario, len(picked)),
            seed=scenario.seed,
            mean_speed=s.mean_speed,
            stop_distance=tuple(s.stop_distance),
            curvature=tuple(s.curvature),
            pauses=s.pauses,
            lead_time=s.lead_time,
            hold_time=s.hold_time,
            tremor_std=s.tremor_std,
            grip_ramp=s.grip_ramp,
            carry_height=s.carry_height,
        )
    index = intended_goal_index(scenario)
    goal = arguments.goal_positions(scenario)[index]
    reach = synthetic_reach(
        start,
        goal,
        seed=scenario.seed,
        mean_speed=s.mean_speed,
        stop_distance=tuple(s.stop_distance),
        curvature=tuple(s.curvature),
        pauses=s.pauses,
        lead_time=s.lead_time,
        hold_time=s.hold_time,
        tremor_std=s.tremor_std,
    )
    if not arguments.goals_move(scenario):
        return reach
    motion = arguments.goal_motion(scenario)
    return carry_with_goal(
        reach,
        lambda t: np.array([motion.at(time)[0][index] for time in np.atleast_1d(t).tolist()]),
        lead_time=s.lead_time,
        hold_time=s.hold_time,
    )


def picked_goals(scenario: Scenario) -> list[int]:
    """The goals a pick-and-place synthetic operator picks, in order: ``operator.synthetic.
    blocks``, or the intended goal alone (:func:`intended_goal_index`)."""
    return list(scenario.operator.synthetic.blocks) or [intended_goal_index(scenario)]


def place_goals_in_turn(scenario: Scenario, count: int) -> np.ndarray:
    """(count, 3) where the k-th picked block goes: the scenario's place goals in turn (m, W)."""
    places = arguments.place_goals(scenario)
    return places[np.arange(count) % len(places)]


def block_indices(robot: Robot) -> list[int]:
    """The free blocks' body indices in the plant, block 1 first."""
    return [int(body.index()) for body in robot.blocks]


def add_pick_place_phase(
    builder: DiagramBuilder, scenario: Scenario, robot: Robot, grip: OutputPort
) -> PickPlacePhase:
    """Adds the pick-and-place goal source (named ``goals``): a
    :class:`~maples_drake.systems.task_phase.PickPlacePhase` on the gripper's measured width, the
    grip command and the TCP, fed the blocks' positions by an
    :class:`~maples_drake.systems.task_phase.ObjectPositionSource` (``perception``: the
    scenario's ``pick_and_place`` noise and latency, seeded by ``seed``). In yaw mode the phase
    block also turns each block's grasp yaw with the block's measured yaw (its ``goal_yaws``)."""
    settings = scenario.pick_and_place
    period = scenario.control_period
    perception = builder.AddNamedSystem(
        "perception",
        ObjectPositionSource(
            body_indices=block_indices(robot),
            period=period,
            latency_steps=settings.perception_latency_steps,
            noise_std=settings.perception_noise_std,
            seed=scenario.seed,
        ),
    )
    builder.Connect(robot.body_poses, perception.GetInputPort("body_poses"))
    yaws = {}
    if scenario.yaw.enabled:  # the blocks' grasp yaws turn with the blocks' measured yaws
        B, P = len(robot.blocks), len(arguments.place_goals(scenario))
        start = arguments.free_block_yaws(scenario)
        yaws = dict(
            grasp_yaws=goal_grasps(scenario, B + P)[0],
            start_yaws=np.zeros(B) if start is None else start,
        )
    phase = builder.AddNamedSystem(
        "goals",
        PickPlacePhase(
            num_objects=len(robot.blocks),
            place_goals=arguments.place_goals(scenario),
            period=period,
            closed_width=0.0,
            width_margin=settings.width_margin,
            settle_time=settings.settle_time,
            grasp_radius=settings.grasp_radius,
            place_region=arguments.place_region(scenario),
            **yaws,
        ),
    )
    builder.Connect(
        perception.GetOutputPort("object_positions"), phase.GetInputPort("object_positions")
    )
    if yaws:
        builder.Connect(perception.GetOutputPort("object_yaws"), phase.GetInputPort("object_yaws"))
    builder.Connect(robot.tool_position, phase.GetInputPort("tool_position"))
    builder.Connect(robot.gripper_width, phase.GetInputPort("gripper_width"))
    builder.Connect(grip, phase.GetInputPort("grip_command"))
    return phase


def make_goal_source(scenario: Scenario) -> GoalSource:
    """The scenario's goals at run time: static, at constant velocity, or along ``goals_csv``."""
    return GoalSource(motion=arguments.goal_motion(scenario))


@dataclass
class DiagramLogs:
    """The diagram's per-control-period log: the logged output ports, concatenated by one C++
    ``Multiplexer`` into one ``VectorLogSink`` (one publish event per period, not one per port).

    ``channels`` maps each name (``"operator"``, ``"robot"``, ``"command"``, ...) to its entries
    of the logged vector. ``controller_ms`` is not logged from a port: the controller's wall time
    per update is kept out of the Context (see :class:`~maples_drake.systems.controllers.base.StepTimer`)
    and :meth:`data` places it at the log's times (NaN for a block without a step timer)."""

    sink: VectorLogSink
    channels: dict[str, slice]
    step_timer: StepTimer | None = None

    def times(self, context: Context) -> np.ndarray:
        """(T,) sample times (s) logged so far in the diagram's root ``context``."""
        return self.sink.FindLog(context).sample_times()

    def data(self, context: Context) -> dict[str, np.ndarray]:
        """Each channel's samples so far, ``(T, size)`` (copies)."""
        samples = self.sink.FindLog(context).data()  # (total size, T)
        data = {name: samples[entries].T.copy() for name, entries in self.channels.items()}
        times = self.times(context)
        timer = self.step_timer
        data["controller_ms"] = (
            timer.at(times) if timer is not None else np.full(len(times), np.nan)
        )[:, None]
        return data

    def clear(self, context: Context) -> None:
        """Drops the samples logged so far, and the step times (a long run logging in chunks)."""
        self.sink.FindMutableLog(context).Clear()
        if self.step_timer is not None:
            self.step_timer.clear()


@dataclass
class MaplesDiagram:
    """The built diagram and handles to its parts."""

    diagram: Diagram
    scenario: Scenario
    operator: OperatorTrajectory
    robot: Robot
    controller: System
    controller_name: str
    logs: DiagramLogs

    def duration(self) -> float:
        """Simulated time (s): the scenario's, or the operator trajectory's length."""
        return self.scenario.duration or self.operator.duration


def build_diagram(
    scenario: Scenario,
    *,
    controller: str | System | None = None,
    operator: OperatorTrajectory | None = None,
    meshcat=None,
    operator_source: LeafSystem | None = None,
    robot_positions: np.ndarray | None = None,
    goal_source: LeafSystem | None = None,
) -> MaplesDiagram:
    """Builds the full diagram (docs/architecture.md, 'The diagram') from a scenario.

    Args:
        scenario: every tunable number.
        controller: a controller name of :mod:`maples_drake.assembly.controller_registry` or a plug-in
            ``MODULE:CALLABLE`` (default: the scenario's), or a ready-made block (e.g.
            learning's mixing block, or a user's). The block's input ports are connected by
            name; it must keep the controller contract (``controller_registry``'s docstring).
        operator: an operator trajectory to replay instead of the scenario's.
        meshcat: a ``pydrake.geometry.Meshcat`` to visualise in, or None (headless); the
            scene also shows the goals, the operator's cursor, the robot's trail and the
            goal weight (:mod:`maples_drake.systems.visualization`).
        operator_source: a ready-made system with an ``operator_position`` output to use
            instead of replaying ``operator`` (a live or streamed operator, e.g.
            :class:`~maples_drake.systems.udp_operator.UdpOperatorSource`). If it also has a
            ``command_scale`` output, a :class:`~maples_drake.systems.udp_operator.CommandGate`
            scales the robot's velocity command by it.
        robot_positions: (n,) the arm's initial joint positions (rad); its home configuration
            when omitted.
        goal_source: a ready-made system with a ``goals`` output (G·7: per goal slot position,
            velocity, valid; :func:`maples_drake.model.goals.goals_vector`) to use instead of the
            scenario's goals (:func:`make_goal_source`), e.g. a perception system. The goal
            weight takes its G slots (with the scenario's goal rotations when the scenario has G
            goals, identity otherwise); its output is logged into the episode's goal path.
    """
    yaw = scenario.yaw.enabled
    if controller is None or isinstance(controller, str):
        name = controller or scenario.controller
        block_system = make_controller(scenario, name)  # checked against the contract
    else:
        block_system, name = controller, type(controller).__name__
        controller_registry.check_block(block_system, scenario.mpc.horizon, yaw=yaw)
    operator = operator or make_operator_trajectory(scenario)
    period, N = scenario.control_period, scenario.mpc.horizon
    builder = DiagramBuilder()
    robot = add_scenario_robot(builder, scenario, initial_positions=robot_positions)
    source = builder.AddNamedSystem(
        "operator",
        operator_source
        or OperatorSource(
            trajectory=operator,
            period=period,
            noise_std=scenario.operator.noise_std,
            noise_seed=scenario.seed,
            duration=scenario.duration or operator.duration,
            yaw=yaw,
        ),
    )
    yaw_settings = {}
    if yaw:
        yaw_settings = dict(
            yaw=True,
            yaw_jerk_psd=scenario.yaw.jerk_psd,
            yaw_measurement_std=np.radians(scenario.yaw.measurement_std_deg),
        )
    estimator = builder.AddNamedSystem(
        "estimator",
        KalmanEstimator(
            horizon=N,
            reference_dt=scenario.mpc.dt,
            period=period,
            jerk_psd=scenario.estimator.jerk_psd,
            measurement_std=scenario.estimator.measurement_std,
            reference_model=scenario.estimator.reference_model,
            lost_time_constant=scenario.estimator.lost_time_constant,
            **yaw_settings,
        ),
    )
    grip = None  # the grip command, 0 open … 1 closed (with a gripper)
    if robot.grip_command is not None:
        if source.HasOutputPort("grip_command"):
            grip = source.GetOutputPort("grip_command")
        else:  # an operator without a grip channel: the gripper stays open
            grip = builder.AddNamedSystem("no_grip", ConstantVectorSource([0.0])).get_output_port()
        builder.Connect(grip, robot.grip_command)
    objects = None  # the free bodies' true positions, logged (objects.csv, the metrics)
    if robot.blocks:
        objects = builder.AddNamedSystem(
            "objects", ObjectPositionSource(body_indices=block_indices(robot), period=period)
        )
        builder.Connect(robot.body_poses, objects.GetInputPort("body_poses"))
    contact = None  # the gripper's contact force on each block (clumsiness before a close)
    if robot.blocks and robot.gripper_instance is not None:
        plant = robot.plant
        contact = builder.AddNamedSystem(
            "gripper_contact",
            GripperContactForces(
                plant=plant,
                gripper_bodies=[int(b) for b in plant.GetBodyIndices(robot.gripper_instance)],
                object_bodies=block_indices(robot),
            ),
        )
        builder.Connect(
            plant.get_contact_results_output_port(), contact.GetInputPort("contact_results")
        )
    phased = goal_source is None and arguments.pick_and_place_phases(scenario)
    if phased:  # pick and place: the goal set follows the task's phase
        goals = add_pick_place_phase(builder, scenario, robot, grip)
    else:
        goals = builder.AddNamedSystem("goals", goal_source or make_goal_source(scenario))
    num_goals = goals.GetOutputPort("goals").size() // GOAL_ROW
    rotations = arguments.goal_rotations(scenario)
    grasps = {}
    if yaw:
        goal_yaws, goal_symmetries = goal_grasps(scenario, num_goals)
        grasps = dict(yaw=True, goal_yaws=goal_yaws, goal_symmetries=goal_symmetries)
        grasps.update(goal_yaw_input=phased)
    goal_weight = builder.AddNamedSystem(
        "goal_weight",
        GoalWeight(
            num_goals=num_goals,
            goal_rotations=rotations if len(rotations) == num_goals else None,
            alpha=scenario.weights.alpha,
            beta=scenario.weights.beta,
            horizon=N,
            dt=scenario.mpc.dt,
            **grasps,
        ),
    )
    builder.Connect(goals.GetOutputPort("goals"), goal_weight.GetInputPort("goals"))
    if grasps.get("goal_yaw_input"):  # pick and place in yaw mode: the blocks' yaws now
        builder.Connect(goals.GetOutputPort("goal_yaws"), goal_weight.GetInputPort("goal_yaws"))
    block = builder.AddNamedSystem("controller", block_system)
    builder.Connect(
        source.GetOutputPort("operator_position"), estimator.GetInputPort("operator_position")
    )
    builder.Connect(
        estimator.GetOutputPort("reference_positions"),
        goal_weight.GetInputPort("reference_positions"),
    )
    inputs = {  # the controller contract's common inputs (controller_registry.INPUT_PORTS)
        "tool_position": robot.tool_position,
        "reference_positions": estimator.GetOutputPort("reference_positions"),
        "reference_velocities": estimator.GetOutputPort("reference_velocities"),
        "weight": goal_weight.GetOutputPort("weight"),
        "nearest_goal": goal_weight.GetOutputPort("nearest_goal"),
        "nearest_goal_rotation": goal_weight.GetOutputPort("nearest_goal_rotation"),
    }
    if yaw:  # the yaw mode's operator yaw, tool yaw and their reference (docs/orientation.md)
        if source.HasOutputPort("operator_yaw"):
            operator_yaw = source.GetOutputPort("operator_yaw")
        else:  # a live or streamed source without yaw: no yaw input
            operator_yaw = builder.AddNamedSystem(
                "no_operator_yaw", ConstantVectorSource([np.nan])
            ).get_output_port()
        builder.Connect(operator_yaw, estimator.GetInputPort("operator_yaw"))
        builder.Connect(robot.tool_yaw, estimator.GetInputPort("tool_yaw"))
        inputs.update(
            tool_yaw=robot.tool_yaw,
            reference_yaws=estimator.GetOutputPort("reference_yaws"),
            reference_yaw_rates=estimator.GetOutputPort("reference_yaw_rates"),
            nearest_goal_yaw=goal_weight.GetOutputPort("nearest_goal_yaw"),
            nearest_goal_symmetry=goal_weight.GetOutputPort("nearest_goal_symmetry"),
        )
    for i in range(block.num_input_ports()):  # only those the block declares, by name
        port = block.get_input_port(i)
        builder.Connect(inputs[port.get_name()], port)
    command = block.GetOutputPort("tool_velocity_command")
    if source.HasOutputPort("command_scale"):  # a pose stream that can stop the robot
        from maples_drake.systems.udp_operator import add_command_gate

        command = add_command_gate(builder, command, source.GetOutputPort("command_scale"))
    safety = builder.AddNamedSystem("safety", make_safety_stage(scenario))
    builder.Connect(command, safety.GetInputPort("tool_velocity_command"))
    builder.Connect(robot.tool_position, safety.GetInputPort("tool_position"))
    command = safety.GetOutputPort("safe_velocity_command")
    builder.Connect(command, robot.tool_velocity_command)
    if yaw:
        _connect_yaw_rate(builder, block, source, safety, robot)

    logs = {
        "operator": source.GetOutputPort("operator_position"),
        "reference": estimator.GetOutputPort("reference_positions"),
        "reference_velocity": estimator.GetOutputPort("reference_velocities"),
        "robot": robot.tool_position,
        "command": safety.GetOutputPort("sent_velocity_command"),
        "stage_status": robot.status,
        "safety_counts": safety.GetOutputPort("safety_counts"),
        "joints": robot.robot_state,  # [q; v] of the arm: episode.mcap draws its links from q
    }
    for spec in controller_registry.LOGGED_PORTS:  # the MPC's solver_status, the guard's status
        if block.HasOutputPort(spec.name):
            logs[spec.name] = block.GetOutputPort(spec.name)
    if goal_source is not None or phased or arguments.goals_move(scenario):  # the goal path
        logs["goals"] = goals.GetOutputPort("goals")
    if grip is not None:
        logs.update(grip=grip, gripper_width=robot.gripper_width)
    if objects is not None:
        logs.update(
            objects=objects.GetOutputPort("object_positions"),
            object_yaws=objects.GetOutputPort("object_yaws"),
        )
    if phased:
        logs["phase"] = goals.GetOutputPort("phase")
    if contact is not None:
        logs["gripper_contact"] = contact.GetOutputPort("forces")
    if yaw:
        logs.update(
            operator_yaw=operator_yaw,
            reference_yaw=estimator.GetOutputPort("reference_yaws"),
            robot_yaw=robot.tool_yaw,
            yaw_rate=safety.GetOutputPort("sent_yaw_rate_command"),
            yaw_safety_counts=safety.GetOutputPort("yaw_safety_counts"),
        )
    sizes = [port.size() for port in logs.values()]
    mux = builder.AddNamedSystem("log_mux", Multiplexer(input_sizes=sizes))
    for k, port in enumerate(logs.values()):
        builder.Connect(port, mux.get_input_port(k))
    sink = LogVectorOutput(mux.get_output_port(), builder, publish_period=period)
    sink.set_name("log")
    ends = np.cumsum(sizes).tolist()
    channels = {
        key: slice(end - size, end) for key, size, end in zip(logs, sizes, ends, strict=True)
    }
    if meshcat is not None:
        from pydrake.visualization import AddDefaultVisualization

        from maples_drake.systems.visualization import add_maples_visualization

        AddDefaultVisualization(builder, meshcat=meshcat)
        overlay = {}
        if yaw:
            from maples_drake.systems.visualization import YawOverlay

            goal_yaws, goal_symmetries = goal_grasps(scenario, num_goals)
            overlay = dict(
                yaw=YawOverlay(
                    goal_yaws=goal_yaws,
                    goal_symmetries=goal_symmetries,
                    align_tolerance=np.radians(scenario.yaw.align_tolerance_deg),
                    zero_direction=YawOverlay.home_direction(robot.arm.R_WT_home.matrix()),
                ),
                operator_yaw=operator_yaw,
                tool_yaw=robot.tool_yaw,
            )
        add_maples_visualization(
            builder,
            meshcat,
            operator_position=source.GetOutputPort("operator_position"),
            tool_position=robot.tool_position,
            weight=goal_weight.GetOutputPort("weight"),
            goal_index=goal_weight.GetOutputPort("goal_index"),
            goals=goals.GetOutputPort("goals"),
            horizon=N,
            beta=scenario.weights.beta,
            period=period,
            **overlay,
        )
    diagram = builder.Build()
    diagram.set_name(f"maples_{name}")
    logs = DiagramLogs(sink, channels, getattr(block_system, "step_timer", None))
    return MaplesDiagram(diagram, scenario, operator, robot, block, name, logs)


def _connect_yaw_rate(builder: DiagramBuilder, block: System, source: System, safety, robot):
    """Yaw mode: the block's ``tool_yaw_rate_command`` (a constant 0 for a block without one:
    the tool keeps its yaw) through the stream's gate, if any, and the safety stage to the
    velocity stage."""
    if block.HasOutputPort("tool_yaw_rate_command"):
        yaw_rate = block.GetOutputPort("tool_yaw_rate_command")
    else:
        yaw_rate = builder.AddNamedSystem(
            "zero_yaw_rate", ConstantVectorSource([0.0])
        ).get_output_port()
    if source.HasOutputPort("command_scale"):
        from maples_drake.systems.udp_operator import add_command_gate

        yaw_rate = add_command_gate(
            builder,
            yaw_rate,
            source.GetOutputPort("command_scale"),
            name="yaw_rate_gate",
            port_name="tool_yaw_rate_command",
        )
    builder.Connect(yaw_rate, safety.GetInputPort("tool_yaw_rate_command"))
    builder.Connect(safety.GetOutputPort("safe_yaw_rate_command"), robot.tool_yaw_rate_command)


@dataclass
class SimulationResult:
    """One simulated episode."""

    log: EpisodeLog
    wall_time_s: float
    simulated_time_s: float
    stage_status: np.ndarray  # (T, 2) velocity stage [scale, stuck]
    safety_counts: np.ndarray  # (T, C) safety-stage interventions so far (see systems.safety)
    yaw_safety_counts: np.ndarray | None = None  # (T, 3) yaw mode: the yaw-rate rule's counts
    controller_logs: dict[str, np.ndarray] = field(default_factory=dict)
    """(T, size) per logged optional controller output present (controller_registry's
    LOGGED_PORTS: ``solver_status``, ``guard_status``), one row per logged control step."""

    def safety_summary(self) -> dict[str, int]:
        """Episode totals of each kind of safety-stage intervention (in yaw mode the yaw-rate
        rule's too)."""
        from maples_drake.systems.safety import COUNT_NAMES, YAW_COUNT_NAMES

        final = self.safety_counts[-1] if len(self.safety_counts) else np.zeros(len(COUNT_NAMES))
        summary = {name: int(value) for name, value in zip(COUNT_NAMES, final, strict=True)}
        if self.yaw_safety_counts is not None and len(self.yaw_safety_counts):
            final = self.yaw_safety_counts[-1]
            summary.update(
                {name: int(value) for name, value in zip(YAW_COUNT_NAMES, final, strict=True)}
            )
        return summary

    @property
    def realtime_factor(self) -> float:
        return self.simulated_time_s / self.wall_time_s


def episode_weight(
    scenario: Scenario, reference: np.ndarray, goals: np.ndarray | None = None
) -> np.ndarray:
    """(T,) the goal weight ``w_0`` of the logged operator references (T, 3): the goal weight
    block's first output, recomputed from its input once per episode rather than logged per step
    (the same function of the same numbers; a controller that never reads the weight, like direct
    teleop, then costs nothing for it). ``goals``: the logged ``goals`` port (T, G·7) when the
    goals change over time; ``None``: the scenario's static goals."""
    weights = scenario.weights
    if goals is None:
        return select_goals(
            reference, arguments.goal_positions(scenario), weights.alpha, weights.beta
        )[0]
    steps = len(reference)
    weight = np.empty((steps, 1))
    select_predicted_goals_into(
        np.ascontiguousarray(reference, dtype=float).reshape(steps, 1, 3),
        np.ascontiguousarray(goals, dtype=float).reshape(steps, -1, GOAL_ROW),
        scenario.mpc.dt,
        weights.alpha,
        weights.beta,
        weight,
        np.empty((steps, 1), dtype=np.int64),
        np.empty((steps, 1, 3)),
    )
    return weight[:, 0]


def simulate(maples: MaplesDiagram, *, duration: float | None = None) -> SimulationResult:
    """Runs the diagram from its default state for ``duration`` (default: the scenario's)."""
    duration = duration if duration is not None else maples.duration()
    simulator = Simulator(maples.diagram)
    context = simulator.get_mutable_context()
    maples.logs.clear(context)
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    return context_result(maples, context, time.perf_counter() - start, duration)


def context_result(
    maples: MaplesDiagram, context: Context, wall: float, duration: float
) -> SimulationResult:
    """The :class:`SimulationResult` of what ``maples``'s logs hold in its root ``context``
    after a run of ``duration`` simulated seconds in ``wall`` seconds (:func:`simulate`'s end; a
    live run that advances its own ``Simulator`` in chunks ends with it too)."""
    data = maples.logs.data(context)
    return simulation_result(
        maples, data, maples.logs.times(context), wall_time_s=wall, simulated_time_s=duration
    )


def simulation_result(
    maples: MaplesDiagram,
    data: dict[str, np.ndarray],
    t: np.ndarray,
    *,
    wall_time_s: float,
    simulated_time_s: float,
) -> SimulationResult:
    """The :class:`SimulationResult` of the logged samples of a run of ``maples``: ``data``
    (:meth:`DiagramLogs.data`, each channel (T, size)) at the times ``t`` (T,). :func:`simulate`
    builds its result so, and so does a live run that drains its log in chunks (``teleop``)."""
    wall, duration = wall_time_s, simulated_time_s
    goals = data.get("goals")  # (T, G·7) when the goals change over time
    if goals is None:
        goal_fields = {"goals": arguments.goal_positions(maples.scenario)}
    else:
        positions, _, valid = split_goals_vector(goals)
        path = positions.reshape(len(t), -1, 3)
        goal_fields = {
            "goals": path[-1],
            "goal_path": path,
            "goal_valid": valid.reshape(len(t), -1),
        }
    yaw_fields = {}
    if "robot_yaw" in data:  # yaw mode (docs/orientation.md)
        num_goals = len(np.atleast_2d(goal_fields["goals"]))
        goal_yaws, goal_symmetries = goal_grasps(maples.scenario, num_goals)
        yaw_fields = dict(
            operator_yaw=data["operator_yaw"][:, 0],
            reference_yaw=wrap(data["reference_yaw"][:, 0]),
            robot_yaw=data["robot_yaw"][:, 0],
            yaw_rate_command=data["yaw_rate"][:, 0],
            goal_yaws=goal_yaws,
            goal_symmetry=goal_symmetries,
        )
    pick_fields = {}
    if "grip" in data:  # a gripper
        pick_fields.update(grip=data["grip"][:, 0], gripper_width=data["gripper_width"][:, 0])
    if "objects" in data:  # free bodies
        robot = maples.robot
        pick_fields.update(
            objects=data["objects"].reshape(len(t), -1, 3),
            object_yaws=data["object_yaws"],
            object_names=tuple(
                robot.plant.GetModelInstanceName(body.model_instance()) for body in robot.blocks
            ),
        )
    if "phase" in data:
        pick_fields["phase"] = data["phase"]
    if "gripper_contact" in data:
        pick_fields["gripper_contact"] = data["gripper_contact"]
    log = EpisodeLog(
        t=t,
        operator=data["operator"],
        reference=data["reference"][:, :3],
        robot=data["robot"],
        command=data["command"],
        reference_velocity=data["reference_velocity"][:, :3],
        weight=episode_weight(maples.scenario, data["reference"][:, :3], goals),
        controller_ms=data["controller_ms"][:, 0],
        constraint_violation=_violation(maples.scenario, data["robot"]),
        joint_positions=data["joints"][:, : maples.robot.arm.num_joints],
        dt=maples.scenario.control_period,
        controller=maples.controller_name,
        **goal_fields,
        **yaw_fields,
        **pick_fields,
    )
    logged = {s.name: data[s.name] for s in controller_registry.LOGGED_PORTS if s.name in data}
    return SimulationResult(
        log,
        wall,
        duration,
        data["stage_status"],
        data["safety_counts"],
        data.get("yaw_safety_counts"),
        logged,
    )


def episode_pick_and_place(log: EpisodeLog, scenario: Scenario) -> dict | None:
    """The pick-and-place metrics of an episode with free bodies and a gripper
    (:func:`maples_drake.model.pick_and_place.pick_and_place_metrics`, the place region of
    :func:`~maples_drake.assembly.arguments.place_region`), plus the phase block's own counts
    when it ran; None for an episode without them."""
    from maples_drake.model.pick_and_place import ObjectLog, pick_and_place_metrics
    from maples_drake.systems.task_phase import PHASE_NAMES

    if log.objects is None or log.grip is None:
        return None
    objects = ObjectLog(log.t, log.object_names, log.objects, log.object_yaws)
    metrics = pick_and_place_metrics(
        objects,
        grip=log.grip,
        place_region=arguments.place_region(scenario),
        finger_forces=log.gripper_contact,
        command=log.command,
        weight0=log.weight,
    )
    if log.phase is not None:  # what the assistance saw, from the gripper's measurement
        last = log.phase[-1]
        metrics["phase_counts"] = {
            name: int(value) for name, value in zip(PHASE_NAMES[2:], last[2:], strict=True)
        }
    return metrics


def _violation(scenario: Scenario, robot: np.ndarray) -> np.ndarray:
    """Per step, the largest violation of the scenario's state constraints by the tool (m)."""
    from maples_drake.solver.ocp import state_constraints

    c = state_constraints(arguments.mpc_constraints(scenario), robot)
    return np.maximum(c.max(axis=-1), 0.0) if c.shape[-1] else np.zeros(len(robot))


def run_scenario_file(path: str | Path, **kwargs) -> SimulationResult:
    """Loads a scenario file, builds the diagram and simulates it."""
    from maples_drake.assembly.scenario import load_scenario

    return simulate(build_diagram(load_scenario(path), **kwargs))


def render_diagram_svg(maples: MaplesDiagram, path: str | Path) -> Path:
    """Draws the diagram's top-level blocks and their ports as an SVG file; returns ``path``.

    Uses ``Diagram.GetGraphvizString(max_depth=1)`` laid out by Graphviz's ``dot`` (through
    pydot); raises ``RuntimeError`` when ``dot`` is not installed (``apt-get install graphviz``).
    """
    import shutil

    import pydot

    if shutil.which("dot") is None:
        raise RuntimeError("render_diagram_svg needs Graphviz's 'dot' program on PATH")
    (graph,) = pydot.graph_from_dot_data(maples.diagram.GetGraphvizString(max_depth=1))
    path = Path(path)
    path.write_bytes(graph.create_svg())
    return path


def _main(argv: list[str]) -> int:
    """``python -m maples_drake.assembly.diagram SCENARIO.yaml OUT.svg [--controller NAME]``."""
    import argparse

    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.base.errors import InputError

    parser = argparse.ArgumentParser(
        prog="python -m maples_drake.assembly.diagram",
        description="Draw a scenario's diagram as SVG.",
    )
    parser.add_argument("scenario", help="SCENARIO.yaml")
    parser.add_argument("out", help="the SVG file to write")
    parser.add_argument(
        "--controller",
        help="controller block to draw, a name or MODULE:CALLABLE (default: the scenario's)",
    )
    args = parser.parse_args(argv)
    try:
        maples = build_diagram(load_scenario(args.scenario), controller=args.controller)
    except InputError as error:
        print(f"maples_drake.assembly.diagram: error: {error}", file=sys.stderr)
        return 2
    print(render_diagram_svg(maples, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))
