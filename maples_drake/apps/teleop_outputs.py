"""What ``teleop --mcap`` and ``teleop --foxglove`` add to the live loop.

A live session has no end known in advance, so its log is drained from the diagram's log sink
after each chunk of simulated time (:meth:`TeleopOutputs.after_chunk`) instead of being read once
at the end:

- ``--foxglove``: each chunk's steps go out at once as the messages of ``episode.mcap``
  (:func:`maples_drake.model.episode_mcap.episode_messages`: the same topics and schemas) on
  foxglove-sdk's WebSocket server (:class:`FoxgloveStream`), bound to 127.0.0.1 beside Meshcat.
  The messages are stamped with wall-clock time (the session's start plus the simulated time), as
  a live connection in Foxglove expects; the scene (goals, obstacles) is sent again with every
  chunk, so a client that connects late sees it.
- ``--mcap FILE``: the chunks are kept and, at the end (:meth:`TeleopOutputs.finish`), joined into
  the session's :class:`~maples_drake.assembly.diagram.SimulationResult` (built by
  :func:`~maples_drake.assembly.diagram.simulation_result`, exactly as ``simulate`` builds its
  own) and written as ``episode.mcap`` (:func:`~maples_drake.assembly.recording.write_result_mcap`),
  stamped with the simulated time from 0.

foxglove-sdk is an optional dependency (the ``foxglove`` extra); only ``--foxglove`` imports it.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.framework import Context

from maples_drake.assembly.diagram import MaplesDiagram, SimulationResult, simulation_result
from maples_drake.assembly.recording import mcap_scene, write_result_mcap
from maples_drake.base.errors import InputError
from maples_drake.model.episode_mcap import CHANNELS, SCHEMAS, episode_messages

FOXGLOVE_HOST = "127.0.0.1"
"""The live stream listens on loopback only: Foxglove on this machine connects to it."""
FOXGLOVE_PORT = 8765
"""The default port of ``teleop --foxglove`` (Foxglove's own default)."""


class FoxgloveStream:
    """foxglove-sdk's WebSocket server on ``127.0.0.1:port`` (0: a free port, see :attr:`port`)
    with one JSON channel per topic of ``episode.mcap``, advertised when its first message is
    sent.

    Raises:
        InputError: foxglove-sdk is not installed (``--foxglove``), or the port cannot be bound
            (``--foxglove-port``).
    """

    def __init__(self, *, port: int = FOXGLOVE_PORT) -> None:
        if not 0 <= port <= 65535:
            raise InputError(f"must be 0 … 65535, got {port}", field="--foxglove-port")
        try:
            import foxglove
        except ImportError:
            raise InputError(
                "needs foxglove-sdk: pip install 'maples-drake[foxglove]'", field="--foxglove"
            ) from None
        self._foxglove = foxglove
        self._context = foxglove.Context()  # its own, so that nothing else logs to its clients
        try:
            self._server = foxglove.start_server(
                name="maples-drake", host=FOXGLOVE_HOST, port=port, context=self._context
            )
        except RuntimeError as error:
            raise InputError(
                f"cannot serve on {FOXGLOVE_HOST}:{port}: {error}", field="--foxglove-port"
            ) from None
        self._channels: dict[str, Any] = {}

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return self._server.port

    @property
    def url(self) -> str:
        """The address to open in Foxglove (Open connection → Foxglove WebSocket)."""
        return f"ws://{FOXGLOVE_HOST}:{self.port}"

    def publish(self, messages: Iterable[tuple[str, int, dict[str, Any]]]) -> None:
        """Sends ``(topic, log time ns, message)`` triples to every subscribed client."""
        for topic, ns, message in messages:
            channel = self._channels.get(topic)
            if channel is None:
                name = CHANNELS[topic]
                schema = self._foxglove.Schema(
                    name=name, encoding="jsonschema", data=json.dumps(SCHEMAS[name]).encode()
                )
                channel = self._foxglove.Channel(
                    topic, schema=schema, message_encoding="json", context=self._context
                )
                self._channels[topic] = channel
            channel.log(message, log_time=ns)

    def close(self) -> None:
        """Stops the server (its clients are disconnected)."""
        self._server.stop()


class TeleopOutputs:
    """The live loop's ``--mcap`` and ``--foxglove`` outputs (module docstring); does nothing
    when given neither.

    Args:
        maples: the live diagram.
        mcap: write the session's ``episode.mcap`` here at the end (its folder must exist).
        foxglove_port: serve the live stream on this port (0: a free one), or None: no stream.
    """

    def __init__(
        self,
        maples: MaplesDiagram,
        *,
        mcap: str | Path | None = None,
        foxglove_port: int | None = None,
    ) -> None:
        self._maples = maples
        self.mcap = None if mcap is None else Path(mcap)
        if self.mcap is not None and not self.mcap.parent.is_dir():
            raise InputError(f"folder {str(self.mcap.parent)!r} does not exist", field="--mcap")
        self.stream = None if foxglove_port is None else FoxgloveStream(port=foxglove_port)
        self._chunks: list[tuple[dict[str, np.ndarray], np.ndarray]] = []
        self._start_ns = time.time_ns()
        self._wall = time.perf_counter()

    @property
    def active(self) -> bool:
        return self.mcap is not None or self.stream is not None

    def after_chunk(self, context: Context) -> None:
        """Drains the steps logged since the last call from ``context`` (the diagram's root
        context): streams them, and keeps them for the MCAP."""
        if not self.active:
            return
        logs = self._maples.logs
        t = np.array(logs.times(context))
        if len(t) == 0:
            return
        data = logs.data(context)
        logs.clear(context)
        if self.mcap is not None:
            self._chunks.append((data, t))
        if self.stream is not None:
            chunk = self._result(data, t, context)
            self.stream.publish(
                episode_messages(
                    chunk.log,
                    safety_counts=chunk.safety_counts,
                    safety_names=_count_names(),
                    start_ns=self._start_ns,
                    **mcap_scene(self._maples.scenario, chunk.log),
                )
            )

    def finish(self, context: Context) -> Path | None:
        """Drains the last steps and writes ``episode.mcap`` (with ``mcap``); returns its path."""
        self.after_chunk(context)
        if self.mcap is None:
            return None
        if not self._chunks:
            raise InputError("the session logged no control step", field="--mcap")
        names = self._chunks[0][0].keys()
        data = {name: np.concatenate([d[name] for d, _ in self._chunks]) for name in names}
        t = np.concatenate([times for _, times in self._chunks])
        result = self._result(data, t, context)
        return write_result_mcap(result, self._maples.scenario, self.mcap)

    def close(self) -> None:
        """Stops the live stream's server, if any."""
        if self.stream is not None:
            self.stream.close()

    def _result(self, data, t, context: Context) -> SimulationResult:
        return simulation_result(
            self._maples,
            data,
            t,
            wall_time_s=time.perf_counter() - self._wall,
            simulated_time_s=context.get_time(),
        )

    def announce(self) -> None:
        """Prints where the stream is served."""
        if self.stream is not None:
            print(
                f"Foxglove: {self.stream.url} (Open connection → Foxglove WebSocket)",
                file=sys.stderr,
            )


def _count_names() -> tuple[str, ...]:
    from maples_drake.systems.safety import COUNT_NAMES

    return COUNT_NAMES
