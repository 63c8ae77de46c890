"""Training the MAPLES policy with the Hamiltonian loss by Algorithm 1 (paper III-C..E; docs/learning.md).

Reads top to bottom: the config (every knob, seeds in one place), the network, the replay buffer,
checkpoints, then :func:`train`, Algorithm 1 with the data generation vectorised:

    for round r = 0 .. rounds-1:
        α ← max(α_floor, 1 − r / alpha_rounds)                       # falls linearly 1 → floor
        draw demos_per_round demonstrations (augmented synthetic reaches and/or recordings)
        run them in lock-step on the point mass, one batched AL-iLQR solve per step,
            stepping with α u_mpc + (1 − α) π_θ plus noise          # the behaviour policy
        append their samples to the replay buffer
        steps_per_round times: θ ← Adam step on mean H(x, π_θ(f)) over a random batch

The loss is the first-stage Hamiltonian (docs/learning.md, 'The policy') evaluated in torch by
:func:`maples_drake.solver.ocp.hamiltonian` (``xp=torch``) on stored samples; since H is quadratic in u
with Hessian 2R, minimising it pulls π_θ to the MPC's u*_0 in the R-norm. The log (``log.csv``)
has per round the training loss (mean H on the batches), the incurred Hamiltonian on held-back
samples and its excess over the MPC's ``H(u*_0)``, and the point-mass closed-loop figures.
Everything is float64.

**Yaw mode** (a scenario with ``yaw.enabled``; issue 14): the same algorithm for the yaw policy
(12 → 128 → 4, :mod:`maples_drake.policy.network`): the demonstrations carry yaw
(:mod:`~maples_drake.learning.demonstrations`), the lock-step driver solves the 4-D MPC, the
samples carry the yaw terms and the loss is the 4-D Hamiltonian ``H(x, ψ, π_θ(f))``, still
quadratic in ``(u, ω)`` (Hessian ``diag(2R, 2r)``). The yaw inputs are scaled by
``yaw_input_scale`` and the yaw rate by ``yaw_output_scale``; everything else is shared.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Scenario
from maples_drake.base.files import atomic_write, atomic_write_text
from maples_drake.learning.demonstrations import (
    GOAL_SETS,
    MAX_GOAL_DISTANCE_M,
    Conditioning,
    DemoConfig,
    Recording,
    condition_demonstrations,
    draw_demonstrations,
    in_moving_frame,
    load_recordings,
    scenario_goal_velocity,
)
from maples_drake.learning.point_mass_driver import MpcSetup, evaluate_point_mass, run_lockstep
from maples_drake.learning.samples import (
    DATASET_FORMATS,
    LABELS,
    SAMPLE_SHAPES,
    HamiltonianSamples,
)
from maples_drake.policy import monitor
from maples_drake.policy.network import (
    ACTIVATIONS,
    CONDITIONED_INPUT_NAMES,
    CONDITIONED_POLICY_FORMAT,
    HIDDEN_SIZE,
    INPUT_NAMES,
    INPUT_SIZE,
    OUTPUT_SIZE,
    POLICY_FORMAT,
    YAW_INPUT_NAMES,
    PolicyWeights,
    save_policy,
)

LOG_CSV = "log.csv"
CHECKPOINT = "checkpoint.pt"
POLICY_NPZ = "maples_policy.npz"


# ---------------------------------------------------------------------------------------------
# Config
# ---------------------------------------------------------------------------------------------


@dataclass
class TrainConfig:
    """Every knob of a training run. Units SI."""

    seed: int = 0
    """The one seed: numpy (demonstrations, noise) and torch (initial weights, batches)."""
    rounds: int = 30
    """Algorithm 1 iterations; each draws ``demos_per_round`` demonstrations at once."""
    demos_per_round: int = 96
    """Demonstrations run in lock-step per round (one batched MPC solve per time step)."""
    steps_per_round: int = 200
    """Adam steps after each round's data (Algorithm 1 takes one per demonstration)."""
    batch_size: int = 1024
    """Samples per optimiser step, drawn uniformly from the replay buffer."""
    replay_capacity: int = 400_000
    """Samples kept in the replay buffer (oldest dropped first)."""
    learning_rate: float = 3e-3
    """Adam's initial step size."""
    final_learning_rate: float = 1e-4
    """Step size at the last optimiser step (cosine decay from ``learning_rate``)."""
    activation: str = "tanh"
    """Hidden-layer activation, ``tanh`` or ``relu``."""
    input_scale: tuple[float, ...] = (0.1, 0.1, 0.1, 0.25, 0.25, 0.25, 0.1, 0.1, 0.1)
    """Training divides the 9 inputs by these (m, m/s); folded into W1 on export."""
    output_scale: float = 0.25
    """The network's raw output is multiplied by this (m/s); folded into W2, b2 on export."""
    yaw_input_scale: tuple[float, ...] = (0.5, 1.0, 0.5)
    """Yaw mode: training divides the 3 yaw inputs by these (rad, rad/s, rad)."""
    yaw_output_scale: float = 1.0
    """Yaw mode: the raw yaw-rate output is multiplied by this (rad/s)."""
    yaw_step_noise_std: float = 0.01
    """Yaw mode: Algorithm 1's noise on the yaw per control step, rad."""
    alpha_rounds: float = 0.6
    """Fraction of the rounds over which α falls linearly from 1 to ``alpha_floor``."""
    alpha_floor: float = 0.0
    """The smallest α (share of the MPC in the behaviour policy)."""
    step_noise_std: float = 0.002
    """Algorithm 1's state noise per control step, m."""
    recentre_std: float = 0.0
    """If > 0, the loss is taken at states perturbed by N(0, σ²) (m) with the re-centred
    costate ``V_x,1 + V_xx,1 (x⁺ − x*_1)`` (docs/learning.md, 'The policy'); 0 = at the stored states."""
    heldout_demos: int = 96
    """Held-back demonstrations (own random stream): samples for the held-back Hamiltonian and
    closed-loop point-mass rollouts."""
    eval_every: int = 10
    """Rounds between held-back evaluations (and log rows with them)."""
    checkpoint_every: int = 20
    """Rounds between checkpoints (one is also written at the end)."""
    evaluate_diagram: bool = True
    """At the end, run the quality gate in the full diagram (16 seeds + packed goals)."""
    packed_goals_scenario: str = "diagrams/packed_goals.yaml"
    """Scenario file of the gate's packed-goals episode ('' to skip it)."""
    synthetic_fraction: float | None = None
    """Fraction (0..1) of each round's demonstrations (and of the held-back ones) that are
    synthetic reaches, the rest drawn from the recordings given to :func:`train`; the count is
    ``synthetic_fraction · demos_per_round`` rounded to the nearest. None = 1 without recordings
    (synthetic only), 0 with them (recordings only); a run stores the number it used."""
    max_goal_distance: float = MAX_GOAL_DISTANCE_M
    """A recording must end within this distance of a scenario goal, m; the nearest is the goal
    it reached for (its intended goal, docs/evaluation.md, 'Metrics'). One that ends farther is an error naming the file."""
    demo: DemoConfig = field(default_factory=DemoConfig)
    """How demonstrations are drawn and augmented."""
    policy_format: str = POLICY_FORMAT
    """The policy trained: the paper's ``maples-policy-1`` (9 inputs, the scenario's tuning and
    static goals) or ``maples-policy-conditioned-2`` (18 inputs: the horizon's goal, the goal's velocity and the
    tuning, each demonstration drawn by ``conditioning``). Yaw mode trains the yaw policy."""
    conditioning: Conditioning = field(default_factory=Conditioning)
    """The conditioned policy's goal speeds and tuning ranges."""
    goal_velocity_scale: float = 0.1
    """The conditioned policy: training divides its goal-velocity inputs (m/s) by this. Its
    tuning inputs (β/α, α, ρ) are centred on the middle of their ``conditioning`` range and
    divided by the range's half-width (:meth:`input_offset`, :meth:`network_scales`), so that
    every tuning inside the range enters the network at order one whatever the units; both are
    folded into W1, b1 on export."""

    @property
    def conditioned(self) -> bool:
        return self.policy_format == CONDITIONED_POLICY_FORMAT

    def alpha(self, round_index: int) -> float:
        """α of a round: linear from 1 at round 0 to the floor at ``alpha_rounds · rounds``."""
        span = max(self.alpha_rounds * self.rounds, 1e-9)
        return max(self.alpha_floor, 1.0 - round_index / span)

    def validate(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"TrainConfig.activation must be one of {ACTIVATIONS}")
        if len(self.input_scale) != INPUT_SIZE or min(self.input_scale) <= 0.0:
            raise ValueError("TrainConfig.input_scale must be 9 positive numbers")
        if len(self.yaw_input_scale) != 3 or min(self.yaw_input_scale) <= 0.0:
            raise ValueError("TrainConfig.yaw_input_scale must be 3 positive numbers")
        if not (self.yaw_output_scale > 0.0 and self.yaw_step_noise_std >= 0.0):
            raise ValueError(
                "TrainConfig: yaw_output_scale must be positive and yaw_step_noise_std ≥ 0"
            )
        if self.demo.goal_set not in GOAL_SETS:
            raise ValueError(f"DemoConfig.goal_set must be one of {GOAL_SETS}")
        if self.rounds < 1 or self.demos_per_round < 1 or self.batch_size < 1:
            raise ValueError("TrainConfig: rounds, demos_per_round, batch_size must be >= 1")
        fraction = self.synthetic_fraction
        if fraction is not None and not 0.0 <= fraction <= 1.0:
            raise ValueError(f"TrainConfig.synthetic_fraction must be in [0, 1], got {fraction}")
        if self.policy_format not in (POLICY_FORMAT, CONDITIONED_POLICY_FORMAT):
            raise ValueError(
                f"TrainConfig.policy_format must be {POLICY_FORMAT!r} or"
                f" {CONDITIONED_POLICY_FORMAT!r}, got {self.policy_format!r}"
            )
        self.conditioning.validate()
        if not self.goal_velocity_scale > 0.0:
            raise ValueError(
                f"TrainConfig.goal_velocity_scale must be positive, got {self.goal_velocity_scale}"
            )
        if not self.max_goal_distance > 0.0:
            raise ValueError(
                f"TrainConfig.max_goal_distance must be positive, got {self.max_goal_distance}"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        data = dict(data)
        demo = DemoConfig(
            **{k: tuple(v) if isinstance(v, list) else v for k, v in data.pop("demo").items()}
        )
        data["input_scale"] = tuple(data["input_scale"])
        if "yaw_input_scale" in data:
            data["yaw_input_scale"] = tuple(data["yaw_input_scale"])
        if "conditioned_input_scale" in data:  # before 0.9: α divided by 0.1, ρ by 50
            raise ValueError(
                "TrainConfig: this run was written with the old conditioned input scales"
                " (conditioned_input_scale, which saturated the network on α); train it again"
            )
        if "conditioning" in data:
            data["conditioning"] = Conditioning(
                **{
                    k: tuple(v) if isinstance(v, list) else v
                    for k, v in data["conditioning"].items()
                }
            )
        return cls(**data, demo=demo)

    def _tuning_ranges(self) -> tuple[tuple[float, float], ...]:
        c = self.conditioning
        return (tuple(c.takeover_distance), tuple(c.sharpness), tuple(c.goal_pull))

    def input_offset(self) -> tuple[float, ...] | None:
        """The conditioned policy: what training subtracts from its inputs before the scale
        (the middle of each tuning range; zeros for the rest). None for the other formats."""
        if not self.conditioned:
            return None
        return (0.0,) * 15 + tuple(0.5 * (low + high) for low, high in self._tuning_ranges())

    def tuning_scales(self) -> tuple[float, float, float]:
        """The conditioned policy's tuning input scales: each range's half-width (its middle,
        or 1, where the range is one value)."""
        scales = []
        for low, high in self._tuning_ranges():
            half = 0.5 * (high - low)
            scales.append(half if half > 0.0 else max(abs(0.5 * (low + high)), 1.0))
        return tuple(scales)

    def network_scales(self, yaw: bool) -> tuple[tuple[float, ...], float | tuple[float, ...]]:
        """The network's input scale and output scale: the position policy's, or in yaw mode
        the 12 input scales and the 4 output scales ``(u ×3, ω)``."""
        if self.conditioned and not yaw:
            g, v = self.input_scale[6:9], self.goal_velocity_scale  # x − ĝ_N as x − g*_0
            return (*self.input_scale, *g, v, v, v, *self.tuning_scales()), self.output_scale
        if not yaw:
            return self.input_scale, self.output_scale
        outputs = (self.output_scale,) * OUTPUT_SIZE + (self.yaw_output_scale,)
        return (*self.input_scale, *self.yaw_input_scale), outputs


# ---------------------------------------------------------------------------------------------
# The network
# ---------------------------------------------------------------------------------------------


class PolicyNet(nn.Module):
    """``u = s_out · (W2 σ(W1 (f / s_in) + b1) + b2)``: 9 → 128 → 3 (float64); the yaw policy
    12 → 128 → 4 with one output scale per output (``output_scale`` a tuple of 4)."""

    def __init__(
        self,
        activation: str,
        input_scale: tuple[float, ...],
        output_scale: float | tuple[float, ...],
        input_offset: tuple[float, ...] | None = None,
    ):
        super().__init__()
        outputs = OUTPUT_SIZE if isinstance(output_scale, float | int) else len(output_scale)
        self.hidden = nn.Linear(len(input_scale), HIDDEN_SIZE, dtype=torch.float64)
        self.out = nn.Linear(HIDDEN_SIZE, outputs, dtype=torch.float64)
        self.activation = activation
        self.register_buffer("input_scale", torch.tensor(input_scale, dtype=torch.float64))
        # The conditioned policy's input offset: a buffer only there (older checkpoints load).
        offset = None if input_offset is None else torch.tensor(input_offset, dtype=torch.float64)
        self.register_buffer("input_offset", offset)
        if isinstance(output_scale, float | int):
            self.output_scale = float(output_scale)
        else:  # per output (yaw mode)
            self.register_buffer("output_scale", torch.tensor(output_scale, dtype=torch.float64))

    def forward(self, features: torch.Tensor) -> torch.Tensor:  # (B, 9) -> (B, 3)
        if self.input_offset is not None:
            features = features - self.input_offset
        h = self.hidden(features / self.input_scale)  # (B, 128)
        h = torch.tanh(h) if self.activation == "tanh" else torch.relu(h)
        if isinstance(self.output_scale, float):
            return self.output_scale * self.out(h)  # (B, 3)
        return self.out(h) * self.output_scale  # (B, 4), yaw mode

    def export(self) -> PolicyWeights:
        """The same function with the scales folded in, for the numpy forward and the file."""
        with torch.no_grad():
            W1 = self.hidden.weight / self.input_scale[None, :]
            b1 = self.hidden.bias
            if self.input_offset is not None:  # W1 (f − o) + b = W1 f + (b − W1 o)
                b1 = b1 - W1 @ self.input_offset
            if isinstance(self.output_scale, float):
                W2 = self.output_scale * self.out.weight
                b2 = self.output_scale * self.out.bias
            else:
                W2 = self.out.weight * self.output_scale[:, None]
                b2 = self.out.bias * self.output_scale
            return PolicyWeights(
                W1=W1.numpy().copy(),
                b1=b1.numpy().copy(),
                W2=W2.numpy().copy(),
                b2=b2.numpy().copy(),
                activation=self.activation,
            )


def torch_module(weights: PolicyWeights) -> nn.Sequential:
    """The exported network as a torch module (float64): Linear(9, 128), activation,
    Linear(128, 3) (the yaw policy's 12 and 4)."""
    hidden = nn.Linear(weights.input_size, HIDDEN_SIZE, dtype=torch.float64)
    out = nn.Linear(HIDDEN_SIZE, weights.output_size, dtype=torch.float64)
    with torch.no_grad():
        hidden.weight.copy_(torch.from_numpy(np.array(weights.W1)))
        hidden.bias.copy_(torch.from_numpy(np.array(weights.b1)))
        out.weight.copy_(torch.from_numpy(np.array(weights.W2)))
        out.bias.copy_(torch.from_numpy(np.array(weights.b2)))
    activation = nn.Tanh() if weights.activation == "tanh" else nn.ReLU()
    return nn.Sequential(hidden, activation, out).requires_grad_(False)


def torch_forward(weights: PolicyWeights, features: torch.Tensor) -> torch.Tensor:
    """The exported network evaluated in torch: features (B, 9) → (B, 3)."""
    return torch_module(weights)(features)


def hamiltonian_loss(
    net: nn.Module, batch: HamiltonianSamples, *, recentre_std: float = 0.0, generator=None
) -> torch.Tensor:
    """Mean of ``H(x, π_θ(f))`` over a batch of torch samples (docs/learning.md, 'The policy'); yaw mode: the
    4-D ``H(x, ψ, π_θ(f))`` (only the position is perturbed by ``recentre_std``)."""
    if recentre_std > 0.0:
        x = batch.x + recentre_std * torch.randn(
            batch.x.shape, generator=generator, dtype=torch.float64
        )
        if batch.conditioned:
            features = batch.features(xp=torch, x=x)
        else:
            features = batch.features(xp=torch)
            features = torch.cat(
                [x - batch.x_ref0, features[:, 3:6], x - batch.goal0, features[:, 9:]], -1
            )
        return batch.hamiltonian(batch.command(net(features)), xp=torch, x=x).mean()
    return batch.hamiltonian(batch.command(net(batch.features(xp=torch))), xp=torch).mean()


# ---------------------------------------------------------------------------------------------
# Replay buffer
# ---------------------------------------------------------------------------------------------


class ReplayBuffer:
    """A ring of the newest ``capacity`` samples as torch tensors.

    The float arrays of a sample are packed side by side in one (capacity, 51) float64 tensor, so
    drawing a batch is one gather; the labels are a (capacity, 2) int64 tensor. Yaw-mode samples
    add their yaw arrays (10 more columns)."""

    def __init__(self, capacity: int, template: HamiltonianSamples):
        self.capacity = int(capacity)
        self.template = template.take(slice(0, 0))
        self.layout: dict[str, tuple[slice, tuple[int, ...]]] = {}
        width = 0
        shapes = {**SAMPLE_SHAPES, **DATASET_FORMATS[template.format][0]}
        for name, shape in shapes.items():
            size = int(np.prod(shape))
            self.layout[name] = (slice(width, width + size), shape)
            width += size
        self.data = torch.zeros((self.capacity, width), dtype=torch.float64)
        self.labels = torch.zeros((self.capacity, len(LABELS)), dtype=torch.int64)
        self.size = 0
        self.position = 0

    def __len__(self) -> int:
        return self.size

    def add(self, samples: HamiltonianSamples) -> None:
        count = len(samples)
        if count > self.capacity:
            samples, count = samples.take(slice(count - self.capacity, None)), self.capacity
        rows = np.concatenate(
            [np.asarray(getattr(samples, name)).reshape(count, -1) for name in self.layout], axis=1
        )  # (count, 51)
        labels = np.stack([np.asarray(getattr(samples, name)) for name in LABELS], axis=1)
        index = torch.from_numpy((self.position + np.arange(count)) % self.capacity)
        self.data[index] = torch.from_numpy(rows)
        self.labels[index] = torch.from_numpy(labels.astype(np.int64))
        self.position = int((self.position + count) % self.capacity)
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int, generator: torch.Generator) -> HamiltonianSamples:
        index = torch.randint(self.size, (batch_size,), generator=generator)
        rows, labels = self.data[index], self.labels[index]  # (B, 51), (B, 2)
        arrays = {
            name: rows[:, where].reshape(batch_size, *shape)
            for name, (where, shape) in self.layout.items()
        }
        arrays.update({name: labels[:, k] for k, name in enumerate(LABELS)})
        return dataclasses.replace(
            self.template,
            **arrays,
            Q=torch.from_numpy(np.asarray(self.template.Q)),
            R=torch.from_numpy(np.asarray(self.template.R)),
        )

    def state_dict(self) -> dict[str, Any]:
        return {
            "data": self.data[: self.size].clone(),
            "labels": self.labels[: self.size].clone(),
            "size": self.size,
            "position": self.position,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.size, self.position = int(state["size"]), int(state["position"])
        self.data[: self.size] = state["data"]
        self.labels[: self.size] = state["labels"]


# ---------------------------------------------------------------------------------------------
# Files: atomic checkpoint and log
# ---------------------------------------------------------------------------------------------


def _atomic_torch_save(obj: Any, path: Path) -> None:
    atomic_write(path, lambda file: torch.save(obj, file), binary=True)


def _write_log(path: Path, rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(rows[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, text.getvalue())


# ---------------------------------------------------------------------------------------------
# Evaluation on held-back data
# ---------------------------------------------------------------------------------------------


def heldout_figures(net: PolicyNet, heldout: HamiltonianSamples) -> dict[str, float]:
    """Mean incurred Hamiltonian ``H(π_θ)``, its excess over ``H(u*_0)`` and the RMS command error
    (m/s) on held-back samples (torch tensors); yaw mode also the RMS yaw-rate error (rad/s)."""
    with torch.no_grad():
        u = heldout.command(net(heldout.features(xp=torch)))
        H = heldout.hamiltonian(u, xp=torch)
        u_star = heldout.u_star0
        if heldout.has_yaw:
            u_star = torch.cat([u_star, heldout.omega_star0[:, None]], -1)
        H_star = heldout.hamiltonian(u_star, xp=torch)
        error = (u[:, :3] - heldout.u_star0).square().sum(-1).mean().sqrt()
    figures = {
        "heldout_hamiltonian": float(H.mean()),
        "heldout_excess_hamiltonian": float((H - H_star).mean()),
        "heldout_u_rmse": float(error),
    }
    if heldout.has_yaw:
        figures["heldout_omega_rmse"] = float((u[:, 3] - u_star[:, 3]).square().mean().sqrt())
    return figures


# ---------------------------------------------------------------------------------------------
# Training (Algorithm 1)
# ---------------------------------------------------------------------------------------------


@dataclass
class TrainResult:
    """What :func:`train` produced: the policy, its files and the card."""

    weights: PolicyWeights
    policy_path: Path
    card: dict[str, Any]
    log: list[dict[str, Any]]


def train(
    scenario: Scenario,
    config: TrainConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    minutes: float | None = None,
    progress: bool = True,
    export: str | Path | None = None,
    recordings: Sequence[Recording] | None = None,
) -> TrainResult:
    """Trains a policy on ``scenario`` and writes ``out_dir/{maples_policy.npz, .json, log.csv,
    checkpoint.pt}`` (and the policy + card to ``export`` if given).

    Everything is checked (config, checkpoint, recordings) before anything is written.

    Args:
        resume: continue from ``out_dir/checkpoint.pt`` (its config is used).
        minutes: wall-time budget of this call; training stops after the round that exceeds it
            and the run can be resumed later. None = no budget.
        progress: show a tqdm bar.
        recordings: operator recordings to train on
            (:func:`~maples_drake.learning.demonstrations.load_recordings`), mixed with synthetic reaches
            by ``config.synthetic_fraction``. With ``resume``: None = the checkpoint's, read
            again from their files (sha256 checked); given = they must be the checkpoint's
            (same contents, same order), else an :class:`InputError` naming the mismatch.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a 9-128-3 net: intra-op threads only contend with the solver's
    try:
        return _train(scenario, config, out_dir, resume, minutes, progress, export, recordings)
    finally:
        torch.set_num_threads(threads)


def _train(
    scenario: Scenario,
    config: TrainConfig,
    out_dir: str | Path,
    resume: bool,
    minutes: float | None,
    progress: bool,
    export: str | Path | None,
    recordings: Sequence[Recording] | None,
) -> TrainResult:
    from tqdm import tqdm

    from maples_drake.base.errors import InputError

    # -- checks: nothing is written before all of them pass -----------------------------------
    out = Path(out_dir)
    checkpoint_path = out / CHECKPOINT
    state = None
    if resume:
        if not checkpoint_path.is_file():
            raise InputError("no checkpoint to resume from", source=checkpoint_path)
        try:  # weights_only: tensors and plain containers, never arbitrary objects
            state = torch.load(checkpoint_path, weights_only=True)
            config = TrainConfig.from_dict(json.loads(state["config"]))
            stored = json.loads(state.get("recordings", "[]"))
        except Exception as error:  # any unreadable checkpoint is bad input
            raise InputError(f"unreadable checkpoint ({error})", source=checkpoint_path) from None
        recordings = _resumed_recordings(stored, recordings, scenario, config, checkpoint_path)
    recordings = list(recordings or [])
    if config.synthetic_fraction is None:
        config = dataclasses.replace(config, synthetic_fraction=0.0 if recordings else 1.0)
    config.validate()
    fraction = float(config.synthetic_fraction)
    if fraction < 1.0 and not recordings:
        raise InputError(
            f"synthetic_fraction = {fraction:g} < 1 needs recordings to draw the rest from",
            source="TrainConfig",
        )
    # The paper's policy on moving goals (the scenario's, a recording's goals CSV) trains in the
    # goal's moving frame: every sample carries the goal velocity (zero for goals at rest).
    moving_frame = not config.conditioned and (
        scenario_goal_velocity(scenario) is not None
        or any(r.goal_velocity is not None for r in recordings)
    )
    if moving_frame and scenario.yaw.enabled:
        raise InputError(
            "moving goals train position-only policies; this scenario is in yaw mode",
            source="TrainConfig",
        )
    out.mkdir(parents=True, exist_ok=True)
    setup = MpcSetup.from_scenario(scenario)
    session_start = time.perf_counter()

    # -- seeding: everything random comes from these three -----------------------------------
    rng = np.random.default_rng([config.seed, 0])  # demonstrations and behaviour noise
    heldout_rng = np.random.default_rng([config.seed, 1])  # held-back demonstrations
    torch.manual_seed(config.seed)  # initial weights
    generator = torch.Generator().manual_seed(config.seed)  # batches, re-centring noise

    # -- model and optimiser ------------------------------------------------------------------
    yaw = scenario.yaw.enabled
    if config.conditioned and yaw:
        raise InputError(
            "the conditioned policy is position-only; train it on a scenario without yaw mode",
            source="TrainConfig",
            field="policy_format",
        )
    net = PolicyNet(config.activation, *config.network_scales(yaw), config.input_offset())
    optimizer = torch.optim.Adam(net.parameters(), lr=config.learning_rate)
    total_steps = config.rounds * config.steps_per_round
    floor = config.final_learning_rate / config.learning_rate

    def lr_factor(step: int) -> float:  # cosine from 1 to floor over the run
        progress_fraction = min(step / max(total_steps, 1), 1.0)
        return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress_fraction))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lr_factor)

    # -- held-back data: pure-MPC samples of demonstrations from their own stream -------------
    heldout_demos, heldout_recorded = draw_demonstrations(
        scenario,
        config.heldout_demos,
        heldout_rng,
        config.demo,
        recordings=recordings,
        synthetic_fraction=fraction,
    )
    if config.conditioned:  # drawn tunings and moving goals (recordings: static goals)
        heldout_demos = condition_demonstrations(
            heldout_demos,
            heldout_rng,
            config.conditioning,
            period=scenario.control_period,
            synthetic=len(heldout_demos) - heldout_recorded,
        )
    if moving_frame:
        heldout_demos = in_moving_frame(heldout_demos)
    heldout_rollout = run_lockstep(setup, heldout_demos, alpha=1.0, with_hessian=False)
    heldout = heldout_rollout.samples.map(torch.from_numpy)

    # -- resume -------------------------------------------------------------------------------
    buffer: ReplayBuffer | None = None
    first_round, elapsed_before, log_rows = 0, 0.0, []
    data_stats = {
        "demos": 0,
        "samples": 0,
        "solves": 0,
        "unconverged": 0,
        "invalid_input": 0,
        "seconds": 0.0,
        "solve_seconds": 0.0,
        "synthetic_demos": 0,
        "recorded_demos": 0,
    }
    if state is not None:
        net.load_state_dict(state["net"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        rng.bit_generator.state = json.loads(state["numpy_rng"])
        generator.set_state(state["torch_generator"])
        first_round = int(state["round"])
        elapsed_before = float(state["elapsed_s"])
        log_rows = json.loads(state["log"])
        data_stats = dict(data_stats, **json.loads(state["data_stats"]))
        template = heldout_rollout.samples
        buffer = ReplayBuffer(config.replay_capacity, template)
        buffer.load_state_dict(state["buffer"])

    stored_recordings = [
        {
            "path": str(r.path.resolve()),
            "name": r.path.name,
            "sha256": r.sha256,
            **({"goals_sha256": r.goals_sha256} if r.goals_sha256 else {}),
        }
        for r in recordings
    ]

    def save_checkpoint(next_round: int) -> None:
        _atomic_torch_save(
            {
                "config": json.dumps(config.to_dict()),
                "round": next_round,
                "net": net.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "numpy_rng": json.dumps(rng.bit_generator.state),
                "torch_generator": generator.get_state(),
                "elapsed_s": elapsed_before + time.perf_counter() - session_start,
                "log": json.dumps(log_rows),
                "data_stats": json.dumps(data_stats),
                "buffer": buffer.state_dict() if buffer is not None else None,
                "recordings": json.dumps(stored_recordings),
            },
            checkpoint_path,
        )

    # -- Algorithm 1 --------------------------------------------------------------------------
    bar = tqdm(
        range(first_round, config.rounds),
        desc="train",
        unit="round",
        disable=not progress,
        initial=first_round,
        total=config.rounds,
    )
    stopped_early = False
    completed = first_round  # rounds finished, this session's included
    for round_index in bar:
        alpha = config.alpha(round_index)
        demos, recorded = draw_demonstrations(
            scenario,
            config.demos_per_round,
            rng,
            config.demo,
            recordings=recordings,
            synthetic_fraction=fraction,
            first_recorded=data_stats["recorded_demos"],
        )
        if config.conditioned:
            demos = condition_demonstrations(
                demos,
                rng,
                config.conditioning,
                period=scenario.control_period,
                synthetic=len(demos) - recorded,
            )
        if moving_frame:
            demos = in_moving_frame(demos)
        behaviour = net.export().forward
        rollout = run_lockstep(
            setup,
            demos,
            policy=behaviour,
            alpha=alpha,
            step_noise_std=config.step_noise_std,
            rng=rng,
            demo_labels=data_stats["demos"] + np.arange(len(demos)),
            yaw_noise_std=config.yaw_step_noise_std if yaw else 0.0,
        )
        data_stats["demos"] += len(demos)
        data_stats["synthetic_demos"] += len(demos) - recorded
        data_stats["recorded_demos"] += recorded
        data_stats["samples"] += len(rollout.samples)
        data_stats["solves"] += rollout.solves
        data_stats["unconverged"] += rollout.unconverged
        data_stats["invalid_input"] = data_stats.get("invalid_input", 0) + rollout.invalid_input
        data_stats["seconds"] += rollout.seconds
        data_stats["solve_seconds"] += rollout.solve_seconds
        if buffer is None:
            buffer = ReplayBuffer(config.replay_capacity, rollout.samples)
        buffer.add(rollout.samples)

        losses = []
        if len(buffer) >= config.batch_size:
            for _ in range(config.steps_per_round):
                batch = buffer.sample(config.batch_size, generator)
                loss = hamiltonian_loss(
                    net, batch, recentre_std=config.recentre_std, generator=generator
                )
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                scheduler.step()
                losses.append(loss.item())

        last = round_index + 1 == config.rounds
        row: dict[str, Any] = {
            "round": round_index,
            "alpha": alpha,
            "samples": data_stats["samples"],
            "buffer": len(buffer),
            "loss": float(np.mean(losses)) if losses else float("nan"),
            "learning_rate": scheduler.get_last_lr()[0],
            "elapsed_s": elapsed_before + time.perf_counter() - session_start,
        }
        if round_index % config.eval_every == 0 or last:
            row.update(heldout_figures(net, heldout))
            closed_loop = evaluate_point_mass(setup, heldout_demos, net.export().forward)
            row["pointmass_success_rate"] = closed_loop["success_rate"]
            row["pointmass_final_error_mm_median"] = 1e3 * closed_loop["final_error_m_median"]
            bar.set_postfix(
                loss=f"{row['loss']:.4g}",
                excess=f"{row['heldout_excess_hamiltonian']:.2e}",
                success=f"{closed_loop['success_rate']:.2f}",
            )
        log_rows.append(row)
        completed = round_index + 1
        _write_log(out / LOG_CSV, _uniform(log_rows))
        if (round_index + 1) % config.checkpoint_every == 0 or last:
            save_checkpoint(round_index + 1)
        if (
            minutes is not None
            and time.perf_counter() - session_start > 60.0 * minutes
            and not last
        ):
            save_checkpoint(round_index + 1)
            stopped_early = True
            break
    bar.close()

    # -- export and evaluation ----------------------------------------------------------------
    weights = net.export()
    training_s = elapsed_before + time.perf_counter() - session_start
    final = heldout_figures(net, heldout)

    final["pointmass"] = evaluate_point_mass(setup, heldout_demos, weights.forward)
    architecture: dict[str, Any] = {
        "format": weights.format,
        "inputs": list(INPUT_NAMES),
        "layers": [INPUT_SIZE, HIDDEN_SIZE, OUTPUT_SIZE],
        "activation": config.activation,
        "forward": "u = W2 act(W1 f + b1) + b2, f = [x - x_d0, u_d0, x - g*_0] (m, m/s)",
    }
    if config.conditioned:
        architecture = {
            "format": weights.format,
            "inputs": list(CONDITIONED_INPUT_NAMES),
            "layers": [weights.input_size, HIDDEN_SIZE, weights.output_size],
            "activation": config.activation,
            "forward": (
                "u = v + W2 act(W1 f + b1) + b2, f = [x - x_d0, u_d0 - v, x - g*_0, x - g^_N,"
                " v, beta/alpha, alpha, P/Q] (m, m/s, m, m, m/s, m, 1/m, 1), v the selected"
                " goal's velocity from knots 0..2 of nearest_goal (0 where the selection"
                " changes), g^_N = g*_N - N dt v the goal selected at the last knot"
            ),
            "goal_speed_m_per_s": list(config.conditioning.goal_speed),
        }
    if yaw:
        architecture = {
            "inputs": list(YAW_INPUT_NAMES),
            "layers": [weights.input_size, HIDDEN_SIZE, weights.output_size],
            "activation": config.activation,
            "forward": (
                "(u, omega) = W2 act(W1 f + b1) + b2, f = [x - x_d0, u_d0, x - g*_0,"
                " wrap(psi - psi_d0), omega_d0, psi (-) psi_g*0] (m, m/s, rad, rad/s)"
            ),
            "yaw": {
                "weights": dataclasses.asdict(arguments.yaw_weights(scenario)),
                "goal_symmetries": [int(n) for n in arguments.goal_symmetries(scenario)],
            },
        }
    card: dict[str, Any] = {
        "format": "maples-policy-card-1",
        "architecture": architecture,
        "scenario": scenario.name,
        arguments.TRAINED_FOR_FIELD: arguments.trained_for(
            scenario, config.conditioning.ranges() if config.conditioned else None
        ),
        "config": config.to_dict(),
        "demonstrations": _demonstrations_card(
            recordings, fraction, data_stats, config, scenario.control_period
        ),
        "data": dict(
            data_stats,
            solves_per_s=data_stats["solves"] / max(data_stats["seconds"], 1e-9),
            samples_per_s=data_stats["samples"] / max(data_stats["seconds"], 1e-9),
            heldout_samples=len(heldout),
        ),
        "training": {
            "rounds_done": completed,
            "rounds": config.rounds,
            "optimizer_steps": int(scheduler.last_epoch),
            "wall_time_s": training_s,
            "complete": not stopped_early,
            "torch": torch.__version__,
        },
        "evaluation": {"heldout": final},
    }
    if buffer is not None and len(buffer) >= 10:  # the guarded policy's monitor (issue 15)
        try:
            card[monitor.CARD_FIELD] = _input_monitor(buffer, config).to_card()
        except ValueError as error:  # e.g. an input that never varies (one goal velocity)
            card[f"{monitor.CARD_FIELD}_missing"] = (
                f"{error}; fit one with `maples-drake input-monitor` from a dataset whose inputs"
                " vary"
            )
    policy_path = save_policy(out / POLICY_NPZ, weights, card)
    if config.evaluate_diagram and not stopped_early:
        card["evaluation"]["diagram_gate"] = _gate(weights, scenario, config)
        card["training"]["wall_time_with_evaluation_s"] = (
            elapsed_before + time.perf_counter() - session_start
        )
        policy_path = save_policy(out / POLICY_NPZ, weights, card)
    if export is not None:
        save_policy(export, weights, card)
    return TrainResult(weights=weights, policy_path=policy_path, card=card, log=log_rows)


def _input_monitor(buffer: ReplayBuffer, config: TrainConfig) -> monitor.InputMonitor:
    """The guarded policy's input monitor (:mod:`maples_drake.policy.monitor`) from the policy
    inputs of the replay buffer at the end of training: the newest ``replay_capacity`` samples,
    those of the last rounds, where the behaviour policy is mostly the policy itself."""
    rows = buffer.data[: buffer.size].numpy()
    arrays = {
        name: rows[:, where].reshape(buffer.size, *shape)
        for name, (where, shape) in buffer.layout.items()
    }
    samples = dataclasses.replace(buffer.template, **arrays)
    # The policy's inputs as training gives them (in the goal's moving frame where the samples
    # carry a goal velocity); the yaw policy's monitor is of its nine position inputs.
    features = samples.features()[:, : len(config.network_scales(False)[0])]
    return monitor.fit_monitor(
        features,
        np.asarray(config.network_scales(False)[0]),
        source=f"maples-drake train: the {buffer.size} samples of the replay buffer at the end",
    )


def _gate(weights: PolicyWeights, scenario: Scenario, config: TrainConfig) -> dict[str, Any]:
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.learning.evaluate import quality_gate

    packed = None
    if config.packed_goals_scenario and Path(config.packed_goals_scenario).is_file():
        packed = load_scenario(config.packed_goals_scenario)
    gate = quality_gate(weights, default=scenario, packed=packed)
    gate = copy.deepcopy(gate)
    gate["default"].pop("episodes_detail")
    return gate


def _resumed_recordings(
    stored: list[dict[str, Any]],
    given: Sequence[Recording] | None,
    scenario: Scenario,
    config: TrainConfig,
    checkpoint: Path,
) -> list[Recording]:
    """The recordings a resumed run trains on: the checkpoint's, read again from their files when
    none are given; else the given ones, which must have the checkpoint's contents in its order."""
    from maples_drake.base.errors import InputError

    if given is None:
        if not stored:
            return []
        paths = [entry["path"] for entry in stored]
        topic = next((entry["topic"] for entry in stored if entry.get("topic")), None)
        given = load_recordings(
            paths, scenario, max_goal_distance=config.max_goal_distance, topic=topic
        )

    def names(items: Sequence[str]) -> str:
        return ", ".join(items) if items else "none"

    if len(given) != len(stored):
        raise InputError(
            f"resuming with {len(given)} recording(s) ({names([str(r.path) for r in given])}),"
            f" but the checkpoint was trained on {len(stored)}"
            f" ({names([entry['path'] for entry in stored])}); resume with the same --demos",
            source=checkpoint,
        )
    for k, (recording, entry) in enumerate(zip(given, stored, strict=True)):
        if recording.goals_sha256 != entry.get("goals_sha256", ""):
            raise InputError(
                f"recording {k + 1} ({recording.path}) has goals CSV contents (sha256"
                f" {recording.goals_sha256[:12] or 'none'}) other than the checkpoint's (sha256"
                f" {entry.get('goals_sha256', '')[:12] or 'none'}); resume with the same --demos",
                source=checkpoint,
            )
        if recording.sha256 != entry["sha256"]:
            raise InputError(
                f"recording {k + 1} is {recording.path} (sha256 {recording.sha256[:12]}…), but"
                f" the checkpoint was trained on {entry['path']} (sha256"
                f" {entry['sha256'][:12]}…); resume with the same --demos",
                source=checkpoint,
            )
    return list(given)


def _demonstrations_card(
    recordings: Sequence[Recording],
    fraction: float,
    data_stats: dict[str, Any],
    config: TrainConfig,
    period: float,
) -> dict[str, Any]:
    """The card's account of the demonstrations: the synthetic fraction, how many of each kind
    were trained on, and per recording its file (name, path, sha256, rows), resampled steps,
    intended goal and the number of augmented demonstrations drawn from it (in turn)."""
    used, count = data_stats["recorded_demos"], len(recordings)
    return {
        "synthetic_fraction": fraction,
        "synthetic": data_stats["synthetic_demos"],
        "recorded": used,
        "max_goal_distance_m": config.max_goal_distance,
        "recordings": [
            dict(r.describe(period), demonstrations=used // count + (k < used % count))
            for k, r in enumerate(recordings)
        ],
    }


def _uniform(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows with the same keys (evaluation columns empty where not evaluated)."""
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    return [{k: row.get(k, "") for k in keys} for row in rows]
