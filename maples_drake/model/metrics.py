"""Per-episode metrics (docs/evaluation.md, 'Metrics') and their aggregate over episodes, as pure functions.

Notation: an :class:`~maples_drake.model.episode.EpisodeLog` of ``T`` control steps ``k`` at times
``t_k`` with period ``dt``; operator position ``o_k``, robot (``tool0``) position ``p_k``, commanded
velocity ``u_k``, Kalman operator velocity ``u_{d,k}``, goal weight ``w_k``; goals ``g_j``,
``j = 0..G−1``. Metres, seconds, m/s. Goals that move: ``g_j`` below is ``g_j(t_k)``, the goal
where it was at the step the distance is taken (the log's goal path), and a goal that is not
valid at a step is infinitely far then; with static goals this is the same arithmetic as fixed
``g_j``, so static scenarios give exactly the same metrics.

Definitions (parameters in brackets, defaults in :func:`episode_metrics`):

- ``intended_goal`` = ``argmin_j ‖o_{T−1} − g_j‖`` (the lowest index on a tie).
- ``reached_goal`` = the goal nearest ``p_{T−1}`` among those with ``‖p_{T−1} − g_j‖ ≤ r``
  [``success_radius`` r, m], or ``None``.
- ``success`` = ``reached_goal == intended_goal``.
- ``final_goal_error_m`` = ``‖p_{T−1} − g_intended‖``, metres.
- ``time_to_goal_s`` = ``t_k − t_0`` for the first step ``k`` from which the robot stays within
  r of the intended goal up to the last step (the last entry into the ball); ``None`` if the
  robot is outside at the end. Resolution: one control period.
- ``tracking_rmse_m`` = ``sqrt(mean ‖p_k − o_k‖²)`` over steps with ``w_k > w_track``
  [``tracking_weight_threshold``, default 0.9], metres; ``None`` if no such step.
- ``operator_agreement`` = mean over steps with ``‖u_{d,k}‖ > v_move`` [``moving_speed_threshold``
  m/s, default 0.05: above the ~0.03 m/s that 1 mm of hand tremor puts into the Kalman velocity at rest] of ``cos(u_k, u_{d,k}) = u_kᵀu_{d,k} / (‖u_k‖ ‖u_{d,k}‖)``, taken as 0 where
  ``u_k = 0`` (the robot stands while the operator moves); in [−1, 1], dimensionless; ``None`` if
  the operator never moves or ``u_d`` was not recorded.
- ``operator_agreement_following`` (reported beside the plain one) = the same mean over the
  steps that also have ``w_k > w_track``: the agreement while the robot is meant to follow the
  operator. The plain agreement also counts the take-over near a goal, where an assisted robot
  goes to the goal (or holds there) while the operator still moves: disagreement there is the
  assistance itself, so it cannot show whether assistance follows the operator as well.
- ``control_effort`` = ``Σ_k ‖u_k‖² dt``, m²/s (the integral of squared commanded speed; a
  constant speed v held for a duration D gives ``v² D``).
- ``max_constraint_violation`` = ``max_k max(0, c_max,k)``, metres (0 when feasible throughout);
  ``None`` if not recorded.
- ``controller_ms`` = ``{"median", "p99"}`` of the per-step controller wall time, milliseconds
  (p99 by linear interpolation between order statistics); values ``None`` if not recorded.

Yaw mode (a log with the yaw series and the goals' grasp yaws; :mod:`maples_drake.base.yaw`) adds,
beside the position metrics (which stay as they are):

- ``final_yaw_error_deg`` = ``|ψ_{T−1} ⊖ ψ_g|`` of the intended goal (n-fold: to its nearest
  grasp yaw), degrees.
- ``grasp_success`` = ``success`` and ``final_yaw_error_deg ≤ a`` [``align_tolerance_deg`` a,
  default 5°]: the tool ends within the success radius *and* the yaw tolerance of a grasp pose of
  the intended goal.
- ``time_to_grasp_s`` = as ``time_to_goal_s``, for being within both the radius and the yaw
  tolerance of the intended goal's grasp; ``None`` if the tool is not there at the end.

:func:`aggregate` summarises a list of such dicts: the success rate with a Wilson score interval,
every other scalar metric by its mean with a percentile-bootstrap interval (fixed seed, so the
report is reproducible); ``None`` entries (e.g. ``time_to_goal_s`` of a failed episode) are left
out and counted.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from statistics import NormalDist
from typing import Any

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text
from maples_drake.base.yaw import grasp_yaw_error
from maples_drake.model.episode import EpisodeLog

METRICS_JSON = "metrics.json"
"""File name of the per-episode metrics inside an episode's output directory."""

SUCCESS_RADIUS_M = 0.01
"""Default success radius around a goal, metres (docs/evaluation.md, 'Metrics')."""
TRACKING_WEIGHT_THRESHOLD = 0.9
"""Default goal weight above which the robot is meant to follow the operator, dimensionless."""
MOVING_SPEED_THRESHOLD_MPS = 0.05
"""Default operator speed ``‖u_d‖`` above which the operator counts as moving, m/s."""
ALIGN_TOLERANCE_DEG = 5.0
"""Default yaw tolerance of a grasp (yaw mode), degrees."""


# ---------------------------------------------------------------------------------------------
# Per-episode metrics
# ---------------------------------------------------------------------------------------------


def intended_goal(log: EpisodeLog) -> int:
    """Index of the goal nearest to the operator's final position (the last one measured: rows of
    NaN are lost measurements)."""
    distances = log.operator_goal_distances()
    seen = np.flatnonzero(np.all(np.isfinite(log.operator), axis=1))
    return int(np.argmin(distances[seen[-1] if len(seen) else -1]))


def reached_goal(log: EpisodeLog, *, success_radius: float = SUCCESS_RADIUS_M) -> int | None:
    """Index of the goal within ``success_radius`` (m) of the robot's final position (the nearest
    if several), or ``None``."""
    distances = log.robot_goal_distances()[-1]  # (G,)
    nearest = int(np.argmin(distances))
    return nearest if distances[nearest] <= success_radius else None


def success(log: EpisodeLog, *, success_radius: float = SUCCESS_RADIUS_M) -> bool:
    """Whether the robot ends within ``success_radius`` (m) of the goal the operator intended."""
    return reached_goal(log, success_radius=success_radius) == intended_goal(log)


def final_goal_error_m(log: EpisodeLog) -> float | None:
    """Distance in metres from the robot's final position to the intended goal (where it is at
    the final step); ``None`` if that goal is not valid then (a masked moving goal)."""
    error = float(log.robot_goal_distances()[-1, intended_goal(log)])
    return error if math.isfinite(error) else None


def time_to_goal_s(log: EpisodeLog, *, success_radius: float = SUCCESS_RADIUS_M) -> float | None:
    """Seconds from the episode start to the last entry into the ``success_radius`` ball of the
    intended goal, after which the robot stays inside; ``None`` if it is outside at the end."""
    inside = log.robot_goal_distances()[:, intended_goal(log)] <= success_radius  # (T,)
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first_inside = 0 if len(outside) == 0 else int(outside[-1]) + 1
    return float(log.t[first_inside] - log.t[0])


def tracking_rmse_m(
    log: EpisodeLog, *, weight_threshold: float = TRACKING_WEIGHT_THRESHOLD
) -> float | None:
    """RMS distance in metres between robot and operator over the steps with ``w > weight_threshold``
    (the robot is meant to follow the operator there); ``None`` if there is no such step."""
    following = (log.weight > weight_threshold) & np.all(np.isfinite(log.operator), axis=1)
    if not np.any(following):
        return None
    squared = np.sum((log.robot[following] - log.operator[following]) ** 2, axis=-1)
    return float(np.sqrt(np.mean(squared)))


def operator_agreement(
    log: EpisodeLog, *, speed_threshold: float = MOVING_SPEED_THRESHOLD_MPS
) -> float | None:
    """Mean cosine between the command ``u`` and the operator velocity ``u_d`` over the steps with
    ``‖u_d‖ > speed_threshold`` (m/s); 0 at a step where ``u = 0``. ``None`` if there is no such
    step or ``u_d`` was not recorded."""
    return _mean_cosine(log, speed_threshold, None)


def operator_agreement_following(
    log: EpisodeLog,
    *,
    speed_threshold: float = MOVING_SPEED_THRESHOLD_MPS,
    weight_threshold: float = TRACKING_WEIGHT_THRESHOLD,
) -> float | None:
    """:func:`operator_agreement` over the steps where the robot is also meant to follow the
    operator (``w > weight_threshold``, as :func:`tracking_rmse_m`): the agreement while the
    operator is in control, before an assisted controller takes over near a goal. ``None`` if
    there is no such step."""
    return _mean_cosine(log, speed_threshold, weight_threshold)


def _mean_cosine(
    log: EpisodeLog, speed_threshold: float, weight_threshold: float | None
) -> float | None:
    if log.reference_velocity is None:
        return None
    operator_speed = np.linalg.norm(log.reference_velocity, axis=-1)  # (T,)
    moving = operator_speed > speed_threshold
    if weight_threshold is not None:
        moving &= log.weight > weight_threshold
    if not np.any(moving):
        return None
    u = log.command[moving]  # (M, 3)
    u_d = log.reference_velocity[moving]  # (M, 3)
    command_speed = np.linalg.norm(u, axis=-1)  # (M,)
    dot = np.sum(u * u_d, axis=-1)
    denominator = command_speed * operator_speed[moving]
    cosine = np.divide(dot, denominator, out=np.zeros_like(dot), where=command_speed > 0.0)
    return float(np.mean(np.clip(cosine, -1.0, 1.0)))


def control_effort(log: EpisodeLog) -> float:
    """``Σ_k ‖u_k‖² dt`` in m²/s: the time integral of the squared commanded speed."""
    return float(np.sum(log.command**2) * log.dt)


def max_constraint_violation(log: EpisodeLog) -> float | None:
    """Largest constraint violation ``max(c, 0)`` over the episode in metres; ``None`` if not
    recorded."""
    if log.constraint_violation is None:
        return None
    return float(max(0.0, np.max(log.constraint_violation)))


def controller_ms(log: EpisodeLog) -> dict[str, float | None]:
    """``{"median", "p99"}`` of the per-step controller wall time in milliseconds, over the steps
    that recorded one (NaN = not recorded, e.g. the first row, before any update, or a block
    without a step timer); ``None`` values if none did."""
    if log.controller_ms is None:
        return {"median": None, "p99": None}
    recorded = log.controller_ms[np.isfinite(log.controller_ms)]
    if len(recorded) == 0:
        return {"median": None, "p99": None}
    return {
        "median": float(np.median(recorded)),
        "p99": float(np.percentile(recorded, 99.0)),
    }


def yaw_errors_deg(log: EpisodeLog, goal: int) -> np.ndarray | None:
    """(T,) ``|ψ_k ⊖ ψ_g|`` of goal ``goal`` (to its nearest grasp yaw) per step, degrees;
    ``None`` for a log without yaw or without the goals' grasp yaws."""
    if not log.has_yaw or log.goal_yaws is None:
        return None
    error = grasp_yaw_error(log.robot_yaw, log.goal_yaws[goal], log.goal_symmetry[goal])
    return np.degrees(np.abs(error))


def final_yaw_error_deg(log: EpisodeLog) -> float | None:
    """The final yaw error to the intended goal's nearest grasp yaw, degrees (yaw mode)."""
    errors = yaw_errors_deg(log, intended_goal(log))
    return None if errors is None else float(errors[-1])


def grasp_success(
    log: EpisodeLog,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    align_tolerance_deg: float = ALIGN_TOLERANCE_DEG,
) -> bool | None:
    """Whether the tool ends within ``success_radius`` (m) and ``align_tolerance_deg`` of a grasp
    pose of the intended goal (yaw mode; ``None`` otherwise)."""
    error = final_yaw_error_deg(log)
    if error is None:
        return None
    return bool(success(log, success_radius=success_radius) and error <= align_tolerance_deg)


def time_to_grasp_s(
    log: EpisodeLog,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    align_tolerance_deg: float = ALIGN_TOLERANCE_DEG,
) -> float | None:
    """Seconds from the start to the last entry into the intended goal's grasp (within the
    radius and the yaw tolerance), after which the tool stays there; ``None`` if it is not there
    at the end or the log has no yaw."""
    goal = intended_goal(log)
    errors = yaw_errors_deg(log, goal)
    if errors is None:
        return None
    inside = (log.robot_goal_distances()[:, goal] <= success_radius) & (
        errors <= align_tolerance_deg
    )
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    first_inside = 0 if len(outside) == 0 else int(outside[-1]) + 1
    return float(log.t[first_inside] - log.t[0])


def episode_metrics(
    log: EpisodeLog,
    *,
    success_radius: float = SUCCESS_RADIUS_M,
    tracking_weight_threshold: float = TRACKING_WEIGHT_THRESHOLD,
    moving_speed_threshold: float = MOVING_SPEED_THRESHOLD_MPS,
    align_tolerance_deg: float = ALIGN_TOLERANCE_DEG,
) -> dict[str, Any]:
    """Every metric (docs/evaluation.md, 'Metrics') for one episode, as a JSON-ready dict.

    Args:
        log: the episode.
        success_radius: radius of the ball around a goal that counts as reached, metres.
        tracking_weight_threshold: goal weight above which tracking error is measured.
        moving_speed_threshold: operator speed ``‖u_d‖`` above which agreement is measured, m/s.
        align_tolerance_deg: yaw tolerance of a grasp, degrees (yaw mode only).

    Returns:
        The keys of docs/evaluation.md, 'Metrics' (plain ``int``, ``float``, ``bool`` or ``None``), plus
        ``controller`` (the log's controller kind) and ``parameters`` (the three arguments, with
        their units in the key names). A yaw-mode log (with the goals' grasp yaws) also gets
        ``final_yaw_error_deg``, ``grasp_success`` and ``time_to_grasp_s`` (module docstring),
        and ``align_tolerance_deg`` among the parameters.
    """
    for name, value in (
        ("success_radius", success_radius),
        ("moving_speed_threshold", moving_speed_threshold),
    ):
        if not (math.isfinite(value) and value > 0.0):
            raise InputError(f"must be positive, got {value}", source="episode_metrics", field=name)
    reached = reached_goal(log, success_radius=success_radius)
    intended = intended_goal(log)
    metrics = {
        "controller": log.controller,
        "intended_goal": intended,
        "reached_goal": reached,
        "success": reached == intended,
        "final_goal_error_m": final_goal_error_m(log),
        "time_to_goal_s": time_to_goal_s(log, success_radius=success_radius),
        "tracking_rmse_m": tracking_rmse_m(log, weight_threshold=tracking_weight_threshold),
        "operator_agreement": operator_agreement(log, speed_threshold=moving_speed_threshold),
        "operator_agreement_following": operator_agreement_following(
            log, speed_threshold=moving_speed_threshold, weight_threshold=tracking_weight_threshold
        ),
        "control_effort": control_effort(log),
        "max_constraint_violation": max_constraint_violation(log),
        "controller_ms": controller_ms(log),
        "parameters": {
            "success_radius_m": float(success_radius),
            "tracking_weight_threshold": float(tracking_weight_threshold),
            "moving_speed_threshold_mps": float(moving_speed_threshold),
        },
    }
    if log.has_yaw and log.goal_yaws is not None:
        if not (math.isfinite(align_tolerance_deg) and align_tolerance_deg > 0.0):
            raise InputError(
                f"must be positive, got {align_tolerance_deg}",
                source="episode_metrics",
                field="align_tolerance_deg",
            )
        grasp = dict(success_radius=success_radius, align_tolerance_deg=align_tolerance_deg)
        metrics["final_yaw_error_deg"] = final_yaw_error_deg(log)
        metrics["grasp_success"] = grasp_success(log, **grasp)
        metrics["time_to_grasp_s"] = time_to_grasp_s(log, **grasp)
        metrics["parameters"]["align_tolerance_deg"] = float(align_tolerance_deg)
    return metrics


def _json_default(value: object) -> object:
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON-serialisable: {type(value).__name__}")


def write_metrics_json(path: str | Path, metrics: Mapping[str, Any]) -> Path:
    """Write ``metrics`` as indented strict JSON (no NaN) to ``path`` atomically. Returns
    ``path``."""
    text = json.dumps(metrics, indent=2, allow_nan=False, default=_json_default) + "\n"
    return atomic_write_text(path, text)


def read_metrics_json(path: str | Path) -> dict[str, Any]:
    """Read a ``metrics.json``; :class:`~maples_drake.base.errors.InputError` if unreadable."""
    try:
        with open(path, encoding="utf-8") as file:
            metrics = json.load(file)
    except OSError as error:
        raise InputError(f"cannot read ({error.strerror})", source=path) from None
    except json.JSONDecodeError as error:
        raise InputError(f"not JSON ({error.msg}, line {error.lineno})", source=path) from None
    if not isinstance(metrics, dict):
        raise InputError("expected a JSON object", source=path)
    return metrics


# ---------------------------------------------------------------------------------------------
# Aggregation over episodes
# ---------------------------------------------------------------------------------------------

RATE_METRICS = ("success",)
"""Boolean metrics, aggregated as a rate with a Wilson score interval."""
MEAN_METRICS = (
    "final_goal_error_m",
    "time_to_goal_s",
    "tracking_rmse_m",
    "operator_agreement",
    "operator_agreement_following",
    "control_effort",
    "max_constraint_violation",
    "controller_ms.median",
    "controller_ms.p99",
)
"""Scalar metrics (dotted = nested key), aggregated as a mean with a bootstrap interval."""


def wilson_interval(
    successes: int, trials: int, *, confidence: float = 0.95
) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` for a binomial rate; ``(0, 1)`` when ``trials == 0``."""
    if trials == 0:
        return 0.0, 1.0
    z = NormalDist().inv_cdf(0.5 + confidence / 2.0)
    rate = successes / trials
    denominator = 1.0 + z**2 / trials
    centre = (rate + z**2 / (2.0 * trials)) / denominator
    half_width = z * math.sqrt(rate * (1.0 - rate) / trials + z**2 / (4.0 * trials**2))
    half_width /= denominator
    low = 0.0 if successes == 0 else max(0.0, centre - half_width)  # exact bounds at 0 and n
    high = 1.0 if successes == trials else min(1.0, centre + half_width)
    return low, high


def bootstrap_interval(
    values: Sequence[float] | np.ndarray,
    *,
    confidence: float = 0.95,
    num_resamples: int = 10_000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile-bootstrap interval ``(low, high)`` of the mean of ``values`` (n,), n ≥ 1, with a
    fixed ``seed`` so that the same values always give the same interval."""
    values = np.asarray(values, dtype=np.float64)
    if values.size == 0:
        raise ValueError("bootstrap_interval needs at least one value")
    rng = np.random.default_rng(seed)
    resampled = rng.integers(0, values.size, size=(num_resamples, values.size))  # (B, n)
    means = values[resampled].mean(axis=1)  # (B,)
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(low), float(high)


def _lookup(metrics: Mapping[str, Any], dotted: str) -> Any:
    value: Any = metrics
    for key in dotted.split("."):
        if not isinstance(value, Mapping) or key not in value:
            return None
        value = value[key]
    return value


def _nest(result: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, last = dotted.split(".")
    for key in parents:
        result = result.setdefault(key, {})
    result[last] = value


def aggregate(
    episodes: Sequence[Mapping[str, Any]],
    *,
    confidence: float = 0.95,
    num_resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, Any]:
    """Summarise the :func:`episode_metrics` dicts of several episodes.

    Returns ``{"num_episodes": E, <metric>: summary, ...}`` with the nesting of the inputs
    (``controller_ms`` holds ``median`` and ``p99``). Each summary is
    ``{"mean", "low", "high", "n", "method"}``: ``n`` episodes had a value (``None`` entries are
    left out); ``mean`` is the success rate for ``success`` (``method`` ``"wilson"``) and the
    mean otherwise (``method`` ``"bootstrap"``, percentile bootstrap of ``num_resamples`` with
    ``seed``); ``low``/``high`` bound the ``confidence`` interval. With ``n == 0`` mean, low and
    high are ``None``.
    """
    result: dict[str, Any] = {"num_episodes": len(episodes)}
    for name in RATE_METRICS:
        values = [bool(v) for v in (_lookup(m, name) for m in episodes) if v is not None]
        summary: dict[str, Any] = {"mean": None, "low": None, "high": None, "n": len(values)}
        if values:
            low, high = wilson_interval(sum(values), len(values), confidence=confidence)
            summary.update(mean=sum(values) / len(values), low=low, high=high)
        summary["method"] = "wilson"
        _nest(result, name, summary)
    for name in MEAN_METRICS:
        values = [float(v) for v in (_lookup(m, name) for m in episodes) if v is not None]
        summary = {"mean": None, "low": None, "high": None, "n": len(values)}
        if values:
            low, high = bootstrap_interval(
                values, confidence=confidence, num_resamples=num_resamples, seed=seed
            )
            mean = float(np.mean(values))
            # Guard against rounding: the interval always contains the mean.
            summary.update(mean=mean, low=min(low, mean), high=max(high, mean))
        summary["method"] = "bootstrap"
        _nest(result, name, summary)
    return result
