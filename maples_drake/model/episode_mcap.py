"""An episode as ``episode.mcap``, for Foxglove: one channel per signal, each with its schema.

Written with the ``mcap`` library's own writer, every message JSON-encoded, every schema a JSON
schema. The poses and the scene use Foxglove's well-known schema names, so that Foxglove's 3D
panel shows them in frame ``world`` (W) without configuration; the scalar signals have schemas of
their own (``maples.*``), which Foxglove's plot panel reads by field. Log and publish times are
the episode's simulated time (nanoseconds from 0). The channels (:data:`CHANNELS`):

==================  =========================  =================================================
topic               schema                     per control step
==================  =========================  =================================================
/operator/pose      foxglove.PoseInFrame       the measured operator position (and yaw)
/reference/pose     foxglove.PoseInFrame       the Kalman reference ``x_{d,0}`` (and ψ_{d,0})
/tool/pose          foxglove.PoseInFrame       the measured ``tool0`` position (and tool yaw)
/tf                 foxglove.FrameTransform    ``world`` → each link of the arm (else ``tool0``)
/command            maples.Command             the commanded velocity u (m/s; yaw rate rad/s)
/goal_weight        maples.GoalWeight          w_0 (1 follow the operator, 0 go to the goal)
/goals              foxglove.SceneUpdate       a cube per goal (once, or per step if they move)
/obstacles          foxglove.SceneUpdate       an ellipsoid per obstacle (once)
/safety             maples.SafetyInterventions the safety stage's counts so far, by kind
/gripper            maples.Gripper             grip command and finger width (with a gripper)
==================  =========================  =================================================

The orientation of a pose is the yaw about W z (identity without yaw mode); the pose positions are
the log's float64 values exactly (JSON numbers are written as Python's shortest round-trip repr).
Given the arm's link poses (:func:`maples_drake.model.robot.link_poses` of the logged joint
positions), ``/tf`` carries one transform ``world`` → link per link and step, with the link's full
orientation, so that Foxglove draws the arm's frames (and a URDF layer the arm); without them it
carries ``world`` → ``tool0`` at the measured tool position and yaw.
The file is written atomically: a failure leaves no partial file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from maples_drake.base.files import atomic_write
from maples_drake.model.episode import EpisodeLog

EPISODE_MCAP = "episode.mcap"
"""File name of the episode's MCAP inside its output directory."""

WORLD = "world"
"""The frame id of W in the file."""

_TIME = {
    "type": "object",
    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
}
_VECTOR = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUATERNION = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_POSE = {"type": "object", "properties": {"position": _VECTOR, "orientation": _QUATERNION}}
_COLOR = {"type": "object", "properties": {k: {"type": "number"} for k in "rgba"}}
_PRIMITIVE = {
    "type": "object",
    "properties": {"pose": _POSE, "size": _VECTOR, "color": _COLOR},
}


def _object(title: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "type": "object", "properties": properties}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.PoseInFrame": _object(
        "foxglove.PoseInFrame",
        {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    ),
    "foxglove.FrameTransform": _object(
        "foxglove.FrameTransform",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VECTOR,
            "rotation": _QUATERNION,
        },
    ),
    "foxglove.SceneUpdate": _object(
        "foxglove.SceneUpdate",
        {
            "deletions": {"type": "array", "items": {"type": "object"}},
            "entities": {
                "type": "array",
                "items": _object(
                    "foxglove.SceneEntity",
                    {
                        "timestamp": _TIME,
                        "frame_id": {"type": "string"},
                        "id": {"type": "string"},
                        "lifetime": _TIME,
                        "frame_locked": {"type": "boolean"},
                        "cubes": {"type": "array", "items": _PRIMITIVE},
                        "spheres": {"type": "array", "items": _PRIMITIVE},
                    },
                ),
            },
        },
    ),
    "maples.Command": _object(
        "maples.Command",
        {"timestamp": _TIME, "velocity": _VECTOR, "yaw_rate": {"type": "number"}},
    ),
    "maples.GoalWeight": _object(
        "maples.GoalWeight", {"timestamp": _TIME, "w": {"type": "number"}}
    ),
    "maples.SafetyInterventions": _object(
        "maples.SafetyInterventions",
        {
            "timestamp": _TIME,
            "counts": {"type": "object", "additionalProperties": {"type": "integer"}},
        },
    ),
    "maples.Gripper": _object(
        "maples.Gripper",
        {"timestamp": _TIME, "grip": {"type": "number"}, "width": {"type": "number"}},
    ),
}
"""The JSON schema of each schema name used."""

CHANNELS: dict[str, str] = {
    "/operator/pose": "foxglove.PoseInFrame",
    "/reference/pose": "foxglove.PoseInFrame",
    "/tool/pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/command": "maples.Command",
    "/goal_weight": "maples.GoalWeight",
    "/goals": "foxglove.SceneUpdate",
    "/obstacles": "foxglove.SceneUpdate",
    "/safety": "maples.SafetyInterventions",
    "/gripper": "maples.Gripper",
}
"""Each topic and its schema name."""

GOAL_CUBE_M = 0.04
"""Edge of the cube drawn at each goal (the pick scene's blocks), m."""


def _stamp(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _vec(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _yaw_quaternion(yaw: float) -> dict[str, float]:
    if not math.isfinite(yaw):  # no yaw input at this step
        yaw = 0.0
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def pose_in_frame(ns: int, position: Sequence[float], yaw: float = 0.0) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame`` message in ``world``: ``position`` (3,) m, ``yaw`` about W z."""
    return {
        "timestamp": _stamp(ns),
        "frame_id": WORLD,
        "pose": {"position": _vec(position), "orientation": _yaw_quaternion(yaw)},
    }


def frame_transform(ns: int, child: str, position: Sequence[float], yaw: float) -> dict[str, Any]:
    """A ``foxglove.FrameTransform`` of ``child`` in ``world``."""
    return {
        "timestamp": _stamp(ns),
        "parent_frame_id": WORLD,
        "child_frame_id": child,
        "translation": _vec(position),
        "rotation": _yaw_quaternion(yaw),
    }


def link_transform(ns: int, child: str, pose: Sequence[float]) -> dict[str, Any]:
    """A ``foxglove.FrameTransform`` of link ``child`` in ``world``: ``pose`` (7,) its position
    (m) then its quaternion ``w, x, y, z``."""
    w, x, y, z = (float(v) for v in pose[3:7])
    return {
        "timestamp": _stamp(ns),
        "parent_frame_id": WORLD,
        "child_frame_id": child,
        "translation": _vec(pose[:3]),
        "rotation": {"x": x, "y": y, "z": z, "w": w},
    }


def _entity(ns: int, name: str, kind: str, primitives: list[dict[str, Any]]) -> dict[str, Any]:
    return {
        "timestamp": _stamp(ns),
        "frame_id": WORLD,
        "id": name,
        "lifetime": _stamp(0),  # 0: until replaced
        "frame_locked": False,
        kind: primitives,
    }


def goals_scene(ns: int, goals: np.ndarray, valid: np.ndarray | None = None) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` with a cube at each goal (G, 3) that is valid (present)."""
    cubes = [
        {
            "pose": {"position": _vec(g), "orientation": _yaw_quaternion(0.0)},
            "size": _vec([GOAL_CUBE_M] * 3),
            "color": {"r": 0.2, "g": 0.7, "b": 0.3, "a": 0.8},
        }
        for j, g in enumerate(np.asarray(goals, dtype=float))
        if valid is None or valid[j]
    ]
    return {"deletions": [], "entities": [_entity(ns, "goals", "cubes", cubes)]}


def obstacles_scene(ns: int, centers: np.ndarray, radii: np.ndarray) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` with an ellipsoid (a scaled sphere) per obstacle (K, 3)."""
    spheres = [
        {
            "pose": {"position": _vec(c), "orientation": _yaw_quaternion(0.0)},
            "size": _vec(2.0 * np.asarray(r, dtype=float)),
            "color": {"r": 0.8, "g": 0.2, "b": 0.2, "a": 0.5},
        }
        for c, r in zip(np.asarray(centers, float), np.asarray(radii, float), strict=True)
    ]
    return {"deletions": [], "entities": [_entity(ns, "obstacles", "spheres", spheres)]}


def episode_messages(
    log: EpisodeLog,
    *,
    safety_counts: np.ndarray | None = None,
    safety_names: Sequence[str] = (),
    obstacles: tuple[np.ndarray, np.ndarray] | None = None,
    steps: range | None = None,
    links: tuple[Sequence[str], np.ndarray] | None = None,
    start_ns: int = 0,
):
    """The episode's messages in time order: ``(topic, log time ns, message dict)``.

    Args:
        log: the episode.
        safety_counts: (T, C) the safety stage's intervention counts so far, per step, or None.
        safety_names: the C names of those counts.
        obstacles: (centers (K, 3), radii (K, 3)) of the ellipsoid obstacles, m, or None.
        steps: only these steps (the live stream's newest); default all.
        links: (the L link names, (T, L, 7) their poses in W per step: position m, quaternion
            ``w, x, y, z``), as :func:`maples_drake.model.robot.link_poses` gives them, or None.
        start_ns: added to every time (the live stream: the wall-clock time of t = 0, ns since
            the Unix epoch); 0: the episode's own time.
    """
    yaw = log.has_yaw
    steps = range(log.num_steps) if steps is None else steps
    grip = getattr(log, "grip", None)  # a gripper's channels, when the log carries them
    width = getattr(log, "gripper_width", None)
    for k in steps:
        ns = start_ns + round(float(log.t[k]) * 1e9)
        op_yaw = float(log.operator_yaw[k]) if yaw else 0.0
        ref_yaw = float(log.reference_yaw[k]) if yaw else 0.0
        tool_yaw = float(log.robot_yaw[k]) if yaw else 0.0
        if k == steps[0] and steps[0] == 0:
            if obstacles is not None and len(obstacles[0]):
                yield "/obstacles", ns, obstacles_scene(ns, *obstacles)
            if not log.goals_move:
                yield "/goals", ns, goals_scene(ns, log.goals)
        if log.goals_move:
            valid = None if log.goal_valid is None else log.goal_valid[k]
            yield "/goals", ns, goals_scene(ns, log.goal_path[k], valid)
        yield "/operator/pose", ns, pose_in_frame(ns, log.operator[k], op_yaw)
        yield "/reference/pose", ns, pose_in_frame(ns, log.reference[k], ref_yaw)
        yield "/tool/pose", ns, pose_in_frame(ns, log.robot[k], tool_yaw)
        if links is None:
            yield "/tf", ns, frame_transform(ns, "tool0", log.robot[k], tool_yaw)
        else:
            for name, pose in zip(links[0], links[1][k], strict=True):
                yield "/tf", ns, link_transform(ns, name, pose)
        command = {"timestamp": _stamp(ns), "velocity": _vec(log.command[k])}
        if yaw:
            command["yaw_rate"] = float(log.yaw_rate_command[k])
        yield "/command", ns, command
        yield "/goal_weight", ns, {"timestamp": _stamp(ns), "w": float(log.weight[k])}
        if safety_counts is not None and len(safety_counts) > k:
            counts = dict(zip(safety_names, (int(c) for c in safety_counts[k]), strict=True))
            yield "/safety", ns, {"timestamp": _stamp(ns), "counts": counts}
        if grip is not None and width is not None:
            message = {"timestamp": _stamp(ns), "grip": float(grip[k]), "width": float(width[k])}
            yield "/gripper", ns, message


def write_episode_mcap(
    log: EpisodeLog,
    path: str | Path,
    *,
    safety_counts: np.ndarray | None = None,
    safety_names: Sequence[str] = (),
    obstacles: tuple[np.ndarray, np.ndarray] | None = None,
    links: tuple[Sequence[str], np.ndarray] | None = None,
) -> Path:
    """Write the episode as an MCAP file (module docstring) at ``path``, atomically; returns it.

    Args: as :func:`episode_messages`.
    """
    from mcap.writer import Writer

    messages = list(
        episode_messages(
            log,
            safety_counts=safety_counts,
            safety_names=safety_names,
            obstacles=obstacles,
            links=links,
        )
    )
    used = list(dict.fromkeys(topic for topic, _, _ in messages))

    def write(file: BinaryIO) -> None:
        writer = Writer(file)
        writer.start(profile="", library="maples-drake")
        schema_ids = {}
        channel_ids = {}
        for topic in used:
            name = CHANNELS[topic]
            if name not in schema_ids:
                schema_ids[name] = writer.register_schema(
                    name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode()
                )
            channel_ids[topic] = writer.register_channel(
                topic=topic, message_encoding="json", schema_id=schema_ids[name]
            )
        for sequence, (topic, ns, message) in enumerate(messages):
            writer.add_message(
                channel_id=channel_ids[topic],
                log_time=ns,
                publish_time=ns,
                sequence=sequence,
                data=json.dumps(message).encode(),
            )
        writer.finish()

    return atomic_write(path, write, binary=True)
