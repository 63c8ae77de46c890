"""``maples-drake generate``: a dataset of Hamiltonian samples from either data driver.

:func:`generate_dataset` draws augmented synthetic demonstrations and runs them in lock-step on
the point mass (:mod:`~maples_drake.learning.point_mass_driver`, ``driver="fast"``), or simulates
the full diagram once per scenario seed (:mod:`~maples_drake.learning.diagram_driver`,
``driver="diagram"``), and returns the samples with the generation figures. Nothing here imports
torch.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from maples_drake.assembly.schema import Scenario
from maples_drake.learning.demonstrations import (
    Conditioning,
    DemoConfig,
    condition_demonstrations,
    sample_demonstrations,
)
from maples_drake.learning.diagram_driver import run_diagram
from maples_drake.learning.point_mass_driver import MpcSetup, run_lockstep
from maples_drake.learning.samples import HamiltonianSamples, Rollout
from maples_drake.policy.network import CONDITIONED_POLICY_FORMAT, POLICY_FORMAT, PolicyWeights


def generate_dataset(
    scenario: Scenario,
    *,
    demos: int,
    seed: int = 0,
    driver: str = "fast",
    alpha: float = 1.0,
    policy: PolicyWeights | None = None,
    step_noise_std: float = 0.0,
    config: DemoConfig | None = None,
    chunk: int = 256,
    progress: bool = False,
    policy_format: str = POLICY_FORMAT,
    conditioning: Conditioning | None = None,
) -> tuple[HamiltonianSamples, dict[str, Any]]:
    """Samples of ``demos`` demonstrations and the generation figures.

    ``driver="fast"`` draws augmented synthetic demonstrations (:func:`sample_demonstrations`)
    and runs them ``chunk`` at a time in lock-step (:func:`run_lockstep`); ``driver="diagram"``
    simulates the full diagram once per scenario seed ``seed, seed+1, …`` (the scenario's own
    synthetic operators, robot from its home pose; :func:`run_diagram`). Goals with a
    ``velocity`` move in either, ``g(t) = position + t·velocity`` from the episode's start, and
    the samples carry the goal velocity (the moving frame).

    ``policy_format="maples-policy-conditioned-2"`` gives the conditioned policy's samples. The
    fast driver's demonstrations go through
    :func:`~maples_drake.learning.demonstrations.condition_demonstrations` with ``conditioning``
    (default :class:`Conditioning`), training's own draw, so they get a tuning and, where their
    goals are at rest, a drawn goal velocity; the diagram driver's episodes have the scenario's
    own goals and tuning (``conditioning`` must then be None).

    Returns:
        (samples, stats) with stats ``demos, samples, solves, unconverged, invalid_input,
        seconds, solve_seconds, samples_per_s, solves_per_s, driver`` (``unconverged`` and
        ``invalid_input``: the samples dropped, see :class:`Rollout`).
    """
    from tqdm import tqdm

    config = config or DemoConfig()
    conditioned = policy_format == CONDITIONED_POLICY_FORMAT
    if policy_format not in (POLICY_FORMAT, CONDITIONED_POLICY_FORMAT):
        raise ValueError(f"generate_dataset: unknown policy format {policy_format!r}")
    if conditioning is not None and not conditioned:
        raise ValueError("generate_dataset: conditioning is the conditioned policy's")
    if conditioned and scenario.yaw.enabled:
        from maples_drake.base.errors import InputError

        raise InputError(
            f"{CONDITIONED_POLICY_FORMAT} is position-only; this scenario is in yaw mode",
            source="--format",
        )
    if conditioning is not None and driver != "fast":
        from maples_drake.base.errors import InputError

        raise InputError(
            "the tuning and goal-speed ranges are drawn by the fast driver; the diagram driver"
            " runs the scenario's own goals and tuning",
            source="--driver",
        )
    if policy is not None and policy.conditioned != conditioned:
        from maples_drake.base.errors import InputError

        raise InputError(
            f"the behaviour policy is a {policy.format!r} policy but the samples are"
            f" {policy_format!r} ones (add --format {policy.format} or give a"
            f" {policy_format!r} policy)",
            source="--policy",
        )
    if driver not in ("fast", "diagram"):
        raise ValueError(f"generate_dataset: driver must be 'fast' or 'diagram', got {driver!r}")
    if alpha < 1.0 and policy is None:
        raise ValueError("generate_dataset: alpha < 1 needs a policy")
    if driver == "diagram" and scenario.yaw.enabled:
        from maples_drake.base.errors import InputError

        raise InputError(
            "the diagram data driver is position-only; in yaw mode use the fast driver (the"
            " lock-step point mass solves the 4-D MPC)",
            source="--driver",
        )
    start = time.perf_counter()
    rollouts: list[Rollout] = []
    bar = tqdm(total=demos, desc=f"generate ({driver})", unit="demo", disable=not progress)
    if driver == "fast":
        setup = MpcSetup.from_scenario(scenario)
        rng = np.random.default_rng(seed)
        forward = policy.forward if policy is not None else None
        for first in range(0, demos, chunk):
            count = min(chunk, demos - first)
            batch = sample_demonstrations(scenario, count, rng, config)
            if conditioned:
                batch = condition_demonstrations(
                    batch, rng, conditioning or Conditioning(), period=scenario.control_period
                )
            rollouts.append(
                run_lockstep(
                    setup,
                    batch,
                    policy=forward,
                    alpha=alpha,
                    step_noise_std=step_noise_std,
                    rng=rng,
                    demo_labels=first + np.arange(count),
                )
            )
            bar.update(count)
    else:
        for i in range(demos):
            episode = dataclasses.replace(scenario, seed=seed + i)
            rollouts.append(
                run_diagram(
                    episode,
                    policy=policy,
                    alpha=alpha,
                    noise_std=step_noise_std,
                    seed=seed + i,
                    demo_label=i,
                    conditioned=conditioned,
                )
            )
            bar.update(1)
    bar.close()
    samples = HamiltonianSamples.concatenate([r.samples for r in rollouts])
    seconds = time.perf_counter() - start
    solves = sum(r.solves for r in rollouts)
    stats = {
        "driver": driver,
        "demos": demos,
        "samples": len(samples),
        "solves": solves,
        "unconverged": sum(r.unconverged for r in rollouts),
        "invalid_input": sum(r.invalid_input for r in rollouts),
        "seconds": seconds,
        "solve_seconds": sum(r.solve_seconds for r in rollouts),
        "samples_per_s": len(samples) / seconds,
        "solves_per_s": solves / seconds,
        "alpha": alpha,
        "seed": seed,
        "format": samples.format,
    }
    return samples, stats
