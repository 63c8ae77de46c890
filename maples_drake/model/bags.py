"""Operator recordings from ROS bags: ROS 1 ``.bag``, ROS 2 folders and their ``.db3`` / ``.mcap``.

A lab records its operator in ROS: the pose of a VR controller or a tracker on a topic. This module
reads one topic of such a bag with ``rosbags`` (its own readers and message decoders; the bag's
embedded message definitions, else the ROS 2 Humble ones) into an
:class:`~maples_drake.model.operators.OperatorTrajectory`, the same object the CSV reader makes.

The messages understood (:data:`MESSAGE_TYPES`):

- ``geometry_msgs/PoseStamped``: the pose, in the header's frame;
- ``nav_msgs/Odometry``: its ``pose.pose``, in the header's frame;
- ``geometry_msgs/TransformStamped``: the transform of ``child_frame_id`` in the header's frame;
- ``tf2_msgs/TFMessage``: of each message, the transform whose ``child_frame_id`` is the named
  child frame (a message without it is skipped), in that transform's header frame.

**Time.** A sample's time is its header stamp, counted from the first sample's stamp (so the
trajectory starts at t = 0; the subtraction is in integer nanoseconds, exact). Only when a stamp is
missing (zero) are the bag's receive times used instead, for every sample, with a
:class:`RecordingTimeWarning`. Times must then strictly increase, in the order recorded.

**Frame.** The positions and rotations are in the recording's frame F (the messages' ``frame_id``);
a fixed transform ``X_WF`` (:class:`FrameTransform`: a translation and a rotation) maps them to the
world frame W: ``p_W = R_WF p_F + t_WF``, ``R_W = R_WF R_F``. When a frame name is given, every
sample must be in that frame; otherwise every sample must be in one and the same frame. The
operator's yaw, when asked for, is the twist about W z of ``R_W``
(:func:`maples_drake.base.yaw.yaw_of_rotation`).

The samples then go through the CSV reader's checks (finite, metres not millimetres, strictly
increasing times, at least two samples). Every problem is an
:class:`~maples_drake.base.errors.InputError` naming the file and the topic.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.yaw import yaw_of_rotation
from maples_drake.model.operators import OperatorTrajectory, check_samples

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
ODOMETRY = "nav_msgs/msg/Odometry"

#: The message types a recording topic may carry (as ``rosbags`` names them, ROS 1 and ROS 2).
MESSAGE_TYPES = (POSE_STAMPED, TRANSFORM_STAMPED, TF_MESSAGE, ODOMETRY)

#: What a bag may be: a file with one of these suffixes or a ROS 2 bag folder.
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


class RecordingTimeWarning(UserWarning):
    """A recording without header stamps: its samples are timed by the bag's receive times."""


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` names a bag by its form: a ``.bag``, ``.db3`` or ``.mcap`` file, or a
    folder holding ``metadata.yaml`` (a ROS 2 bag). Says nothing about its contents."""
    path = Path(path)
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    return path.suffix.lower() in BAG_SUFFIXES


# ---------------------------------------------------------------------------------------------
# The recording frame
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FrameTransform:
    """``X_WF``: where the recording's frame F sits in the world frame W (a fixed transform).

    Attributes:
        translation: (3,) ``t_WF``, F's origin in W, metres.
        rotation: (3, 3) ``R_WF``, F's axes in W (orthonormal, determinant 1).
        frame_id: the name of F in the recording (``""``: whatever single frame it uses).
    """

    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    frame_id: str = ""

    def __post_init__(self) -> None:
        translation = np.array(self.translation, dtype=float)
        rotation = np.array(self.rotation, dtype=float)
        if translation.shape != (3,) or not np.all(np.isfinite(translation)):
            raise ValueError(
                f"FrameTransform: translation must be 3 finite numbers, got {translation}"
            )
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-9):
            raise ValueError("FrameTransform: rotation must be a (3, 3) rotation matrix")
        object.__setattr__(self, "translation", translation)
        object.__setattr__(self, "rotation", rotation)

    @classmethod
    def from_rpy(
        cls, translation: Sequence[float], rpy: Sequence[float], frame_id: str = ""
    ) -> FrameTransform:
        """From roll, pitch, yaw (rad) about the fixed x, y, z axes: ``R = R_z(y) R_y(p) R_x(r)``
        (the ROS and URDF convention)."""
        return cls(translation, rpy_matrix(rpy), frame_id)

    @classmethod
    def from_quaternion(
        cls, translation: Sequence[float], xyzw: Sequence[float], frame_id: str = ""
    ) -> FrameTransform:
        """From a quaternion in ROS order ``(x, y, z, w)`` (normalised here; not zero)."""
        return cls(translation, quaternion_matrix(np.asarray(xyzw, dtype=float)[None])[0], frame_id)

    def points(self, p_F: np.ndarray) -> np.ndarray:
        """(T, 3) positions in F -> (T, 3) in W: ``R_WF p + t_WF``."""
        return np.asarray(p_F, dtype=float) @ self.rotation.T + self.translation

    def rotations(self, R_F: np.ndarray) -> np.ndarray:
        """(T, 3, 3) orientations in F -> (T, 3, 3) in W: ``R_WF R``."""
        return np.einsum("ij,tjk->tik", self.rotation, R_F)


def rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """(3, 3) ``R_z(yaw) R_y(pitch) R_x(roll)`` of ``rpy`` = (roll, pitch, yaw) in radians."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quaternion_matrix(xyzw: np.ndarray) -> np.ndarray:
    """(T, 4) quaternions ``(x, y, z, w)`` (any norm but zero) -> (T, 3, 3) rotation matrices.

    Raises:
        ValueError: a quaternion of zero (or non-finite) norm.
    """
    q = np.asarray(xyzw, dtype=float).reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1)
    bad = ~(np.isfinite(norm) & (norm > 1e-9))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ValueError(f"sample {k}: the quaternion {q[k].tolist()} is not a rotation")
    x, y, z, w = (q / norm[:, None]).T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Sample:
    stamp_ns: int
    receive_ns: int
    frame_id: str
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]  # x, y, z, w


def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vector(v) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _quaternion(q) -> tuple[float, float, float, float]:
    return (float(q.x), float(q.y), float(q.z), float(q.w))


def _samples_of(message, msgtype: str, receive_ns: int, child_frame: str) -> list[_Sample]:
    """The samples of one decoded message (none for a TF message without ``child_frame``)."""
    if msgtype == POSE_STAMPED:
        pose = message.pose
    elif msgtype == ODOMETRY:
        pose = message.pose.pose
    elif msgtype == TRANSFORM_STAMPED:
        return [_transform_sample(message, receive_ns)]
    else:  # TF_MESSAGE
        return [
            _transform_sample(transform, receive_ns)
            for transform in message.transforms
            if transform.child_frame_id == child_frame
        ]
    return [
        _Sample(
            _stamp_ns(message.header),
            receive_ns,
            message.header.frame_id,
            _vector(pose.position),
            _quaternion(pose.orientation),
        )
    ]


def _transform_sample(transform, receive_ns: int) -> _Sample:
    return _Sample(
        _stamp_ns(transform.header),
        receive_ns,
        transform.header.frame_id,
        _vector(transform.transform.translation),
        _quaternion(transform.transform.rotation),
    )


def _listing(topics: dict) -> str:
    return ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items())) or "none"


def _short(msgtype: str | None) -> str:
    return (msgtype or "mixed types").replace("/msg/", "/")


def read_operator_bag(
    path: str | Path,
    topic: str,
    *,
    frame: FrameTransform | None = None,
    child_frame: str = "",
    yaw: bool = False,
) -> OperatorTrajectory:
    """Read the operator trajectory on ``topic`` of the bag at ``path`` (module docstring).

    Args:
        path: a ROS 1 ``.bag``, a ROS 2 bag folder, or a ROS 2 ``.db3`` / ``.mcap`` file.
        topic: the topic of the operator's pose, e.g. ``/vr/right_controller/pose``.
        frame: ``X_WF``, the recording frame in W (default: F is W, any one frame name).
        child_frame: the tracked frame's name; needed for a ``tf2_msgs/TFMessage`` topic (which
            carries many frames), checked against a ``TransformStamped``'s ``child_frame_id``
            when given.
        yaw: also take the operator's yaw (twist about W z of the rotation in W).

    Raises:
        InputError: naming the file and the topic: not a bag, an unknown topic or message type
            (listing the bag's topics and types), no samples, a frame with no transform to W,
            a rotation that is not one (with ``yaw``), or a failed check of the samples.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    frame = frame or FrameTransform()
    where = f"{path}, topic {topic}"
    if not path.exists():
        raise InputError("no such file or folder", source=path)
    expected = ", ".join(_short(t) for t in MESSAGE_TYPES)
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as error:  # rosbags, sqlite and mcap raise many kinds for a file not a bag
        raise InputError(
            "not a ROS bag (expected a ROS 1 .bag, a ROS 2 bag folder, or a ROS 2 .db3 or .mcap "
            f"file): {str(error).splitlines()[0] if str(error) else type(error).__name__}",
            source=path,
        ) from None
    try:
        topics = reader.topics
        if topic not in topics:
            raise InputError(
                f"the bag has no topic {topic!r}; its topics: {_listing(topics)}", source=path
            )
        msgtype = topics[topic].msgtype
        if msgtype not in MESSAGE_TYPES:
            raise InputError(
                f"message type {_short(msgtype)} is not an operator pose; expected one of "
                f"{expected} (the bag's topics: {_listing(topics)})",
                source=where,
            )
        if msgtype == TF_MESSAGE and not child_frame:
            raise InputError(
                "a tf2_msgs/TFMessage topic carries many frames: name the operator's child frame"
                " (--child-frame, or operator.child_frame in the scenario)",
                source=where,
            )
        connections = [c for c in reader.connections if c.topic == topic]
        samples: list[_Sample] = []
        children: set[str] = set()
        try:
            for connection, receive_ns, raw in reader.messages(connections=connections):
                message = reader.deserialize(raw, connection.msgtype)
                if msgtype == TF_MESSAGE:
                    children.update(t.child_frame_id for t in message.transforms)
                elif msgtype == TRANSFORM_STAMPED and child_frame:
                    if message.child_frame_id != child_frame:
                        raise InputError(
                            f"a transform of child frame {message.child_frame_id!r}, expected "
                            f"{child_frame!r}",
                            source=where,
                        )
                samples.extend(_samples_of(message, msgtype, int(receive_ns), child_frame))
        except InputError:
            raise
        except Exception as error:
            raise InputError(f"cannot decode the messages: {error}", source=where) from None
    finally:
        reader.close()
    if not samples:
        if msgtype == TF_MESSAGE and children:
            raise InputError(
                f"no transform of child frame {child_frame!r}; the topic's child frames: "
                f"{', '.join(sorted(children))}",
                source=where,
            )
        raise InputError(f"the topic has no messages (expected {_short(msgtype)})", source=where)
    return _trajectory(samples, frame, yaw=yaw, where=where)


def _trajectory(
    samples: list[_Sample], frame: FrameTransform, *, yaw: bool, where: str
) -> OperatorTrajectory:
    frames = sorted({s.frame_id for s in samples})
    if frame.frame_id:
        other = [f for f in frames if f != frame.frame_id]
        if other:
            raise InputError(
                f"frame {other[0]!r} has no transform to W: the recording frame mapped to W is "
                f"{frame.frame_id!r} (operator.frame.frame_id)",
                source=where,
            )
    elif len(frames) > 1:
        raise InputError(
            f"the samples are in {len(frames)} frames ({', '.join(map(repr, frames))}) and only "
            "one can be mapped to W: name it in operator.frame.frame_id",
            source=where,
        )
    stamps = np.array([s.stamp_ns for s in samples], dtype=np.int64)
    if np.any(stamps == 0):
        warnings.warn(
            f"{where}: {int(np.sum(stamps == 0))} of {len(stamps)} samples have no header stamp;"
            " timing every sample by the bag's receive time instead",
            RecordingTimeWarning,
            stacklevel=3,
        )
        stamps = np.array([s.receive_ns for s in samples], dtype=np.int64)
    t = (stamps - stamps[0]).astype(float) * 1e-9
    positions = frame.points(np.array([s.position for s in samples], dtype=float))
    headings = None
    if yaw:
        try:
            rotations = frame.rotations(quaternion_matrix([s.quaternion for s in samples]))
        except ValueError as error:
            raise InputError(str(error), source=where, field="orientation") from None
        headings = np.array([yaw_of_rotation(R) for R in rotations])
    check_samples(t, positions, yaw=headings, source=where)
    return OperatorTrajectory(t=t, positions=positions, yaw=headings)
