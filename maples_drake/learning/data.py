"""Hamiltonian samples and their generation by Algorithm 1 (paper III-E, spec section 5).

Notation as in :mod:`maples_drake.ocp`. A *sample* is one MPC solve at a state ``x``: everything
the first-stage Hamiltonian

    ``H(x, u) = ℓ_0(x, u) + λ_0ᵀ c_0(u) + V_{x,1}ᵀ (x + δt u)``

needs, so training evaluates ``H(x, π_θ(·))`` in torch without calling the solver. The state
constraints contribute nothing at knot 0 (the solver's ``x_0`` is given, its multipliers there are
zero), so ``λ_0`` is the speed box's six multipliers. ``argmin_u H = u*_0`` at every stored sample
(the key identity, to solver tolerance). Samples also carry ``V_{xx,1}`` and ``x*_1`` for the
optional re-centred costate ``V_{x,1} + V_{xx,1} (x⁺ − x*_1)``, ``x⁺ = x + δt u*_0`` at a state
``x`` perturbed off the MPC path (spec section 5).

Generation follows Algorithm 1: draw a demonstration and its goal (synthetic reaches towards the
scenario's goals, augmented by scaling and rotating about the goal and by translating), start at
its first point plus noise, run the Kalman filter along it, solve AL-iLQR at every step, store a
sample, and step the point mass with the behaviour policy ``α u_mpc + (1 − α) π_θ`` plus noise.
Two drivers share :func:`samples_from_solution`, the one code path that turns an MPC problem and
its solution into samples:

- :func:`run_lockstep`, the fast driver: a vectorised point-mass loop that advances many
  demonstrations in lock-step and solves all their MPC problems as one
  :func:`~maples_drake.al_ilqr.solve_batch` per time step, warm-started from the shifted previous
  solution;
- :func:`run_diagram`, the full Drake diagram (UR5, differential IK) with the MPC inside the
  mixing block :class:`~maples_drake.systems.maples_policy.BehaviourController`.

Decisions where the paper and spec are silent:

- Each demonstration reaches for one goal (the paper trains "using only single goal at a time"),
  but its MPC sees the scene's whole goal set, moved with the demonstration by the same scaling,
  rotations and translation, and selects per knot the goal nearest the reference (spec 2), as the
  MPC does at run time. The samples' ``g*_0`` is then the goal the run-time policy is given (the
  one nearest ``x_{d,0}``), also while the reference passes another goal on its way, and the
  samples teach what the MPC does there (``DemoConfig.goal_set``; ``"own"`` = its goal only).
  Goals equally near (within :data:`GOAL_TIE_M`) go to the demonstration's own, else the first.
- Demonstrations of different lengths advance together; a finished one holds its last position
  (the operator rests there), which adds samples of the robot settling on the goal.
- A sample whose solve did not converge (after a cold retry) is not stored; nor is one whose
  problem holds a NaN or infinity (``invalid_input``, e.g. a behaviour policy that diverged): the
  drivers count both (``Rollout.unconverged``, ``Rollout.invalid_input``, and the figures of
  :func:`generate_dataset` and ``maples-drake generate``).
- Recorded demonstrations (``train --demos``, spec 7 CSVs at any sample rate) are read and checked
  by :func:`load_recordings` before training: a recording's goal is spec 8's intended goal, the
  scenario goal nearest its final position, and one ending more than ``max_goal_distance`` from
  every goal is an error naming the file (not skipped: a silently dropped file is a surprise). It
  is sampled every control period by :func:`demonstration_from_trajectory`, the operator source's
  sampling (linear interpolation of :meth:`OperatorTrajectory.position_at` at ``k·period`` from
  its first sample), and augmented by :func:`augment_demonstration`, the synthetic reaches' own
  augmentation. Recordings are used in turn (round-robin), each use freshly augmented, so every
  file counts equally; a round's synthetic share is drawn first (:func:`draw_demonstrations`).

Datasets are ``.npz`` files of the sample arrays, written atomically and read with
``allow_pickle=False`` and every shape checked. Nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from maples_drake import al_ilqr, ocp
from maples_drake.errors import InputError
from maples_drake.learning.arrays import load_npz, save_npz
from maples_drake.learning.policy import PolicyWeights, policy_features
from maples_drake.operators import (
    OperatorTrajectory,
    axis_angle_rotation,
    rotate_about_goal,
    scale_about_goal,
    synthetic_reach,
    translate,
)
from maples_drake.reference import (
    DEFAULT_JERK_PSD,
    DEFAULT_MEASUREMENT_STD,
    STATE_SIZE,
    initial_covariance,
    make_operator_filter,
)
from maples_drake.scenario import Scenario
from maples_drake.warm_start import WarmStartShift

#: Per-sample arrays and their shapes (after the leading sample axis).
SAMPLE_SHAPES: dict[str, tuple[int, ...]] = {
    "x": (3,),  # state where the MPC was solved, m
    "x_ref0": (3,),  # x_{d,0}, m
    "u_ref0": (3,),  # u_{d,0}, m/s
    "weight0": (),  # w_0
    "goal0": (3,),  # g*_0, m
    "goal_metric0": (3, 3),  # P̃_0 = R*ᵀ P R*
    "value_gradient1": (3,),  # V_{x,1}
    "speed_multipliers0": (6,),  # λ_0 of [u − u_max, −u − u_max]
    "u_star0": (3,),  # the MPC's u*_0, m/s
    "value_hessian1": (3, 3),  # V_{xx,1}
    "x_star1": (3,),  # x*_1, m
}
#: Per-sample integer labels: which demonstration (within the dataset) and which time step.
LABELS = ("demo", "step")
DATASET_FORMAT = "maples-hamiltonian-samples-1"


# ---------------------------------------------------------------------------------------------
# Samples
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HamiltonianSamples:
    """S Hamiltonian samples as a structure of arrays (numpy, or torch after :meth:`map`).

    Attributes:
        x, x_ref0, u_ref0, weight0, goal0, goal_metric0, value_gradient1, speed_multipliers0,
        u_star0, value_hessian1, x_star1: see :data:`SAMPLE_SHAPES`, each with a leading (S,).
        demo, step: (S,) integer labels.
        dt: MPC step δt (s). Q, R: (3, 3) weights. u_max: speed limit (m/s) or None.
    """

    x: Any
    x_ref0: Any
    u_ref0: Any
    weight0: Any
    goal0: Any
    goal_metric0: Any
    value_gradient1: Any
    speed_multipliers0: Any
    u_star0: Any
    value_hessian1: Any
    x_star1: Any
    demo: Any
    step: Any
    dt: float
    Q: Any
    R: Any
    u_max: float | None

    def __len__(self) -> int:
        return len(self.x)

    # -- the loss's ingredients ---------------------------------------------------------------

    def features(self, xp: ModuleType = np) -> Any:
        """Policy inputs ``[x − x_{d,0}, u_{d,0}, x − g*_0]`` (S, 9)."""
        return policy_features(self.x, self.x_ref0, self.u_ref0, self.goal0, xp)

    def recentred_value_gradient(self, x: Any) -> Any:
        """``V_{x,1} + V_{xx,1} (x + δt u*_0 − x*_1)`` (S, 3) at states x (S, 3) (spec section 5);
        at the stored states it is ``V_{x,1}`` itself."""
        offset = x + self.dt * self.u_star0 - self.x_star1  # (S, 3)
        return self.value_gradient1 + (self.value_hessian1 @ offset[..., None])[..., 0]

    def hamiltonian(self, u: Any, *, xp: ModuleType = np, x: Any = None) -> Any:
        """``H(x, u)`` (S,) for controls u (S, 3), via :func:`maples_drake.ocp.hamiltonian`.

        Args:
            u: (S, 3) controls (numpy or torch, like the samples).
            xp: numpy or torch.
            x: (S, 3) states to evaluate at instead of the stored ones; the costate is then
                re-centred (:meth:`recentred_value_gradient`).
        """
        value_gradient = self.value_gradient1 if x is None else self.recentred_value_gradient(x)
        return ocp.hamiltonian(
            u,
            x=self.x if x is None else x,
            x_ref=self.x_ref0,
            u_ref=self.u_ref0,
            weight=self.weight0,
            goal=self.goal0,
            goal_metric=self.goal_metric0,
            value_gradient_next=value_gradient,
            speed_multipliers=self.speed_multipliers0,
            state_constraint_term=0.0,
            Q=self.Q,
            R=self.R,
            dt=self.dt,
            u_max=self.u_max,
            xp=xp,
        )

    # -- arrays -------------------------------------------------------------------------------

    @staticmethod
    def array_names() -> tuple[str, ...]:
        return (*SAMPLE_SHAPES, *LABELS)

    def map(self, convert: Callable[[Any], Any]) -> HamiltonianSamples:
        """The samples with every array (Q and R included) passed through ``convert``, e.g.
        ``torch.from_numpy``."""
        arrays = {name: convert(getattr(self, name)) for name in (*self.array_names(), "Q", "R")}
        return dataclasses.replace(self, **arrays)

    def take(self, index: Any) -> HamiltonianSamples:
        """The samples at ``index`` (an index array, mask or slice along S)."""
        return dataclasses.replace(
            self, **{name: getattr(self, name)[index] for name in self.array_names()}
        )

    @staticmethod
    def concatenate(parts: Sequence[HamiltonianSamples]) -> HamiltonianSamples:
        """Samples of several parts that share δt, Q, R and u_max, in order."""
        first = parts[0]
        for part in parts[1:]:
            same = (
                part.dt == first.dt
                and part.u_max == first.u_max
                and np.array_equal(part.Q, first.Q)
                and np.array_equal(part.R, first.R)
            )
            if not same:
                raise ValueError("HamiltonianSamples.concatenate: dt, Q, R and u_max must agree")
        arrays = {
            name: np.concatenate([getattr(p, name) for p in parts]) for name in first.array_names()
        }
        return dataclasses.replace(first, **arrays)

    # -- files --------------------------------------------------------------------------------

    def save(self, path: str | Path) -> Path:
        """Write the samples as an ``.npz`` atomically (temporary file + ``os.replace``)."""
        arrays = {name: np.asarray(getattr(self, name)) for name in self.array_names()}
        arrays.update(
            dt=np.array(self.dt),
            Q=np.asarray(self.Q),
            R=np.asarray(self.R),
            u_max=np.array(np.nan if self.u_max is None else self.u_max),
            format=np.array(DATASET_FORMAT),
        )
        return save_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> HamiltonianSamples:
        """Read a dataset written by :meth:`save`; raises :class:`InputError` naming the file
        and array on a missing, corrupt, truncated or mismatched file."""
        spec: dict[str, tuple[tuple, str]] = {
            name: (("S", *shape), "f") for name, shape in SAMPLE_SHAPES.items()
        }
        spec.update({name: (("S",), "iu") for name in LABELS})
        spec.update(
            dt=((), "f"), Q=((3, 3), "f"), R=((3, 3), "f"), u_max=((), "f"), format=((), "U")
        )
        arrays = load_npz(path, spec, what="dataset", allow_nan=("u_max",))
        if str(arrays["format"]) != DATASET_FORMAT:
            raise InputError(
                f"unknown dataset format {str(arrays['format'])!r} (expected {DATASET_FORMAT!r})",
                source=path,
                field="format",
            )
        dt = float(arrays["dt"])
        if not dt > 0.0:
            raise InputError(f"must be positive, got {dt}", source=path, field="dt")
        u_max = float(arrays["u_max"])
        if not (math.isnan(u_max) or u_max > 0.0):
            raise InputError(
                f"must be positive or NaN (none), got {u_max}", source=path, field="u_max"
            )
        return cls(
            **{name: arrays[name] for name in cls.array_names()},
            dt=dt,
            Q=arrays["Q"],
            R=arrays["R"],
            u_max=None if math.isnan(u_max) else u_max,
        )


def samples_from_solution(
    batch: al_ilqr.ProblemBatch,
    solution: al_ilqr.BatchSolution,
    *,
    u_max: float | None,
    demo: np.ndarray | int = 0,
    step: np.ndarray | int = 0,
    with_hessian: bool = True,
) -> HamiltonianSamples:
    """The samples of B solved MPC problems: their first knot (the one code path of both drivers).

    Args:
        batch: the B problems as solved (``x0`` is where each sample's state ``x`` is).
        solution: their solution.
        u_max: the problems' speed limit (m/s) or None.
        demo, step: labels, (B,) or one for all.
        with_hessian: also store ``V_{xx,1}`` (else zeros).

    Returns:
        One sample per converged problem, in batch order.
    """
    B = batch.size
    if np.any(solution.state_multipliers[:, 0] != 0.0):  # the solver's convention, relied on
        raise ValueError("samples_from_solution: state multipliers at knot 0 must be zero")
    keep = solution.status == al_ilqr.SolverStatus.CONVERGED.value  # (B,)
    hessian = solution.value_hessian[:, 1] if with_hessian else np.zeros((B, 3, 3))
    samples = HamiltonianSamples(
        x=batch.x0,
        x_ref0=batch.x_ref[:, 0],
        u_ref0=batch.u_ref[:, 0],
        weight0=batch.weight[:, 0],
        goal0=batch.goal[:, 0],
        goal_metric0=batch.goal_metric[:, 0],
        value_gradient1=solution.value_gradient[:, 1],
        speed_multipliers0=solution.speed_multipliers[:, 0],
        u_star0=solution.u[:, 0],
        value_hessian1=hessian,
        x_star1=solution.x[:, 1],
        demo=np.broadcast_to(np.asarray(demo, dtype=np.int64), (B,)),
        step=np.broadcast_to(np.asarray(step, dtype=np.int64), (B,)),
        dt=float(batch.dt),
        Q=np.asarray(batch.Q, dtype=float),
        R=np.asarray(batch.R, dtype=float),
        u_max=u_max,
    )
    picked = samples.take(keep)
    return picked.map(np.array)  # own, contiguous copies (not views of the batch)


# ---------------------------------------------------------------------------------------------
# The MPC of a scenario
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MpcSetup:
    """What the data drivers take from a scenario: control period, MPC problem and solver, and
    the operator-reference model (spec sections 2-4)."""

    period: float
    dt: float
    horizon: int
    Q: np.ndarray
    R: np.ndarray
    P: np.ndarray
    alpha: float
    beta: float
    constraints: ocp.Constraints
    options: al_ilqr.SolverOptions
    reference_model: str = "constant_acceleration"
    jerk_psd: float = 10.0
    measurement_std: float = 0.001

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> MpcSetup:
        return cls(
            period=scenario.control_period,
            dt=scenario.mpc.dt,
            horizon=scenario.mpc.horizon,
            Q=scenario.Q(),
            R=scenario.R(),
            P=scenario.P(),
            alpha=scenario.weights.alpha,
            beta=scenario.weights.beta,
            constraints=scenario.mpc_constraints(),
            options=al_ilqr.SolverOptions(
                violation_tolerance=scenario.mpc.violation_tolerance,
                max_outer_iterations=scenario.mpc.max_outer_iterations,
            ),
            reference_model=scenario.estimator.reference_model,
            jerk_psd=scenario.estimator.jerk_psd,
            measurement_std=scenario.estimator.measurement_std,
        )

    @property
    def u_max(self) -> float | None:
        return self.constraints.u_max

    def limit(self, u: np.ndarray) -> np.ndarray:
        """Commands clipped to the speed box, as the controllers do."""
        return u if self.u_max is None else np.clip(u, -self.u_max, self.u_max)


def filter_positions_batch(
    positions: np.ndarray,
    dt: float,
    *,
    jerk_psd: float = DEFAULT_JERK_PSD,
    measurement_std: float = DEFAULT_MEASUREMENT_STD,
) -> np.ndarray:
    """:func:`maples_drake.reference.filter_positions` for M operators at once.

    Every operator's filter has the same model and starts from the same covariance, and every
    measurement is finite, so their covariances and Kalman gains ``K_k`` are one sequence: it is
    computed once with filterpy's filter, then ``s_k = F s_{k−1} + K_k (z_k − H F s_{k−1})`` is
    applied to all M operators together.

    Args:
        positions: (M, T, 3) finite measurements every ``dt`` seconds.

    Returns:
        (M, T, 9) posterior states ``[p, v, a]``, equal to ``filter_positions`` of each row.
    """
    positions = np.asarray(positions, dtype=float)
    if not np.all(np.isfinite(positions)):
        raise ValueError("filter_positions_batch: measurements must be finite")
    M, T, _ = positions.shape
    kf = make_operator_filter(dt, jerk_psd=jerk_psd, measurement_std=measurement_std)
    kf.P = initial_covariance(measurement_std)
    F, H = kf.F, kf.H
    states = np.zeros((M, T, STATE_SIZE))
    states[:, 0, :3] = positions[:, 0]  # at rest at the first measurement
    for k in range(1, T):
        kf.predict()
        kf.update(np.zeros(3), H=H)  # the gain does not depend on the measurement
        predicted = states[:, k - 1] @ F.T  # (M, 9)
        innovation = positions[:, k] - predicted[:, :3]  # (M, 3)
        states[:, k] = predicted + innovation @ kf.K.T
    return states


def operator_references(setup: MpcSetup, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman filter along each operator and the horizon reference at every step (spec 3).

    Args:
        positions: (M, T, 3) operator measurements, one per control period.

    Returns:
        x_ref (M, T, N+1, 3) and u_ref (M, T, N, 3): what
        :func:`maples_drake.reference.propagate_reference` gives from the filter's estimate at
        each step, in closed form ``x_{d,i} = p + iδt v + ½ (iδt)² a``, ``u_{d,i} = v + iδt a``.
    """
    estimates = filter_positions_batch(
        positions, setup.period, jerk_psd=setup.jerk_psd, measurement_std=setup.measurement_std
    )  # (M, T, 9) [p, v, a]
    p, v, a = estimates[..., None, 0:3], estimates[..., None, 3:6], estimates[..., None, 6:9]
    N = setup.horizon
    if setup.reference_model == "constant_position":
        x_ref = np.broadcast_to(p, (*positions.shape[:2], N + 1, 3)).copy()
        return x_ref, np.zeros((*positions.shape[:2], N, 3))
    if setup.reference_model == "constant_velocity":
        a = np.zeros_like(a)
    t = (np.arange(N + 1) * setup.dt)[:, None]  # (N+1, 1)
    x_ref = p + t * v + (0.5 * t * t) * a  # (M, T, N+1, 3)
    u_ref = v + t[:-1] * a  # (M, T, N, 3)
    return x_ref, u_ref


# ---------------------------------------------------------------------------------------------
# Demonstrations (Algorithm 1's SetOfDemoTraj)
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Demonstration:
    """One operator demonstration as the drivers replay it.

    Attributes:
        positions: (T, 3) operator measurements, one per control period, m.
        goal: (3,) its goal, m. goal_rotation: (3, 3) the goal's ``ᵍR_b``.
        start: (3,) where the robot (point mass) starts, m.
    """

    positions: np.ndarray
    goal: np.ndarray
    goal_rotation: np.ndarray
    start: np.ndarray
    goals: np.ndarray | None = None
    """(G, 3) the scene's goal set the MPC selects from (``goal`` among them), m; None = ``goal``
    alone."""
    goal_rotations: np.ndarray | None = None
    """(G, 3, 3) their ``ᵍR_b`` (with ``goals``)."""

    def goal_set(self) -> tuple[np.ndarray, np.ndarray]:
        """(G, 3) goals and (G, 3, 3) rotations the MPC selects from (its own goal if none)."""
        if self.goals is None:
            return self.goal[None], self.goal_rotation[None]
        return np.asarray(self.goals, dtype=float), np.asarray(self.goal_rotations, dtype=float)


GOAL_SETS = ("all", "own")


@dataclass(frozen=True)
class DemoConfig:
    """How demonstrations are drawn and augmented; ranges are (low, high), drawn uniformly."""

    mean_speed: tuple[float, float] = (0.15, 0.35)
    """Mean hand speed of the synthetic reach before scaling, m/s."""
    stop_distance: tuple[float, float] = (0.0, 0.045)
    """Where the hand stops short of the goal, m (before scaling)."""
    curvature: tuple[float, float] = (0.0, 0.3)
    """Lateral bump of the path as a fraction of its length."""
    max_pauses: int = 1
    """Hesitation pauses per reach, drawn from 0..max_pauses."""
    lead_time: tuple[float, float] = (0.0, 0.4)
    """Rest before the reach, s."""
    hold_time: tuple[float, float] = (1.0, 2.0)
    """Rest at the end of the reach, s."""
    tremor_std: tuple[float, float] = (0.0, 0.002)
    """Hand tremor, m."""
    scale: tuple[float, float] = (0.6, 1.4)
    """Scaling about the goal (distances and speeds)."""
    rotation_deg: float = 180.0
    """Rotation about the vertical through the goal, drawn from ±this, degrees."""
    tilt_deg: float = 20.0
    """Then a tilt about a random horizontal axis through the goal, up to this, degrees."""
    translation: tuple[float, float, float] = (0.1, 0.1, 0.05)
    """Translation of demonstration and goal: x, y from ±these, z from [0, this], m."""
    start_noise_std: float = 0.06
    """Algorithm 1's start noise: the robot starts at the first point plus N(0, σ²I), m."""
    goal_set: str = "all"
    """Goals the demonstration's MPC selects from, per knot the one nearest the reference:
    ``"all"`` = every goal of the scenario, moved with the demonstration (scaled, rotated and
    translated about its goal as the reach is); ``"own"`` = its own goal only."""


def demonstration_from_trajectory(
    trajectory: OperatorTrajectory,
    *,
    goal: np.ndarray,
    goal_rotation: np.ndarray | None = None,
    start: np.ndarray | None = None,
    period: float,
) -> Demonstration:
    """A trajectory sampled as the diagram's operator source samples it: at ``k·period`` from
    its first sample, k = 0..floor(duration/period). ``start`` defaults to its first point."""
    steps = int(math.floor(trajectory.duration / period + 1e-9))
    positions = trajectory.position_at(trajectory.start_time + period * np.arange(steps + 1))
    return Demonstration(
        positions=positions,
        goal=np.asarray(goal, dtype=float),
        goal_rotation=np.eye(3) if goal_rotation is None else np.asarray(goal_rotation, float),
        start=positions[0].copy() if start is None else np.asarray(start, dtype=float),
    )


def sample_demonstrations(
    scenario: Scenario,
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
) -> list[Demonstration]:
    """``count`` augmented synthetic reaches towards the scenario's goals.

    Each: a goal drawn uniformly; a :func:`~maples_drake.operators.synthetic_reach` from the
    scenario's operator start (default the home tool position) with its parameters drawn from
    ``config``; then scaled about the goal, rotated about the vertical through it, tilted, and
    translated together with the goal (and with the other goals, for ``goal_set="all"``); the
    robot starts at the first point plus noise.
    """
    goals, rotations = scenario.goal_positions(), scenario.goal_rotations()
    s = scenario.operator.synthetic
    home = np.array(s.start, dtype=float) if s.start else scenario.robot.home_tool_position()
    c = config
    if c.goal_set not in GOAL_SETS:
        raise ValueError(f"DemoConfig.goal_set must be one of {GOAL_SETS}, got {c.goal_set!r}")
    demos = []
    for _ in range(count):
        j = int(rng.integers(len(goals)))
        goal = goals[j]
        reach = synthetic_reach(
            home,
            goal,
            rng=rng,
            mean_speed=rng.uniform(*c.mean_speed),
            stop_distance=c.stop_distance,
            curvature=c.curvature,
            pauses=int(rng.integers(c.max_pauses + 1)),
            lead_time=rng.uniform(*c.lead_time),
            hold_time=rng.uniform(*c.hold_time),
            tremor_std=rng.uniform(*c.tremor_std),
        )
        demos.append(
            augment_demonstration(
                reach, j, goals, rotations, rng, c, period=scenario.control_period
            )
        )
    return demos


def augment_demonstration(
    trajectory: OperatorTrajectory,
    goal_index: int,
    goals: np.ndarray,
    rotations: np.ndarray,
    rng: np.random.Generator,
    config: DemoConfig,
    *,
    period: float,
) -> Demonstration:
    """Algorithm 1's augmentation of one reach for goal ``goals[goal_index]``, as a demonstration.

    Scaled about the goal, rotated about the vertical through it, tilted about a random horizontal
    axis through it, and translated together with the goal (and with the other goals, for
    ``goal_set="all"``), then sampled every ``period`` (:func:`demonstration_from_trajectory`);
    the robot starts at the first point plus noise. Draws, in this order: scale, angle, heading,
    tilt, offset (3), start noise (3) — synthetic reaches and recordings share it.

    Args:
        trajectory: the reach (synthetic or recorded), m.
        goal_index: index of its goal in ``goals``.
        goals: (G, 3) the scene's goals, m. rotations: (G, 3, 3) their ``ᵍR_b``.
        rng: the generator drawn from. config: the augmentation ranges.
        period: control period, s.
    """
    c, j = config, goal_index
    goal = goals[j]
    reach = trajectory
    scale = rng.uniform(*c.scale)
    reach = scale_about_goal(reach, goal, scale)
    angle = math.radians(rng.uniform(-c.rotation_deg, c.rotation_deg))
    heading = rng.uniform(0.0, 2.0 * math.pi)
    tilt_axis = np.array([math.cos(heading), math.sin(heading), 0.0])
    tilt = math.radians(rng.uniform(0.0, c.tilt_deg))
    reach = rotate_about_goal(reach, goal, angle)
    reach = rotate_about_goal(reach, goal, tilt, axis=tilt_axis)
    rotation = axis_angle_rotation(tilt_axis, tilt) @ axis_angle_rotation([0, 0, 1], angle)
    tx, ty, tz = c.translation
    offset = np.array([rng.uniform(-tx, tx), rng.uniform(-ty, ty), rng.uniform(0.0, tz)])
    reach = translate(reach, offset)
    demo = demonstration_from_trajectory(
        reach,
        goal=goal + offset,
        goal_rotation=rotations[j] @ rotation.T,  # the goal frame turns with the scene
        period=period,
    )
    start = demo.positions[0] + c.start_noise_std * rng.standard_normal(3)
    demo = dataclasses.replace(demo, start=start)
    if c.goal_set == "all":  # the scene moves as a whole: g + offset + Rot (s (g_i − g))
        moved = goal + offset + (scale * (goals - goal)) @ rotation.T  # (G, 3)
        moved[j] = demo.goal  # exactly the demonstration's goal
        demo = dataclasses.replace(demo, goals=moved, goal_rotations=rotations @ rotation.T)
    return demo


# ---------------------------------------------------------------------------------------------
# Recorded demonstrations (maples-drake train --demos)
# ---------------------------------------------------------------------------------------------

#: The default of ``max_goal_distance`` (m): synthetic reaches stop up to 4.5 cm short of the
#: goal, 6.3 cm after the largest scaling; a recording that ends farther than this from every goal
#: is taken as one that reached for none of the scenario's goals (or for another scene).
MAX_GOAL_DISTANCE_M = 0.10


@dataclass(frozen=True)
class Recording:
    """An operator recording (spec 7 CSV) as training uses it.

    Attributes:
        path: the file, as given. sha256: hex SHA-256 of its bytes.
        trajectory: its samples (any sample rate).
        goal_index: its intended goal: the scenario goal nearest its final position (spec 8).
        goal_distance: distance of the final position from that goal, m.
    """

    path: Path
    sha256: str
    trajectory: OperatorTrajectory
    goal_index: int
    goal_distance: float

    @property
    def rows(self) -> int:
        """Samples (CSV rows) in the file."""
        return len(self.trajectory.t)

    def steps(self, period: float) -> int:
        """Samples after resampling every ``period`` s (:func:`demonstration_from_trajectory`)."""
        return int(math.floor(self.trajectory.duration / period + 1e-9)) + 1

    def describe(self, period: float) -> dict[str, Any]:
        """The card's entry: name, path, sha256, rows, duration, steps, intended goal."""
        return {
            "name": self.path.name,
            "path": str(self.path),
            "sha256": self.sha256,
            "rows": self.rows,
            "duration_s": self.trajectory.duration,
            "steps": self.steps(period),
            "goal": self.goal_index,
            "goal_distance_m": self.goal_distance,
        }


def recording_paths(paths: Sequence[str | Path]) -> list[Path]:
    """The CSV files named by ``paths``: each a file, or a folder meaning its ``*.csv`` (sorted,
    not recursive), in the order given.

    Raises:
        InputError: naming the path for a missing path, a folder without CSV files, no paths at
            all, or a file named twice.
    """
    if not paths:
        raise InputError("no recordings given", source="--demos")
    files: list[Path] = []
    for given in map(Path, paths):
        if given.is_dir():
            found = sorted(p for p in given.glob("*.csv") if p.is_file())
            if not found:
                raise InputError("the folder holds no *.csv recordings", source=given)
            files.extend(found)
        elif given.is_file():
            files.append(given)
        else:
            raise InputError("no such file or folder", source=given)
    seen: dict[Path, Path] = {}
    for file in files:
        key = file.resolve()
        if key in seen:
            raise InputError(f"named twice (also as {seen[key]})", source=file)
        seen[key] = file
    return files


def load_recordings(
    paths: Sequence[str | Path],
    scenario: Scenario,
    *,
    max_goal_distance: float = MAX_GOAL_DISTANCE_M,
) -> list[Recording]:
    """Read and check every recording before anything is trained or written.

    Each file is read by :func:`~maples_drake.operators.read_operator_csv` (its checks and
    messages), must span at least one control period, and must end within ``max_goal_distance``
    (m) of a scenario goal; the nearest is its intended goal (spec 8).

    Args:
        paths: files or folders (:func:`recording_paths`).
        scenario: the scenario trained on (goals, control period).
        max_goal_distance: the largest distance of a recording's end from its goal, m.

    Raises:
        InputError: naming the file (and line and field, from the CSV reader) of the first bad one.
    """
    import hashlib

    from maples_drake.operators import read_operator_csv

    goals = scenario.goal_positions()
    period = scenario.control_period
    recordings = []
    for path in recording_paths(paths):
        try:
            digest = hashlib.sha256(path.read_bytes()).hexdigest()
        except OSError as error:
            raise InputError(f"cannot read the file: {error}", source=path) from None
        trajectory = read_operator_csv(path)
        if trajectory.duration < period - 1e-9:
            raise InputError(
                f"spans {trajectory.duration:g} s, less than one control period ({period:g} s)",
                source=path,
                field="t",
            )
        distances = np.linalg.norm(goals - trajectory.positions[-1], axis=-1)  # (G,)
        j = int(np.argmin(distances))
        if distances[j] > max_goal_distance:
            end = ", ".join(f"{v:.3f}" for v in trajectory.positions[-1])
            raise InputError(
                f"the recording ends at ({end}) m, {distances[j]:.3f} m from the nearest goal "
                f"{j} ({', '.join(f'{v:.3f}' for v in goals[j])}), farther than "
                f"max_goal_distance = {max_goal_distance:g} m: it reached for none of the "
                "scenario's goals",
                source=path,
            )
        recordings.append(Recording(path, digest, trajectory, j, float(distances[j])))
    return recordings


def recording_demonstration(recording: Recording, scenario: Scenario) -> Demonstration:
    """A recording as it is, without augmentation: sampled every control period as the operator
    source samples it (:func:`demonstration_from_trajectory`), for its intended goal, the MPC
    selecting among all the scenario's goals; the robot starts at its first point."""
    goals, rotations = scenario.goal_positions(), scenario.goal_rotations()
    j = recording.goal_index
    demo = demonstration_from_trajectory(
        recording.trajectory,
        goal=goals[j],
        goal_rotation=rotations[j],
        period=scenario.control_period,
    )
    return dataclasses.replace(demo, goals=goals, goal_rotations=rotations)


def recorded_demonstrations(
    scenario: Scenario,
    recordings: Sequence[Recording],
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
    *,
    first: int = 0,
) -> list[Demonstration]:
    """``count`` augmented demonstrations from recordings, taken in turn (round-robin from the
    ``first``-th use on), each with fresh augmentation (:func:`augment_demonstration`, the same
    as the synthetic reaches')."""
    goals, rotations = scenario.goal_positions(), scenario.goal_rotations()
    if config.goal_set not in GOAL_SETS:
        raise ValueError(f"DemoConfig.goal_set must be one of {GOAL_SETS}, got {config.goal_set!r}")
    demos = []
    for k in range(count):
        recording = recordings[(first + k) % len(recordings)]
        demos.append(
            augment_demonstration(
                recording.trajectory,
                recording.goal_index,
                goals,
                rotations,
                rng,
                config,
                period=scenario.control_period,
            )
        )
    return demos


def synthetic_count(count: int, synthetic_fraction: float) -> int:
    """How many of ``count`` demonstrations are synthetic: ``synthetic_fraction · count``
    rounded to the nearest integer (halves up)."""
    return int(math.floor(synthetic_fraction * count + 0.5))


def draw_demonstrations(
    scenario: Scenario,
    count: int,
    rng: np.random.Generator,
    config: DemoConfig = DemoConfig(),
    *,
    recordings: Sequence[Recording] = (),
    synthetic_fraction: float = 1.0,
    first_recorded: int = 0,
) -> tuple[list[Demonstration], int]:
    """One round's demonstrations: :func:`synthetic_count` synthetic reaches
    (:func:`sample_demonstrations`) first, then augmented recordings
    (:func:`recorded_demonstrations`, from their ``first_recorded``-th use on).

    With no recordings (``synthetic_fraction = 1``) this is exactly
    ``sample_demonstrations(scenario, count, rng, config)``, draw for draw.

    Returns:
        (demonstrations, number of recorded ones).
    """
    synthetic = synthetic_count(count, synthetic_fraction)
    if synthetic < count and not recordings:
        raise ValueError("draw_demonstrations: synthetic_fraction < 1 needs recordings")
    demos = sample_demonstrations(scenario, synthetic, rng, config) if synthetic else []
    recorded = count - synthetic
    if recorded:
        demos += recorded_demonstrations(
            scenario, recordings, recorded, rng, config, first=first_recorded
        )
    return demos, recorded


# ---------------------------------------------------------------------------------------------
# The fast driver: many demonstrations in lock-step, one batched solve per step
# ---------------------------------------------------------------------------------------------

#: A batched policy: features (M, 9) -> commands (M, 3).
BatchPolicy = Callable[[np.ndarray], np.ndarray]


@dataclass
class Rollout:
    """What a driver produced.

    Attributes:
        states: (M, T+1, 3) robot (point-mass or tool) positions; ``states[:, 0]`` the starts.
        commands: (M, T, 3) commands applied.
        samples: the Hamiltonian samples (None when not recorded).
        solves: MPC problems solved (cold retries included). unconverged: samples dropped because
        the solve did not converge. invalid_input: samples dropped because the problem held a NaN
        or infinity (not solved). solve_seconds: time in the solver. seconds: the driver's whole
        wall time.
    """

    states: np.ndarray
    commands: np.ndarray
    samples: HamiltonianSamples | None
    solves: int = 0
    unconverged: int = 0
    invalid_input: int = 0
    solve_seconds: float = 0.0
    seconds: float = 0.0


def _pad(demos: Sequence[Demonstration]) -> np.ndarray:
    """(M, T, 3) positions, shorter demonstrations holding their last position."""
    T = max(len(d.positions) for d in demos)
    out = np.empty((len(demos), T, 3))
    for m, d in enumerate(demos):
        out[m, : len(d.positions)] = d.positions
        out[m, len(d.positions) :] = d.positions[-1]
    return out


def solve_with_retry(
    batch: al_ilqr.ProblemBatch,
    options: al_ilqr.SolverOptions,
    warm_start: al_ilqr.WarmStart | None,
) -> tuple[al_ilqr.BatchSolution, int]:
    """:func:`~maples_drake.al_ilqr.solve_batch`, then a cold solve of the problems whose warm
    start did not converge (as the MPC controller does; not those whose input is invalid).
    Returns the merged solution and the number of problems solved in all."""
    solution = al_ilqr.solve_batch(batch, options, warm_start)
    bad = (solution.status != al_ilqr.SolverStatus.CONVERGED.value) & (
        solution.status != al_ilqr.SolverStatus.INVALID_INPUT.value
    )
    if warm_start is None or not bad.any():
        return solution, batch.size
    index = np.flatnonzero(bad)
    sub_batch = dataclasses.replace(
        batch,
        **{
            name: getattr(batch, name)[index]
            for name in ("x0", "x_ref", "u_ref", "weight", "goal", "goal_metric")
        },
    )
    retry = al_ilqr.solve_batch(sub_batch, options)

    changes: dict[str, Any] = {"solve_ms": solution.solve_ms + retry.solve_ms}
    for item in dataclasses.fields(solution):
        value = getattr(solution, item.name)
        if isinstance(value, np.ndarray) and value.ndim and len(value) == batch.size:
            merged = np.array(value)
            merged[index] = getattr(retry, item.name)
            changes[item.name] = merged
        elif callable(value):  # a lazily computed per-problem array (e.g. V_xx)
            changes[item.name] = functools.partial(
                _merge_lazy, value, getattr(retry, item.name), index
            )
    merged_solution = dataclasses.replace(solution, **changes)
    return merged_solution, batch.size + len(index)


def _merge_lazy(whole: Callable, part: Callable, index: np.ndarray) -> np.ndarray:
    merged = np.array(whole())
    merged[index] = part()
    return merged


#: Goals nearer than the nearest plus this count as equally near (m): far above rounding, far below
#: anything physical. Among equally near goals the demonstration's own is taken, else the first,
#: so the choice does not depend on rounding (e.g. at the home pose, midway between two blocks) and
#: translating a scene translates its rollouts exactly.
GOAL_TIE_M = 1e-9


def _goal_sets(setup: MpcSetup, demos: Sequence[Demonstration]) -> tuple[np.ndarray, np.ndarray]:
    """(M, G, 3) goal sets and (M, G, 3, 3) metrics ``R_jᵀ P R_j`` of the demonstrations, each
    one's own goal first (then the rest of its set, in order); a smaller set is padded with copies
    of the own goal, which are never selected."""
    sets = []
    for d in demos:
        goals, rotations = d.goal_set()
        others = ~np.all(goals == d.goal, axis=1)
        sets.append(
            (
                np.concatenate([d.goal[None], goals[others]]),
                np.concatenate([d.goal_rotation[None], rotations[others]]),
            )
        )
    G = max(len(goals) for goals, _ in sets)
    goal_sets = np.empty((len(demos), G, 3))
    rotation_sets = np.empty((len(demos), G, 3, 3))
    for m, (d, (goals, rotations)) in enumerate(zip(demos, sets, strict=True)):
        goal_sets[m], rotation_sets[m] = d.goal, d.goal_rotation
        goal_sets[m, : len(goals)], rotation_sets[m, : len(goals)] = goals, rotations
    metric_sets = np.swapaxes(rotation_sets, -1, -2) @ setup.P @ rotation_sets
    return goal_sets, metric_sets


def nearest_goals(references: np.ndarray, goal_sets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per reference point the index of the nearest goal of its set and the distance to it.

    Args:
        references: (M, K, 3) reference points.
        goal_sets: (M, G, 3) goals, the demonstration's own first (:func:`_goal_sets`).

    Returns:
        index (M, K) and distance (M, K): the first goal within :data:`GOAL_TIE_M` of the nearest.
    """
    distances = np.linalg.norm(references[:, :, None] - goal_sets[:, None], axis=-1)  # (M, K, G)
    near = distances <= distances.min(axis=-1, keepdims=True) + GOAL_TIE_M
    index = np.argmax(near, axis=-1)  # the first True
    return index, np.take_along_axis(distances, index[..., None], axis=-1)[..., 0]


def run_lockstep(
    setup: MpcSetup,
    demos: Sequence[Demonstration],
    *,
    policy: BatchPolicy | None = None,
    alpha: float = 1.0,
    step_noise_std: float = 0.0,
    rng: np.random.Generator | None = None,
    record: bool = True,
    with_hessian: bool = True,
    demo_labels: np.ndarray | None = None,
) -> Rollout:
    """Algorithm 1's inner loop for M demonstrations at once on the point mass.

    At every control step k: build the M MPC problems at the current states, solve them as one
    batch (warm-started from the shifted previous solutions), store their samples, and step
    ``x ← x + period (α u*_0 + (1 − α) π(f)) + N(0, σ²I)`` with the policy's command clipped to
    the speed box. With ``alpha = 0`` and ``record=False`` no MPC is solved (a pure policy
    rollout).

    Args:
        setup: the scenario's MPC.
        demos: the demonstrations; each one's MPC selects per knot the goal of its goal set
            (:meth:`Demonstration.goal_set`) nearest the reference, as the policy's ``g*_0``.
        policy: batched policy (features (M, 9) → (M, 3)); required when ``alpha < 1``.
        alpha: the mixing weight of the MPC in [0, 1].
        step_noise_std: σ of the state noise per step, m.
        rng: generator of that noise (required when σ > 0).
        record: store the samples.
        with_hessian: store ``V_{xx,1}`` too.
        demo_labels: (M,) labels for the samples' ``demo`` (default 0..M-1).
    """
    start = time.perf_counter()
    if alpha < 1.0 and policy is None:
        raise ValueError("run_lockstep: a policy is needed when alpha < 1")
    M = len(demos)
    positions = _pad(demos)  # (M, T, 3)
    T = positions.shape[1]
    x_ref, u_ref = operator_references(setup, positions)  # (M, T, N+1, 3), (M, T, N, 3)
    goal_sets, metric_sets = _goal_sets(setup, demos)  # (M, G, 3), (M, G, 3, 3)
    labels = np.arange(M) if demo_labels is None else np.asarray(demo_labels)
    rows = np.arange(M)[:, None]  # (M, 1)

    x = np.stack([d.start for d in demos]).astype(float)  # (M, 3)
    states = np.empty((M, T + 1, 3))
    commands = np.empty((M, T, 3))
    states[:, 0] = x
    parts: list[HamiltonianSamples] = []
    warm = None
    shift = WarmStartShift(horizon=setup.horizon, dt=setup.dt, period=setup.period)
    solves, solve_seconds, unconverged, invalid = 0, 0.0, 0, 0
    solve_mpc = record or alpha > 0.0
    for k in range(T):
        # Eq. 2 per knot: the goal nearest the reference, its weight and metric.
        nearest, distance = nearest_goals(x_ref[:, k], goal_sets)  # (M, N+1) each
        weight = ocp.goal_weight(distance, setup.alpha, setup.beta)
        goal_knots = goal_sets[rows, nearest]  # (M, N+1, 3)
        if solve_mpc:
            batch = al_ilqr.ProblemBatch(
                dt=setup.dt,
                x0=x,
                x_ref=x_ref[:, k],
                u_ref=u_ref[:, k],
                weight=weight,
                goal=goal_knots,
                goal_metric=metric_sets[rows, nearest],  # (M, N+1, 3, 3)
                Q=setup.Q,
                R=setup.R,
                constraints=setup.constraints,
            )
            tic = time.perf_counter()
            solution, count = solve_with_retry(batch, setup.options, warm)
            solve_seconds += time.perf_counter() - tic
            solves += count
            warm = shift(solution)  # by one control period (one knot when it is dt)
            if record:
                part = samples_from_solution(
                    batch,
                    solution,
                    u_max=setup.u_max,
                    demo=labels,
                    step=k,
                    with_hessian=with_hessian,
                )
                invalid_now = _count_invalid(solution)
                invalid += invalid_now
                unconverged += M - len(part) - invalid_now
                parts.append(part)
            u_mpc = solution.u[:, 0]  # (M, 3)
        if alpha >= 1.0:
            u = u_mpc
        else:
            features = policy_features(x, x_ref[:, k, 0], u_ref[:, k, 0], goal_knots[:, 0])
            u_policy = setup.limit(policy(features))  # (M, 3)
            u = u_policy if alpha <= 0.0 else alpha * u_mpc + (1.0 - alpha) * u_policy
        x = x + setup.period * u
        if step_noise_std > 0.0:
            x = x + step_noise_std * rng.standard_normal(x.shape)
        commands[:, k] = u
        states[:, k + 1] = x
    samples = HamiltonianSamples.concatenate(parts) if parts else None
    return Rollout(
        states=states,
        commands=commands,
        samples=samples,
        solves=solves,
        unconverged=unconverged,
        invalid_input=invalid,
        solve_seconds=solve_seconds,
        seconds=time.perf_counter() - start,
    )


def _count_invalid(solution: al_ilqr.BatchSolution) -> int:
    """How many problems of a solved batch were not solved because their input is not finite."""
    return int(np.count_nonzero(solution.status == al_ilqr.SolverStatus.INVALID_INPUT.value))


def evaluate_point_mass(
    setup: MpcSetup,
    demos: Sequence[Demonstration],
    policy: BatchPolicy,
    *,
    success_radius: float = 0.01,
) -> dict[str, float]:
    """The policy alone driving the point mass along each demonstration.

    Returns ``final_error_m_median``, ``final_error_m_p90``, ``success_rate`` (final position
    within ``success_radius`` of the demonstration's goal) and ``count``."""
    rollout = run_lockstep(setup, demos, policy=policy, alpha=0.0, record=False)
    goals = np.stack([d.goal for d in demos])
    errors = np.linalg.norm(rollout.states[:, -1] - goals, axis=-1)
    return {
        "final_error_m_median": float(np.median(errors)),
        "final_error_m_p90": float(np.quantile(errors, 0.9)),
        "success_rate": float(np.mean(errors <= success_radius)),
        "count": len(demos),
    }


# ---------------------------------------------------------------------------------------------
# The diagram driver: the full Drake diagram with the MPC in the mixing block
# ---------------------------------------------------------------------------------------------


def run_diagram(
    scenario: Scenario,
    *,
    policy: PolicyWeights | None = None,
    alpha: float = 1.0,
    noise_std: float = 0.0,
    seed: int = 0,
    operator: OperatorTrajectory | None = None,
    with_hessian: bool = True,
    demo_label: int = 0,
) -> Rollout:
    """One episode of the full diagram (UR5, differential IK) with Algorithm 1's behaviour policy.

    The controller block is a :class:`~maples_drake.systems.maples_policy.BehaviourController`:
    the scenario's AL-iLQR MPC mixed with the policy, ``α u_mpc + (1 − α) π_θ`` plus command noise
    of ``noise_std / period`` (m/s, i.e. ``noise_std`` metres per step). The simulator advances one
    control period at a time; before each controller update the driver reads the inputs the
    controller is about to see, after it the solution the MPC computed from them (the state the
    block's ``value_gradient``/``speed_multipliers``/``solver_status`` ports show), and turns the
    pair into a sample with :func:`samples_from_solution`.
    """
    from pydrake.systems.analysis import Simulator

    from maples_drake.diagram import build_diagram
    from maples_drake.systems.maples_policy import make_behaviour_controller

    start = time.perf_counter()
    block = make_behaviour_controller(
        scenario, policy=policy, alpha=alpha, noise_std=noise_std, noise_seed=seed
    )
    maples = build_diagram(scenario, controller=block, operator=operator)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    context = block.GetMyContextFromRoot(simulator.get_context())
    period = scenario.control_period
    steps = int(math.floor(maples.duration() / period + 1e-9))
    parts, states, commands = [], [], []
    solves, solve_seconds, unconverged, invalid = 0, 0.0, 0, 0
    for k in range(steps + 1):
        simulator.AdvanceTo(k * period)  # stops before the controller's update at k·period
        inputs = block.read_inputs(context)
        states.append(inputs.x.copy())
        if k == steps:
            break
        simulator.AdvanceTo((k + 0.5) * period)  # runs the update at k·period
        solution = block.last_solution(context)
        if not np.array_equal(solution.x[0, 0], inputs.x):
            raise RuntimeError("run_diagram: the MPC solved at another state than was read")
        solves += 1
        solve_seconds += 1e-3 * solution.solve_ms
        part = samples_from_solution(
            block.problem(inputs),
            solution,
            u_max=scenario.constraints.u_max,
            demo=demo_label,
            step=k,
            with_hessian=with_hessian,
        )
        invalid_now = _count_invalid(solution)
        invalid += invalid_now
        unconverged += 1 - len(part) - invalid_now
        parts.append(part)
        commands.append(block.last_command(context))
    return Rollout(
        states=np.array(states)[None],
        commands=np.array(commands)[None],
        samples=HamiltonianSamples.concatenate(parts),
        solves=solves,
        unconverged=unconverged,
        invalid_input=invalid,
        solve_seconds=solve_seconds,
        seconds=time.perf_counter() - start,
    )


# ---------------------------------------------------------------------------------------------
# Datasets (maples-drake generate)
# ---------------------------------------------------------------------------------------------


def generate_dataset(
    scenario: Scenario,
    *,
    demos: int,
    seed: int = 0,
    driver: str = "fast",
    alpha: float = 1.0,
    policy: PolicyWeights | None = None,
    step_noise_std: float = 0.0,
    config: DemoConfig = DemoConfig(),
    chunk: int = 256,
    progress: bool = False,
) -> tuple[HamiltonianSamples, dict[str, Any]]:
    """Samples of ``demos`` demonstrations and the generation figures.

    ``driver="fast"`` draws augmented synthetic demonstrations (:func:`sample_demonstrations`)
    and runs them ``chunk`` at a time in lock-step (:func:`run_lockstep`); ``driver="diagram"``
    simulates the full diagram once per scenario seed ``seed, seed+1, …`` (the scenario's own
    synthetic operators, robot from its home pose; :func:`run_diagram`).

    Returns:
        (samples, stats) with stats ``demos, samples, solves, unconverged, invalid_input,
        seconds, solve_seconds, samples_per_s, solves_per_s, driver`` (``unconverged`` and
        ``invalid_input``: the samples dropped, see :class:`Rollout`).
    """
    from tqdm import tqdm

    if driver not in ("fast", "diagram"):
        raise ValueError(f"generate_dataset: driver must be 'fast' or 'diagram', got {driver!r}")
    if alpha < 1.0 and policy is None:
        raise ValueError("generate_dataset: alpha < 1 needs a policy")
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
    }
    return samples, stats
