"""Resumability (issue 7, part 6): a training run killed midway (SIGKILL, no chance to clean up)
resumes from its last checkpoint, keeps every completed sample in its replay buffer, and ends with
the same weights as a run that was never interrupted."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import torch

from maples_drake.assembly.scenario import load_scenario
from maples_drake.learning import train
from maples_drake.learning.train import CHECKPOINT, TrainConfig
from tests.support import TINY_TRAINING, assert_same_weights

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "diagrams" / "pick_four_blocks.yaml"
TINY = dict(TINY_TRAINING, rounds=6, checkpoint_every=1)


def test_a_killed_training_run_resumes_without_losing_samples(tmp_path) -> None:
    scenario = load_scenario(SCENARIO)
    whole = train.train(scenario, TrainConfig(**TINY), tmp_path / "whole", progress=False)

    run = tmp_path / "killed"
    script = textwrap.dedent(
        f"""
        import time
        from maples_drake.learning import train, point_mass_driver
        from maples_drake.learning.train import TrainConfig
        from maples_drake.assembly.scenario import load_scenario
        slow = point_mass_driver.run_lockstep
        def run_lockstep(*args, **kwargs):  # slow enough to be killed between rounds
            time.sleep(0.4)
            return slow(*args, **kwargs)
        train.run_lockstep = run_lockstep
        train.train(load_scenario({str(SCENARIO)!r}), TrainConfig(**{TINY!r}), {str(run)!r},
                    progress=False)
        """
    )
    process = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    checkpoint = run / CHECKPOINT
    deadline = time.monotonic() + 240.0
    rounds_done = 0
    try:
        while time.monotonic() < deadline and process.poll() is None:
            if checkpoint.is_file():
                try:
                    rounds_done = int(torch.load(checkpoint, weights_only=True)["round"])
                except Exception:  # being replaced right now: read it again
                    rounds_done = 0
                if 1 <= rounds_done < TINY["rounds"] - 1:
                    break
            time.sleep(0.05)
        os.kill(process.pid, signal.SIGKILL)  # mid-run, without any clean-up
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    state = torch.load(checkpoint, weights_only=True)  # the last checkpoint is whole
    killed_at = int(state["round"])
    assert 1 <= killed_at < TINY["rounds"]
    samples_at_kill = int(state["buffer"]["size"])
    assert not [p for p in run.iterdir() if p.name.endswith(".tmp") and p.stat().st_size == 0]

    resumed = train.train(scenario, TrainConfig(**TINY), run, resume=True, progress=False)
    assert resumed.card["training"]["complete"]
    assert_same_weights(resumed.weights, whole.weights)
    # Every sample of the completed rounds was kept: the resumed run's data equals the whole run's.
    assert samples_at_kill > 0
    timing = {"seconds", "solve_seconds", "solves_per_s", "samples_per_s"}
    counts = {k: v for k, v in whole.card["data"].items() if k not in timing}
    assert {k: resumed.card["data"][k] for k in counts} == counts
