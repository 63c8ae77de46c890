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
from pydrake.multibody.tree import JointActuatorIndex, ModelInstanceIndex, PdControllerGains
from pydrake.systems.controllers import InverseDynamics
from pydrake.systems.framework import (
    Context,
    DiagramBuilder,
    InputPort,
    LeafSystem,
    OutputPort,
    ValueProducer,
)

from maples_drake.base.yaw import tool_yaw
from maples_drake.model.robot import (
    TOOL_FRAME,
    Arm,
    add_arm,
    add_pick_scene,
    make_parser,
)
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
    ):
        """
        Args:
            plant: the finalized plant whose state (q, v) arrives on ``plant_state``; each
                context of this system keeps its own Context of it (a cache entry).
            frame_name: the tool frame T.
            R_WT_home: the home tool orientation that yaw is measured from; declares the
                ``tool_yaw`` output (yaw mode). None: no yaw output.
        """
        super().__init__()
        self._plant = plant
        self._frame_T = plant.GetFrameByName(frame_name)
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
    velocity_stage: DifferentialIkVelocityStage
    tool_sensor: ToolSensor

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

    Returns:
        The added systems; the caller connects ``tool_velocity_command`` and reads
        ``tool_position``. Nothing is exported.
    """
    q0 = arm.home_positions if initial_positions is None else np.asarray(initial_positions, float)
    # Unsampled output ports: the plant's step is then a plain discrete update and its outputs
    # (the diagram reads only the state) are computed from the current state, ~8 % fewer
    # instructions per step than keeping sampled results in an abstract state.
    plant_config = MultibodyPlantConfig(
        time_step=plant_time_step,
        discrete_contact_approximation="sap",
        use_sampled_output_ports=False,
    )
    plant, scene_graph = AddMultibodyPlant(plant_config, builder)
    instance = add_arm(plant, arm, parser=make_parser(plant, dict(arm.packages)))
    if include_scene:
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
        builder.Connect(
            gravity.get_output_port_generalized_force(), plant.get_actuation_input_port()
        )

    stage = builder.AddNamedSystem(
        "velocity_stage",
        DifferentialIkVelocityStage(
            plant=plant,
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
            plant=plant, frame_name=arm.tool_frame, R_WT_home=arm.R_WT_home if yaw else None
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
    return Robot(plant, scene_graph, instance, arm, stage, sensor)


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


def _make_selector(size: int, indices: list[int]):
    """A C++ MatrixGain picking ``indices`` out of a vector of ``size`` (no Python per step)."""
    from pydrake.systems.primitives import MatrixGain

    D = np.zeros((len(indices), size))
    D[np.arange(len(indices)), indices] = 1.0
    return MatrixGain(D)
