"""The evaluation's numbers: ``metrics.json`` and ``episodes.json``.

:func:`collect` turns the episode results into the numbers: every metric of docs/evaluation.md, 'Metrics', per
experiment and controller, by :func:`maples_drake.model.metrics.aggregate` (success and wrong-goal rates
with Wilson intervals, means with percentile-bootstrap intervals, all 95 %), the closed-loop cost
against the MPC's on the same operators, the rotated scenes against their unrotated twins, the
computation time per control step and the safety checks. :mod:`~maples_drake.evaluation.markdown`
writes exactly these numbers into ``report.md``; :mod:`~maples_drake.evaluation.figures` draws the
figures.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from maples_drake.assembly import controller_registry
from maples_drake.evaluation.experiments import (
    CONSTRAINT_TOLERANCE_M,
    EXPERIMENTS,
    TITLES,
    TOOL_SPEED_TOLERANCE,
    EpisodeResult,
)
from maples_drake.model.metrics import aggregate, bootstrap_interval, wilson_interval
from maples_drake.model.operators import axis_angle_rotation

NOT_IN_SUMMARY = ("obstacle", "yaw", "moving", "tuning", "pick_and_place", "pick_and_place_yaw")
"""Experiments left out of the main table's pooled figures (reported in their own section)."""


def _rate(flags: Sequence[bool]) -> dict[str, Any]:
    """A rate with its Wilson interval, in :func:`aggregate`'s summary format."""
    n = len(flags)
    if n == 0:
        return {"mean": None, "low": None, "high": None, "n": 0, "method": "wilson"}
    low, high = wilson_interval(sum(flags), n)
    return {"mean": sum(flags) / n, "low": low, "high": high, "n": n, "method": "wilson"}


def _mean(values: Sequence[float]) -> dict[str, Any]:
    """A mean with its bootstrap interval, in :func:`aggregate`'s summary format."""
    values = [float(v) for v in values if v is not None]
    if not values:
        return {"mean": None, "low": None, "high": None, "n": 0, "method": "bootstrap"}
    mean = float(np.mean(values))
    low, high = bootstrap_interval(values)
    return {
        "mean": mean,
        "low": min(low, mean),
        "high": max(high, mean),
        "n": len(values),
        "method": "bootstrap",
    }


def _median(values: Sequence[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else None


def by_controller(results: Sequence[EpisodeResult]) -> dict[str, list[EpisodeResult]]:
    grouped: dict[str, list[EpisodeResult]] = defaultdict(list)
    for result in results:
        grouped[result.spec.controller].append(result)
    return dict(grouped)


def _cost_ratio(
    results: Sequence[EpisodeResult], controller: str, passing: bool | None = None
) -> float | None:
    """Mean closed-loop cost of ``controller`` over that of the MPC on the same operators; with
    ``passing`` only the operators that do (True) or do not (False) pass another goal on the way
    (:func:`~maples_drake.evaluation.experiments.passes_another_goal`)."""
    cost = {(r.spec.experiment, r.spec.operator_index, r.spec.controller): r for r in results}
    mine, mpc = [], []
    for (experiment, index, name), result in cost.items():
        twin = cost.get((experiment, index, controller_registry.COST_REFERENCE))
        if name != controller or twin is None:
            continue
        if passing is not None and bool(twin.metrics.get("passes_another_goal")) != passing:
            continue
        if result.metrics["closed_loop_cost"] is None or twin.metrics["closed_loop_cost"] is None:
            continue
        mine.append(result.metrics["closed_loop_cost"])
        mpc.append(twin.metrics["closed_loop_cost"])
    return float(np.sum(mine) / np.sum(mpc)) if mine and np.sum(mpc) > 0.0 else None


def _passing_counts(results: Sequence[EpisodeResult]) -> dict[str, int]:
    """How many operators (the MPC's episodes, one per operator) pass another goal, and not."""
    flags = [
        bool(r.metrics.get("passes_another_goal"))
        for r in results
        if r.spec.controller == controller_registry.COST_REFERENCE
    ]
    return {"passing": sum(flags), "not_passing": len(flags) - sum(flags)}


def _controller_numbers(
    mine: Sequence[EpisodeResult], everything: Sequence[EpisodeResult], controller: str
) -> dict[str, Any]:
    episodes = [r.metrics for r in mine]
    numbers = aggregate(episodes)
    numbers["wrong_goal"] = _rate([bool(m["wrong_goal"]) for m in episodes])
    numbers["final_goal_error_median_m"] = _median([m["final_goal_error_m"] for m in episodes])
    numbers["closed_loop_cost"] = _mean([m["closed_loop_cost"] for m in episodes])
    numbers["closed_loop_cost_vs_mpc"] = _cost_ratio(everything, controller)
    numbers["operator_mismatch"] = sum(m["intended_goal"] != m["target_goal"] for m in episodes)
    if any("grasp_success" in m for m in episodes):  # yaw mode (issue 14)
        numbers.update(_grasp_numbers(episodes))
    if any("placed" in m for m in episodes):  # pick and place (issue 22)
        numbers.update(pick_and_place_numbers(episodes))
    return numbers


#: A block of the others that moved farther than this (m) from its start was knocked.
KNOCKED_M = 0.005


def pick_and_place_numbers(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """A pick-and-place experiment's figures of some episodes (each picking one target block,
    :func:`~maples_drake.evaluation.experiments.pick_and_place_episode`): the rates of
    ``picked`` and ``placed`` (Wilson), the ``dropped`` count, the means of the time to pick and
    to place (bootstrap; over the episodes that did), ``knocked`` (episodes in which another
    block moved more than :data:`KNOCKED_M`), and the phase block's grasps detected, drops and
    closes on nothing, summed."""

    def total(key: str) -> int:
        return int(sum(m.get(key) or 0 for m in episodes))

    return {
        "picked": _rate([bool(m.get("picked")) for m in episodes]),
        "placed": _rate([bool(m.get("placed")) for m in episodes]),
        "dropped": total("dropped"),
        "time_to_pick_s": _mean([m.get("time_to_pick_s") for m in episodes]),
        "time_to_place_s": _mean([m.get("time_to_place_s") for m in episodes]),
        "knocked": sum((m.get("others_moved_m") or 0.0) > KNOCKED_M for m in episodes),
        "phase_grasps": total("phase_grasps"),
        "phase_drops": total("phase_drops"),
        "phase_empty_closes": total("phase_empty_closes"),
    }


def _grasp_numbers(episodes: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Yaw mode's figures of some episodes: grasp success (within the success radius and the
    yaw tolerance of a grasp pose of the intended goal), the final yaw error and the time to
    grasp (:mod:`maples_drake.model.metrics`)."""
    yaw_errors = [m.get("final_yaw_error_deg") for m in episodes]
    return {
        "grasp_success": _rate([bool(m.get("grasp_success")) for m in episodes]),
        "final_yaw_error_deg": _mean(yaw_errors),
        "final_yaw_error_median_deg": _median(yaw_errors),
        "final_yaw_error_max_deg": max((v for v in yaw_errors if v is not None), default=None),
        "time_to_grasp_s": _mean([m.get("time_to_grasp_s") for m in episodes]),
    }


def _groups(
    mine: Sequence[EpisodeResult], everything: Sequence[EpisodeResult] = (), controller: str = ""
) -> dict[str, dict[str, Any]]:
    grouped: dict[str, list[dict]] = defaultdict(list)
    for result in mine:
        grouped[result.spec.group].append(result.metrics)
    numbers = {
        group: {
            "episodes": len(episodes),
            "success": sum(bool(m["success"]) for m in episodes) / len(episodes),
            "final_goal_error_median_m": _median([m["final_goal_error_m"] for m in episodes]),
            "time_to_goal_s": _median([m.get("time_to_goal_s") for m in episodes]),
            "closed_loop_cost_vs_mpc": _cost_ratio(
                [r for r in everything if r.spec.group == group], controller
            )
            if controller
            else None,
        }
        for group, episodes in grouped.items()
    }
    for group, episodes in grouped.items():  # pick and place: placed, time to place
        if any("placed" in m for m in episodes):
            numbers[group]["placed"] = sum(bool(m.get("placed")) for m in episodes) / len(episodes)
            numbers[group]["time_to_place_median_s"] = _median(
                [m.get("time_to_place_s") for m in episodes]
            )
    for group, episodes in grouped.items():  # yaw mode: grasp success and yaw error too
        if any("grasp_success" in m for m in episodes):
            numbers[group]["grasp_success"] = sum(
                bool(m.get("grasp_success")) for m in episodes
            ) / len(episodes)
            numbers[group]["final_yaw_error_median_deg"] = _median(
                [m.get("final_yaw_error_deg") for m in episodes]
            )
    return numbers


def _invariance(mine: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Each rotated episode against its unrotated twin: its robot path turned back by the angle."""
    by_index = {r.spec.operator_index: r for r in mine}
    deviations, final_changes = [], []
    for result in mine:
        twin = by_index.get(result.spec.twin_index) if result.spec.twin_index is not None else None
        if twin is None or result is twin or len(twin.log.t) != len(result.log.t):
            continue
        back = axis_angle_rotation([0.0, 0.0, 1.0], -math.radians(result.spec.rotation_deg))
        path = result.log.robot @ back.T  # (T, 3)
        deviations.append(float(np.max(np.linalg.norm(path - twin.log.robot, axis=-1))))
        final_changes.append(
            abs(result.metrics["final_goal_error_m"] - twin.metrics["final_goal_error_m"])
        )
    return {
        "pairs": len(deviations),
        "max_path_deviation_m": max(deviations) if deviations else None,
        "max_final_error_change_m": max(final_changes) if final_changes else None,
    }


def recorded_steps(results: Sequence[EpisodeResult]) -> np.ndarray:
    """The controller times (ms) the episodes recorded, pooled (NaN rows — no update yet, or no
    step timer — left out)."""
    steps = [r.log.controller_ms for r in results if r.log.controller_ms is not None]
    steps = np.concatenate(steps) if steps else np.empty(0)
    return steps[np.isfinite(steps)]


def _obstacle(mine: Sequence[EpisodeResult]) -> dict[str, Any]:
    """The obstacle check of one controller's episodes (:func:`experiments.safety_check`)."""
    clearances = [r.safety["min_obstacle_clearance_m"] for r in mine]
    clearances = [c for c in clearances if c is not None]
    return {
        "episodes": len(mine),
        "episodes_inside": sum(not r.safety["obstacle_ok"] for r in mine),
        "steps_inside": sum(r.safety["obstacle_steps_inside"] for r in mine),
        "max_depth_m": max((r.safety["max_obstacle_depth_m"] for r in mine), default=0.0),
        "min_clearance_m": min(clearances) if clearances else None,
        "obstacle_limited_steps": sum(
            r.safety.get("safety_stage", {}).get("obstacle_limited", 0) for r in mine
        ),
    }


def _computation(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    numbers = {}
    for controller, mine in by_controller(results).items():
        steps = recorded_steps(mine)
        if steps.size == 0:
            continue
        numbers[controller] = {
            "steps": int(steps.size),
            "median_ms": float(np.median(steps)),
            "mean_ms": float(np.mean(steps)),
            "p99_ms": float(np.percentile(steps, 99.0)),
            "p99.9_ms": float(np.percentile(steps, 99.9)),
            "max_ms": float(np.max(steps)),
        }
    return numbers


def _guarded(results: Sequence[EpisodeResult], computation: Mapping[str, Any]) -> dict[str, Any]:
    """The guarded policy's figures (issue 15), per controller with a guard (``fallback_steps`` in
    its metrics): the share of control steps in fallback on the in-distribution experiments (all
    but the obstacle) and on the obstacle experiment, and per step its compute time beside the
    controllers it is compared with (:func:`maples_drake.assembly.controller_registry.compared_with`;
    median and p99.9, :func:`_computation`)."""
    numbers: dict[str, Any] = {}
    for controller, mine in by_controller(results).items():
        guarded = [r for r in mine if "fallback_steps" in r.metrics]
        if not guarded:
            continue
        entry: dict[str, Any] = {}
        for part, episodes in (
            ("in_distribution", [r for r in guarded if r.spec.experiment != "obstacle"]),
            ("obstacle", [r for r in guarded if r.spec.experiment == "obstacle"]),
        ):
            steps = sum(r.metrics["control_steps"] for r in episodes)
            fallback = sum(r.metrics["fallback_steps"] for r in episodes)
            entry[part] = {
                "episodes": len(episodes),
                "control_steps": steps,
                "fallback_steps": fallback,
                "fallback_fraction": fallback / steps if steps else None,
                "episodes_with_fallback": sum(r.metrics["fallback_steps"] > 0 for r in episodes),
                "flagged_out_of_distribution_steps": sum(
                    r.metrics["flagged_out_of_distribution_steps"] for r in episodes
                ),
                "flagged_constraint_steps": sum(
                    r.metrics["flagged_constraint_steps"] for r in episodes
                ),
                "largest_distance_ratio": max(
                    (r.metrics["largest_distance_ratio"] for r in episodes), default=None
                ),
            }
        entry["compute_ms"] = {
            c: {k: computation.get(c, {}).get(k) for k in ("median_ms", "p99.9_ms")}
            for c in (controller, *controller_registry.compared_with(controller))
        }
        numbers[controller] = entry
    return numbers


def _safety(results: Sequence[EpisodeResult]) -> dict[str, Any]:
    def names(flag: str) -> list[str]:
        return [
            f"{r.spec.experiment}/{r.spec.controller}/{r.spec.operator_index}"
            for r in results
            if not r.safety[flag]
        ]

    interventions: dict[str, dict[str, int]] = {}
    for r in results:
        counts = interventions.setdefault(r.spec.controller, {})
        for kind, steps in r.safety.get("safety_stage", {}).items():
            counts[kind] = counts.get(kind, 0) + int(steps)
    u_max = {r.safety["u_max_mps"] for r in results}
    return {
        "episodes": len(results),
        "constraint_violations": len(names("constraint_ok")),
        "obstacle_violations": len(names("obstacle_ok")),
        "max_obstacle_depth_m": max(r.safety["max_obstacle_depth_m"] for r in results),
        "command_speed_violations": len(names("command_speed_ok")),
        "tool_speed_violations": len(names("tool_speed_ok")),
        "max_constraint_violation_m": max(r.safety["max_constraint_violation_m"] for r in results),
        "max_command_speed_mps": max(r.safety["max_command_speed_mps"] for r in results),
        "max_tool_speed_mps": max(r.safety["max_tool_speed_mps"] for r in results),
        "u_max_mps": sorted(u_max, key=lambda v: (v is None, v))[0] if u_max else None,
        "constraint_tolerance_m": CONSTRAINT_TOLERANCE_M,
        "tool_speed_tolerance": TOOL_SPEED_TOLERANCE,
        "safety_stage_interventions": interventions,
        "violating_episodes": sorted(
            set(
                names("constraint_ok")
                + names("command_speed_ok")
                + names("tool_speed_ok")
                + names("obstacle_ok")
            )
        ),
    }


def safety_violations(numbers: Mapping[str, Any]) -> int:
    """Total count of failed safety checks in :func:`collect`'s output."""
    safety = numbers["safety"]
    return (
        safety["constraint_violations"]
        + safety["command_speed_violations"]
        + safety["tool_speed_violations"]
        + safety["obstacle_violations"]
    )


def collect(
    results: Sequence[EpisodeResult],
    *,
    controllers: Sequence[str],
    unavailable: Mapping[str, str],
    settings: Mapping[str, Any],
) -> dict[str, Any]:
    """Every number of the report (the content of ``metrics.json``).

    Args:
        results: all episodes of every experiment.
        controllers: the controllers that ran, in table order.
        unavailable: controllers that could not run, with the reason.
        settings: how the evaluation ran (sizes, seed, workers, wall time…), stored as given.
    """
    by_experiment: dict[str, list[EpisodeResult]] = defaultdict(list)
    for result in results:
        by_experiment[result.spec.experiment].append(result)
    experiments: dict[str, Any] = {}
    for name in EXPERIMENTS:
        if name == "computation":
            experiments[name] = {"title": TITLES[name], "controllers": _computation(results)}
            continue
        mine = by_experiment.get(name, [])
        grouped = by_controller(mine)
        entry: dict[str, Any] = {
            "title": TITLES[name],
            "operators": len({r.spec.operator_index for r in mine}),
            "controllers": {
                c: _controller_numbers(grouped[c], mine, c) for c in controllers if c in grouped
            },
        }
        if name in (
            "rotated",
            "surrogates",
            "packed",
            "yaw",
            "moving",
            "tuning",
            "pick_and_place",
            "pick_and_place_yaw",
        ):
            entry["groups"] = {c: _groups(grouped[c], mine, c) for c in controllers if c in grouped}
        if name == "rotated":
            entry["invariance"] = {c: _invariance(grouped[c]) for c in controllers if c in grouped}
        if name == "obstacle":
            entry["obstacle"] = {c: _obstacle(grouped[c]) for c in controllers if c in grouped}
        experiments[name] = entry

    summary: dict[str, dict[str, Any]] = {}
    # The paper's experiments only: the obstacle experiment (its own section and the safety
    # check) would change the summary's pooled figures with a task the paper does not have.
    pooled = [r for r in results if r.spec.experiment not in NOT_IN_SUMMARY]
    everything = by_controller(pooled)
    for c in controllers:
        mine = everything.get(c, [])
        row: dict[str, Any] = {}
        for experiment in ("noise", "novel", "rotated", "surrogates"):
            rate = experiments[experiment]["controllers"].get(c, {}).get("success")
            row[f"success_{experiment}"] = rate
        row["wrong_goal_packed"] = experiments["packed"]["controllers"].get(c, {}).get("wrong_goal")
        row["final_goal_error_median_m"] = _median([r.metrics["final_goal_error_m"] for r in mine])
        for key in ("operator_agreement", "operator_agreement_following"):
            row[key] = _mean([r.metrics.get(key) for r in mine])
        row["closed_loop_cost_vs_mpc"] = _cost_ratio(pooled, c)
        row["closed_loop_cost_vs_mpc_passing_another_goal"] = _cost_ratio(pooled, c, True)
        row["closed_loop_cost_vs_mpc_not_passing"] = _cost_ratio(pooled, c, False)
        row["step_median_ms"] = (
            experiments["computation"]["controllers"].get(c, {}).get("median_ms")
        )
        summary[c] = row
    return {
        "evaluation": {
            **settings,
            "controllers": list(controllers),
            "unavailable": dict(unavailable),
            "episodes": len(results),
            "operators_passing_another_goal": _passing_counts(pooled),
        },
        "summary": summary,
        "safety": _safety(results),
        "experiments": experiments,
        "guarded": _guarded(results, experiments["computation"]["controllers"]),
    }


def episode_records(results: Sequence[EpisodeResult]) -> list[dict[str, Any]]:
    """Per-episode metrics and safety checks (``episodes.json``)."""
    return [{**r.metrics, "safety": r.safety, "wall_time_s": r.wall_time_s} for r in results]
