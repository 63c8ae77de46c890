"""``maples-drake evaluate --replay SELECTOR``: Meshcat replays of chosen episodes.

A selector names episodes the way the evaluation names them elsewhere (the runner's error
messages, ``metrics.json``'s list of violating episodes): ``EXPERIMENT/CONTROLLER/INDEX``, where
INDEX is the operator index within the experiment (the same operator for every controller, as in
``episodes.json``'s ``operator_index``). ``:`` may separate the parts instead of ``/``; any part
may be ``*`` (every one); trailing parts may be left out (a missing controller is ``*``, a missing
index is 0):

- ``noise/mpc/3``: the AL-iLQR MPC on operator 3 of the noise experiment;
- ``noise/mpc``: its operator 0; ``noise``: operator 0 with every controller;
- ``*/policy``: the first episode of every experiment with the MAPLES policy;
- ``packed/*/*``: every episode of the packed-goals experiment;
- ``packed/examples.goal_belief:make/0``: a plug-in controller, named whole (its ``:`` is not a
  separator); its file name uses :func:`maples_drake.assembly.controller_registry.slug`.

:func:`select` resolves the selectors against the planned episodes before any episode runs, so a
bad one (malformed, an unknown experiment or controller, a controller that cannot run here, an
index out of range) is an :class:`~maples_drake.base.errors.InputError` and nothing is written. With a
``*`` experiment, experiments without the index are skipped. After the sweep, :func:`record` runs
each chosen episode again in this process with a Meshcat recording it (the episodes are
deterministic, and the visualisers only publish, so it is the same episode: its final tool
position is compared with the sweep's) and writes ``OUT/replays/<experiment>_<controller>_<index>
.html`` atomically, by :func:`maples_drake.assembly.recording.simulate_recording` and
:func:`maples_drake.assembly.recording.write_replay`, the code ``simulate --html`` uses. Only then is a Meshcat
server started. With ``--mcap`` each replayed episode is also written beside its page as
``<experiment>_<controller>_<index>.mcap`` (:func:`maples_drake.assembly.recording.write_log_mcap`,
what ``simulate --mcap`` writes as ``episode.mcap``).
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from maples_drake.assembly import controller_registry
from maples_drake.base.errors import InputError
from maples_drake.evaluation.experiments import (
    EpisodeResult,
    EpisodeSpec,
    run_episode,
)

REPLAY_FOLDER = "replays"
"""Where the replays go, relative to the evaluation's output directory."""
EXAMPLE = "noise/mpc/0"


@dataclass(frozen=True)
class Selector:
    """One parsed ``--replay`` argument; ``None`` parts are ``*`` (any)."""

    text: str
    experiment: str | None
    controller: str | None
    index: int | None


def parse_selector(text: str, controllers: Sequence[str] = ()) -> Selector:
    """Parses ``EXPERIMENT[/CONTROLLER[/INDEX]]`` (module docstring) without checking the names.

    ``controllers`` are names to keep whole although they contain ``:`` or ``/`` (plug-ins
    ``MODULE:CALLABLE``).

    Raises:
        InputError: not of that form, or INDEX neither a whole number nor ``*``.
    """
    kept, protected = text.strip(), {}
    plugins = sorted((c for c in controllers if re.search(r"[/:]", c)), key=len, reverse=True)
    for k, name in enumerate(plugins):
        if name in kept:
            token = f"\x00{k}\x00"
            kept = kept.replace(name, token)
            protected[token] = name
    parts = [protected.get(part, part) for part in re.split(r"[/:]", kept)]
    if not 1 <= len(parts) <= 3 or any(not part.strip() for part in parts):
        raise _error(text, f"expected EXPERIMENT/CONTROLLER/INDEX, e.g. {EXAMPLE}")
    parts = [part.strip() for part in parts] + ["*", "0"][len(parts) - 1 :]
    experiment, controller, index = parts
    if index != "*" and not re.fullmatch(r"[+-]?\d+", index):
        raise _error(text, f"operator index {index!r} is not a whole number or *")
    return Selector(
        text=text,
        experiment=None if experiment == "*" else experiment,
        controller=None if controller == "*" else controller,
        index=None if index == "*" else int(index),
    )


def select(
    selectors: Sequence[str],
    planned: Mapping[str, Sequence[EpisodeSpec]],
    *,
    controllers: Sequence[str],
    unavailable: Mapping[str, str] | None = None,
    quick: bool = False,
) -> list[EpisodeSpec]:
    """The planned episodes that ``selectors`` name, in the order given, each once.

    Args:
        selectors: ``--replay`` arguments (module docstring).
        planned: :func:`~maples_drake.evaluation.experiments.plan`'s episodes per experiment.
        controllers: the controllers that run.
        unavailable: controllers that cannot run, with the reason (for the message).
        quick: the plan is ``--quick``'s (for the message about the index range).

    Raises:
        InputError: a selector is malformed, names an unknown experiment or controller, one that
            cannot run, or an operator index the experiment does not have; one line naming it.
    """
    unavailable = unavailable or {}
    experiments = [name for name, specs in planned.items() if specs]
    chosen: dict[tuple[str, str, int], EpisodeSpec] = {}
    for text in selectors:
        selector = parse_selector(text, controllers)
        if selector.experiment is not None and selector.experiment not in experiments:
            raise _error(
                text,
                f"unknown experiment {selector.experiment!r} (choose from "
                f"{', '.join(experiments)})",
            )
        if selector.controller is not None and selector.controller not in controllers:
            if selector.controller in unavailable:
                reason = unavailable[selector.controller]
                raise _error(text, f"controller {selector.controller!r} is not evaluated: {reason}")
            raise _error(
                text,
                f"unknown controller {selector.controller!r} (choose from {', '.join(controllers)})",
            )
        found = 0
        for experiment in [selector.experiment] if selector.experiment else experiments:
            specs = planned[experiment]
            count = 1 + max(spec.operator_index for spec in specs)
            if selector.index is not None and not 0 <= selector.index < count:
                if selector.experiment is None:
                    continue  # "*": only the experiments that have this operator
                raise _error(
                    text,
                    f"operator index {selector.index} out of range: {experiment} has operators "
                    f"0–{count - 1}{' with --quick' if quick else ''}",
                )
            for spec in specs:
                if selector.controller not in (None, spec.controller):
                    continue
                if selector.index not in (None, spec.operator_index):
                    continue
                chosen.setdefault(spec.key, spec)
                found += 1
        if found == 0:
            raise _error(text, "names no episode of this evaluation")
    return list(chosen.values())


def episode_name(spec: EpisodeSpec) -> str:
    """``EXPERIMENT/CONTROLLER/INDEX``: how the evaluation names an episode."""
    return f"{spec.experiment}/{spec.controller}/{spec.operator_index}"


def replay_path(spec: EpisodeSpec) -> str:
    """The replay file of ``spec`` relative to the output directory."""
    controller = controller_registry.slug(spec.controller)
    return f"{REPLAY_FOLDER}/{spec.experiment}_{controller}_{spec.operator_index}.html"


def mcap_path(spec: EpisodeSpec) -> str:
    """The ``episode.mcap`` of ``spec``'s replay, beside its page, relative to the output
    directory."""
    return replay_path(spec).removesuffix(".html") + ".mcap"


def record(
    chosen: Sequence[EpisodeSpec],
    sweep: Sequence[EpisodeResult],
    out: str | Path,
    *,
    progress: bool = True,
    mcap: bool = False,
) -> list[dict[str, Any]]:
    """Runs each chosen episode again with Meshcat recording and writes its replay into ``out``.

    Args:
        chosen: episodes from :func:`select`.
        sweep: the evaluation's results (each chosen episode among them).
        out: the evaluation's output directory; the replays go to ``out/replays/``.
        progress: show a progress bar over the replays.
        mcap: also write each episode's MCAP beside its replay (:func:`mcap_path`).

    Returns:
        Per replay: ``episode`` (``EXPERIMENT/CONTROLLER/INDEX``), ``experiment``, ``controller``,
        ``operator_index``, ``file`` (relative to ``out``), the replay's and the sweep's
        ``final_robot_position_m`` and their distance ``deviation_from_sweep_m``; with
        ``mcap``, ``mcap`` (its file, relative to ``out``).
    """
    from maples_drake.assembly.recording import new_meshcat, write_log_mcap, write_replay
    from maples_drake.systems.safety import COUNT_NAMES

    out = Path(out)
    by_key = {result.spec.key: result for result in sweep}
    entries = []
    if not chosen:
        return entries
    (out / REPLAY_FOLDER).mkdir(parents=True, exist_ok=True)
    # One Meshcat for all: Drake keeps a Meshcat (its server, port and recording) alive as long as
    # a diagram that drew in it, so one per replay would pile up. Cleared between episodes, it
    # writes the same replay as a fresh one (up to the objects' random UUIDs).
    meshcat = new_meshcat()
    for spec in tqdm(chosen, desc="replays", unit="ep", disable=not progress):
        meshcat.Delete()
        meshcat.DeleteRecording()
        replayed = run_episode(spec, meshcat=meshcat, keep_safety_counts=mcap)
        write_replay(meshcat, out / replay_path(spec))
        if mcap:
            write_log_mcap(
                replayed.log,
                spec.scenario,
                out / mcap_path(spec),
                safety_counts=replayed.safety_counts,
                safety_names=COUNT_NAMES,
            )
        final = replayed.log.robot[-1]
        swept = by_key[spec.key].log.robot[-1]
        entries.append(
            {
                "episode": episode_name(spec),
                "experiment": spec.experiment,
                "controller": spec.controller,
                "operator_index": spec.operator_index,
                "file": replay_path(spec),
                "final_robot_position_m": [float(v) for v in final],
                "sweep_final_robot_position_m": [float(v) for v in swept],
                "deviation_from_sweep_m": float(np.linalg.norm(final - swept)),
                **({"mcap": mcap_path(spec)} if mcap else {}),
            }
        )
    return entries


def _error(text: str, message: str) -> InputError:
    return InputError(f"--replay {text!r}: {message}", source="arguments")
