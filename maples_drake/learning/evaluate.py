"""A policy in the full diagram: episodes, and the quality gate of the shipped policy.

The gate (issue 4): in the full diagram (UR5, differential IK) the policy ends within
``success_radius`` (1 cm) of the intended goal in at least 15 of 16 seeds of the default scenario,
and reaches the intended goal of the packed-goals scenario. The intended goal is the synthetic
operator's goal (:func:`maples_drake.assembly.diagram.intended_goal_index`). No torch here.

For a yaw policy (yaw mode, issue 14) the episodes run the yaw policy block on the yaw scenario
and also report grasp success (within the radius and ``yaw.align_tolerance_deg`` of a grasp
pose of the intended goal) and the final yaw error; the gate counts grasp successes, and the
packed-goals episode (a position-only scenario) is left out.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any

import numpy as np

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Scenario
from maples_drake.policy.network import PolicyWeights

#: Seeds of the default scenario in the gate, and how many must succeed.
GATE_SEEDS = tuple(range(16))
GATE_REQUIRED = 15


def diagram_episode(scenario: Scenario, weights: PolicyWeights) -> dict[str, Any]:
    """Simulates one episode of ``scenario`` with the policy ``weights`` as the controller.

    Returns:
        ``seed``, ``intended_goal`` (the operator's goal), ``final_goal_error_m`` (robot's final
        distance to it), ``success`` (that distance ≤ the scenario's success radius),
        ``reached_goal`` (the goal within the radius, or None), ``realtime_factor``; for a yaw
        policy also ``grasp_success`` and ``final_yaw_error_deg`` (:mod:`maples_drake.model.metrics`).
    """
    from maples_drake.assembly.diagram import build_diagram, intended_goal_index, simulate
    from maples_drake.systems.controllers.maples_policy import MaplesPolicy, MaplesYawPolicy

    if weights.yaw:
        block = MaplesYawPolicy(
            weights=weights,
            horizon=scenario.mpc.horizon,
            period=scenario.control_period,
            u_max=arguments.command_limit(scenario),
            omega_max=scenario.yaw.omega_max,
        )
    else:
        block = MaplesPolicy(
            weights=weights,
            horizon=scenario.mpc.horizon,
            period=scenario.control_period,
            u_max=arguments.command_limit(scenario),
            tuning=arguments.policy_tuning(scenario) if weights.conditioned else None,
            dt=scenario.mpc.dt,
        )
    result = simulate(build_diagram(scenario, controller=block))
    goals = arguments.goal_positions(scenario)
    final = result.log.robot[-1]
    distances = np.linalg.norm(goals - final, axis=-1)  # (G,)
    intended = intended_goal_index(scenario)
    nearest = int(np.argmin(distances))
    reached = nearest if distances[nearest] <= scenario.success_radius else None
    episode = {
        "seed": scenario.seed,
        "intended_goal": intended,
        "reached_goal": reached,
        "final_goal_error_m": float(distances[intended]),
        "success": bool(distances[intended] <= scenario.success_radius and reached == intended),
        "realtime_factor": result.realtime_factor,
    }
    if weights.yaw:
        from maples_drake.model.metrics import episode_metrics

        metrics = episode_metrics(
            result.log,
            success_radius=scenario.success_radius,
            align_tolerance_deg=scenario.yaw.align_tolerance_deg,
        )
        episode["grasp_success"] = bool(episode["success"] and metrics["grasp_success"])
        episode["final_yaw_error_deg"] = float(metrics["final_yaw_error_deg"])
    return episode


def quality_gate(
    weights: PolicyWeights,
    *,
    default: Scenario,
    packed: Scenario | None = None,
    seeds: Iterable[int] = GATE_SEEDS,
) -> dict[str, Any]:
    """The gate's episodes and verdict.

    Returns:
        ``{"default": {successes, episodes, required, final_goal_error_mm {median, max},
        failed_seeds, episodes_detail}, "packed_goals": episode or None, "passed": bool}``.
    """
    episodes = [diagram_episode(dataclasses.replace(default, seed=s), weights) for s in seeds]
    errors_mm = np.array([1e3 * e["final_goal_error_m"] for e in episodes])
    successes = sum(e["grasp_success" if weights.yaw else "success"] for e in episodes)
    if weights.yaw:
        packed = None  # a position-only scenario: not for a yaw policy
    part: dict[str, Any] = {
        "default": {
            "scenario": default.name,
            "successes": successes,
            "episodes": len(episodes),
            "required": GATE_REQUIRED,
            "final_goal_error_mm": {
                "median": float(np.median(errors_mm)),
                "max": float(errors_mm.max()),
            },
            "failed_seeds": [
                e["seed"] for e in episodes if not e["grasp_success" if weights.yaw else "success"]
            ],
            "realtime_factor_median": float(np.median([e["realtime_factor"] for e in episodes])),
            "episodes_detail": episodes,
        },
        **({"counts": "grasp_success"} if weights.yaw else {}),
        "packed_goals": diagram_episode(packed, weights) if packed is not None else None,
    }
    part["passed"] = bool(
        successes >= min(GATE_REQUIRED, len(episodes))
        and (packed is None or part["packed_goals"]["success"])
    )
    return part
