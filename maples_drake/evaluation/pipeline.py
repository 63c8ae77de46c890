"""``maples-drake evaluate``: plan every experiment, run the episodes, write the report.

Which controllers run is decided when the command runs (:func:`available_controllers`): every
controller of :mod:`maples_drake.assembly.controller_registry` that can be built (the learned policy joins
as soon as ``models/policy/maples_policy.npz`` is shipped, with no change here), or the ones
``--controller`` names, plug-ins ``MODULE:CALLABLE`` included.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text
from maples_drake.evaluation import experiments, figures, markdown, numbers, replays
from maples_drake.evaluation.runner import run_episodes
from maples_drake.model.metrics import write_metrics_json


def default_workers() -> int:
    """The CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def evaluate(
    out: str | Path,
    *,
    quick: bool = False,
    workers: int | None = None,
    ray_address: str | None = None,
    seed: int = 0,
    progress: bool = True,
    replay: Sequence[str] = (),
    controllers: Sequence[str] | None = None,
    scenario: str | Path | None = None,
    only: Sequence[str] | None = None,
    replay_mcap: bool = False,
) -> tuple[dict[str, Any], Path]:
    """Runs the whole evaluation into ``out`` and returns ``metrics.json``'s content and ``out``.

    Writes ``metrics.json``, ``episodes.json`` (per-episode metrics and safety checks),
    ``report.md``, the figures and the replays of ``replay``, each atomically, after every
    episode has finished.

    Args:
        out: output directory (created).
        quick: few episodes per experiment (:data:`experiments.QUICK`) instead of
            :data:`experiments.FULL`.
        workers: worker processes (default: every CPU this process may use).
        ray_address: run the episodes on Ray instead (``"local"``, ``"auto"``, ``ray://…``).
        seed: the evaluation's one seed.
        progress: show a progress bar over episodes.
        replay: ``--replay`` selectors (:mod:`~maples_drake.evaluation.replays`): these episodes
            are run again here after the sweep with Meshcat recording, into ``out/replays/``.
            Checked before any episode runs.
        controllers: the controllers to evaluate, in table order (registered names or plug-ins
            ``MODULE:CALLABLE``); default: every registered one that can be built.
        scenario: the pick task whose robot, goals and operator the experiments use (default
            ``diagrams/pick_four_blocks.yaml``); the packed-goals experiment runs on its robot
            (:func:`~maples_drake.evaluation.experiments.default_scenarios`).
        replay_mcap: also write each replayed episode as an MCAP beside its page
            (``evaluate --replay ... --mcap``).

        only: run only these experiments (``evaluate --experiment``; the computation time
            pools theirs); default: every one.

    Raises:
        InputError: bad ``workers``, selector, controller, scenario or experiment name, before
            anything runs or is written.
    """
    start = time.perf_counter()
    out = Path(out)
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}", source="arguments")
    runnable = [name for name in experiments.EXPERIMENTS if name != "computation"]
    unknown = [name for name in only or () if name not in runnable]
    if unknown:
        raise InputError(
            f"unknown experiment {unknown[0]!r}; use one of {', '.join(runnable)}",
            source="arguments",
            field="--experiment",
        )
    if replay_mcap and not replay:
        raise InputError("--mcap goes with --replay", source="arguments", field="--mcap")
    sizes = experiments.QUICK if quick else experiments.FULL
    pick, packed = experiments.default_scenarios(scenario)
    controllers, unavailable = experiments.available_controllers(pick, requested=controllers)
    planned = experiments.plan(
        controllers, sizes=sizes, seed=seed, scenario=pick, packed_scenario=packed, only=only
    )
    if only:
        planned = {name: specs for name, specs in planned.items() if name in only}
    specs = [spec for name in experiments.EXPERIMENTS for spec in planned.get(name, [])]
    chosen = replays.select(
        replay, planned, controllers=controllers, unavailable=unavailable, quick=quick
    )
    # Every argument is checked: now the policies' mismatches, here and not only in the workers
    # (whose warnings may not reach this terminal).
    warn_policy_mismatches(specs)
    results = run_episodes(specs, workers=workers, ray_address=ray_address, progress=progress)
    runner = f"Ray at {ray_address}" if ray_address else f"{workers} worker process(es)"
    settings = {
        "quick": quick,
        "seed": seed,
        "scenario": str(scenario) if scenario else "diagrams/pick_four_blocks.yaml",
        "runner": runner,
        "workers": None if ray_address else workers,
        "ray_address": ray_address,
        "sizes": dataclasses.asdict(sizes),
        "experiments": list(only) if only else None,
        "episode_wall_time_s": sum(r.wall_time_s for r in results),
        "policy_mismatch": policy_mismatch(pick, controllers),
    }
    collected = numbers.collect(
        results, controllers=controllers, unavailable=unavailable, settings=settings
    )
    out.mkdir(parents=True, exist_ok=True)
    figure_paths = figures.write_figures(results, collected, out)
    for name, paths in figure_paths.items():
        collected["experiments"][name]["figures"] = paths
    collected["evaluation"]["replays"] = replays.record(
        chosen, results, out, progress=progress, mcap=replay_mcap
    )
    collected["evaluation"]["wall_time_s"] = time.perf_counter() - start
    write_metrics_json(out / "metrics.json", collected)
    records = numbers.episode_records(results)
    atomic_write_text(out / "episodes.json", json.dumps(records, indent=1, default=_plain) + "\n")
    atomic_write_text(out / "report.md", markdown.render_markdown(collected, figure_paths))
    return collected, out


def warn_policy_mismatches(specs: Sequence[experiments.EpisodeSpec]) -> None:
    """The policy-mismatch check of every episode's scenario and learned-policy controller, once
    per distinct scenario tuning, in this process: a warning per mismatch (or, with
    ``policy.require_match``, the :class:`InputError`) before any episode runs, whether the
    episodes then run here, in worker processes or on Ray."""
    from maples_drake.assembly import arguments, controller_registry

    seen = set()
    for spec in specs:
        policy = controller_registry.policy_section(spec.controller, spec.scenario)
        if policy is None:
            continue
        scenario = dataclasses.replace(spec.scenario, policy=policy)
        path = arguments.policy_file(policy, scenario.yaw.enabled)
        key = (spec.controller, str(path), repr(scenario.weights), repr(scenario.mpc))
        key += (repr(scenario.constraints),)
        if key in seen or not path.is_file():
            continue
        seen.add(key)
        arguments.check_policy_match(
            scenario, path, unseen_constraints_guarded=spec.controller == "guarded"
        )


def policy_mismatch(scenario, controllers: Sequence[str]) -> dict[str, list[str]]:
    """Per learned-policy controller, where the pick scenario asks for another problem than its
    policy was trained for (:func:`maples_drake.assembly.arguments.policy_mismatches`; the report
    shows it beside the policy's figures)."""
    from maples_drake.assembly import arguments, controller_registry
    from maples_drake.policy.network import read_card

    lines = {}
    for name in controllers:
        policy = controller_registry.policy_section(name, scenario)
        if policy is None:
            continue
        changed = dataclasses.replace(scenario, policy=policy)
        path = arguments.policy_file(changed.policy, changed.yaw.enabled)
        if not path.is_file():
            continue
        found = arguments.policy_mismatches(
            changed, read_card(path), unseen_constraints_guarded=name == "guarded"
        )
        if found:
            lines[name] = found
    return lines


def _plain(value: object) -> object:
    if hasattr(value, "item"):  # numpy scalars
        return value.item()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")
