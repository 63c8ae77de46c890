"""The robot side of the diagram: discrete arm plant with PD actuators, velocity stage, tool sensor.

:func:`add_robot` adds to a :class:`DiagramBuilder`::

    tool_velocity_command ─▶ DifferentialIkVelocityStage ─desired_state─▶ MultibodyPlant (arm + scene)
                                   ▲ joint_position_measured                   │ state
                                   └───────────────────────────────────────────┤
                                                 tool_position, tool_velocity ◀─ ToolSensor

The arm is a loaded and checked :class:`~maples_drake.model.robot.Arm` (:func:`maples_drake.model.robot.load_arm`;
the diagram builder passes the scenario's ``robot:`` model, the shipped UR5 by default), and every
plant and servo setting is a plain argument of :func:`add_robot` (the scenario's
:class:`~maples_drake.assembly.schema.RobotConfig` holds them with their units). Its actuators are Drake PD-controlled
actuators (``JointActuator.set_controller_gains``), which the SAP solver of the discrete plant
integrates implicitly, so stiff gains are stable at a large plant time step. Like a real arm's
controller, the servos also compensate the arm's weight: Drake's ``InverseDynamics`` in
gravity-compensation mode (C++, no Python per plant step) feeds the gravity torques of the measured
state forward on the plant's actuation input.

(Switching gravity off for the arm would be cheaper but is not used: with no net force on an arm at
rest, Drake 1.51's SAP solver fails to converge ("The SAP solver failed to converge") once the PD
error has decayed to ~1e-9.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import GeometryInstance, SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    AddMultibodyPlantSceneGraph,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import (
    JointActuatorIndex,
    ModelInstanceIndex,
    PdControllerGains,
    RigidBody,
)
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    InputPort,
    LeafSystem,
    OutputPort,
    ValueProducer,
)
from pydrake.systems.primitives import MatrixGain

from maples_drake.base.yaw import tool_yaw
from maples_drake.model.gripper import Gripper, add_gripper, tool_mount, with_gripper
from maples_drake.model.robot import (
    PACKAGE_NAME,
    TOOL_FRAME,
    Arm,
    add_arm,
    add_pick_scene,
    make_parser,
)
from maples_drake.systems.gripper import GripperController
from maples_drake.systems.velocity_stage import DifferentialIkVelocityStage


class ToolSensor(LeafSystem):
    """Measured tool frame position and linear velocity in W from the plant state.

    With ``R_WT_home`` given (yaw mode) it also outputs ``tool_yaw`` (1, rad, in (−π, π]): the
    robot's yaw ψ, the twist about W z of the rotation ``R_WT R_WT_homeᵀ`` from the home tool
    orientation to the measured one, ``atan2(R₁₀ − R₀₁, R₀₀ + R₁₁)``
    (:func:`maples_drake.base.yaw.tool_yaw`); for a tool pointing down, as the velocity stage keeps it,
    the angle by which the tool's x axis has turned about W z from home.

    .. pydrake_system::

        name: ToolSensor
        input_ports:
        - plant_state
        output_ports:
        - tool_position
        - tool_velocity
        - tool_yaw (yaw mode)
    """

    def __init__(
        self,
        *,
        plant: MultibodyPlant,
        frame_name: str = TOOL_FRAME,
        R_WT_home: RotationMatrix | np.ndarray | None = None,
        model_instance: ModelInstanceIndex | None = None,
    ):
        """
        Args:
            plant: the finalized plant whose state (q, v) arrives on ``plant_state``; each
                context of this system keeps its own Context of it (a cache entry).
            frame_name: the tool frame T (a gripper's TCP when the arm carries one).
            R_WT_home: the home tool orientation that yaw is measured from; declares the
                ``tool_yaw`` output (yaw mode). None: no yaw output.
            model_instance: the model instance that ``frame_name`` is looked up in; any when
                omitted.
        """
        super().__init__()
        self._plant = plant
        self._frame_T = (
            plant.GetFrameByName(frame_name)
            if model_instance is None
            else plant.GetFrameByName(frame_name, model_instance)
        )
        nx = plant.num_multibody_states()
        self._state = self.DeclareVectorInputPort(name="plant_state", size=nx)
        # The plant's context at the measured state, one per context of this system, set once
        # per new state and shared by the outputs (with the plant's own kinematics caches).
        self._kinematics = self.DeclareCacheEntry(
            description="the plant's context at the measured state",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(plant.CreateDefaultContext()),
                calc=self._calc_kinematics,
            ),
            prerequisites_of_calc={self._state.ticket()},
        )
        self._position = self.DeclareVectorOutputPort(
            name="tool_position", size=3, calc=self._calc_position
        )
        self._velocity = self.DeclareVectorOutputPort(
            name="tool_velocity", size=3, calc=self._calc_velocity
        )
        if R_WT_home is not None:
            R = R_WT_home.matrix() if isinstance(R_WT_home, RotationMatrix) else R_WT_home
            self._R_home = np.array(R, dtype=float)
            self._yaw = self.DeclareVectorOutputPort(name="tool_yaw", size=1, calc=self._calc_yaw)

    def get_plant_state_input_port(self) -> InputPort:
        return self._state

    def get_tool_position_output_port(self) -> OutputPort:
        return self._position

    def get_tool_velocity_output_port(self) -> OutputPort:
        return self._velocity

    def _calc_kinematics(self, context: Context, value: AbstractValue) -> None:
        self._plant.SetPositionsAndVelocities(value.get_mutable_value(), self._state.Eval(context))

    def _calc_position(self, context: Context, output) -> None:
        plant_context = self._kinematics.Eval(context)
        output.SetFromVector(self._frame_T.CalcPoseInWorld(plant_context).translation())

    def _calc_yaw(self, context: Context, output) -> None:
        R_WT = self._frame_T.CalcRotationMatrixInWorld(self._kinematics.Eval(context)).matrix()
        output.SetAtIndex(0, tool_yaw(R_WT, self._R_home))

    def _calc_velocity(self, context: Context, output) -> None:
        V_WT = self._frame_T.CalcSpatialVelocityInWorld(self._kinematics.Eval(context))
        output.SetFromVector(V_WT.translational())


@dataclass
class Robot:
    """What :func:`add_robot` added, and the ports a diagram connects to."""

    plant: MultibodyPlant
    scene_graph: SceneGraph
    instance: ModelInstanceIndex
    """The arm's model instance."""
    arm: Arm
    """The arm as the controllers see it: with a gripper, its tool point is the gripper's TCP
    (:func:`~maples_drake.model.robot.with_tool_point`)."""
    velocity_stage: DifferentialIkVelocityStage
    tool_sensor: ToolSensor
    gripper: GripperController | None = None
    """The gripper's controller when the arm carries a gripper; else None."""
    gripper_instance: ModelInstanceIndex | None = None
    """The gripper's model instance in the plant, or None."""
    blocks: tuple[RigidBody, ...] = ()
    """The free blocks' bodies, block 1..4 (a scene with free blocks); else empty."""

    @property
    def grip_command(self) -> InputPort | None:
        """(1) the grip command, 0 open … 1 closed, with a gripper; else None."""
        return None if self.gripper is None else self.gripper.GetInputPort("grip_command")

    @property
    def gripper_width(self) -> OutputPort | None:
        """(1) the measured width between the fingertips (m), with a gripper; else None."""
        return None if self.gripper is None else self.gripper.GetOutputPort("measured_width")

    @property
    def grip_force(self) -> OutputPort | None:
        """(1) the measured grip force on each side (N), with a gripper; else None."""
        return None if self.gripper is None else self.gripper.GetOutputPort("grip_force")

    @property
    def body_poses(self) -> OutputPort:
        """The plant's body poses (``std::vector<RigidTransform>`` by body index): the free
        blocks' poses are ``[block.index()]``."""
        return self.plant.get_body_poses_output_port()

    @property
    def tool_velocity_command(self) -> InputPort:
        """(3) commanded tool linear velocity in W (m/s)."""
        return self.velocity_stage.get_tool_velocity_command_input_port()

    @property
    def tool_position(self) -> OutputPort:
        """(3) measured tool position p_WT (m)."""
        return self.tool_sensor.get_tool_position_output_port()

    @property
    def tool_velocity(self) -> OutputPort:
        """(3) measured tool linear velocity in W (m/s)."""
        return self.tool_sensor.get_tool_velocity_output_port()

    @property
    def tool_yaw(self) -> OutputPort | None:
        """(1) measured tool yaw ψ (rad, :class:`ToolSensor`), in yaw mode; else None."""
        sensor = self.tool_sensor
        return sensor.GetOutputPort("tool_yaw") if sensor.HasOutputPort("tool_yaw") else None

    @property
    def tool_yaw_rate_command(self) -> InputPort | None:
        """(1) commanded tool yaw rate ω about W z (rad/s), in yaw mode; else None."""
        stage = self.velocity_stage
        name = "tool_yaw_rate_command"
        return stage.GetInputPort(name) if stage.HasInputPort(name) else None

    @property
    def status(self) -> OutputPort:
        """(2) velocity stage status [scale, stuck]."""
        return self.velocity_stage.get_status_output_port()

    @property
    def robot_state(self) -> OutputPort:
        """(2n) measured joint state [q; v] of the n-joint arm."""
        return self.plant.get_state_output_port(self.instance)


def set_pd_gains(
    plant: MultibodyPlant, model_instance: ModelInstanceIndex, stiffness, damping
) -> None:
    """Gives every actuator of ``model_instance`` the PD gains ``stiffness[i]``, ``damping[i]``."""
    actuators = [
        plant.get_joint_actuator(JointActuatorIndex(i)) for i in range(plant.num_actuators())
    ]
    actuators = [a for a in actuators if a.model_instance() == model_instance]  # in index order
    if len(stiffness) != len(actuators) or len(damping) != len(actuators):
        raise ValueError(f"need {len(actuators)} stiffness and damping gains")
    for actuator, kp, kd in zip(actuators, stiffness, damping, strict=True):
        actuator.set_controller_gains(PdControllerGains(p=kp, d=kd))


def add_robot(
    builder: DiagramBuilder,
    *,
    arm: Arm,
    stiffness: np.ndarray,
    damping: np.ndarray,
    control_period: float,
    plant_time_step: float,
    orientation_gain: float,
    joint_centering_gain: float,
    max_tracking_error: float,
    gravity_compensation: bool = True,
    include_scene: bool = True,
    initial_positions: np.ndarray | None = None,
    yaw: bool = False,
    gripper: Gripper | None = None,
    free_blocks: bool = False,
    block_yaws: np.ndarray | None = None,
) -> Robot:
    """Adds the discrete arm plant (with the pick scene), the velocity stage and the tool sensor.

    Args:
        builder: the diagram builder.
        arm: the loaded arm (:func:`maples_drake.model.robot.load_arm`).
        stiffness: (n,) PD proportional gains of the joint actuators (N m/rad).
        damping: (n,) PD derivative gains (N m s/rad).
        control_period: the velocity stage's update period (s), i.e. the controller period.
        plant_time_step: time step of the discrete MultibodyPlant (s).
        orientation_gain: velocity stage, feedback gain holding the home orientation (1/s).
        joint_centering_gain: velocity stage, nullspace gain towards the start pose (1/s; arms
            with more than 6 joints).
        max_tracking_error: velocity stage, joint tracking error (rad) past which ``q_d``
            restarts from the measurement.
        gravity_compensation: whether the servos add the arm's gravity torques.
        include_scene: whether to add the pick scene's visual geometry.
        initial_positions: (n,) the arm's initial joint positions (rad); its home when omitted.
            The velocity stage's nullspace motion (arms with more than 6 joints) pulls towards
            them.
        yaw: yaw mode: the velocity stage takes a ``tool_yaw_rate_command`` and the tool sensor
            outputs ``tool_yaw`` (both measured from the arm's home tool orientation).
        gripper: a gripper to weld to the arm's tool frame
            (:func:`maples_drake.model.gripper.add_gripper`), with its controller
            (:class:`~maples_drake.systems.gripper.GripperController`, at the control period)
            wired to the plant; the tool the velocity stage moves and the tool sensor measures
            is then its TCP. None: no gripper.
        free_blocks: the pick scene with its table and drop box as static collision geometry and
            its four blocks as free bodies (:func:`add_scene_with_free_blocks`), instead of the
            scene as visual geometry only (``include_scene``).
        block_yaws: (4,) rad, with ``free_blocks``: each block turned by this about the vertical
            through its centre; None: as the scene file stands them.

    Returns:
        The added systems; the caller connects ``tool_velocity_command`` and reads
        ``tool_position``. Nothing is exported.
    """
    q0 = arm.home_positions if initial_positions is None else np.asarray(initial_positions, float)
    # Unsampled output ports: the plant's step is then a plain discrete update and its outputs
    # (the diagram reads only the state) are computed from the current state, ~8 % fewer
    # instructions per step than keeping sampled results in an abstract state.
    # With contact (a gripper, free blocks): Drake's preferred convex approximation of compliant
    # contact, kLagged (Hunt & Crossley dissipation, no "gliding" of kSap's friction; kSap lets
    # blocks resting on the table sink and jump at 20 ms). Without contact the arm keeps kSap, so
    # a scenario without them runs as it always has. Both use the SAP solver (PD actuators,
    # coupler constraints).
    has_contact = gripper is not None or free_blocks
    plant_config = MultibodyPlantConfig(
        time_step=plant_time_step,
        discrete_contact_approximation="lagged" if has_contact else "sap",
        contact_model="hydroelastic_with_fallback",
        # With contact the gripper's contact forces are logged: sampled results are the last
        # step's, read for free, where unsampled ones would solve the contact problem again.
        use_sampled_output_ports=has_contact,
    )
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    instance = add_arm(plant, arm, parser=make_parser(plant, dict(arm.packages)))
    gripper_instance = None
    if gripper is not None:
        frame_T = plant.GetFrameByName(arm.tool_frame, instance)
        gripper_instance = add_gripper(
            plant, gripper, frame_T=frame_T, X_TA=tool_mount(arm, gripper)
        )
    blocks: tuple[RigidBody, ...] = ()
    if free_blocks:
        blocks = add_scene_with_free_blocks(plant, offset=arm.scene_offset, block_yaws=block_yaws)
    elif include_scene:
        add_scene_visuals(plant, offset=arm.scene_offset)
    set_pd_gains(plant, instance, stiffness, damping)
    plant.Finalize()
    plant.SetDefaultPositions(instance, q0)
    if gravity_compensation:
        gravity = builder.AddNamedSystem(
            "gravity_compensation",
            InverseDynamics(plant, InverseDynamics.InverseDynamicsMode.kGravityCompensation),
        )
        builder.Connect(plant.get_state_output_port(), gravity.get_input_port_estimated_state())
        generalized_force = gravity.get_output_port_generalized_force()
        if plant.num_actuated_dofs() != plant.num_velocities():  # free blocks: drop their forces
            B = plant.MakeActuationMatrix()  # (nv, nu), a selection of the actuated velocities
            select = builder.AddNamedSystem("actuated_gravity_forces", MatrixGain(B.T))
            builder.Connect(generalized_force, select.get_input_port())
            generalized_force = select.get_output_port()
        builder.Connect(generalized_force, plant.get_actuation_input_port())

    # The velocity stage moves (and the tool sensor measures) the TCP when the arm carries a
    # gripper. The stage's kinematics plant must be the arm alone (its positions are the arm's
    # joints): the simulated plant itself, unless it holds more (fingers, free blocks).
    stage_plant = plant
    if gripper is not None:
        arm = with_gripper(arm, gripper)
        stage_plant = arm.plant
    elif plant.num_positions() != plant.num_positions(instance):
        stage_plant = arm.plant

    stage = builder.AddNamedSystem(
        "velocity_stage",
        DifferentialIkVelocityStage(
            plant=stage_plant,
            frame_name=arm.tool_frame,
            period=control_period,
            orientation_gain=orientation_gain,
            R_WT_desired=arm.R_WT_home,
            initial_positions=q0,
            nominal_positions=q0,
            joint_centering_gain=joint_centering_gain,
            max_tracking_error=max_tracking_error,
            yaw=yaw,
        ),
    )
    sensor = builder.AddNamedSystem(
        "tool_sensor",
        ToolSensor(
            plant=plant,
            frame_name=arm.tool_frame if gripper is None else gripper.tcp_frame,
            R_WT_home=arm.R_WT_home if yaw else None,
            model_instance=instance if gripper is None else gripper_instance,
        ),
    )
    builder.Connect(
        stage.get_desired_state_output_port(), plant.get_desired_state_input_port(instance)
    )
    builder.Connect(plant.get_state_output_port(), sensor.get_plant_state_input_port())
    robot_state = plant.get_state_output_port(instance)
    nq = plant.num_positions(instance)
    positions = builder.AddNamedSystem("joint_positions", _make_selector(2 * nq, list(range(nq))))
    builder.Connect(robot_state, positions.get_input_port())
    builder.Connect(positions.get_output_port(), stage.get_joint_position_measured_input_port())
    controller = None
    if gripper is not None:
        controller = builder.AddNamedSystem(
            "gripper", GripperController(gripper=gripper, period=control_period)
        )
        builder.Connect(
            plant.get_state_output_port(gripper_instance), controller.GetInputPort("finger_state")
        )
        builder.Connect(
            plant.get_net_actuation_output_port(gripper_instance),
            controller.GetInputPort("finger_actuation"),
        )
        builder.Connect(
            controller.GetOutputPort("finger_desired_state"),
            plant.get_desired_state_input_port(gripper_instance),
        )
    return Robot(
        plant, scene_graph, instance, arm, stage, sensor, controller, gripper_instance, blocks
    )


def add_scene_visuals(plant: MultibodyPlant, *, offset: np.ndarray | None = None) -> int:
    """Adds the pick scene's visual geometry to ``plant`` (not finalized), fixed to its world body,
    moved by ``offset`` (3,) m (the scene's placement for the arm, :attr:`Arm.scene_offset`).

    The scene is static and the arm has no collision geometry, so in the simulated plant the scene
    is only something to look at. Its six welded bodies would still cost every plant step their
    kinematics and a share of the SAP problem (~14 % of the plant's instructions), so the scene is
    parsed into a scratch plant instead and its illustration (and perception) geometry copied onto
    the world body at the same world poses. The scene's frames (goals, table top) are read from
    the file by :mod:`maples_drake.model.robot` as before.

    Returns:
        The number of geometries added.
    """
    builder = DiagramBuilder()
    scratch, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    scene = add_pick_scene(scratch, parser=make_parser(scratch))
    scratch.Finalize()
    context = scratch.CreateDefaultContext()
    inspector = scene_graph.model_inspector()
    count = 0
    for body_index in scratch.GetBodyIndices(scene):
        body = scratch.get_body(body_index)
        X_WB = body.EvalPoseInWorld(context)
        if offset is not None:
            X_WB = RigidTransform(np.asarray(offset, dtype=float)) @ X_WB
        for geometry in scratch.GetVisualGeometriesForBody(body):
            instance = GeometryInstance(
                X_WB @ inspector.GetPoseInFrame(geometry),
                inspector.GetShape(geometry),
                f"pick_scene::{body.name()}::{inspector.GetName(geometry)}",
            )
            illustration = inspector.GetIllustrationProperties(geometry)
            if illustration is not None:
                instance.set_illustration_properties(illustration)
            perception = inspector.GetPerceptionProperties(geometry)
            if perception is not None:
                instance.set_perception_properties(perception)
            plant.RegisterVisualGeometry(plant.world_body(), instance)
            count += 1
    return count


BLOCK_URL = f"package://{PACKAGE_NAME}/scene/block.sdf"
"""One free block (0.05 m cube, 0.1 kg, compliant hydroelastic, friction 0.5)."""

SCENE_FRICTION = 0.5
"""Friction coefficient of the table and the drop box (wood, painted sheet metal) in the scene
with free blocks."""


def add_scene_with_free_blocks(
    plant: MultibodyPlant,
    *,
    offset: np.ndarray | None = None,
    block_yaws: np.ndarray | None = None,
) -> tuple[RigidBody, ...]:
    """Adds the pick scene to ``plant`` (discrete, not finalized) for grasping: the table and the
    drop box as static collision geometry (rigid hydroelastic, friction :data:`SCENE_FRICTION`)
    fixed to the world body, and each block as a free body (:data:`BLOCK_URL`) resting where the
    scene file's welded block stands, in its colour. Everything is moved by ``offset`` (3,) m.
    With ``block_yaws`` (4,) rad, block i is turned by ``block_yaws[i]`` about the vertical
    through its centre (the rotated scene of yaw mode; its resting place is unchanged).

    The layout is read from ``pick_scene.sdf`` (as :func:`add_scene_visuals` reads it), so the
    two scenes cannot drift apart.

    Returns:
        The blocks' bodies, block 1..4 (model instances ``block_1`` … ``block_4``).
    """
    from pydrake.geometry import (
        AddContactMaterial,
        AddRigidHydroelasticProperties,
        ProximityProperties,
    )
    from pydrake.multibody.plant import CoulombFriction

    builder = DiagramBuilder()
    scratch, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    scene = add_pick_scene(scratch, parser=make_parser(scratch))
    scratch.Finalize()
    context = scratch.CreateDefaultContext()
    inspector = scene_graph.model_inspector()
    X_WO = RigidTransform(np.zeros(3) if offset is None else np.asarray(offset, dtype=float))
    parser = make_parser(plant)
    blocks = []
    for body_index in scratch.GetBodyIndices(scene):
        body = scratch.get_body(body_index)
        X_WB = X_WO @ body.EvalPoseInWorld(context)
        if body.name().startswith("block_"):
            if block_yaws is not None:
                turn = RotationMatrix.MakeZRotation(float(block_yaws[len(blocks)]))
                X_WB = RigidTransform(turn @ X_WB.rotation(), X_WB.translation())
            (instance,) = parser.AddModels(url=BLOCK_URL)
            plant.RenameModelInstance(instance, body.name())
            block = plant.GetBodyByName("block", instance)
            plant.SetDefaultFloatingBaseBodyPose(block, X_WB)
            _copy_visuals(plant, scratch, inspector, body, block, RigidTransform())
            blocks.append(block)
            continue
        _copy_visuals(plant, scratch, inspector, body, plant.world_body(), X_WB)
        for geometry in scratch.GetCollisionGeometriesForBody(body):
            properties = ProximityProperties()
            AddRigidHydroelasticProperties(properties)
            AddContactMaterial(
                friction=CoulombFriction(SCENE_FRICTION, SCENE_FRICTION), properties=properties
            )
            plant.RegisterCollisionGeometry(
                plant.world_body(),
                X_WB @ inspector.GetPoseInFrame(geometry),
                inspector.GetShape(geometry),
                f"pick_scene::{body.name()}::{inspector.GetName(geometry)}",
                properties,
            )
    return tuple(blocks)


def _copy_visuals(plant, scratch, inspector, body, target, X_target_body) -> None:
    """Registers ``body``'s visual geometry (of ``scratch``) on ``target`` of ``plant``, at
    ``X_target_body`` times its pose in ``body``."""
    for geometry in scratch.GetVisualGeometriesForBody(body):
        instance = GeometryInstance(
            X_target_body @ inspector.GetPoseInFrame(geometry),
            inspector.GetShape(geometry),
            f"pick_scene::{body.name()}::{inspector.GetName(geometry)}",
        )
        illustration = inspector.GetIllustrationProperties(geometry)
        if illustration is not None:
            instance.set_illustration_properties(illustration)
        perception = inspector.GetPerceptionProperties(geometry)
        if perception is not None:
            instance.set_perception_properties(perception)
        plant.RegisterVisualGeometry(target, instance)


def _make_selector(size: int, indices: list[int]):
    """A C++ MatrixGain picking ``indices`` out of a vector of ``size`` (no Python per step)."""
    D = np.zeros((len(indices), size))
    D[np.arange(len(indices)), indices] = 1.0
    return MatrixGain(D)
