"""The shipped robot and scene models: where they live, how to load them, and their named poses.

Conventions, fixed once here (monogram notation, as in Drake and *manipulation*):

- ``W`` world frame = the UR5 base frame (DH frame 0), z up, metres. The robot stands on the table,
  whose top surface is the plane ``z = 0`` of W; "in front of the robot" is +x.
- ``T`` the tool frame ``tool0`` = DH frame 6 (the flange frame, z out of the flange).
  ``X_WT`` its pose in W, ``p_WT`` its position, ``R_WT`` its orientation.
- Joint order ``q = [shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3]`` (radians),
  which is also the order of the plant's positions, velocities and actuators.

The models are addressed as ``package://maples_drake_models/...`` through a :class:`PackageMap`
that knows one local folder (see :func:`models_directory`); nothing is ever downloaded.

**Any serial arm** (:class:`Arm`, :func:`load_arm`, :func:`add_arm`): the scenario's ``robot:``
section names a URDF, SDF or MJCF file, its base and tool frames and its home joint positions;
everything the diagram needs is derived from the model, so nothing here assumes six joints or the
UR5's frame names:

- W is the arm's base frame (welded to the world at the origin); the table top stays the plane
  z = 0 of W (the robot stands on the table).
- The home tool pose ``X_WT_home`` is the forward kinematics of the home positions at the tool
  frame; the velocity stage holds the tool at that orientation ("pointing down" for the shipped
  arms), and the synthetic operator starts at that position.
- The pick scene (table, blocks, drop box) is laid out for a home tool position 0.45 m in front of
  the base (:data:`PICK_SCENE_HOME_XY`); for another arm it is shifted horizontally by
  ``p_WT_home.xy − (0.45, 0)`` (:attr:`Arm.scene_offset`), so the blocks lie under its home as
  they do for the UR5 (zero shift for the UR5; +0.10 m in x for the shipped Panda, whose home is
  0.55 m out so that the scene lies inside its workspace).
- Joint position and velocity limits and joint inertias (``M(q_home)``'s diagonal, reflected rotor
  inertia included) come from the model; a joint without an actuator in the file gets one.
- A goal is reachable when the tool can be placed there at the home orientation within the joint
  limits (:meth:`Arm.solve_ik`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sysconfig
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable, ModelInstanceIndex
from pydrake.systems.framework import Context

from maples_drake.base.errors import InputError

PACKAGE_NAME = "maples_drake_models"
"""The ROS-style package that holds the models (``models/package.xml``)."""

UR5_URL = f"package://{PACKAGE_NAME}/ur5/ur5.urdf"
PICK_SCENE_URL = f"package://{PACKAGE_NAME}/scene/pick_scene.sdf"

UR5_MODEL_NAME = "ur5"
PICK_SCENE_MODEL_NAME = "pick_scene"
UR5_BASE_FRAME = "base_link"
TOOL_FRAME = "tool0"
UR5_JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
NUM_BLOCKS = 4

R_WT_DOWN = RotationMatrix(np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
"""Tool orientation "pointing down": tool z = −W z, tool x = −W y (tool y = −W x)."""

p_WT_HOME = np.array([0.45, 0.0, 0.30])
"""Home tool position in W (m): 0.45 m in front of the base, 0.30 m above the table."""

UR5_HOME_POSITIONS = np.array(
    [
        2.896593446501189,
        -1.636338394908321,
        1.976706636643493,
        -1.911164568530069,
        -np.pi / 2,
        2.896593446501189 - np.pi,
    ]
)
"""Home joint positions (rad): the elbow-up inverse kinematics solution of
``X_WT = (R_WT_DOWN, p_WT_HOME)``, solved to machine precision by Newton's method on the pose error.
Pointing down makes ``q2 + q3 + q4 = −π/2``, ``q5 = −π/2`` and ``q6 = q1 − π``."""

_MODELS_ENV = "MAPLES_DRAKE_MODELS"


def models_directory() -> Path:
    """The folder holding ``package.xml`` of ``maples_drake_models``.

    Looked up in this order: the environment variable ``MAPLES_DRAKE_MODELS``; the ``models/``
    folder of a source checkout (beside the ``maples_drake`` package); the wheel's data files,
    ``<prefix>/share/maples_drake_models`` (or the user base's, after ``pip install --user``).

    Raises:
        FileNotFoundError: when none of them holds a ``package.xml``.
    """
    candidates = []
    if os.environ.get(_MODELS_ENV):
        candidates.append(Path(os.environ[_MODELS_ENV]))
    candidates.append(Path(__file__).resolve().parents[2] / "models")
    for scheme in (sysconfig.get_default_scheme(), f"{os.name}_user"):  # pip install [--user]
        candidates.append(Path(sysconfig.get_path("data", scheme)) / "share" / PACKAGE_NAME)
    for folder in candidates:
        if (folder / "package.xml").is_file():
            return folder
    tried = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(f"package '{PACKAGE_NAME}' not found (tried {tried})")


def make_package_map(packages: Mapping[str, str] | None = None) -> PackageMap:
    """A :class:`PackageMap` that knows ``maples_drake_models`` and ``packages`` (name → folder)
    and nothing else (no network packages)."""
    package_map = PackageMap.MakeEmpty()
    package_map.Add(PACKAGE_NAME, str(models_directory()))
    for name, folder in (packages or {}).items():
        package_map.Add(name, str(folder))
    return package_map


def make_parser(plant: MultibodyPlant, packages: Mapping[str, str] | None = None) -> Parser:
    """A :class:`Parser` for ``plant`` that resolves ``package://maples_drake_models/...`` and the
    ``packages`` (name → folder)."""
    parser = Parser(plant)
    parser.package_map().AddMap(make_package_map(packages))
    return parser


def add_ur5(
    plant: MultibodyPlant,
    *,
    parser: Parser | None = None,
    X_WB: RigidTransform | None = None,
    model_name: str = UR5_MODEL_NAME,
) -> ModelInstanceIndex:
    """Adds the UR5 to an unfinalized ``plant`` and welds its base frame B to the world.

    Args:
        plant: the plant to add to (not yet finalized).
        parser: a parser for ``plant`` that knows the package; made with :func:`make_parser`
            when omitted.
        X_WB: pose of the base frame in W; identity (W = base frame, the project's convention)
            when omitted.
        model_name: the model instance name.

    Returns:
        The UR5's model instance. Its default positions are :data:`UR5_HOME_POSITIONS`.
    """
    parser = parser or make_parser(plant)
    parser.SetAutoRenaming(True)
    (ur5,) = parser.AddModels(url=UR5_URL)
    plant.RenameModelInstance(ur5, model_name)
    plant.WeldFrames(
        plant.world_frame(),
        plant.GetFrameByName(UR5_BASE_FRAME, ur5),
        X_WB if X_WB is not None else RigidTransform(),
    )
    for name, angle in zip(UR5_JOINT_NAMES, UR5_HOME_POSITIONS, strict=True):
        plant.GetJointByName(name, ur5).set_default_angle(angle)
    return ur5


def add_pick_scene(plant: MultibodyPlant, *, parser: Parser | None = None) -> ModelInstanceIndex:
    """Adds the static pick scene (table, four blocks, drop box) to an unfinalized ``plant``."""
    parser = parser or make_parser(plant)
    (scene,) = parser.AddModels(url=PICK_SCENE_URL)
    return scene


def make_ur5_kinematics_plant() -> tuple[MultibodyPlant, ModelInstanceIndex]:
    """A finalized continuous plant holding only the UR5 (base at W), for kinematics.

    Returns:
        (plant, ur5 model instance).
    """
    plant = MultibodyPlant(time_step=0.0)
    ur5 = add_ur5(plant)
    plant.Finalize()
    return plant, ur5


def tool_pose(
    plant: MultibodyPlant, context: Context, *, frame_name: str = TOOL_FRAME
) -> RigidTransform:
    """``X_WT``, the pose of the tool frame in W, for the plant ``context``."""
    return plant.GetFrameByName(frame_name).CalcPoseInWorld(context)


def tool_position(
    plant: MultibodyPlant, context: Context, *, frame_name: str = TOOL_FRAME
) -> np.ndarray:
    """``p_WT``, (3,) the tool frame's origin in W (m), for the plant ``context``."""
    return tool_pose(plant, context, frame_name=frame_name).translation().copy()


@functools.cache
def _scene_frame_poses() -> dict[str, RigidTransform]:
    plant = MultibodyPlant(time_step=0.0)
    add_pick_scene(plant)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    names = ["table_top", "drop_box_opening"] + [f"block_{i}_top" for i in range(1, NUM_BLOCKS + 1)]
    names += [f"block_{i}" for i in range(1, NUM_BLOCKS + 1)]  # the blocks' body frames (centres)
    return {name: plant.GetFrameByName(name).CalcPoseInWorld(context) for name in names}


def pick_goals(offset: np.ndarray | None = None) -> np.ndarray:
    """(4, 3) the centres of the four blocks' top faces in W (m): the goals of the pick task.

    Read from the frames ``block_i_top`` of the scene file, in the order i = 1..4, and moved by
    ``offset`` (3,) m, the scene's placement for the arm (:attr:`Arm.scene_offset`; none for the
    UR5).
    """
    poses = _scene_frame_poses()
    goals = np.array([poses[f"block_{i}_top"].translation() for i in range(1, NUM_BLOCKS + 1)])
    return goals if offset is None else goals + offset


def block_centres(offset: np.ndarray | None = None) -> np.ndarray:
    """(4, 3) the centres of the four blocks in W (m), in the order i = 1..4, moved by ``offset``
    (3,) m: the grasp points of the pick task when the arm carries a gripper (its TCP between
    the fingertips at a block's centre)."""
    poses = _scene_frame_poses()
    centres = np.array([poses[f"block_{i}"].translation() for i in range(1, NUM_BLOCKS + 1)])
    return centres if offset is None else centres + offset


def drop_box_position(offset: np.ndarray | None = None) -> np.ndarray:
    """(3,) the centre of the drop box's opening in W (m), moved by ``offset`` (3,) m."""
    position = _scene_frame_poses()["drop_box_opening"].translation().copy()
    return position if offset is None else position + offset


#: Half the drop box's inside width (m): 0.20 m outside, 0.01 m walls (models/scene/pick_scene.sdf).
DROP_BOX_INSIDE_HALF_WIDTH = 0.09


def drop_box_inside(offset: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` corners (m, W) of the drop box's inside, from the table top to the
    opening, moved by ``offset`` (3,) m: a block whose centre is in there is in the box."""
    opening = drop_box_position(offset)
    half = np.array([DROP_BOX_INSIDE_HALF_WIDTH, DROP_BOX_INSIDE_HALF_WIDTH, 0.0])
    lower = opening - half
    lower[2] = 0.0 if offset is None else float(offset[2])
    return lower, opening + half


def table_plane() -> tuple[np.ndarray, float]:
    """The table's top surface as ``(n, d)``: unit normal n (3,) and offset d (m).

    Points above the table satisfy ``nᵀx ≥ d``, i.e. the MPC's plane constraint ``d − nᵀx ≤ 0``.
    """
    X_WS = _scene_frame_poses()["table_top"]
    n = X_WS.rotation().col(2).copy()
    return n, float(n @ X_WS.translation())


# ---------------------------------------------------------------------------------------------
# Any serial arm from a model file
# ---------------------------------------------------------------------------------------------

PICK_SCENE_HOME_XY = (0.45, 0.0)
"""(x, y) of the home tool position the pick scene is laid out for (m): the UR5's."""

UR5_STIFFNESS = (4000.0, 4000.0, 2000.0, 300.0, 250.0, 250.0)
"""The shipped UR5's tuned PD proportional gains (N m/rad): ``M_ii ω²`` for ω = 50 rad/s and
rounded joint inertias M_ii ≈ [1.6, 1.6, 0.8, 0.12, 0.1, 0.1] kg m². The derivation from the model
at home (:attr:`Arm.joint_inertias`) gives [2036, 4092, 2019, 295, 260, 250]: joints 2–6 agree
within 4 %; the base joint's 4000 is twice its home inertia's (M_11 = 0.81 kg m² at home, and it
grows as the arm reaches out), kept so that the UR5's figures stay those measured with it."""
UR5_DAMPING = (160.0, 160.0, 80.0, 12.0, 10.0, 10.0)
"""The shipped UR5's PD derivative gains (N m s/rad): ``2 M_ii ω`` with the same M_ii."""

_IK_TOLERANCE = 1e-9  # pose error (rad, m) below which an inverse-kinematics solution counts


@dataclass(frozen=True, eq=False)
class Arm:
    """A serial arm loaded from its model file, and what the diagram derives from it.

    Joint order is the plant's position order (base to tool for a serial chain). Build it with
    :func:`load_arm`; it keeps a finalized continuous plant of the arm alone (base welded at W)
    for kinematics, never simulation state.
    """

    model: str
    """The model: a file path or a ``package://`` URL."""
    packages: tuple[tuple[str, str], ...]
    """Extra packages (name, folder) that ``package://`` URLs of the model resolve through."""
    base_frame: str
    """The frame welded to W's origin."""
    tool_frame: str
    """The tool frame T whose position the controllers command."""
    joint_names: tuple[str, ...]
    """One name per joint, in position order."""
    home_positions: np.ndarray
    """(n,) home joint positions (rad)."""
    p_WT_home: np.ndarray
    """(3,) the tool position at home in W (m): where the synthetic operator starts."""
    R_WT_home: RotationMatrix
    """The tool orientation at home: the one the velocity stage holds."""
    position_lower: np.ndarray
    """(n,) joint position lower limits from the model (rad)."""
    position_upper: np.ndarray
    """(n,) joint position upper limits from the model (rad)."""
    velocity_lower: np.ndarray
    """(n,) joint velocity lower limits from the model (rad/s)."""
    velocity_upper: np.ndarray
    """(n,) joint velocity upper limits from the model (rad/s)."""
    joint_inertias: np.ndarray
    """(n,) the diagonal of the mass matrix at home, reflected rotor inertia included (kg m²)."""
    plant: MultibodyPlant
    """The arm alone, finalized, continuous, base welded at W (for kinematics)."""

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def is_shipped_ur5(self) -> bool:
        """Whether this is the shipped UR5 (empty ``model``), whose gains are tuned by hand."""
        return self.model == UR5_URL and not self.packages

    @property
    def scene_offset(self) -> np.ndarray:
        """(3,) the pick scene's horizontal shift for this arm (m): ``p_WT_home.xy − (0.45, 0)``."""
        return np.array(
            [
                self.p_WT_home[0] - PICK_SCENE_HOME_XY[0],
                self.p_WT_home[1] - PICK_SCENE_HOME_XY[1],
                0,
            ]
        )

    def default_gains(
        self, frequency: float, joint_inertias: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(stiffness (n,) N m/rad, damping (n,) N m s/rad): ``M_ii ω²`` and ``2 M_ii ω`` (critical
        damping of each joint's servo with the inertia it sees at home) for ω = ``frequency``
        rad/s; the tuned :data:`UR5_STIFFNESS`, :data:`UR5_DAMPING` for the shipped UR5.
        ``joint_inertias`` (n,) kg m² replace :attr:`joint_inertias` as ``M_ii``: the inertias
        with what the arm carries (a gripper,
        :func:`maples_drake.model.gripper.carried_joint_inertias`)."""
        if self.is_shipped_ur5:
            return np.array(UR5_STIFFNESS), np.array(UR5_DAMPING)
        M = self.joint_inertias if joint_inertias is None else np.asarray(joint_inertias, float)
        return M * frequency**2, 2.0 * M * frequency

    def tool_pose(self, q: np.ndarray) -> RigidTransform:
        """``X_WT`` at joint positions ``q`` (n,) rad."""
        context = self._context()
        self.plant.SetPositions(context, q)
        return self.plant.GetFrameByName(self.tool_frame).CalcPoseInWorld(context)

    def base_yaw_joint(self) -> int | None:
        """The index of the first joint when it turns the whole arm about W's vertical axis through
        the base (a revolute joint with axis ±z on W's z axis, at home), else None."""
        from pydrake.multibody.tree import RevoluteJoint

        context = self._context()
        self.plant.SetPositions(context, self.home_positions)
        joint = _position_joints(self.plant)[0]
        if not isinstance(joint, RevoluteJoint):
            return None
        X_WJ = joint.frame_on_child().CalcPoseInWorld(context)
        axis = X_WJ.rotation() @ joint.revolute_axis()
        on_axis = np.linalg.norm(X_WJ.translation()[:2]) < 1e-12
        return 0 if on_axis and abs(abs(axis[2]) - 1.0) < 1e-12 else None

    def tool_axis_joint(self) -> tuple[int, float] | None:
        """``(index, s)`` of the last joint when, at home, it is revolute about the vertical line
        through the tool origin, with ``s = ±1`` the sign of its axis' z: turning it by ``φ``
        turns the tool about W's z by ``s φ`` in place. None otherwise."""
        from pydrake.multibody.tree import RevoluteJoint

        context = self._context()
        self.plant.SetPositions(context, self.home_positions)
        joint = _position_joints(self.plant)[-1]
        if not isinstance(joint, RevoluteJoint):
            return None
        X_WJ = joint.frame_on_child().CalcPoseInWorld(context)
        axis = X_WJ.rotation() @ joint.revolute_axis()
        offset = self.p_WT_home - X_WJ.translation()
        if abs(abs(axis[2]) - 1.0) > 1e-12 or np.linalg.norm(offset[:2]) > 1e-12:
            return None
        return len(self.joint_names) - 1, float(np.sign(axis[2]))

    def solve_ik(
        self,
        p_WT: np.ndarray,
        R_WT: RotationMatrix | None = None,
        *,
        starts: Sequence[np.ndarray] = (),
        random_starts: int = 8,
    ) -> np.ndarray | None:
        """Joint positions (n,) within the limits that put the tool at ``p_WT`` (3,) m with
        orientation ``R_WT`` (default: the home orientation), or None if none was found.

        Damped least squares (Newton steps damped by 1e-4) on the pose error with Drake's tool Jacobian, the
        joints clamped to their limits, from ``starts``, then from home (with the base turned
        towards the target when the first joint is a base yaw), then from ``random_starts``
        seeded points within the limits. A returned solution has a pose error below 1e-9.
        """
        R_WT = R_WT or self.R_WT_home
        p_WT = np.asarray(p_WT, dtype=float)
        home = self.home_positions.copy()
        candidates = [np.asarray(q, dtype=float) for q in starts] + [home]
        yaw = self.base_yaw_joint()
        if yaw is not None:
            turn = math.atan2(p_WT[1], p_WT[0]) - math.atan2(self.p_WT_home[1], self.p_WT_home[0])
            turned = home.copy()
            turned[yaw] += math.remainder(turn, 2 * math.pi)
            candidates.append(turned)
        lower, upper = self.position_lower, self.position_upper
        finite_lower = np.where(np.isfinite(lower), lower, -math.pi)
        finite_upper = np.where(np.isfinite(upper), upper, math.pi)
        rng = np.random.default_rng(0)
        candidates += list(rng.uniform(finite_lower, finite_upper, (random_starts, len(home))))
        for q in candidates:
            solution = self._newton(np.clip(q, lower, upper), p_WT, R_WT)
            if solution is not None:
                return solution
        return None

    def _newton(self, q: np.ndarray, p_WT: np.ndarray, R_WT: RotationMatrix) -> np.ndarray | None:
        plant, context = self.plant, self._context()
        frame_T, frame_W = plant.GetFrameByName(self.tool_frame), plant.world_frame()
        damping = 1e-4
        for _ in range(100):
            plant.SetPositions(context, q)
            X = frame_T.CalcPoseInWorld(context)
            angle_axis = (R_WT @ X.rotation().inverse()).ToAngleAxis()
            error = np.concatenate([angle_axis.angle() * angle_axis.axis(), p_WT - X.translation()])
            if np.max(np.abs(error)) < _IK_TOLERANCE:
                return q
            J = plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, frame_T, np.zeros(3), frame_W, frame_W
            )
            step = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), error)
            norm = np.linalg.norm(step)
            if norm > 0.5:
                step *= 0.5 / norm
            q_next = np.clip(q + step, self.position_lower, self.position_upper)
            if np.max(np.abs(q_next - q)) < 1e-14:
                return None  # stalled (at a limit, or at a singularity)
            q = q_next
        return None

    def _context(self) -> Context:
        return _plant_context(self)


@functools.cache
def _plant_context(arm: Arm) -> Context:
    return arm.plant.CreateDefaultContext()


def link_poses(arm: Arm, joint_positions: np.ndarray) -> tuple[tuple[str, ...], np.ndarray]:
    """The pose in W of every link of ``arm`` at each of ``joint_positions``, by forward
    kinematics of the arm's own plant (base welded at W, as in the diagram).

    Args:
        arm: the arm.
        joint_positions: (T, n) joint positions in the arm's position order (rad).

    Returns:
        The L link (body) names, and (T, L, 7) their poses: position (m) then the quaternion
        ``w, x, y, z`` of ``R_WL``.
    """
    plant = arm.plant
    q = np.asarray(joint_positions, dtype=float)
    if q.ndim != 2 or q.shape[1] != plant.num_positions():
        raise InputError(
            f"expected (T, {plant.num_positions()}), got {q.shape}", field="joint_positions"
        )
    bodies = [plant.get_body(BodyIndex(b)) for b in range(1, plant.num_bodies())]  # 0: world
    context = plant.CreateDefaultContext()
    poses = np.empty((len(q), len(bodies), 7))
    for k, q_k in enumerate(q):
        plant.SetPositions(context, q_k)
        for j, body in enumerate(bodies):
            X_WL = plant.EvalBodyPoseInWorld(context, body)
            poses[k, j, :3] = X_WL.translation()
            poses[k, j, 3:] = X_WL.rotation().ToQuaternion().wxyz()
    return tuple(b.name() for b in bodies), poses


def _position_joints(plant: MultibodyPlant) -> list:
    """The plant's joints with positions, in position order."""
    joints = [plant.get_joint(j) for j in plant.GetJointIndices()]
    joints = [j for j in joints if j.num_positions() > 0]
    return sorted(joints, key=lambda j: j.position_start())


def load_arm(
    model: str = "",
    *,
    packages: Mapping[str, str] | None = None,
    base_frame: str = "",
    tool_frame: str = "",
    home_positions: Sequence[float] = (),
) -> Arm:
    """Loads and checks an arm (cached per argument values).

    Args:
        model: a URDF, SDF or MJCF file path (absolute, or relative to the working directory) or a
            ``package://`` URL; empty = the shipped UR5 (:data:`UR5_URL`).
        packages: package name → folder for ``package://`` URLs in ``model`` and the files it
            uses (``maples_drake_models`` is always known).
        base_frame: the frame welded to W's origin; empty = the model's root link.
        tool_frame: the tool frame; empty = the model's only leaf link (the end of the chain).
        home_positions: one angle per joint (rad), in position order; empty is allowed for the
            shipped UR5 only (:data:`UR5_HOME_POSITIONS`).

    Raises:
        InputError: naming the scenario field (``robot.model``, ``robot.packages``,
            ``robot.base_frame``, ``robot.tool_frame``, ``robot.home_positions``): a file that
            is missing or does not parse, an unknown package or frame, a model that is not one
            fixed-base chain of ≥ 6 one-degree-of-freedom joints, a wrong number of home
            positions or one outside the joint limits.
    """
    key = (
        model or UR5_URL,
        tuple(sorted((packages or {}).items())),
        base_frame,
        tool_frame,
        tuple(float(v) for v in home_positions),
    )
    return _load_arm(*key)


@functools.cache
def _load_arm(
    model: str,
    packages: tuple[tuple[str, str], ...],
    base_frame: str,
    tool_frame: str,
    home_positions: tuple[float, ...],
) -> Arm:
    for name, folder in packages:
        if not Path(folder).is_dir():
            raise InputError(
                f"package folder {folder} does not exist", field=f"robot.packages.{name}"
            )
    is_url = "://" in model
    if not is_url and not Path(model).is_file():
        raise InputError(f"no model file {model}", field="robot.model")
    plant = MultibodyPlant(time_step=0.0)
    parser = make_parser(plant, dict(packages))
    try:
        instances = parser.AddModels(url=model) if is_url else parser.AddModels(file_name=model)
    except Exception as error:  # Drake reports parse errors as RuntimeError (or ValueError)
        message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise InputError(f"cannot load {model}: {message}", field="robot.model") from None
    if len(instances) != 1:
        raise InputError(
            f"{model} holds {len(instances)} models; the arm must be the only one",
            field="robot.model",
        )
    (instance,) = instances
    base_frame = base_frame or _root_link(plant, instance, model)
    tool_frame = tool_frame or _leaf_link(plant, instance, model)
    for field_name, frame in (("robot.base_frame", base_frame), ("robot.tool_frame", tool_frame)):
        if not plant.HasFrameNamed(frame, instance):
            names = sorted({plant.get_frame(i).name() for i in plant.GetFrameIndices(instance)})
            raise InputError(
                f"no frame {frame!r} in {model} (frames: {', '.join(names)})", field=field_name
            )
    try:
        plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(base_frame, instance))
    except RuntimeError as error:
        message = str(error).splitlines()[0]
        raise InputError(
            f"cannot weld {base_frame!r} to the world: {message}", field="robot.base_frame"
        ) from None
    add_missing_actuators(plant, instance)
    plant.Finalize()
    joints = _position_joints(plant)
    n = plant.num_positions()
    if plant.num_velocities() != n or any(j.num_positions() != 1 for j in joints):
        free = [plant.get_body(b).name() for b in plant.GetFloatingBaseBodies()]
        detail = (
            f"bodies {free} are not connected to {base_frame!r}"
            if free
            else "a joint has several degrees of freedom"
        )
        raise InputError(
            f"the arm must be one chain of revolute or prismatic joints from {base_frame!r}: {detail}",
            field="robot.model",
        )
    if n < 6:
        raise InputError(
            f"{model} has {n} joints; holding the tool's orientation while moving it needs at least 6",
            field="robot.model",
        )
    names = tuple(j.name() for j in joints)
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    is_ur5 = model == UR5_URL and not packages
    if not home_positions and is_ur5:
        home = UR5_HOME_POSITIONS.copy()
    else:
        home = np.array(home_positions, dtype=float)
        if home.shape != (n,):
            raise InputError(
                f"needs {n} joint angles (rad), one per joint ({', '.join(names)}), got {len(home)}",
                field="robot.home_positions",
            )
        outside = [i for i in range(n) if not lower[i] <= home[i] <= upper[i]]
        if outside:
            i = outside[0]
            raise InputError(
                f"{names[i]} = {home[i]} is outside its limits [{lower[i]}, {upper[i]}]",
                field="robot.home_positions",
            )
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, home)
    X_WT = plant.GetFrameByName(tool_frame, instance).CalcPoseInWorld(context)
    p_WT, R_WT = X_WT.translation().copy(), X_WT.rotation()
    if is_ur5 and np.array_equal(home, UR5_HOME_POSITIONS) and tool_frame == TOOL_FRAME:
        # The documented home is the exact IK solution of (R_WT_DOWN, p_WT_HOME), which the forward
        # kinematics reproduces to ~1e-16 (tests/test_robot_model.py): use the pose it was solved for.
        p_WT, R_WT = p_WT_HOME.copy(), R_WT_DOWN
    plant.SetDefaultPositions(home)
    return Arm(
        model=model,
        packages=packages,
        base_frame=base_frame,
        tool_frame=tool_frame,
        joint_names=names,
        home_positions=home,
        p_WT_home=p_WT,
        R_WT_home=R_WT,
        position_lower=lower,
        position_upper=upper,
        velocity_lower=plant.GetVelocityLowerLimits(),
        velocity_upper=plant.GetVelocityUpperLimits(),
        joint_inertias=np.diag(plant.CalcMassMatrix(context)).copy(),
        plant=plant,
    )


TCP_FRAME = "gripper_tcp"
"""The name of the frame that :func:`with_tool_point` adds on an arm's tool frame."""


def with_tool_point(arm: Arm, X_TC: RigidTransform) -> Arm:
    """The same arm with its tool point moved to ``C`` at ``X_TC`` in its tool frame T (a gripper's
    TCP; cached per arm and pose).

    The returned arm's kinematics plant has a frame :data:`TCP_FRAME` fixed to T at ``X_TC``, and
    its ``tool_frame``, ``p_WT_home`` and ``R_WT_home`` are that frame's: everything that moves or
    checks "the tool" (the velocity stage, inverse kinematics, the operator's start) then works on
    the TCP. Joint limits, home positions and joint inertias are the arm's (the inertias without
    the tool's mass, which the servos' gravity compensation carries in the simulation).
    """
    return _with_tool_point(arm, tuple(X_TC.GetAsMatrix34().ravel()))


@functools.cache
def _with_tool_point(arm: Arm, X_TC_34: tuple[float, ...]) -> Arm:
    from pydrake.multibody.tree import FixedOffsetFrame

    X_TC = RigidTransform(np.array(X_TC_34).reshape(3, 4))
    plant = MultibodyPlant(time_step=0.0)
    parser = make_parser(plant, dict(arm.packages))
    is_url = "://" in arm.model
    (instance,) = (
        parser.AddModels(url=arm.model) if is_url else parser.AddModels(file_name=arm.model)
    )
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(arm.base_frame, instance))
    add_missing_actuators(plant, instance)
    frame_T = plant.GetFrameByName(arm.tool_frame, instance)
    plant.AddFrame(FixedOffsetFrame(TCP_FRAME, frame_T, X_TC, instance))
    plant.Finalize()
    plant.SetDefaultPositions(arm.home_positions)
    context = plant.CreateDefaultContext()
    X_WC = plant.GetFrameByName(TCP_FRAME, instance).CalcPoseInWorld(context)
    return dataclasses.replace(
        arm,
        tool_frame=TCP_FRAME,
        p_WT_home=X_WC.translation().copy(),
        R_WT_home=X_WC.rotation(),
        plant=plant,
    )


def _links(plant: MultibodyPlant, instance: ModelInstanceIndex) -> tuple[list[str], set, set]:
    """The instance's body names, and the names of the bodies that are a joint's parent / child."""
    bodies = [plant.get_body(b).name() for b in plant.GetBodyIndices(instance)]
    joints = [plant.get_joint(j) for j in plant.GetJointIndices(instance)]
    return (
        bodies,
        {j.parent_body().name() for j in joints},
        {j.child_body().name() for j in joints},
    )


def _root_link(plant: MultibodyPlant, instance: ModelInstanceIndex, model: str) -> str:
    bodies, _, children = _links(plant, instance)
    roots = [b for b in bodies if b not in children]
    if len(roots) != 1:
        raise InputError(
            f"{model} has {len(roots)} root links ({', '.join(roots)}); name the base",
            field="robot.base_frame",
        )
    return roots[0]


def _leaf_link(plant: MultibodyPlant, instance: ModelInstanceIndex, model: str) -> str:
    bodies, parents, _ = _links(plant, instance)
    leaves = [b for b in bodies if b not in parents]
    if len(leaves) != 1:
        raise InputError(
            f"{model} has {len(leaves)} end links ({', '.join(leaves)}); name the tool frame",
            field="robot.tool_frame",
        )
    return leaves[0]


def add_missing_actuators(plant: MultibodyPlant, instance: ModelInstanceIndex) -> None:
    """Adds an actuator (no effort limit) to each joint of ``instance`` with a degree of freedom
    that has none in the model file (e.g. a URDF without ``<transmission>`` elements)."""
    from pydrake.multibody.tree import JointActuatorIndex

    actuators = [
        plant.get_joint_actuator(JointActuatorIndex(a)) for a in range(plant.num_actuators())
    ]
    actuated = {int(a.joint().index()) for a in actuators}  # (by index: unfinalized plant)
    for index in plant.GetJointIndices(instance):
        joint = plant.get_joint(index)
        if joint.num_velocities() == 1 and int(index) not in actuated:
            plant.AddJointActuator(f"{joint.name()}_actuator", joint)


def add_arm(plant: MultibodyPlant, arm: Arm, *, parser: Parser | None = None) -> ModelInstanceIndex:
    """Adds ``arm`` to an unfinalized ``plant``: parses its model, welds its base frame to W's
    origin, gives every joint an actuator and sets the default positions to its home.

    Returns:
        The arm's model instance.
    """
    parser = parser or make_parser(plant, dict(arm.packages))
    parser.SetAutoRenaming(True)
    is_url = "://" in arm.model
    (instance,) = (
        parser.AddModels(url=arm.model) if is_url else parser.AddModels(file_name=arm.model)
    )
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName(arm.base_frame, instance))
    add_missing_actuators(plant, instance)
    for name, angle in zip(arm.joint_names, arm.home_positions, strict=True):
        plant.GetJointByName(name, instance).set_default_positions([angle])
    return instance
