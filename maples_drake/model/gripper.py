"""A parallel-jaw gripper on the arm's tool flange: its model file, frames and what is derived from it.

Conventions (monogram notation, as in :mod:`maples_drake.model.robot`):

- ``A`` the gripper's attach frame, welded to the arm's tool frame ``T`` at ``X_TA``
  (:func:`tool_mount`: turned about T's z so that the fingers close along W x or W y at the
  arm's home pose, as the blocks' faces lie; identity for the UR5, 45° for the Panda's flange);
  ``C`` its tool centre point (TCP), between the fingertips, where the controllers act when the
  gripper is on. ``X_AC`` is the TCP's pose in A, a constant (the TCP is on the gripper's body).
- The gripper has exactly two prismatic joints, the fingers. Each joint's position is that
  finger's travel from the closed position (0) outwards, so the **width** between the fingertips
  is ``q₁ + q₂``. The simulation couples them (``q₂ = q₁``, as a 2F-85's linkage or a WSG's belt
  does) and drives both with Drake's PD-controlled actuators, whose force it limits to
  ``max_force`` (N, on each finger: the grip force on an object held between them).
- The shipped model is a Robotiq 2F-85 from its published figures (:data:`ROBOTIQ_2F85_URL`,
  ``models/gripper/robotiq_2f85.sdf``): 85 mm stroke, 20–235 N grip force, 20–150 mm/s.

:func:`load_gripper` reads and checks a model (cached); :func:`add_gripper` adds it to a plant on
an arm. Nothing here builds a diagram.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Box, Capsule, Convex, Cylinder, Ellipsoid, Mesh, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, PrismaticJoint
from pydrake.systems.framework import DiagramBuilder

from maples_drake.base.errors import InputError
from maples_drake.model.robot import PACKAGE_NAME, Arm, make_parser, with_tool_point

ROBOTIQ_2F85_URL = f"package://{PACKAGE_NAME}/gripper/robotiq_2f85.sdf"
"""The shipped gripper: a Robotiq 2F-85 from primitive shapes."""

ROBOTIQ_2F85_ATTACH_FRAME = "gripper_base"
ROBOTIQ_2F85_TCP_FRAME = "tcp"

FULL_FORCE_TRAVEL = 0.002
"""How far (m) a finger's set point runs past the point where the finger is stopped (by an
object) before the servo pushes with the full ``max_force``: the finger servo's stiffness is
``max_force / FULL_FORCE_TRAVEL``. Objects narrower than twice this get less than full force."""


@dataclass(frozen=True, eq=False)
class Gripper:
    """A gripper model loaded and checked by :func:`load_gripper`, with its settings."""

    model: str
    """The model: a file path or a ``package://`` URL."""
    packages: tuple[tuple[str, str], ...]
    """Extra packages (name, folder) for ``package://`` URLs of the model."""
    attach_frame: str
    """The frame A welded to the arm's tool frame."""
    tcp_frame: str
    """The TCP frame C between the fingertips."""
    finger_joints: tuple[str, str]
    """The two prismatic finger joints, in the model's joint order."""
    X_AC: RigidTransform
    """The TCP's pose in the attach frame."""
    closing_axis_A: np.ndarray
    """(3,) unit: the first finger joint's axis of travel, expressed in the attach frame (the
    line along which the fingers close)."""
    max_width: float
    """Width between the fingertips when fully open (m)."""
    max_force: float
    """Force limit of each finger's servo (N): the grip force on a held object."""
    speed: float
    """Rate of change of the width set point (m/s)."""
    finger_mass: float
    """The mass of one finger body (kg), for the servo's damping."""
    fingertip_reach: float
    """How far the gripper's collision geometry reaches beyond the TCP along the TCP's z axis (m),
    at any finger opening: with the tool pointing down, the fingertips are that far below the
    TCP, so a TCP at that height above the table keeps them off it."""

    @property
    def stiffness(self) -> float:
        """Each finger servo's proportional gain (N/m): ``max_force / FULL_FORCE_TRAVEL``."""
        return self.max_force / FULL_FORCE_TRAVEL

    @property
    def damping(self) -> float:
        """Each finger servo's derivative gain (N s/m): critical for the finger's mass."""
        return 2.0 * float(np.sqrt(self.stiffness * self.finger_mass))


def load_gripper(
    model: str = "",
    *,
    packages: Mapping[str, str] | None = None,
    attach_frame: str = "",
    tcp_frame: str = "",
    max_width: float = 0.085,
    max_force: float = 100.0,
    speed: float = 0.1,
) -> Gripper:
    """Loads and checks a gripper (cached per argument values).

    Args:
        model: a URDF, SDF or MJCF file path or a ``package://`` URL; empty = the shipped
            Robotiq 2F-85 (:data:`ROBOTIQ_2F85_URL`).
        packages: package name → folder for ``package://`` URLs.
        attach_frame: the frame welded to the arm's tool frame; empty = the shipped model's
            ``gripper_base`` (required for another model).
        tcp_frame: the TCP frame; empty = the shipped model's ``tcp`` (required for another model).
        max_width: the open width (m), > 0 and at most the fingers' joint travel summed.
        max_force: each finger's force limit (N), > 0.
        speed: the width set point's rate (m/s), > 0.

    Raises:
        InputError: naming the scenario field (``gripper.model``, ``gripper.attach_frame``,
            ``gripper.tcp_frame``, ``gripper.max_width``, ``gripper.max_force``,
            ``gripper.speed``): a file that is missing or does not parse, a frame the model does
            not have, a model without exactly two prismatic joints, a setting out of range.
    """
    key = (
        model or ROBOTIQ_2F85_URL,
        tuple(sorted((packages or {}).items())),
        attach_frame,
        tcp_frame,
        float(max_width),
        float(max_force),
        float(speed),
    )
    return _load_gripper(*key)


@functools.cache
def _load_gripper(
    model: str,
    packages: tuple[tuple[str, str], ...],
    attach_frame: str,
    tcp_frame: str,
    max_width: float,
    max_force: float,
    speed: float,
) -> Gripper:
    for field_name, value in (
        ("gripper.max_width", max_width),
        ("gripper.max_force", max_force),
        ("gripper.speed", speed),
    ):
        if not (np.isfinite(value) and value > 0.0):
            raise InputError(f"must be a positive number, got {value}", field=field_name)
    for name, folder in packages:
        if not Path(folder).is_dir():
            raise InputError(
                f"package folder {folder} does not exist", field=f"gripper.packages.{name}"
            )
    if "://" not in model and not Path(model).is_file():
        raise InputError(f"no model file {model}", field="gripper.model")

    is_shipped = model == ROBOTIQ_2F85_URL and not packages
    if is_shipped:
        attach_frame = attach_frame or ROBOTIQ_2F85_ATTACH_FRAME
        tcp_frame = tcp_frame or ROBOTIQ_2F85_TCP_FRAME
    for field_name, frame in (
        ("gripper.attach_frame", attach_frame),
        ("gripper.tcp_frame", tcp_frame),
    ):
        if not frame:
            raise InputError(
                "name the frame (required for a model other than the shipped one)", field=field_name
            )
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    instance = _parse(plant, model, dict(packages))
    for field_name, frame in (
        ("gripper.attach_frame", attach_frame),
        ("gripper.tcp_frame", tcp_frame),
    ):
        if not plant.HasFrameNamed(frame, instance):
            names = sorted({plant.get_frame(i).name() for i in plant.GetFrameIndices(instance)})
            raise InputError(
                f"no frame {frame!r} in {model} (frames: {', '.join(names)})", field=field_name
            )
    frame_A = plant.GetFrameByName(attach_frame, instance)
    plant.WeldFrames(plant.world_frame(), frame_A)
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(instance)]
    moving = [j for j in joints if j.num_velocities() > 0]
    if len(moving) != 2 or not all(isinstance(j, PrismaticJoint) for j in moving):
        kinds = ", ".join(f"{j.name()} ({j.type_name()})" for j in moving) or "none"
        raise InputError(
            f"a gripper needs exactly two prismatic finger joints, {model} has: {kinds}",
            field="gripper.model",
        )
    plant.Finalize()
    upper = [float(j.position_upper_limits()[0]) for j in moving]
    lower = [float(j.position_lower_limits()[0]) for j in moving]
    if any(lo > 0.0 for lo in lower):
        raise InputError(
            f"finger joints must reach 0 (closed): lower limits {lower}", field="gripper.model"
        )
    if max_width > 2 * min(upper) + 1e-12:  # coupled fingers: the width is 2 q₁
        raise InputError(
            f"{max_width} m is wider than the fingers open ({2 * min(upper)} m)",
            field="gripper.max_width",
        )
    context = plant.CreateDefaultContext()
    X_AC = plant.GetFrameByName(tcp_frame, instance).CalcPose(context, frame_A)
    reach = -np.inf
    inspector = scene_graph.model_inspector()
    for q in ((0.0, 0.0), tuple(upper)):
        for joint, value in zip(moving, q, strict=True):
            joint.set_translation(context, value)
        X_CA = plant.GetFrameByName(tcp_frame, instance).CalcPose(context, frame_A).inverse()
        for body_index in plant.GetBodyIndices(instance):
            body = plant.get_body(body_index)
            X_AB = body.body_frame().CalcPose(context, frame_A)
            for geometry in plant.GetCollisionGeometriesForBody(body):
                X_CG = X_CA @ X_AB @ inspector.GetPoseInFrame(geometry)
                shape = inspector.GetShape(geometry)
                reach = max(reach, _support(shape, X_CG, np.array([0.0, 0.0, 1.0]), model))
    if not np.isfinite(reach):
        raise InputError(f"{model} has no collision geometry", field="gripper.model")
    finger_mass = max(plant.get_body(moving[0].child_body().index()).default_mass(), 1e-3)
    for joint in moving:
        joint.set_translation(context, 0.0)
    R_AF = moving[0].frame_on_parent().CalcPose(context, frame_A).rotation()
    axis = R_AF.multiply(np.asarray(moving[0].translation_axis(), dtype=float))
    return Gripper(
        model=model,
        packages=packages,
        attach_frame=attach_frame,
        tcp_frame=tcp_frame,
        finger_joints=(moving[0].name(), moving[1].name()),
        X_AC=X_AC,
        closing_axis_A=axis / np.linalg.norm(axis),
        max_width=max_width,
        max_force=max_force,
        speed=speed,
        finger_mass=float(finger_mass),
        fingertip_reach=float(reach),
    )


def _parse(plant: MultibodyPlant, model: str, packages: dict[str, str]) -> ModelInstanceIndex:
    parser = make_parser(plant, packages)
    parser.SetAutoRenaming(True)
    try:
        if "://" in model:
            instances = parser.AddModels(url=model)
        else:
            instances = parser.AddModels(file_name=model)
    except Exception as error:  # Drake reports parse errors as RuntimeError (or ValueError)
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise InputError(f"cannot load {model}: {message}", field="gripper.model") from None
    if len(instances) != 1:
        raise InputError(
            f"{model} holds {len(instances)} models; the gripper must be the only one",
            field="gripper.model",
        )
    return instances[0]


def _support(shape, X_CG: RigidTransform, direction: np.ndarray, model: str) -> float:
    """``max dᵀp`` over the points p (in C) of ``shape`` posed at ``X_CG``, for a unit d in C."""
    R, p = X_CG.rotation().matrix(), X_CG.translation()
    d_G = R.T @ direction  # the direction in the geometry's frame
    if isinstance(shape, Box):
        extent = np.abs(d_G) @ (np.array([shape.width(), shape.depth(), shape.height()]) / 2)
    elif isinstance(shape, Sphere):
        extent = shape.radius()
    elif isinstance(shape, Ellipsoid):
        extent = float(np.linalg.norm(d_G * np.array([shape.a(), shape.b(), shape.c()])))
    elif isinstance(shape, Cylinder):  # axis z
        extent = shape.radius() * np.hypot(d_G[0], d_G[1]) + abs(d_G[2]) * shape.length() / 2
    elif isinstance(shape, Capsule):
        extent = shape.radius() + abs(d_G[2]) * shape.length() / 2
    elif isinstance(shape, (Mesh, Convex)):
        vertices = np.asarray(shape.GetConvexHull().vertices())  # (k, 3) scaled, in G
        extent = float(np.max(vertices @ d_G))
    else:
        raise InputError(
            f"{model}: collision shape {type(shape).__name__} is not supported",
            field="gripper.model",
        )
    return float(direction @ p + extent)


#: The tool's z must be within this angle of W's vertical at the home pose for
#: :func:`tool_mount` to turn the gripper (rad).
MOUNT_VERTICAL_TOLERANCE = np.radians(10.0)


def tool_mount(arm: Arm, gripper: Gripper) -> RigidTransform:
    """``X_TA``: where the gripper's attach frame A is welded on the arm's tool frame T.

    A is T turned about T's z (the flange axis) by the smallest angle that puts the fingers'
    closing axis along W x or W y (either sign) at the arm's home pose, where the velocity stage
    holds the tool: the pick scene's blocks stand square to W, so the pads close on two opposite
    faces rather than across a block's corners. Franka mounts its own hand on the Panda's flange
    turned by −45° for this reason. The angle is 0 (``X_TA`` = identity, bit for bit) when the
    axis is already along W x or W y (the shipped UR5: within 1e-9 rad), and when T's z is more
    than :data:`MOUNT_VERTICAL_TOLERANCE` off the vertical at home (no square grasp to line up).
    An axis at 45° to W x (a tie) is turned to the larger multiple of 90°.
    No translation: the attach frame's origin stays on the flange.
    """
    R_WT = arm.R_WT_home.matrix()
    s = float(R_WT[2, 2])  # T z · W z: −1 pointing down
    if abs(s) < np.cos(MOUNT_VERTICAL_TOLERANCE):
        return RigidTransform()
    a_W = R_WT @ gripper.closing_axis_A
    yaw = float(np.arctan2(a_W[1], a_W[0]))
    quarter = np.pi / 2
    # Turning A by φ about T's z turns the axis by s·φ about W z (T's z is ±W z). A tie (the
    # axis at 45° to W x, as the Panda's is) goes to the larger multiple of 90°, whichever way
    # rounding error leans.
    phi = np.sign(s) * (quarter * np.floor(yaw / quarter + 0.5 + 1e-9) - yaw)
    if abs(phi) < 1e-9:
        return RigidTransform()
    return RigidTransform(RotationMatrix.MakeZRotation(phi), np.zeros(3))


def with_gripper(arm: Arm, gripper: Gripper) -> Arm:
    """``arm`` with its tool point at the gripper's TCP, mounted by :func:`tool_mount`
    (``X_TC = X_TA X_AC``; :func:`maples_drake.model.robot.with_tool_point`, cached): the arm
    that the velocity stage, the controllers and the tool sensor's home yaw see."""
    return with_tool_point(arm, tool_mount(arm, gripper) @ gripper.X_AC)


@functools.cache
def carried_joint_inertias(arm: Arm, gripper: Gripper) -> np.ndarray:
    """(n,) kg m²: the diagonal of the mass matrix at home of the arm with ``gripper`` welded on
    by :func:`tool_mount` (cached): the inertia each joint's servo moves when the arm carries it.
    On the shipped Panda the 2F-85 raises them by 16 to 117 % (joint 6 the most)."""
    plant = MultibodyPlant(time_step=0.0)
    is_url = "://" in arm.model
    parser = make_parser(plant, dict(arm.packages))
    (instance,) = (
        parser.AddModels(url=arm.model) if is_url else parser.AddModels(file_name=arm.model)
    )
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(arm.base_frame, instance))
    frame_T = plant.GetFrameByName(arm.tool_frame, instance)
    finger_instance = _parse(plant, gripper.model, dict(gripper.packages))
    plant.WeldFrames(
        frame_T,
        plant.GetFrameByName(gripper.attach_frame, finger_instance),
        tool_mount(arm, gripper),
    )
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, instance, arm.home_positions)
    for name in gripper.finger_joints:  # open, as at the start
        plant.GetJointByName(name, finger_instance).set_translation(context, gripper.max_width / 2)
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(instance)]
    columns = [j.velocity_start() for j in joints if j.num_velocities() == 1]
    return np.diag(plant.CalcMassMatrix(context))[columns].copy()


def add_gripper(
    plant: MultibodyPlant,
    gripper: Gripper,
    *,
    frame_T,
    X_TA: RigidTransform | None = None,
) -> ModelInstanceIndex:
    """Adds ``gripper`` to an unfinalized discrete (SAP) ``plant``: parses its model, welds its
    attach frame to ``frame_T`` (the arm's tool frame) at ``X_TA`` (:func:`tool_mount`; None =
    identity), couples the fingers (``q₂ = q₁``) and gives
    each finger joint a PD-controlled actuator limited to ``max_force`` (the model's own
    actuator on a finger joint, if any, gets that limit and the gains).

    Returns:
        The gripper's model instance; its two actuators take the desired state
        ``[q₁, q₂, v₁, v₂]`` on ``plant.get_desired_state_input_port(instance)``.
    """
    from pydrake.multibody.tree import PdControllerGains

    instance = _parse(plant, gripper.model, dict(gripper.packages))
    plant.WeldFrames(
        frame_T,
        plant.GetFrameByName(gripper.attach_frame, instance),
        RigidTransform() if X_TA is None else X_TA,
    )
    joints = [plant.GetJointByName(name, instance) for name in gripper.finger_joints]
    existing = {}  # joint index → the model's own actuator on it
    for index in plant.GetJointActuatorIndices():  # (by instance: empty before Finalize)
        actuator = plant.get_joint_actuator(index)
        existing[int(actuator.joint().index())] = actuator
    gains = PdControllerGains(p=gripper.stiffness, d=gripper.damping)
    for joint in joints:
        actuator = existing.get(int(joint.index()))
        if actuator is None:
            actuator = plant.AddJointActuator(f"{joint.name()}_servo", joint, gripper.max_force)
        else:
            actuator.set_effort_limit(gripper.max_force)
        actuator.set_controller_gains(gains)
    plant.AddCouplerConstraint(joint0=joints[0], joint1=joints[1], gear_ratio=1.0, offset=0.0)
    for joint in joints:
        joint.set_default_translation(gripper.max_width / 2)
    return instance
