"""Training by Algorithm 1 (docs/learning.md, 'The policy', issue 4).

- a short run (well under 60 s) lowers the mean Hamiltonian on held-back samples it never saw
  and its policy, alone, moves the point mass towards the goal;
- the policy is translation invariant: shifting the whole scenario (operator, goals, start) by a
  constant shifts the policy-driven point-mass trajectory by that constant (1e-9);
- a run stopped by its time budget and resumed from its checkpoint ends with the same weights
  as an uninterrupted run; the log and checkpoint are written atomically;
- every config field is documented;
- a tiny yaw-mode run writes a yaw policy (12 inputs, 4 outputs) and its card, and the file is
  the trained network's function.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import functools
import inspect
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Goal
from maples_drake.learning import train
from maples_drake.learning.demonstrations import DemoConfig, sample_demonstrations
from maples_drake.learning.point_mass_driver import MpcSetup, run_lockstep
from maples_drake.learning.train import PolicyNet, TrainConfig
from maples_drake.policy.network import CONDITIONED_POLICY_FORMAT, load_policy, read_card
from tests.support import TINY_TRAINING, assert_same_weights

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"

SHORT = dict(
    rounds=8,
    demos_per_round=32,
    steps_per_round=60,
    batch_size=512,
    heldout_demos=16,
    eval_every=4,
    evaluate_diagram=False,
)


@pytest.fixture(scope="module")
def short_run(pick, tmp_path_factory):
    out = tmp_path_factory.mktemp("short")
    start = time.perf_counter()
    result = train.train(pick, TrainConfig(**SHORT), out, progress=False)
    return result, out, time.perf_counter() - start


@pytest.fixture(scope="module")
def heldback(pick):
    """Demonstrations and pure-MPC samples from a stream the run never draws from."""
    demos = sample_demonstrations(pick, 24, np.random.default_rng(12345))
    rollout = run_lockstep(MpcSetup.from_scenario(pick), demos, alpha=1.0)
    return demos, rollout.samples


def mean_hamiltonian(forward, samples) -> float:
    return float(samples.hamiltonian(forward(samples.features())).mean())


def test_short_run_lowers_heldback_hamiltonian_and_moves_towards_the_goal(
    short_run, heldback, pick
):
    result, _, seconds = short_run
    assert seconds < 60.0
    demos, samples = heldback
    torch.manual_seed(SHORT.get("seed", 0))  # the run's initial weights
    initial = PolicyNet("tanh", TrainConfig().input_scale, TrainConfig().output_scale).export()
    before = mean_hamiltonian(initial.forward, samples)
    after = mean_hamiltonian(result.weights.forward, samples)
    best = float(samples.hamiltonian(samples.u_star0).mean())  # the MPC's own commands
    assert best <= after < before
    assert (after - best) < 0.5 * (before - best)  # most of the excess over u* is gone

    # The trained policy alone drives the point mass towards each demonstration's goal.
    rollout = run_lockstep(
        MpcSetup.from_scenario(pick), demos, policy=result.weights.forward, alpha=0.0, record=False
    )
    goals = np.stack([d.goal for d in demos])
    start = np.linalg.norm(rollout.states[:, 0] - goals, axis=-1)
    end = np.linalg.norm(rollout.states[:, -1] - goals, axis=-1)
    assert np.all(end < start)
    assert np.median(end) < 0.02


def test_log_checkpoint_and_policy_files(short_run):
    result, out, _ = short_run
    names = sorted(p.name for p in out.iterdir())
    assert names == ["checkpoint.pt", "log.csv", "maples_policy.json", "maples_policy.npz"]
    with open(out / "log.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == SHORT["rounds"]
    for column in ("loss", "heldout_hamiltonian", "heldout_excess_hamiltonian", "alpha"):
        assert column in rows[0]
    alphas = [float(r["alpha"]) for r in rows]
    assert alphas[0] == 1.0 and alphas == sorted(alphas, reverse=True) and alphas[-1] == 0.0
    evaluated = [float(r["heldout_hamiltonian"]) for r in rows if r["heldout_hamiltonian"]]
    assert len(evaluated) >= 2 and evaluated[-1] < evaluated[0]
    card = result.card
    assert card["training"]["complete"] and card["training"]["wall_time_s"] > 0
    assert card["data"]["samples"] > 0 and card["data"]["unconverged"] == 0
    assert card["config"]["rounds"] == SHORT["rounds"]


def test_translation_invariance(short_run, pick):
    weights = short_run[0].weights
    shift = np.array([0.3, -0.2, 0.1])
    shifted = dataclasses.replace(
        pick,
        goals=[Goal(position=list(g + shift)) for g in arguments.goal_positions(pick)],
        operator=dataclasses.replace(
            pick.operator,
            synthetic=dataclasses.replace(
                pick.operator.synthetic, start=list(np.array([0.45, 0.0, 0.30]) + shift)
            ),
        ),
    )
    setup = MpcSetup.from_scenario(pick)
    runs = []
    for scenario in (pick, shifted):
        demos = sample_demonstrations(scenario, 8, np.random.default_rng(7), DemoConfig())
        runs.append(run_lockstep(setup, demos, policy=weights.forward, alpha=0.0, record=False))
    np.testing.assert_allclose(runs[1].states, runs[0].states + shift, rtol=0, atol=1e-9)
    assert np.abs(runs[0].commands).max() > 0.05  # the policy did move the point mass


def test_resume_continues_exactly(pick, tmp_path, monkeypatch):
    tiny = dict(TINY_TRAINING, rounds=3, checkpoint_every=100)
    whole = train.train(pick, TrainConfig(**tiny), tmp_path / "whole", progress=False)
    stopped = train.train(
        pick, TrainConfig(**tiny), tmp_path / "split", progress=False, minutes=1e-9
    )
    assert not stopped.card["training"]["complete"]
    assert stopped.card["training"]["rounds_done"] == 1
    resumed = train.train(
        pick, TrainConfig(rounds=99), tmp_path / "split", progress=False, resume=True
    )  # the checkpoint's config wins
    assert resumed.card["training"]["complete"] and resumed.card["config"]["rounds"] == 3
    assert_same_weights(resumed.weights, whole.weights)
    assert len(resumed.log) == 3
    assert not [p for p in (tmp_path / "split").iterdir() if p.name.endswith(".tmp")]


def test_resume_without_checkpoint_is_an_input_error(pick, tmp_path):
    from maples_drake.base.errors import InputError

    with pytest.raises(InputError, match="checkpoint"):
        train.train(pick, TrainConfig(), tmp_path, resume=True, progress=False)


@pytest.mark.parametrize("config", [TrainConfig, DemoConfig])
def test_every_config_field_has_a_docstring(config):
    module = inspect.getmodule(config)
    tree = ast.parse(inspect.getsource(module))
    (node,) = [
        n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == config.__name__
    ]
    documented = set()
    for first, second in zip(node.body, node.body[1:], strict=False):
        is_doc = isinstance(second, ast.Expr) and isinstance(second.value, ast.Constant)
        if isinstance(first, ast.AnnAssign) and is_doc and isinstance(second.value.value, str):
            documented.add(first.target.id)
    assert documented == {f.name for f in dataclasses.fields(config)}


def test_alpha_falls_linearly_to_the_floor():
    config = TrainConfig(rounds=10, alpha_rounds=0.5, alpha_floor=0.1)
    assert [round(config.alpha(r), 12) for r in range(7)] == [1.0, 0.8, 0.6, 0.4, 0.2, 0.1, 0.1]


def test_config_round_trips_through_a_dict():
    config = TrainConfig(seed=3, demo=DemoConfig(scale=(0.9, 1.1)))
    assert TrainConfig.from_dict(config.to_dict()) == config
    assert DemoConfig().scale == (0.6, 1.4)


@settings(max_examples=60, deadline=None)
@given(
    bounds=st.tuples(
        st.floats(0.01, 0.5),
        st.floats(1.0, 4.0),  # takeover distance low (m), high / low
        st.floats(5.0, 200.0),
        st.floats(1.0, 6.0),  # sharpness low (1/m), high / low
        st.floats(0.05, 2.0),
        st.floats(1.0, 20.0),  # goal pull low, high / low
    ),
    where=st.tuples(*[st.floats(0.0, 1.0)] * 3),
)
def test_conditioned_tuning_inputs_enter_the_network_at_order_one(bounds, where):
    # Every tuning inside the declared ranges, whatever their units, reaches the hidden layer
    # as a number of order one (a tanh layer cannot use an input it sees as ±400, nor one it
    # sees as ±0.05): (f - offset) / scale in [-1, 1] for each of beta/alpha, alpha, P/Q,
    # and the range's ends map to at least 0.2 apart.
    d, dk, a, ak, p, pk = bounds
    ranges = ((d, d * dk), (a, a * ak), (p, p * pk))
    conditioning = train.Conditioning(
        takeover_distance=ranges[0], sharpness=ranges[1], goal_pull=ranges[2]
    )
    config = TrainConfig(policy_format=CONDITIONED_POLICY_FORMAT, conditioning=conditioning)
    scales, _ = config.network_scales(False)
    offset = config.input_offset()
    assert len(scales) == len(offset) == 18
    for k, ((low, high), t) in enumerate(zip(ranges, where, strict=True)):
        i = 15 + k
        inside = low + t * (high - low)
        for value in (low, inside, high):
            assert abs((value - offset[i]) / scales[i]) <= 1.0 + 1e-12, (k, value)
        assert (high - low) / scales[i] >= 0.2 or high == low


def test_train_command_writes_the_policy_and_rejects_bad_arguments(tmp_path, capsys, monkeypatch):
    from maples_drake.apps.cli import main
    from maples_drake.policy.network import load_policy, read_card

    # The command's wiring is under test, not the held-back evaluation: 4 held-back reaches
    # instead of the default 96 (which would also compile the solver's parallel kernels).
    monkeypatch.setattr(train, "TrainConfig", functools.partial(TrainConfig, heldout_demos=4))
    out = tmp_path / "run"
    export = tmp_path / "exported" / "p.npz"
    argv = ["train", str(PICK), "--out", str(out), "--rounds", "1", "--demos-per-round", "4"]
    argv += ["--steps-per-round", "2", "--no-gate", "--quiet", "--export", str(export)]
    assert main(argv) == 0
    assert "policy:" in capsys.readouterr().out
    weights = load_policy(out / "maples_policy.npz")
    np.testing.assert_array_equal(load_policy(export).W1, weights.W1)
    assert read_card(export)["config"]["demos_per_round"] == 4
    assert main(["train", str(PICK), "--rounds", "0", "--out", str(out)]) == 2
    assert main(["train", str(PICK), "--minutes", "-1", "--out", str(out)]) == 2
    assert "error" in capsys.readouterr().err


def test_corrupt_checkpoint_is_an_input_error(pick, tmp_path):
    from maples_drake.base.errors import InputError

    (tmp_path / "checkpoint.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="checkpoint"):
        train.train(pick, TrainConfig(), tmp_path, resume=True, progress=False)


# ---------------------------------------------------------------------------------------------
# Yaw mode
# ---------------------------------------------------------------------------------------------


def test_a_tiny_yaw_training_run_writes_a_yaw_policy_and_its_card(
    rotated, yaw_rollout, tmp_path
) -> None:
    config = TrainConfig(
        rounds=2,
        demos_per_round=4,
        steps_per_round=5,
        batch_size=64,
        heldout_demos=4,
        eval_every=1,
        evaluate_diagram=False,
    )
    result = train.train(rotated, config, tmp_path, progress=False)
    weights = load_policy(result.policy_path)
    assert weights.yaw and weights.W1.shape == (128, 12) and weights.W2.shape == (4, 128)
    card = read_card(result.policy_path)
    assert card["architecture"]["layers"] == [12, 128, 4]
    assert card["architecture"]["inputs"][-3:] == ["yaw_err", "yaw_rate_ref", "grasp_yaw_err"]
    held = card["evaluation"]["heldout"]
    assert math.isfinite(held["heldout_omega_rmse"]) and "grasp_success_rate" in held["pointmass"]
    # The exported weights are the trained network's function (scales folded in).
    samples = yaw_rollout[1].samples.take(slice(0, 32))
    net = PolicyNet(config.activation, *config.network_scales(True))
    net.load_state_dict(torch.load(tmp_path / "checkpoint.pt", weights_only=True)["net"])
    with torch.no_grad():
        expected = net(torch.from_numpy(samples.features())).numpy()
    np.testing.assert_allclose(
        weights.forward(samples.features()), expected, rtol=1e-10, atol=1e-12
    )
