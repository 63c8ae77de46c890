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
"""

from __future__ import annotations

import functools
import os
import sysconfig
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex
from pydrake.systems.framework import Context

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
    candidates.append(Path(__file__).resolve().parent.parent / "models")
    for scheme in (sysconfig.get_default_scheme(), f"{os.name}_user"):  # pip install [--user]
        candidates.append(Path(sysconfig.get_path("data", scheme)) / "share" / PACKAGE_NAME)
    for folder in candidates:
        if (folder / "package.xml").is_file():
            return folder
    tried = ", ".join(str(c) for c in candidates)
    raise FileNotFoundError(f"package '{PACKAGE_NAME}' not found (tried {tried})")


def make_package_map() -> PackageMap:
    """A :class:`PackageMap` that knows only ``maples_drake_models`` (no network packages)."""
    package_map = PackageMap.MakeEmpty()
    package_map.Add(PACKAGE_NAME, str(models_directory()))
    return package_map


def make_parser(plant: MultibodyPlant) -> Parser:
    """A :class:`Parser` for ``plant`` that resolves ``package://maples_drake_models/...``."""
    parser = Parser(plant)
    parser.package_map().AddMap(make_package_map())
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
    return {name: plant.GetFrameByName(name).CalcPoseInWorld(context) for name in names}


def pick_goals() -> np.ndarray:
    """(4, 3) the centres of the four blocks' top faces in W (m): the goals of the pick task.

    Read from the frames ``block_i_top`` of the scene file, in the order i = 1..4.
    """
    poses = _scene_frame_poses()
    return np.array([poses[f"block_{i}_top"].translation() for i in range(1, NUM_BLOCKS + 1)])


def drop_box_position() -> np.ndarray:
    """(3,) the centre of the drop box's opening in W (m)."""
    return _scene_frame_poses()["drop_box_opening"].translation().copy()


def table_plane() -> tuple[np.ndarray, float]:
    """The table's top surface as ``(n, d)``: unit normal n (3,) and offset d (m).

    Points above the table satisfy ``nᵀx ≥ d``, i.e. the spec's plane constraint ``d − nᵀx ≤ 0``.
    """
    X_WS = _scene_frame_poses()["table_top"]
    n = X_WS.rotation().col(2).copy()
    return n, float(n @ X_WS.translation())
