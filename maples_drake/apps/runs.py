"""What ``maples-drake simulate`` does: one episode from a scenario file to an output directory.

The output directory gets ``metrics.json`` (docs/evaluation.md, 'Metrics'), ``trajectory.csv`` (docs/evaluation.md, 'Files simulate writes'),
the figures ``xy.png``, ``3d.png``, ``xyz_time.png``, ``goal_distances.png``, with goals that move
``goals.csv`` (the goals at every control step, in the goal-path CSV format that ``goals_csv``
reads), with Meshcat a self-contained ``replay.html`` and with ``--mcap`` ``episode.mcap`` for Foxglove
(:mod:`maples_drake.model.episode_mcap`). Every file is written atomically after the simulation has finished,
so a failed run leaves no partial file.

The replay is made by :mod:`maples_drake.assembly.recording` (as ``teleop --html`` and ``evaluate --replay``
make theirs). Command-line layer.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from maples_drake.assembly import controller_registry
from maples_drake.assembly.diagram import (
    SimulationResult,
    build_diagram,
    episode_pick_and_place,
    read_scenario_bag,
    simulate,
)
from maples_drake.assembly.recording import (
    new_meshcat,
    simulate_recording,
    write_replay,
    write_result_mcap,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text
from maples_drake.model.episode import TRAJECTORY_CSV, write_trajectory_csv
from maples_drake.model.episode_figures import save_episode_figures
from maples_drake.model.episode_mcap import EPISODE_MCAP
from maples_drake.model.goals import write_goals_csv
from maples_drake.model.metrics import METRICS_JSON, episode_metrics, write_metrics_json
from maples_drake.model.operators import read_operator_csv
from maples_drake.model.pick_and_place import OBJECTS_CSV, ObjectLog, write_objects_csv

GOALS_CSV = "goals.csv"
"""File name of the goal path of an episode whose goals move (``t,goal,x,y,z``)."""


def simulate_to_directory(
    scenario_path: str | Path,
    *,
    controller: str | None = None,
    operator_csv: str | Path | None = None,
    operator_bag: str | Path | None = None,
    topic: str | None = None,
    child_frame: str | None = None,
    out_dir: str | Path | None = None,
    meshcat: bool = False,
    html: str | Path | None = None,
    mcap: bool = False,
    quiet: bool = False,
) -> tuple[SimulationResult, dict, Path]:
    """Simulates one episode and writes its outputs; returns the result, metrics and directory.

    The operator is the scenario's, or the recording ``operator_csv``, or the ROS bag
    ``operator_bag`` (its ``topic`` and ``child_frame``, read in the scenario's recording frame:
    :func:`~maples_drake.assembly.diagram.read_scenario_bag`).
    """
    scenario = load_scenario(scenario_path)
    if operator_csv and operator_bag:
        raise InputError("give --operator-csv or --operator-bag, not both", source="arguments")
    if topic and not operator_bag:
        raise InputError("--topic goes with --operator-bag", source="arguments")
    operator = None
    if operator_csv:
        operator = read_operator_csv(operator_csv)
    elif operator_bag:
        operator = read_scenario_bag(scenario, operator_bag, topic=topic, child_frame=child_frame)
    name = controller or scenario.controller
    out = (
        Path(out_dir)
        if out_dir
        else Path("out") / f"{scenario.name}_{controller_registry.slug(name)}"
    )
    viewer = new_meshcat() if meshcat or html else None
    if viewer is not None and not quiet and meshcat:
        print(f"Meshcat: {viewer.web_url()}", file=sys.stderr)
    maples = build_diagram(scenario, controller=name, operator=operator, meshcat=viewer)
    result = simulate(maples) if viewer is None else simulate_recording(maples, viewer)
    metrics = episode_metrics(
        result.log,
        success_radius=scenario.success_radius,
        align_tolerance_deg=scenario.yaw.align_tolerance_deg,
    )
    metrics["realtime_factor"] = result.realtime_factor
    metrics["safety_interventions"] = result.safety_summary()
    metrics["scenario"] = scenario.name
    pick = episode_pick_and_place(result.log, scenario)
    if pick is not None:
        metrics["pick_and_place"] = pick

    out.mkdir(parents=True, exist_ok=True)
    write_metrics_json(out / METRICS_JSON, metrics)
    write_trajectory_csv(result.log, out / TRAJECTORY_CSV)
    if result.log.objects is not None:
        log = result.log
        objects = ObjectLog(log.t, log.object_names, log.objects, log.object_yaws)
        write_objects_csv(out / OBJECTS_CSV, objects)
    if result.log.goals_move:
        log = result.log
        valid = log.goal_valid if log.goal_valid is not None else np.ones(log.goal_path.shape[:2])
        write_goals_csv(out / GOALS_CSV, log.t, log.goal_path, valid)
    save_episode_figures(
        result.log,
        out,
        success_radius=scenario.success_radius,
        align_tolerance_deg=scenario.yaw.align_tolerance_deg,
    )
    atomic_write_text(out / "scenario.json", json.dumps(dataclasses.asdict(scenario), indent=2))
    if mcap:
        write_result_mcap(result, scenario, out / EPISODE_MCAP)
    if viewer is not None:
        write_replay(viewer, Path(html) if html else out / "replay.html")
    return result, metrics, out


def summary(metrics: dict, out: Path) -> str:
    """A few lines for the terminal."""

    def fmt(value, unit="", scale=1.0, digits=1):
        return "n/a" if value is None else f"{value * scale:.{digits}f}{unit}"

    pick = metrics.get("pick_and_place")
    if pick is not None:  # a pick-and-place task: its outcome, not the reach's
        objects = pick["objects"]
        placed = [o for o in objects if o["placed"]]
        outcome = [
            f"{metrics['scenario']} with {metrics['controller']}: {len(placed)} of"
            f" {len(objects)} blocks placed, {pick['picked']} picked, {pick['dropped']} dropped",
            "  times to place     "
            + (", ".join(f"{o['object']} {o['time_to_place']:.2f} s" for o in placed) or "n/a"),
        ]
    else:
        outcome = [
            f"{metrics['scenario']} with {metrics['controller']}: "
            + ("success" if metrics["success"] else "no success")
            + f" (intended goal {metrics['intended_goal']}, reached {metrics['reached_goal']})",
            f"  final goal error   {fmt(metrics['final_goal_error_m'], ' mm', 1e3)}",
            f"  time to goal       {fmt(metrics['time_to_goal_s'], ' s', digits=2)}",
        ]
    lines = [
        *outcome,
        f"  tracking RMSE      {fmt(metrics['tracking_rmse_m'], ' mm', 1e3)}",
        f"  operator agreement {fmt(metrics['operator_agreement'], '', digits=3)}"
        f" ({fmt(metrics.get('operator_agreement_following'), '', digits=3)} while following)",
        f"  controller step    {fmt(metrics['controller_ms']['median'], ' ms', digits=3)} median,"
        f" {fmt(metrics['controller_ms']['p99'], ' ms', digits=3)} p99",
        *(
            [  # yaw mode
                f"  final yaw error    {fmt(metrics['final_yaw_error_deg'], ' deg')}, grasp"
                f" {'success' if metrics['grasp_success'] else 'missed'}"
            ]
            if "grasp_success" in metrics
            else []
        ),
        f"  real-time factor   {metrics['realtime_factor']:.1f}x",
        f"  outputs in {out}/ (metrics.json, trajectory.csv,"
        + (" objects.csv," if pick is not None else "")
        + " xy.png, 3d.png, xyz_time.png, goal_distances.png)",
    ]
    return "\n".join(lines)
