"""Meshcat recordings of an episode and their self-contained HTML replays.

:func:`new_meshcat`, :func:`simulate_recording` and :func:`write_replay` are the one way a replay
is made: ``simulate --html`` (:mod:`maples_drake.apps.runs`), ``teleop --html``
(:mod:`maples_drake.apps.teleop`) and ``evaluate --replay`` (re-running a chosen episode of the
evaluation, :mod:`maples_drake.evaluation.replays`) all use them. Diagram layer: it runs a built
diagram (:func:`maples_drake.assembly.diagram.simulate`) and knows nothing of the command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from maples_drake.assembly.diagram import MaplesDiagram, SimulationResult, simulate
from maples_drake.base.files import atomic_write_text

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
