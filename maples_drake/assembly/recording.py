"""Recordings of an episode: Meshcat's self-contained HTML replays, and ``episode.mcap``.

:func:`new_meshcat`, :func:`simulate_recording` and :func:`write_replay` are the one way a replay
is made: ``simulate --html`` (:mod:`maples_drake.apps.runs`), ``teleop --html``
(:mod:`maples_drake.apps.teleop`) and ``evaluate --replay`` (re-running a chosen episode of the
evaluation, :mod:`maples_drake.evaluation.replays`) all use them. Diagram layer: it runs a built
diagram (:func:`maples_drake.assembly.diagram.simulate`) and knows nothing of the command line.

:func:`write_result_mcap` and :func:`write_log_mcap` write an episode as ``episode.mcap``
(:mod:`maples_drake.model.episode_mcap`) with what only the scenario knows: its ellipsoid
obstacles and its arm, whose links' poses come from the logged joint positions. ``simulate
--mcap``, ``teleop --mcap`` and ``evaluate --replay ... --mcap`` write theirs so, and
:func:`mcap_scene` gives the live Foxglove stream (``teleop --foxglove``) the same.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import MaplesDiagram, SimulationResult, simulate
from maples_drake.assembly.schema import Scenario
from maples_drake.base.files import atomic_write_text
from maples_drake.model.episode import EpisodeLog

if TYPE_CHECKING:
    from pydrake.geometry import Meshcat


def new_meshcat() -> Meshcat:
    """A new Meshcat. Its server starts here, so only runs that show or record a scene start one
    (pydrake is imported here too); it keeps running while a diagram that drew in it lives."""
    from pydrake.geometry import Meshcat

    return Meshcat()


def simulate_recording(maples: MaplesDiagram, meshcat: Meshcat) -> SimulationResult:
    """:func:`~maples_drake.assembly.diagram.simulate` with ``meshcat`` (the one ``maples`` was built with)
    recording the whole episode; the recording is published as the meshcat's animation."""
    meshcat.StartRecording()
    try:
        result = simulate(maples)
    finally:
        meshcat.StopRecording()
    meshcat.PublishRecording()
    return result


def write_replay(meshcat: Meshcat, path: str | Path) -> Path:
    """Writes ``meshcat``'s scene and animation as one self-contained HTML file (every script and
    model inside; it opens from disk with no server) atomically at ``path``; returns ``path``."""
    path = Path(path)
    atomic_write_text(path, meshcat.StaticHtml())
    return path


def mcap_scene(scenario: Scenario, log: EpisodeLog) -> dict[str, Any]:
    """The keyword arguments of :func:`maples_drake.model.episode_mcap.episode_messages` that
    come from the scenario: ``obstacles`` (its ellipsoids' centres and radii, m) and ``links``
    (the arm's link poses from ``log``'s joint positions, when it has them)."""
    from maples_drake.model.robot import link_poses

    ellipsoids = scenario.constraints.ellipsoids
    obstacles = (
        np.array([e.center for e in ellipsoids], dtype=float).reshape(-1, 3),
        np.array([e.radii for e in ellipsoids], dtype=float).reshape(-1, 3),
    )
    links = None
    if log.joint_positions is not None:
        links = link_poses(arguments.arm(scenario.robot), log.joint_positions)
    return {"obstacles": obstacles, "links": links}


def write_log_mcap(
    log: EpisodeLog,
    scenario: Scenario,
    path: str | Path,
    *,
    safety_counts: np.ndarray | None = None,
    safety_names: Sequence[str] = (),
) -> Path:
    """``episode.mcap`` of ``log`` (:mod:`maples_drake.model.episode_mcap`), an episode of
    ``scenario``, with the safety stage's counts (T, C) named ``safety_names`` when given; written
    atomically at ``path``, returned."""
    from maples_drake.model.episode_mcap import write_episode_mcap

    return write_episode_mcap(
        log,
        path,
        safety_counts=safety_counts,
        safety_names=safety_names,
        **mcap_scene(scenario, log),
    )


def write_result_mcap(result: SimulationResult, scenario: Scenario, path: str | Path) -> Path:
    """``episode.mcap`` of a simulated episode: :func:`write_log_mcap` of its log and its safety
    stage's counts."""
    from maples_drake.systems.safety import COUNT_NAMES

    return write_log_mcap(
        result.log,
        scenario,
        path,
        safety_counts=result.safety_counts,
        safety_names=COUNT_NAMES,
    )
