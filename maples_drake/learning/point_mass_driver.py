"""The fast data driver: many demonstrations in lock-step on the point mass, one batched solve per
step (Algorithm 1's inner loop, paper III-E).

:func:`run_lockstep` advances M demonstrations together on the point-mass model of eq. 3 and solves
all their MPC problems as one :func:`~maples_drake.solver.al_ilqr.solve_batch` per time step,
warm-started from the previous solution advanced by one control period, storing the samples
(:func:`~maples_drake.learning.samples.samples_from_solution`); :func:`evaluate_point_mass` runs
a policy alone the same way. :class:`MpcSetup` is what it takes from a scenario, and
:func:`operator_references` the Kalman reference of many operators at once (docs/solver.md, 'The operator reference').

Decisions where the paper and spec are silent:

- Each demonstration's MPC selects per knot, among its goal set
  (:meth:`~maples_drake.learning.demonstrations.Demonstration.goal_set`), the goal nearest the
  reference, as at run time. The samples' ``g*_0`` is then the goal the run-time policy is given
  (the one nearest ``x_{d,0}``), also while the reference passes another goal on its way, and the
  samples teach what the MPC does there. Goals equally near (within :data:`GOAL_TIE_M`) go to the
  demonstration's own, else the first.
- Demonstrations of different lengths advance together; a finished one holds its last position
  (the operator rests there, :func:`~maples_drake.learning.demonstrations.pad_positions`), which
  adds samples of the robot settling on the goal.
- **A demonstration's run does not depend on its batch**: its samples, states and commands are
  bit for bit the same alone or beside any others, with any number of numba threads. Nothing it
  computes reads another row: the filters and the policy's forward use
  :func:`~maples_drake.base.rowwise.row_products` (BLAS's ``@`` gives a row bits that depend on
  the other rows), and the solver solves each problem on its own. Across machines (another CPU,
  BLAS or numpy build) the results agree to rounding, not bit for bit.
- **Yaw mode** (``MpcSetup.yaw`` set, from a scenario with ``yaw.enabled``): the point mass
  also turns, ``ψ ← ψ + period ω``; the operator's yaw goes through the estimator's yaw filter
  (:func:`yaw_references`; the same constant-acceleration model, initialised at rest at the first
  sample), and a demonstration without yaw input has, as at run time, the robot's current yaw at
  rest as its reference. Each step solves the position batch and the yaw batch
  (:func:`maples_drake.solver.yaw_lq.solve_yaw_batch`, branch fixed by
  :func:`maples_drake.solver.ocp_yaw.fix_branches` from each robot yaw, with the grasp yaw and symmetry
  of each knot's nearest goal): the 4-D MPC. The behaviour policy is the yaw policy (12 inputs,
  ``(u, ω)``).
- **Moving goals** (demonstrations with a ``goal_velocity``: a scenario's goals with
  ``velocity``, a recording with a goals CSV, the conditioned policy's draws): the goal set moves
  at its ``goal_velocity``: at step k (time ``k·period`` from the episode start) the goals are at
  ``g + k·period·v`` and the MPC predicts them at constant velocity over its horizon,
  ``+ i·δt·v`` at knot i, exactly as the goal weight block does at run time (and as the diagram
  driver's goals move, ``g(t) = position + t·velocity``). Once any demonstration of a batch has a
  goal velocity (zero included) every sample carries ``goal_velocity0`` (``v̂`` of
  :func:`~maples_drake.policy.network.goal_velocity_feature`) and the behaviour policy runs in the
  goal's moving frame, as the block does; with none, the samples are the paper's, bit for bit.
- **The conditioned policy** (demonstrations with a ``tuning``, issues 24 and 25): each
  demonstration's MPC has its own α, β and P = ρ Q (:func:`conditioned_problem`). The behaviour
  policy and the samples get the 18 inputs of
  :func:`maples_drake.policy.network.conditioned_features`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Scenario
from maples_drake.base.rowwise import row_products
from maples_drake.base.yaw import grasp_yaw_error, wrap
from maples_drake.learning.demonstrations import Demonstration, goals_at, pad_positions
from maples_drake.learning.samples import (
    HamiltonianSamples,
    Rollout,
    count_invalid,
    samples_from_solution,
)
from maples_drake.model.reference import (
    DEFAULT_JERK_PSD,
    DEFAULT_MEASUREMENT_STD,
    STATE_SIZE,
    YAW_STATE_SIZE,
    initial_covariance,
    initial_yaw_covariance,
    make_operator_filter,
    make_yaw_filter,
)
from maples_drake.policy.network import (
    conditioned_features,
    goal_velocity_feature,
    horizon_goal_feature,
    policy_features,
    yaw_features,
)
from maples_drake.solver import al_ilqr, ocp, yaw_lq
from maples_drake.solver.ocp_yaw import YawWeights, fix_branches
from maples_drake.solver.warm_start import WarmStartShift

# ---------------------------------------------------------------------------------------------
# The MPC of a scenario
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MpcSetup:
    """What the data drivers take from a scenario: control period, MPC problem and solver, and
    the operator-reference model (docs/solver.md)."""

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
    yaw: YawWeights | None = None
    """Yaw mode: the yaw half's weights and box (None: position only)."""
    yaw_jerk_psd: float = 3000.0
    """Yaw mode: the yaw filter's jerk spectral density, rad²/s⁵."""
    yaw_measurement_std: float = math.radians(1.0)
    """Yaw mode: the yaw filter's measurement noise, rad."""

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> MpcSetup:
        y = scenario.yaw
        return cls(
            period=scenario.control_period,
            dt=scenario.mpc.dt,
            horizon=scenario.mpc.horizon,
            Q=arguments.cost_matrices(scenario)[0],
            R=arguments.cost_matrices(scenario)[1],
            P=arguments.cost_matrices(scenario)[2],
            alpha=scenario.weights.alpha,
            beta=scenario.weights.beta,
            constraints=arguments.mpc_constraints(scenario),
            options=arguments.solver_options(scenario),
            reference_model=scenario.estimator.reference_model,
            jerk_psd=scenario.estimator.jerk_psd,
            measurement_std=scenario.estimator.measurement_std,
            yaw=arguments.yaw_weights(scenario) if y.enabled else None,
            yaw_jerk_psd=y.jerk_psd,
            yaw_measurement_std=math.radians(y.measurement_std_deg),
        )

    @property
    def u_max(self) -> float | None:
        return self.constraints.u_max

    def limit(self, u: np.ndarray) -> np.ndarray:
        """Commands clipped to the speed box, as the controllers do (yaw mode: (M, 4) ``(u, ω)``
        with ω clipped to the yaw-rate box)."""
        if u.shape[-1] == 4:
            omega_max = self.yaw.omega_max if self.yaw is not None else None
            omega = u[..., 3:] if omega_max is None else np.clip(u[..., 3:], -omega_max, omega_max)
            return np.concatenate([self.limit(u[..., :3]), omega], -1)
        return u if self.u_max is None else np.clip(u, -self.u_max, self.u_max)


def filter_positions_batch(
    positions: np.ndarray,
    dt: float,
    *,
    jerk_psd: float = DEFAULT_JERK_PSD,
    measurement_std: float = DEFAULT_MEASUREMENT_STD,
) -> np.ndarray:
    """:func:`maples_drake.model.reference.filter_positions` for M operators at once.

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
        predicted = row_products(states[:, k - 1], F)  # (M, 9)
        innovation = positions[:, k] - predicted[:, :3]  # (M, 3)
        states[:, k] = predicted + row_products(innovation, kf.K)
    return states


def operator_references(setup: MpcSetup, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kalman filter along each operator and the horizon reference at every step (docs/solver.md, 'The operator reference').

    Args:
        positions: (M, T, 3) operator measurements, one per control period.

    Returns:
        x_ref (M, T, N+1, 3) and u_ref (M, T, N, 3): what
        :func:`maples_drake.model.reference.propagate_reference` gives from the filter's estimate at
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


def filter_yaws_batch(
    yaws: np.ndarray, dt: float, *, jerk_psd: float, measurement_std: float
) -> np.ndarray:
    """The estimator's yaw filter (yaw mode) along M operators at once, as
    :func:`filter_positions_batch` does the position: at rest at the first sample, then one
    predict and update per sample, the gains computed once with filterpy's filter.

    Args:
        yaws: (M, T) finite, continuous (unwrapped) yaw measurements every ``dt`` seconds (rad).

    Returns:
        (M, T, 3) posterior states ``[ψ, ω, α]``.
    """
    yaws = np.asarray(yaws, dtype=float)
    if not np.all(np.isfinite(yaws)):
        raise ValueError("filter_yaws_batch: measurements must be finite")
    M, T = yaws.shape
    kf = make_yaw_filter(dt, jerk_psd=jerk_psd, measurement_std=measurement_std)
    kf.P = initial_yaw_covariance(measurement_std)
    F = kf.F
    states = np.zeros((M, T, YAW_STATE_SIZE))
    states[:, 0, 0] = yaws[:, 0]
    for k in range(1, T):
        kf.predict()
        kf.update(np.zeros(1), H=kf.H)
        predicted = row_products(states[:, k - 1], F)  # (M, 3)
        innovation = yaws[:, k] - predicted[:, 0]  # (M,)
        states[:, k] = predicted + innovation[:, None] * kf.K[:, 0]
    return states


def yaw_references(setup: MpcSetup, yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The yaw filter along each operator and the horizon's yaw reference at every step.

    Args:
        yaws: (M, T) operator yaws, one per control period (finite, continuous; rad).

    Returns:
        psi_ref (M, T, N+1) and omega_ref (M, T, N) (rad, rad/s), in closed form
        ``ψ_{d,i} = ψ + iδt ω + ½ (iδt)² α``, ``ω_{d,i} = ω + iδt α`` (the reference model's
        constant-velocity and constant-position variants as the position's).
    """
    estimates = filter_yaws_batch(
        yaws, setup.period, jerk_psd=setup.yaw_jerk_psd, measurement_std=setup.yaw_measurement_std
    )  # (M, T, 3)
    psi, omega, alpha = (estimates[..., None, k] for k in range(3))
    N = setup.horizon
    if setup.reference_model == "constant_position":
        return np.broadcast_to(psi, (*yaws.shape, N + 1)).copy(), np.zeros((*yaws.shape, N))
    if setup.reference_model == "constant_velocity":
        alpha = np.zeros_like(alpha)
    t = np.arange(N + 1) * setup.dt
    return psi + t * omega + (0.5 * t * t) * alpha, omega + t[:-1] * alpha


# ---------------------------------------------------------------------------------------------
# The driver: many demonstrations in lock-step, one batched solve per step
# ---------------------------------------------------------------------------------------------

#: A batched policy: features (M, 9) -> commands (M, 3).
BatchPolicy = Callable[[np.ndarray], np.ndarray]


def solve_with_retry(
    batch: al_ilqr.ProblemBatch,
    options: al_ilqr.SolverOptions,
    warm_start: al_ilqr.WarmStart | None,
    prepared: al_ilqr.PreparedSolver | None = None,
) -> tuple[al_ilqr.BatchSolution, int]:
    """:func:`~maples_drake.solver.al_ilqr.solve_batch`, then a cold solve of the problems whose warm
    start did not converge (as the MPC controller does; not those whose input is invalid).
    Returns the merged solution and the number of problems solved in all.

    prepared: a :class:`~maples_drake.solver.al_ilqr.PreparedSolver` of the batch's shape and
    ``options`` to solve the batch with (the same answers as ``solve_batch``, bit for bit,
    without building its arrays again each step)."""
    if prepared is None:
        solution = al_ilqr.solve_batch(batch, options, warm_start)
    else:
        prepared.set_problems(batch)
        prepared.set_warm_start(warm_start)
        solution = prepared.solve()
    fields = ("x0", "x_ref", "u_ref", "weight", "goal", "goal_metric")
    return _cold_retry(al_ilqr.solve_batch, batch, options, warm_start, solution, fields)


def solve_yaw_with_retry(
    batch: yaw_lq.YawBatch,
    options: al_ilqr.SolverOptions,
    warm_start: yaw_lq.YawWarmStart | None,
) -> tuple[yaw_lq.YawBatchSolution, int]:
    """:func:`~maples_drake.solver.yaw_lq.solve_yaw_batch`, then a cold solve of the problems whose warm
    start did not converge (not those whose input is invalid), like :func:`solve_with_retry`."""
    solution = yaw_lq.solve_yaw_batch(batch, options, warm_start)
    fields = ("psi0", "psi_ref", "omega_ref", "weight", "goal")
    return _cold_retry(yaw_lq.solve_yaw_batch, batch, options, warm_start, solution, fields)


def _cold_retry(solve: Callable, batch, options, warm_start, solution, fields: tuple[str, ...]):
    """``solution`` with the problems whose warm start did not converge (not those whose input
    is invalid) solved again cold by ``solve``; ``fields`` are the batch's per-problem arrays.
    Returns the merged solution and the number of problems solved in all."""
    bad = (solution.status != al_ilqr.SolverStatus.CONVERGED.value) & (
        solution.status != al_ilqr.SolverStatus.INVALID_INPUT.value
    )
    if warm_start is None or not bad.any():
        return solution, batch.size
    index = np.flatnonzero(bad)
    sub_batch = dataclasses.replace(batch, **{name: getattr(batch, name)[index] for name in fields})
    retry = solve(sub_batch, options)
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
    return dataclasses.replace(solution, **changes), batch.size + len(index)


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


def _goal_rotation_sets(demos: Sequence[Demonstration], G: int) -> np.ndarray:
    """(M, G, 3, 3) the goal rotations of :func:`_goal_sets`, in its order."""
    rotation_sets = np.empty((len(demos), G, 3, 3))
    for m, d in enumerate(demos):
        goals, rotations = d.goal_set()
        others = ~np.all(goals == d.goal, axis=1)
        row = np.concatenate([d.goal_rotation[None], rotations[others]])
        rotation_sets[m] = d.goal_rotation
        rotation_sets[m, : len(row)] = row
    return rotation_sets


def _grasp_sets(demos: Sequence[Demonstration], G: int) -> tuple[np.ndarray, np.ndarray]:
    """Yaw mode: (M, G) grasp yaws and (M, G) symmetries of the goal sets of :func:`_goal_sets`,
    in the same order (own goal first, padded with copies of it)."""
    yaw_sets = np.empty((len(demos), G))
    symmetry_sets = np.empty((len(demos), G))
    for m, d in enumerate(demos):
        goals, _ = d.goal_set()
        yaws, symmetries = d.goal_grasps()
        others = ~np.all(goals == d.goal, axis=1)
        row_yaws = np.concatenate([[d.goal_yaw], yaws[others]])
        row_symmetries = np.concatenate([[d.goal_symmetry], symmetries[others]])
        yaw_sets[m], symmetry_sets[m] = d.goal_yaw, d.goal_symmetry
        yaw_sets[m, : len(row_yaws)], symmetry_sets[m, : len(row_yaws)] = row_yaws, row_symmetries
    return yaw_sets, symmetry_sets


def _operator_yaws(setup: MpcSetup, demos: Sequence[Demonstration], T: int):
    """Yaw mode: (M,) whether each demonstration has yaw input, and the yaw reference of those
    that have, (M, T, N+1) and (M, T, N) (NaN for the others)."""
    M, N = len(demos), setup.horizon
    has_input = np.array([d.yaws is not None and bool(np.isfinite(d.yaws).all()) for d in demos])
    for d, given in zip(demos, has_input, strict=True):
        if d.yaws is not None and not given and np.isfinite(d.yaws).any():
            raise ValueError("run_lockstep: a demonstration's yaw must be all finite or all NaN")
    psi_ref = np.full((M, T, N + 1), np.nan)
    omega_ref = np.full((M, T, N), np.nan)
    if has_input.any():
        rows = [d.yaws for d, given in zip(demos, has_input, strict=True) if given]
        padded = np.stack([np.concatenate([y, np.full(T - len(y), y[-1])]) for y in rows])
        psi_ref[has_input], omega_ref[has_input] = yaw_references(setup, padded)
    return has_input, psi_ref, omega_ref


def conditioned_problem(
    setup: MpcSetup, demos: Sequence[Demonstration]
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The conditioned demonstrations' per-demonstration MPC: (M, 3) tunings ``[β/α, α, ρ]``,
    (M, 1) α, (M, 1) β, (M, 3, 3) P = ρ Q and (M, 3) goal velocities (zeros for static goals);
    None when no demonstration has a tuning (the scenario's MPC for all)."""
    if all(d.tuning is None for d in demos):
        return None
    if any(d.tuning is None for d in demos):
        raise ValueError("run_lockstep: every demonstration or none must have a tuning")
    tuning = np.stack([np.asarray(d.tuning, dtype=float) for d in demos])  # (M, 3)
    alpha = tuning[:, 1:2]
    beta = tuning[:, 0:1] * alpha
    P = tuning[:, 2, None, None] * setup.Q  # (M, 3, 3)
    velocity = np.stack(
        [np.zeros(3) if d.goal_velocity is None else d.goal_velocity for d in demos]
    ).astype(float)
    return tuning, alpha, beta, P, velocity


def goal_velocities(demos: Sequence[Demonstration]) -> np.ndarray | None:
    """(M, 3) the demonstrations' goal velocities (m/s; zeros for goals at rest), or None when
    none has one (every goal at rest, the paper's samples without a goal velocity)."""
    if all(d.goal_velocity is None for d in demos):
        return None
    return np.stack(
        [np.zeros(3) if d.goal_velocity is None else d.goal_velocity for d in demos]
    ).astype(float)


def nearest_moving_goals(
    references: np.ndarray, goals: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`nearest_goals` with goals per knot: references (M, K, 3), goals (M, K, G, 3)."""
    distances = np.linalg.norm(references[:, :, None] - goals, axis=-1)  # (M, K, G)
    near = distances <= distances.min(axis=-1, keepdims=True) + GOAL_TIE_M
    index = np.argmax(near, axis=-1)
    return index, np.take_along_axis(distances, index[..., None], axis=-1)[..., 0]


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
    yaw_noise_std: float = 0.0,
) -> Rollout:
    """Algorithm 1's inner loop for M demonstrations at once on the point mass.

    At every control step k: build the M MPC problems at the current states, solve them as one
    batch (warm-started from the shifted previous solutions), store their samples, and step
    ``x ← x + period (α u*_0 + (1 − α) π(f)) + N(0, σ²I)`` with the policy's command clipped to
    the speed box. With ``alpha = 0`` and ``record=False`` no MPC is solved (a pure policy
    rollout). Yaw mode (``setup.yaw``; module docstring): the yaw too, ``(u, ω)`` from the 4-D
    MPC and the yaw policy, ``ψ ← ψ + period ω + N(0, σ_ψ²)``.

    Args:
        setup: the scenario's MPC.
        demos: the demonstrations; each one's MPC selects per knot the goal of its goal set
            (:meth:`Demonstration.goal_set`) nearest the reference, as the policy's ``g*_0``.
        policy: batched policy (features (M, 9) → (M, 3); yaw mode (M, 12) → (M, 4)); required
            when ``alpha < 1``.
        alpha: the mixing weight of the MPC in [0, 1].
        step_noise_std: σ of the state noise per step, m.
        rng: generator of that noise (required when σ > 0).
        record: store the samples.
        with_hessian: store ``V_{xx,1}`` too.
        demo_labels: (M,) labels for the samples' ``demo`` (default 0..M-1).
        yaw_noise_std: yaw mode: σ_ψ of the yaw noise per step, rad.
    """
    start = time.perf_counter()
    if alpha < 1.0 and policy is None:
        raise ValueError("run_lockstep: a policy is needed when alpha < 1")
    M = len(demos)
    positions = pad_positions(demos, setup.period)  # (M, T, 3)
    T = positions.shape[1]
    x_ref, u_ref = operator_references(setup, positions)  # (M, T, N+1, 3), (M, T, N, 3)
    goal_sets, metric_sets = _goal_sets(setup, demos)  # (M, G, 3), (M, G, 3, 3)
    labels = np.arange(M) if demo_labels is None else np.asarray(demo_labels)
    rows = np.arange(M)[:, None]  # (M, 1)
    conditioned = conditioned_problem(setup, demos)
    alpha_w, beta_w = setup.alpha, setup.beta
    velocity = goal_velocities(demos)  # None: every goal at rest (no goal-velocity input)
    if conditioned is not None:  # per demonstration: α, β, P = ρ Q and the goals' velocity
        tuning, alpha_w, beta_w, P_m, velocity = conditioned
        rotation_sets = _goal_rotation_sets(demos, goal_sets.shape[1])
        metric_sets = np.swapaxes(rotation_sets, -1, -2) @ P_m[:, None] @ rotation_sets
    if velocity is not None and setup.yaw is not None:
        raise ValueError("run_lockstep: moving goals are position-only (not in yaw mode)")
    moving = velocity is not None and bool(np.any(velocity != 0.0))
    if moving:
        lead = setup.dt * np.arange(setup.horizon + 1)  # (N+1,) knot times ahead, s
        knots = np.arange(setup.horizon + 1)[None, :]  # (1, N+1)

    x = np.stack([d.start for d in demos]).astype(float)  # (M, 3)
    states = np.empty((M, T + 1, 3))
    commands = np.empty((M, T, 3))
    states[:, 0] = x
    yaw_mode = setup.yaw is not None
    if yaw_mode:
        has_yaw_input, psi_ref_all, omega_ref_all = _operator_yaws(setup, demos, T)
        grasp_sets, symmetry_sets = _grasp_sets(demos, goal_sets.shape[1])  # (M, G) each
        psi = np.array([d.start_yaw for d in demos], dtype=float)  # (M,)
        yaws = np.empty((M, T + 1))
        yaw_rates = np.empty((M, T))
        yaws[:, 0] = psi
        yaw_warm = None
    parts: list[HamiltonianSamples] = []
    warm = None
    shift = WarmStartShift(horizon=setup.horizon, dt=setup.dt, period=setup.period)
    prepared = None  # the step's solver, built at the first solve (every step has its shape)
    solves, solve_seconds, unconverged, invalid = 0, 0.0, 0, 0
    solve_mpc = record or alpha > 0.0
    for k in range(T):
        # Eq. 2 per knot: the goal nearest the reference, its weight and metric.
        if moving:  # the goals now and predicted at constant velocity over the horizon
            times = k * setup.period + lead  # (N+1,)
            predicted = goal_sets[:, None] + (times[None, :, None, None] * velocity[:, None, None])
            nearest, distance = nearest_moving_goals(x_ref[:, k], predicted)  # (M, N+1)
            goal_knots = predicted[rows, knots, nearest]  # (M, N+1, 3)
        else:
            nearest, distance = nearest_goals(x_ref[:, k], goal_sets)  # (M, N+1) each
            goal_knots = goal_sets[rows, nearest]  # (M, N+1, 3)
        weight = ocp.goal_weight(distance, alpha_w, beta_w)
        frame = horizon_goal = None  # the selected goal's velocity v̂ and ĝ_N (the goal's frame)
        if velocity is not None:
            frame = goal_velocity_feature(goal_knots, setup.dt)  # (M, 3)
            if conditioned is not None:
                horizon_goal = horizon_goal_feature(goal_knots, setup.dt, frame)  # (M, 3)
        if yaw_mode:  # the yaw reference (the robot's yaw at rest without yaw input), grasps
            psi_ref = np.where(has_yaw_input[:, None], psi_ref_all[:, k], psi[:, None])
            omega_ref = np.where(has_yaw_input[:, None], omega_ref_all[:, k], 0.0)
            grasp_knots = grasp_sets[rows, nearest]  # (M, N+1)
            symmetry_knots = symmetry_sets[rows, nearest]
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
            if prepared is None:
                prepared = al_ilqr.PreparedSolver(
                    horizon=setup.horizon,
                    dt=setup.dt,
                    Q=setup.Q,
                    R=setup.R,
                    constraints=setup.constraints,
                    options=setup.options,
                    batch_size=M,
                )
            solution, count = solve_with_retry(batch, setup.options, warm, prepared)
            yaw_batch = yaw_solution = None
            if yaw_mode:  # the yaw half of the 4-D MPC, branch fixed from each robot yaw
                psi_ref_fixed, branch = fix_branches(psi, psi_ref, grasp_knots, symmetry_knots)
                yaw_batch = yaw_lq.YawBatch(
                    dt=setup.dt,
                    psi0=psi,
                    psi_ref=psi_ref_fixed,
                    omega_ref=omega_ref,
                    weight=weight,
                    goal=branch,
                    weights=setup.yaw,
                )
                yaw_solution, _ = solve_yaw_with_retry(yaw_batch, setup.options, yaw_warm)
                yaw_warm = yaw_solution.shifted()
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
                    yaw_batch=yaw_batch,
                    yaw_solution=yaw_solution,
                    conditioning=None
                    if frame is None
                    else {
                        "goal_velocity0": frame,
                        **(
                            {}
                            if conditioned is None
                            else {"horizon_goal0": horizon_goal, "tuning0": tuning}
                        ),
                    },
                )
                invalid_now = count_invalid(solution, yaw_solution)
                invalid += invalid_now
                unconverged += M - len(part) - invalid_now
                parts.append(part)
            u_mpc = solution.u[:, 0]  # (M, 3)
            if yaw_mode:
                u_mpc = np.concatenate([u_mpc, yaw_solution.omega[:, :1]], -1)  # (M, 4)
        if alpha >= 1.0:
            u = u_mpc
        else:
            if conditioned is not None:  # the policy runs in the goal's moving frame
                features = conditioned_features(
                    x, x_ref[:, k, 0], u_ref[:, k, 0], goal_knots[:, 0], horizon_goal, frame, tuning
                )  # (M, 18)
            else:
                features = policy_features(
                    x, x_ref[:, k, 0], u_ref[:, k, 0], goal_knots[:, 0], goal_velocity=frame
                )
            if yaw_mode:
                turn = yaw_features(
                    wrap(psi - psi_ref[:, 0]),
                    omega_ref[:, 0],
                    grasp_yaw_error(psi, grasp_knots[:, 0], symmetry_knots[:, 0]),
                )
                features = np.concatenate([features, turn], -1)  # (M, 12)
            output = policy(features)  # (M, 3); yaw mode (M, 4)
            u_policy = setup.limit(output if frame is None else output + frame)
            u = u_policy if alpha <= 0.0 else alpha * u_mpc + (1.0 - alpha) * u_policy
        x = x + setup.period * u[:, :3]
        if step_noise_std > 0.0:
            x = x + step_noise_std * rng.standard_normal(x.shape)
        commands[:, k] = u[:, :3]
        states[:, k + 1] = x
        if yaw_mode:
            psi = psi + setup.period * u[:, 3]
            if yaw_noise_std > 0.0:
                psi = psi + yaw_noise_std * rng.standard_normal(M)
            yaw_rates[:, k] = u[:, 3]
            yaws[:, k + 1] = psi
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
        yaws=yaws if yaw_mode else None,
        yaw_rates=yaw_rates if yaw_mode else None,
    )


def evaluate_point_mass(
    setup: MpcSetup,
    demos: Sequence[Demonstration],
    policy: BatchPolicy,
    *,
    success_radius: float = 0.01,
    align_tolerance_deg: float = 5.0,
) -> dict[str, float]:
    """The policy alone driving the point mass along each demonstration.

    Returns ``final_error_m_median``, ``final_error_m_p90``, ``success_rate`` (final position
    within ``success_radius`` of the demonstration's goal) and ``count``; in yaw mode also
    ``final_yaw_error_deg_median`` (to the goal's nearest grasp yaw) and ``grasp_success_rate``
    (within ``success_radius`` and ``align_tolerance_deg``)."""
    rollout = run_lockstep(setup, demos, policy=policy, alpha=0.0, record=False)
    final_time = setup.period * (rollout.states.shape[1] - 1)  # moving goals: where they are then
    goals = np.stack([goals_at(d, final_time) for d in demos])
    errors = np.linalg.norm(rollout.states[:, -1] - goals, axis=-1)
    figures = {
        "final_error_m_median": float(np.median(errors)),
        "final_error_m_p90": float(np.quantile(errors, 0.9)),
        "success_rate": float(np.mean(errors <= success_radius)),
        "count": len(demos),
    }
    if rollout.yaws is not None:
        grasp = np.array([d.goal_yaw for d in demos])
        symmetry = np.array([d.goal_symmetry for d in demos], dtype=float)
        yaw_errors = np.degrees(np.abs(grasp_yaw_error(rollout.yaws[:, -1], grasp, symmetry)))
        figures["final_yaw_error_deg_median"] = float(np.median(yaw_errors))
        figures["grasp_success_rate"] = float(
            np.mean((errors <= success_radius) & (yaw_errors <= align_tolerance_deg))
        )
    return figures
