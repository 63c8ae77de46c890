"""The soak: a long stretch of simulated teleoperation, many reaches, every controller (issue 7).

A benchmark-style command (``maples-drake soak``), not a test. One long operator trajectory chains
seeded synthetic reaches from goal to goal (each lifting off and stopping short of the next goal
as people do); the full diagram runs it in chunks of simulated time, and after each chunk the run
records, then clears, its logs, so the figures below are about the diagram, not about logging:

- **estimator drift**: RMS of ``x_{d,0} − operator`` per chunk; the last chunks against the first;
- **memory**: the process's resident set after each chunk; growth after the first chunk;
- **solver failures**: MPC steps whose AL-iLQR did not converge;
- **safety**: largest table violation, steps with a non-finite command, speed/plane interventions;
- **reaches**: how many ended with the tool within the success radius of the goal.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.diagram import build_diagram
from maples_drake.assembly.schema import Scenario
from maples_drake.model.operators import OperatorTrajectory, synthetic_reach


def long_operator(
    scenario: Scenario, duration: float, seed: int
) -> tuple[OperatorTrajectory, list]:
    """Chained reaches to random goals covering ``duration`` seconds; also the (end time, goal
    index) of each reach."""
    rng = np.random.default_rng(seed)
    goals = arguments.goal_positions(scenario)
    s = scenario.operator.synthetic
    home = arguments.home_tool_position(scenario.robot)
    times, points, reaches = [np.zeros(1)], [home[None]], []
    start, clock = home.copy(), 0.0
    while clock < duration:
        index = int(rng.integers(len(goals)))
        lift = start + np.array([0.0, 0.0, 0.12])  # up from the last goal before the next reach
        reach = synthetic_reach(
            lift if reaches else start,
            goals[index],
            rng=rng,
            mean_speed=s.mean_speed,
            stop_distance=tuple(s.stop_distance),
            curvature=tuple(s.curvature),
            lead_time=0.3,
            hold_time=1.5,
            tremor_std=s.tremor_std,
            start_time=clock + 0.5,
        )
        if reaches:  # the lift itself: half a second up
            times.append(np.array([clock + 0.5]))
            points.append(lift[None])
        times.append(reach.t[1:] if not reaches else reach.t)
        points.append(reach.positions[1:] if not reaches else reach.positions)
        clock = float(reach.t[-1])
        reaches.append((clock, index))
        start = reach.positions[-1].copy()
    t = np.concatenate(times)
    keep = np.concatenate([[True], np.diff(t) > 1e-9])
    return OperatorTrajectory(t[keep], np.concatenate(points)[keep]), reaches


def _rss_mb() -> float:
    """Current resident set of this process (MB)."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    import os

    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


def soak_controller(
    scenario: Scenario, controller: str, *, minutes: float, chunk_s: float = 60.0, seed: int = 0
) -> dict:
    """Soaks one controller for ``minutes`` of simulated time; returns its figures."""
    operator, reaches = long_operator(scenario, 60.0 * minutes, seed)
    maples = build_diagram(
        replace(scenario, duration=0.0), controller=controller, operator=operator
    )
    simulator = Simulator(maples.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    goals = arguments.goal_positions(scenario)
    chunks, failures, nonfinite, worst_violation = [], 0, 0, 0.0
    reach_index, reached = 0, 0
    end = float(operator.t[-1])
    clock, wall0 = 0.0, time.perf_counter()
    while clock < end - 1e-9:
        clock = min(end, clock + chunk_s)
        start = time.perf_counter()
        simulator.AdvanceTo(clock)
        wall = time.perf_counter() - start
        logs = maples.logs.data(context)
        t = maples.logs.times(context)
        robot = logs["robot"]
        operator_now = logs["operator"]
        reference = logs["reference"][:, :3]
        error = np.sqrt(np.mean(np.sum((reference - operator_now) ** 2, axis=1)))
        worst_violation = max(worst_violation, float(np.max(-robot[:, 2], initial=0.0)))
        if "solver_status" in logs:
            failures += int(np.count_nonzero(logs["solver_status"][:, 0] != 0.0))
        safety = logs["safety_counts"]  # (T, C)
        if safety.size:
            nonfinite = int(safety[-1, 0])
        while reach_index < len(reaches) and reaches[reach_index][0] <= t[-1]:
            stop, goal = reaches[reach_index]
            k = int(np.searchsorted(t, stop) - 1)
            if k >= 0 and np.linalg.norm(robot[k] - goals[goal]) <= scenario.success_radius:
                reached += 1
            reach_index += 1
        chunks.append(
            {
                "simulated_s": clock,
                "realtime_factor": (t[-1] - t[0]) / wall if wall > 0 else None,
                "estimator_rms_m": float(error),
                "rss_mb": _rss_mb(),
            }
        )
        maples.logs.clear(context)
    rss = [c["rss_mb"] for c in chunks]
    errors = [c["estimator_rms_m"] for c in chunks]
    third = max(1, len(errors) // 3)
    return {
        "controller": controller,
        "simulated_minutes": end / 60.0,
        "wall_minutes": (time.perf_counter() - wall0) / 60.0,
        "reaches": reach_index,
        "reaches_within_radius": reached,
        "solver_failures": failures,
        "nonfinite_commands": nonfinite,
        "max_table_violation_m": worst_violation,
        "estimator_rms_first_m": float(np.mean(errors[:third])),
        "estimator_rms_last_m": float(np.mean(errors[-third:])),
        "rss_after_first_chunk_mb": rss[0],
        "rss_growth_mb": rss[-1] - rss[0],
        "chunks": chunks,
    }


def run_soak(
    scenario: Scenario,
    *,
    hours: float = 1.0,
    controllers: tuple[str, ...] | None = None,
    out: Path | None = None,
) -> dict:
    """``hours`` of simulated teleoperation shared out among ``controllers`` (registered names or
    plug-ins ``MODULE:CALLABLE``; default: every controller of
    :mod:`maples_drake.assembly.controller_registry`, skipping one that cannot be built, such as the
    policy without its file); a named controller that cannot be built is an
    :class:`~maples_drake.base.errors.InputError`."""
    from maples_drake.assembly.diagram import make_controller
    from maples_drake.base.errors import InputError

    available = []
    for name in controllers or controller_registry.names():
        try:
            make_controller(scenario, name)
            available.append(name)
        except InputError as error:
            if controllers:
                raise
            print(f"soak: skipping {name}: {error}")
    minutes = 60.0 * hours / max(len(available), 1)
    results = [
        soak_controller(scenario, name, minutes=minutes, seed=i) for i, name in enumerate(available)
    ]
    report = {"hours": hours, "controllers": results}
    if out is not None:
        from maples_drake.base.files import atomic_write_text

        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(report, indent=2))
    return report


def summary(report: dict) -> str:
    lines = [f"soak: {report['hours']:.2f} h of simulated teleoperation"]
    lines.append(
        "  controller  sim min  wall min  reaches  in radius  solver fails  estimator RMS first→last"
        "  RSS growth"
    )
    for r in report["controllers"]:
        lines.append(
            f"  {r['controller']:<10} {r['simulated_minutes']:7.1f} {r['wall_minutes']:9.1f}"
            f" {r['reaches']:8d} {r['reaches_within_radius']:10d} {r['solver_failures']:13d}"
            f"  {1e3 * r['estimator_rms_first_m']:6.2f} → {1e3 * r['estimator_rms_last_m']:6.2f} mm"
            f"  {r['rss_growth_mb']:+7.1f} MB"
        )
    return "\n".join(lines)
