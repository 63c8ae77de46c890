"""Seeded surrogate operators, as the shared-autonomy literature uses them in place of people.

Each surrogate is a human-like reach (:func:`maples_drake.model.operators.synthetic_reach`: minimum-jerk
along a gently curved path) from ``start`` towards ``goal`` that comes to rest a little off the
goal, as people in VR do, changed in one way (Reddy et al. 2018 use "noisy" and "laggy" pilots;
Dragan & Srinivasa 2013 and Javdani et al. 2015 hesitant and overshooting users):

=============  ===================================================================  ============
kind           what the operator does                                               rest (cm)
=============  ===================================================================  ============
smooth         the reach alone, no tremor                                           1.2 – 3.8
noisy          plus white noise of :data:`NOISE_STD_M` on every sample               1.0 – 4.0
laggy          repeats its last command (pose) with probability                      1.0 – 4.0
               :data:`LAG_REPEAT_PROBABILITY` per sample (a stale, jerky stream)
hesitant       :data:`HESITANT_PAUSES` pauses of 0.3–0.8 s during the reach          1.0 – 4.0
overshooting   goes 3–6 cm past the goal, then comes back slowly                     1.0 – 4.0
tremor         coloured-noise tremor of :data:`TREMOR_STD_M` (two first-order         1.0 – 4.0
               low-passes of :data:`TREMOR_TIME_CONSTANT_S`, ≈ 8 Hz band)
=============  ===================================================================  ============

"Rest" is the distance from the goal to the operator's :func:`rest_point`, the mean position over
the last :data:`REST_WINDOW_S` seconds; the stop point itself is drawn uniformly from
:data:`STOP_DISTANCE_M` (the columns give the guaranteed range, with the noise's share where a
surrogate adds noise). All positions are metres in the world frame W, times in seconds.

The same ``(kind, seed)`` always gives the same trajectory; different kinds with the same seed are
independent draws. Pure numpy; nothing here imports Drake.

:func:`surrogate_pick_and_place` gives the same six operators for a pick-and-place task
(:func:`maples_drake.model.operators.synthetic_pick_and_place`: approach, descend, dwell, close,
lift, carry, open, retreat, block after block), changed in the same ways: ``noisy`` and
``tremor`` on every position, ``laggy`` repeating the whole sample (pose, grip and yaw),
``hesitant`` pausing in the approach, descent and carry, ``overshooting`` going past the point
above the block and past the place goal (never past the block itself, which it would knock
over). Each stop point is 1.2–3.8 cm off the block and off the place goal.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maples_drake.model.operators import (
    OperatorTrajectory,
    synthetic_pick_and_place,
    synthetic_reach,
)

STOP_DISTANCE_M = (0.012, 0.038)
"""Range of the stop point's distance from the goal, m (inside the 1–4 cm people leave)."""
REST_WINDOW_S = 1.0
"""Window at the end of a trajectory over which :func:`rest_point` averages, s."""
HOLD_TIME_S = 1.5
"""Rest at the stop point at the end of every surrogate, s."""
LEAD_TIME_S = 0.3
"""Rest at the start before moving, s."""
MEAN_SPEED_MPS = 0.25
"""Mean hand speed of a reach, m/s."""
TREMOR_BASE_STD_M = 0.001
"""The ordinary ~1 mm tremor that every surrogate but ``smooth`` carries, m."""

NOISE_STD_M = 0.002
"""``noisy``: standard deviation of the white noise per axis and sample, m."""
LAG_REPEAT_PROBABILITY = 0.8
"""``laggy``: probability that a sample repeats the previous one (Reddy et al. use 0.8)."""
HESITANT_PAUSES = 2
"""``hesitant``: number of pauses during the reach."""
HESITANT_PAUSE_S = (0.3, 0.8)
"""``hesitant``: range of each pause, s."""
OVERSHOOT_M = (0.03, 0.06)
"""``overshooting``: how far past the goal (horizontally, 1 cm above it) the hand first goes, m."""
OVERSHOOT_RETURN_SPEED_MPS = 0.08
"""``overshooting``: mean speed of the corrective movement back, m/s."""
TREMOR_STD_M = 0.003
"""``tremor``: stationary standard deviation of the coloured tremor per axis, m."""
TREMOR_TIME_CONSTANT_S = 0.02
"""``tremor``: time constant of each of the tremor's two low-pass stages, s."""


@dataclass(frozen=True)
class SurrogateKind:
    """One kind of surrogate operator."""

    name: str
    description: str
    rest_distance_m: tuple[float, float]
    """Guaranteed range of the rest point's distance from the goal, m (the table above)."""


SURROGATES: dict[str, SurrogateKind] = {
    kind.name: kind
    for kind in (
        SurrogateKind("smooth", "minimum-jerk reach, no tremor", (0.012, 0.038)),
        SurrogateKind("noisy", "reach + 2 mm white noise per sample", (0.010, 0.040)),
        SurrogateKind("laggy", "repeats its last pose with probability 0.8", (0.010, 0.040)),
        SurrogateKind("hesitant", "two pauses of 0.3-0.8 s during the reach", (0.010, 0.040)),
        SurrogateKind("overshooting", "3-6 cm past the goal, then back", (0.010, 0.040)),
        SurrogateKind("tremor", "3 mm coloured tremor (~8 Hz band)", (0.010, 0.040)),
    )
}
"""The surrogate kinds by name, in the order of the table above."""

SURROGATE_KINDS = tuple(SURROGATES)


def rest_point(trajectory: OperatorTrajectory, *, window: float = REST_WINDOW_S) -> np.ndarray:
    """(3,) the mean operator position over the last ``window`` seconds, m."""
    resting = trajectory.t >= trajectory.end_time - window
    return trajectory.positions[resting].mean(axis=0)


def surrogate_operator(
    kind: str,
    start: np.ndarray,
    goal: np.ndarray,
    *,
    seed: int,
    mean_speed: float = MEAN_SPEED_MPS,
) -> OperatorTrajectory:
    """A seeded surrogate operator of ``kind`` reaching from ``start`` towards ``goal``.

    Args:
        kind: one of :data:`SURROGATE_KINDS`.
        start: (3,) start of the reach, m (the first sample is exactly there).
        goal: (3,) the goal the operator means, m.
        seed: the same seed gives the same trajectory.
        mean_speed: mean hand speed of the reach, m/s.

    Returns:
        ``LEAD_TIME_S`` at rest, the reach, ``HOLD_TIME_S`` at rest, sampled at 90 Hz.

    Raises:
        ValueError: for an unknown ``kind``.
    """
    if kind not in SURROGATES:
        raise ValueError(f"unknown surrogate {kind!r}; use one of {', '.join(SURROGATE_KINDS)}")
    rng = np.random.default_rng([seed, SURROGATE_KINDS.index(kind)])
    start = np.asarray(start, dtype=float).reshape(3)
    goal = np.asarray(goal, dtype=float).reshape(3)
    common = dict(
        mean_speed=mean_speed,
        stop_distance=STOP_DISTANCE_M,
        lead_time=LEAD_TIME_S,
        hold_time=HOLD_TIME_S,
        tremor_std=TREMOR_BASE_STD_M,
    )
    if kind == "smooth":
        return synthetic_reach(start, goal, rng=rng, **{**common, "tremor_std": 0.0})
    if kind == "noisy":
        reach = synthetic_reach(start, goal, rng=rng, **common)
        noise = rng.normal(0.0, NOISE_STD_M, size=reach.positions.shape)  # (T, 3)
        noise[0] = 0.0
        return reach.with_positions(reach.positions + noise)
    if kind == "laggy":
        reach = synthetic_reach(start, goal, rng=rng, **common)
        fresh = rng.random(len(reach.t)) >= LAG_REPEAT_PROBABILITY  # (T,)
        fresh[0] = True
        last_fresh = np.maximum.accumulate(np.where(fresh, np.arange(len(fresh)), 0))
        return reach.with_positions(reach.positions[last_fresh])
    if kind == "hesitant":
        return synthetic_reach(
            start, goal, rng=rng, pauses=HESITANT_PAUSES, pause_duration=HESITANT_PAUSE_S, **common
        )
    if kind == "tremor":
        return synthetic_reach(
            start,
            goal,
            rng=rng,
            **{**common, "tremor_std": TREMOR_STD_M},
            tremor_time_constant=TREMOR_TIME_CONSTANT_S,
        )
    return _overshooting(start, goal, rng, common)


def _overshooting(
    start: np.ndarray, goal: np.ndarray, rng: np.random.Generator, common: dict
) -> OperatorTrajectory:
    """Past the goal (horizontally, 1 cm above it), a short stop, then back to rest near it."""
    horizontal = (goal - start) * [1.0, 1.0, 0.0]
    norm = float(np.linalg.norm(horizontal))
    horizontal = horizontal / norm if norm > 1e-6 else np.array([1.0, 0.0, 0.0])
    beyond = goal + rng.uniform(*OVERSHOOT_M) * horizontal + [0.0, 0.0, 0.01]
    out = synthetic_reach(
        start, beyond, rng=rng, **{**common, "stop_distance": (0.0, 0.0), "hold_time": 0.2}
    )
    back = synthetic_reach(
        out.positions[-1],
        goal,
        rng=rng,
        start_time=out.end_time + 1.0 / 90.0,
        curvature=(0.0, 0.1),
        **{**common, "mean_speed": OVERSHOOT_RETURN_SPEED_MPS, "lead_time": 0.0},
    )
    return OperatorTrajectory(
        t=np.concatenate([out.t, back.t]),
        positions=np.concatenate([out.positions, back.positions]),
    )


def surrogate_pick_and_place(
    kind: str,
    start: np.ndarray,
    blocks: np.ndarray,
    places: np.ndarray,
    *,
    seed: int,
    yaws: np.ndarray | None = None,
    grip_ramp: float = 0.0,
    carry_height: float = 0.0,
    mean_speed: float = MEAN_SPEED_MPS,
) -> OperatorTrajectory:
    """A seeded surrogate operator of ``kind`` picking ``blocks`` (N, 3) and placing each at
    ``places`` (N, 3) or one (3,) place (m, W; the blocks' grasp points), from ``start`` (3,).

    Args:
        kind: one of :data:`SURROGATE_KINDS` (the module docstring says what each does here).
        seed: the same seed gives the same trajectory; other kinds are independent draws.
        yaws: (N,) the yaw the operator turns to for each block (rad), or None (no yaw input).
        grip_ramp: how long the grip takes to close or open (s; 0 = a step).
        carry_height: the height the block is carried at, then lowered to the place (m, W z;
            :func:`~maples_drake.model.operators.synthetic_pick_and_place`); 0 = none.
        mean_speed: mean hand speed of each movement, m/s.

    Returns:
        The trajectory with its grip channel (and yaw with ``yaws``), sampled at 90 Hz;
        ``LEAD_TIME_S`` at rest first and ``HOLD_TIME_S`` at rest last.

    Raises:
        ValueError: for an unknown ``kind``.
    """
    if kind not in SURROGATES:
        raise ValueError(f"unknown surrogate {kind!r}; use one of {', '.join(SURROGATE_KINDS)}")
    rng = np.random.default_rng([seed, SURROGATE_KINDS.index(kind), 22])
    options = dict(
        rng=rng,
        mean_speed=mean_speed,
        stop_distance=STOP_DISTANCE_M,
        lead_time=LEAD_TIME_S,
        hold_time=HOLD_TIME_S,
        tremor_std=TREMOR_BASE_STD_M,
        yaws=yaws,
        grip_ramp=grip_ramp,
        carry_height=carry_height,
    )
    if kind == "smooth":
        options["tremor_std"] = 0.0
    elif kind == "hesitant":
        options.update(pauses=HESITANT_PAUSES, pause_duration=HESITANT_PAUSE_S)
    elif kind == "overshooting":
        options.update(overshoot=OVERSHOOT_M, overshoot_return_speed=OVERSHOOT_RETURN_SPEED_MPS)
    elif kind == "tremor":
        options.update(tremor_std=TREMOR_STD_M, tremor_time_constant=TREMOR_TIME_CONSTANT_S)
    trajectory = synthetic_pick_and_place(start, blocks, places, **options)
    if kind == "noisy":
        noise = rng.normal(0.0, NOISE_STD_M, size=trajectory.positions.shape)  # (T, 3)
        noise[0] = 0.0
        return trajectory.with_positions(trajectory.positions + noise)
    if kind == "laggy":
        fresh = rng.random(len(trajectory.t)) >= LAG_REPEAT_PROBABILITY  # (T,)
        fresh[0] = True
        last = np.maximum.accumulate(np.where(fresh, np.arange(len(fresh)), 0))
        return OperatorTrajectory(
            t=trajectory.t,
            positions=trajectory.positions[last],
            yaw=None if trajectory.yaw is None else trajectory.yaw[last],
            grip=trajectory.grip[last],
        )
    return trajectory
