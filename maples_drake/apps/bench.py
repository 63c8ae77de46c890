"""``maples-drake bench``: the timing figures (docs/deployment.md, 'Speed'), all measured in one run.

The bench is a registry of sections. Each section is a function ``(repeats) -> dict`` whose dict
is merged into the JSON output under its own keys, plus a function that renders that part as
text. Sections: ``"mpc"``, ``"mpc_yaw"`` (the 4-D MPC of yaw mode), ``"realtime_factor"`` (one
figure per controller of :mod:`maples_drake.assembly.controller_registry`, or of ``bench --controller``) and
``"policy"`` (``"policy_us"``, the torch forward, the controller step, data-generation throughput,
training time); later issues add more by registering them with :func:`bench_section`
(``"realtime_pick_and_place"``: the real-time factor of ``diagrams/pick_and_place.yaml``, a gripper
and free blocks, per controller).

``mpc``: the instances of :data:`MPC_INSTANCES` (N = 20 and 50; free, the table plane of the
``plane`` example of :mod:`maples_drake.solver.examples` (whose reference dips below the table),
the table and a speed box, and the ``ellipsoid`` obstacle), the median wall time over
``repeats`` of

- ``al_ilqr_ms``: one MPC step, :func:`maples_drake.solver.al_ilqr.solve` from a cold start (the whole
  call: what a controller pays per step);
- ``clarabel_ms`` / ``osqp_ms``: ``solver.Solve(prog)`` on the same problem built once by
  :mod:`maples_drake.solver.drake_ocp` (program construction is not timed), with Drake's default solver
  settings;
- ``peer_ms``: DAQP, PIQP, ProxQP and OSQP through their own APIs on the condensed QP in u
  (:mod:`maples_drake.apps.bench_peers`: built and set up outside the timer, cold solves), with
  each answer's distance from Clarabel's at tight tolerance (``peer_vs_clarabel_max_du``). The
  obstacle is not convex: AL-iLQR alone.

Every timed figure is preceded by warm-up calls. ``null`` marks a figure that could not be taken
(e.g. the solver raised); ``errors`` says why.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

#: AL-iLQR time per MPC step reported by the paper (Fig. 10: i7 laptop, Python 3.10), in ms.
PAPER_AL_ILQR_MS = 43.0
#: Warm-up calls before each timed figure.
WARMUP = 3


@dataclass(frozen=True)
class BenchSection:
    """One part of the bench output.

    Attributes:
        name: the section's name (for ordering and messages).
        run: ``repeats -> dict``; the dict's keys are merged into the JSON output.
        render: ``dict -> str``, the readable text of what ``run`` returned.
    """

    name: str
    run: Callable[..., dict[str, Any]]
    render: Callable[[dict[str, Any]], str]
    takes_controllers: bool = False
    """``run(repeats, controllers)``: it times controllers, ``bench --controller`` chooses them."""


#: Registered sections in run order.
SECTIONS: dict[str, BenchSection] = {}


def bench_section(
    name: str, render: Callable[[dict[str, Any]], str], *, takes_controllers: bool = False
) -> Callable[[Callable[..., dict[str, Any]]], Callable[..., dict[str, Any]]]:
    """Decorator registering ``run(repeats) -> dict`` as the bench section ``name``
    (``run(repeats, controllers)`` with ``takes_controllers``)."""

    def register(run: Callable[..., dict[str, Any]]) -> Callable[..., dict[str, Any]]:
        SECTIONS[name] = BenchSection(
            name=name, run=run, render=render, takes_controllers=takes_controllers
        )
        return run

    return register


def median_ms(call: Callable[[], Any], repeats: int, warmup: int = WARMUP) -> float:
    """Median wall time of ``call()`` in milliseconds over ``repeats`` runs after ``warmup``."""
    for _ in range(warmup):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        call()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def machine_info() -> dict[str, Any]:
    """Where the figures were measured."""
    from importlib.metadata import PackageNotFoundError, version

    import scipy

    try:
        drake_version = version("drake")
    except PackageNotFoundError:  # pragma: no cover - a source build of Drake
        drake_version = None
    return {
        "platform": platform.platform(),
        "machine": platform.machine(),
        "processor": platform.processor() or None,
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "drake": drake_version,
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


# ---------------------------------------------------------------------------------------------
# MPC step: AL-iLQR against Drake's MathematicalProgram (Clarabel, OSQP)
# ---------------------------------------------------------------------------------------------

MPC_HORIZONS = (20, 50)


def _ms_cell(value: float | None) -> str:
    """A median in ms, 8 wide, or n/a."""
    return "     n/a" if value is None else f"{value:8.3f}"


def _ratio_cell(a: float | None, b: float | None) -> str:
    """``a / b``, 6 wide, or n/a."""
    return "   n/a" if a is None or b is None or b == 0 else f"{a / b:6.2f}"


def _render_mpc(part: dict[str, Any]) -> str:
    ms, ratio = _ms_cell, _ratio_cell
    lines = [
        "MPC step (median ms; Drake programs pre-built, only Solve timed)",
        "   N  instance    AL-iLQR  Clarabel      OSQP  AL/Clar  AL/OSQP",
    ]
    for row in part["mpc"]:
        lines.append(
            f"{row['horizon']:4d}  {row['instance']:<10}"
            f" {ms(row['al_ilqr_ms'])}  {ms(row['clarabel_ms'])}  {ms(row['osqp_ms'])}"
            f"   {ratio(row['al_ilqr_ms'], row['clarabel_ms'])}   "
            f"{ratio(row['al_ilqr_ms'], row['osqp_ms'])}"
        )
    lines += [
        "",
        "Against QP solvers through their own APIs (median ms; the condensed QP in u built and set",
        "up outside the timer, every solve cold; 'prepared': AL-iLQR's PreparedSolver.solve, the",
        "MPC's hot path; 'kernel': its compiled kernels alone; ratio = prepared / peer, < 1: faster)",
        "   N  instance    AL-iLQR  prepared    kernel"
        + "".join(f"  {name:>8}" for name in PEER_COLUMNS)
        + "".join(f"  {'/' + name:>7}" for name in PEER_COLUMNS),
    ]
    for row in part["mpc"]:
        peers = row.get("peer_ms", {})
        mine = row.get("prepared_ms")
        lines.append(
            f"{row['horizon']:4d}  {row['instance']:<10} {ms(row['al_ilqr_ms'])}"
            f"  {ms(mine)}  {ms(row.get('kernel_ms'))}"
            + "".join(f"  {ms(peers.get(name))}" for name in PEER_COLUMNS)
            + "".join(f"   {ratio(mine, peers.get(name))}" for name in PEER_COLUMNS)
        )
    fixed = [
        f"N = {row['horizon']} {row['instance']} {1e3 * (row['prepared_ms'] - row['kernel_ms']):.1f}"
        for row in part["mpc"]
        if row.get("prepared_ms") is not None and row.get("kernel_ms") is not None
    ]
    if fixed:
        lines.append("prepared solve's fixed cost (prepared − kernel, µs): " + ", ".join(fixed))
    block = part.get("mpc_block")
    if block:
        lines.append(
            f"MPC block at N = {block['horizon']} ({block['instance']}, inputs fixed, warm"
            f" started, {block['steps']} steps): whole update {block['update_ms']:.3f} ms,"
            f" its solve {block['solve_ms']:.3f} ms, ratio {block['update_over_solve']:.2f}"
            " (target ≤ 2)"
        )
    lines.append(f"paper: AL-iLQR ≈ {PAPER_AL_ILQR_MS:g} ms per step (i7 laptop, Python 3.10)")
    for error in part.get("errors", []):
        lines.append(f"note: {error}")
    return "\n".join(lines)


#: The ``mpc`` instances: (horizon, name). ``box+table``: the table plane and a 0.25 m/s speed
#: box; ``obstacle``: the ``ellipsoid`` example (not convex: no QP solver takes it).
MPC_INSTANCES = ((20, "free"), (20, "box+table"), (20, "obstacle"), (50, "free"), (50, "table"))
PEER_COLUMNS = ("clarabel", "daqp", "piqp", "proxqp", "osqp")


def mpc_instance(horizon: int, name: str):
    """The problem of one ``mpc`` row (:data:`MPC_INSTANCES`)."""
    from dataclasses import replace

    from maples_drake.solver.examples import example_problem

    if name == "free":
        return example_problem("plane", horizon, constrained=False)
    if name == "table":
        return example_problem("plane", horizon)
    if name == "box+table":
        problem = example_problem("plane", horizon)
        return replace(problem, constraints=replace(problem.constraints, u_max=0.25))
    if name == "obstacle":
        return example_problem("ellipsoid", horizon)
    raise ValueError(f"unknown mpc instance {name!r}")


def prepared_solver(problem):
    """A :class:`~maples_drake.solver.al_ilqr.PreparedSolver` holding ``problem``, every solve
    cold (as the timed ``al_ilqr.solve``)."""
    from maples_drake.solver import al_ilqr

    solver = al_ilqr.PreparedSolver(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        constraints=problem.constraints,
    )
    solver.set_problems(al_ilqr.ProblemBatch.from_problems([problem]))
    solver.set_cold()
    return solver


#: Control steps of the MPC block timed by :func:`mpc_block_timing` (after one warm-up step).
MPC_BLOCK_STEPS = 400


def mpc_block_timing(repeats: int, horizon: int = 20) -> dict[str, Any]:
    """The MPC block's whole update against its solve alone, at ``horizon`` on the free example:
    an :class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc` with its inputs fixed, advanced by
    a Simulator :data:`MPC_BLOCK_STEPS` control periods (each update warm-started from the last,
    as in a run). ``update_ms``: the block's timed update (its inputs read, the goal metric, the
    warm start, the solve, the outputs and state written); ``solve_ms``: the prepared solver's
    ``solve`` inside it (the solution's ``solve_ms``); medians over the steps, and their ratio."""
    from pydrake.systems.analysis import Simulator

    from maples_drake.systems.controllers.mpc import AlIlqrMpc

    del repeats
    problem = mpc_instance(horizon, "free")
    block = AlIlqrMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        period=problem.dt,
    )
    context = block.CreateDefaultContext()
    terms = problem.stage_terms()
    values = {
        "tool_position": problem.x0,
        "reference_positions": problem.x_ref,
        "reference_velocities": problem.u_ref,
        "weight": terms.weight,
        "nearest_goal": terms.goal,
        "nearest_goal_rotation": problem.goal_rotations[terms.goal_index],
    }
    for name, value in values.items():
        block.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float).ravel())
    simulator = Simulator(block, context)
    simulator.AdvanceTo(0.5 * problem.dt)  # the first update: a cold solve
    block.step_timer.clear()
    solve_ms = []
    for k in range(1, MPC_BLOCK_STEPS + 1):
        simulator.AdvanceTo((k + 0.5) * problem.dt)
        solution = context.get_abstract_state(0).get_value()  # the block's one: its memory
        solve_ms.append(solution.solve_ms)
    update = float(np.median(block.step_timer.step_ms))
    solve = float(np.median(solve_ms))
    return {
        "horizon": horizon,
        "instance": "free",
        "steps": MPC_BLOCK_STEPS,
        "update_ms": update,
        "solve_ms": solve,
        "update_over_solve": update / solve,
    }


@bench_section("mpc", render=_render_mpc)
def mpc_section(repeats: int) -> dict[str, Any]:
    """``{"mpc": [{horizon, instance, constrained, al_ilqr_ms, clarabel_ms, osqp_ms, peer_ms,
    peer_vs_clarabel_max_du, ...}], ...}``; ``peer_ms`` holds the QP solvers called through their
    own APIs (:mod:`maples_drake.apps.bench_peers`) and Clarabel's Drake figure again."""
    from maples_drake.apps.bench_peers import condensed_qp, peer_solvers
    from maples_drake.solver import al_ilqr
    from maples_drake.solver.drake_ocp import build_program, make_solver

    rows, errors = [], []
    for horizon, instance in MPC_INSTANCES:
        problem = mpc_instance(horizon, instance)
        constrained = not problem.constraints.empty
        row: dict[str, Any] = {"horizon": horizon, "instance": instance, "constrained": constrained}
        try:
            solution = al_ilqr.solve(problem)
            row["al_ilqr_ms"] = median_ms(lambda p=problem: al_ilqr.solve(p), repeats)
            prepared = prepared_solver(problem)
            row["prepared_ms"] = median_ms(prepared.solve, repeats)
            row["kernel_ms"] = median_ms(prepared.kernel_only(), repeats)
        except Exception as error:  # the solver is another module's; report, don't die
            row["al_ilqr_ms"] = row["prepared_ms"] = row["kernel_ms"] = None
            errors.append(f"AL-iLQR N={horizon} {instance}: {error!r}")
            solution = None
        c = problem.constraints
        if c.num_ellipsoids:  # not convex: AL-iLQR alone
            row["clarabel_ms"] = row["osqp_ms"] = None
            row["peer_ms"] = {}
            if solution is not None:
                row["al_ilqr_status"] = str(solution.status)
            rows.append(row)
            continue
        program = build_program(problem)
        results = {}
        for name in ("clarabel", "osqp"):
            solver, options = make_solver(name, tight=False)
            results[name] = solver.Solve(program.prog, None, options)
            row[f"{name}_ms"] = median_ms(
                lambda s=solver, o=options, p=program.prog: s.Solve(p, None, o), repeats
            )
            if not results[name].is_success():
                status = results[name].get_solution_result().name
                errors.append(f"{name} N={horizon} {instance}: {status}")
        # The reference answer: Clarabel at tight tolerance.
        solver, options = make_solver("clarabel", tight=True)
        reference = program.controls(solver.Solve(program.prog, None, options))
        x = program.states(results["clarabel"])
        slack = c.plane_offsets - x[1:] @ c.plane_normals.T  # (N, K), ≤ 0 when feasible
        active = int((slack > -1e-6).sum())
        if c.has_speed_box:
            active += int((np.abs(reference) > c.u_max - 1e-6).sum())
        row["active_rows"] = active
        row["active_planes"] = int((slack > -1e-6).sum())
        if solution is not None:
            row["al_ilqr_status"] = str(solution.status)
            row["al_ilqr_vs_clarabel_max_du"] = float(np.abs(solution.u - reference).max())
        peers, missing = peer_solvers(condensed_qp(problem))
        errors += [note for note in missing if note not in errors]
        row["peer_ms"] = {"clarabel": row["clarabel_ms"]}
        row["peer_vs_clarabel_max_du"] = {}
        for name, solve in peers.items():
            try:
                z = solve()
                row["peer_ms"][name] = median_ms(solve, repeats)
                du = np.abs(z.reshape(-1, 3) - reference).max()
                row["peer_vs_clarabel_max_du"][name] = float(du)
            except Exception as error:  # a peer's failure is a note, not the bench's end
                row["peer_ms"][name] = None
                errors.append(f"{name} N={horizon} {instance}: {error!r}")
        rows.append(row)
    part: dict[str, Any] = {
        "mpc": rows,
        "mpc_block": mpc_block_timing(repeats),
        "mpc_settings": {
            "problem": "examples.plane (table plane z >= 0), dt = 0.02 s; box+table adds a "
            "0.25 m/s speed box; obstacle is examples.ellipsoid",
            "timing": f"median of repeats after {WARMUP} warm-up calls",
            "drake_solver_options": "Drake defaults",
            "peers": "condensed QP in u, set up outside the timer, cold solves, tolerance 1e-9",
            "paper_al_ilqr_ms": PAPER_AL_ILQR_MS,
        },
    }
    if errors:
        part["errors"] = errors
    return part


# ---------------------------------------------------------------------------------------------
# Real-time factor of the full diagram, per controller
# ---------------------------------------------------------------------------------------------

#: Episodes simulated per controller; the figure is their median.
REALTIME_RUNS = 9


def _render_realtime(part: dict[str, Any]) -> str:
    settings = part["realtime_factor_settings"]
    episode = "n/a" if settings["episode_s"] is None else f"{settings['episode_s']:.2f}"
    lines = [
        f"Full diagram real-time factor (simulated / wall time, median of {settings['runs']}"
        f" episodes of {episode} s; build excluded) and the controller block's full step in the"
        " diagram (its update with its inputs evaluated through the diagram; all steps of those"
        " episodes, and the first step of a fresh process)",
        "  controller   real-time factor   step p50     p99      max   first step (fresh process)",
    ]
    steps = part["controller_step_ms"]
    for name, factor in part["realtime_factor"].items():
        step = steps.get(name) or {}

        lines.append(
            f"  {name:<10}   {'n/a' if factor is None else f'{factor:7.1f}x':>16}  "
            f"{_step_cell(step, 'p50')}  {_step_cell(step, 'p99')}  {_step_cell(step, 'max')}   {_step_cell(step, 'first')} ms"
        )
    for error in part.get("realtime_factor_notes", []):
        lines.append(f"note: {error}")
    return "\n".join(lines)


def step_statistics(step_ms: np.ndarray) -> dict[str, float]:
    """p50, p99, p99.9 and max (ms) of a set of step times, and how many there were."""
    step_ms = np.asarray(step_ms, dtype=float)
    p50, p99, p999 = np.percentile(step_ms, [50.0, 99.0, 99.9])
    return {
        "p50": float(p50),
        "p99": float(p99),
        "p99.9": float(p999),
        "max": float(step_ms.max()),
        "steps": len(step_ms),
    }


_FIRST_STEP_SCRIPT = """
import json, sys
from pydrake.systems.analysis import Simulator
from maples_drake.apps import bench
from maples_drake.assembly.diagram import build_diagram
maples = build_diagram(getattr(bench, sys.argv[2])(), controller=sys.argv[1])
simulator = Simulator(maples.diagram)
simulator.Initialize()
simulator.AdvanceTo(0.5 * maples.scenario.control_period)  # the update at t = 0 only
print(json.dumps(float(maples.controller.step_timer.step_ms[0])))
"""


def default_scenario():
    """The default scenario (:class:`~maples_drake.assembly.schema.Scenario` defaults, which
    ``diagrams/pick_four_blocks.yaml`` spells out)."""
    from maples_drake.assembly.schema import Scenario

    return Scenario(name="pick_four_blocks")


def first_step_ms(controller: str, scenario: str = "default_scenario") -> float:
    """The controller's first update (ms, inputs included) in a fresh Python process that has
    just built the diagram of ``scenario`` (the name of a function of this module returning the
    scenario: :func:`default_scenario`, :func:`scenario_500hz`, :func:`step_time_scenario`): what
    a cold start pays (imports and the diagram's build are not timed; compiled kernels load from
    their on-disk cache at build)."""
    import subprocess

    done = subprocess.run(
        [sys.executable, "-c", _FIRST_STEP_SCRIPT, controller, scenario],
        capture_output=True,
        text=True,
        check=True,
    )
    return float(json.loads(done.stdout.strip().splitlines()[-1]))


@bench_section("realtime_factor", render=_render_realtime, takes_controllers=True)
def realtime_factor_section(
    repeats: int, controllers: Sequence[str] | None = None
) -> dict[str, Any]:
    """``{"realtime_factor": {controller: factor}, "controller_step_ms": ...}`` for
    ``controllers`` (default: every controller of :mod:`maples_drake.assembly.controller_registry`, in its
    order; plug-ins ``MODULE:CALLABLE`` too).

    The default scenario (:class:`~maples_drake.assembly.schema.Scenario` defaults, which
    ``diagrams/pick_four_blocks.yaml`` spells out: seed 0, synthetic operator, control period
    0.02 s) with each controller: the median over :data:`REALTIME_RUNS` freshly built diagrams of
    simulated time / wall time of :func:`maples_drake.assembly.diagram.simulate` (``Simulator``
    initialisation and ``AdvanceTo``; building the diagram is not timed). One untimed episode per
    controller first warms caches (and JIT compilation). ``repeats`` is not used: an episode
    already contains ~160 control steps. A registered controller that cannot be built (the
    policy without a trained policy file) is omitted with a note; a named one is an error.

    ``controller_step_ms``: per controller, :func:`step_statistics` of the block's full update
    (:attr:`~maples_drake.systems.controllers.base.StepTimer.step_ms`: its inputs evaluated through the
    diagram — upstream calculations included — the command and the state written) over every
    control step of the timed episodes, and ``first``: :func:`first_step_ms`; ``None`` for a block
    without a step timer (a plug-in need not have one).

    Raises:
        InputError: a controller of ``controllers`` cannot be built.
    """
    del repeats
    scenario = default_scenario()
    factors, steps, errors, episode_s, _ = _realtime_factors(
        scenario, controllers, REALTIME_RUNS, "default_scenario"
    )
    part: dict[str, Any] = {
        "realtime_factor": factors,
        "controller_step_ms": steps,
        "realtime_factor_settings": {
            "scenario": "default (diagrams/pick_four_blocks.yaml), seed 0",
            "control_period_s": scenario.control_period,
            "plant_time_step_s": scenario.robot.plant_time_step,
            "episode_s": episode_s,
            "runs": REALTIME_RUNS,
            "timing": "median over runs of simulated time / wall time, after one warm-up episode;"
            " diagram build excluded",
            "controller_step": "StepTimer.step_ms of the controller block: its whole periodic"
            " update inside the diagram, input evaluation included, over every step of the timed"
            " episodes; 'first': the first update in a fresh process",
        },
    }
    if errors:
        part["realtime_factor_notes"] = errors
    return part


def _realtime_factors(
    scenario, controllers: Sequence[str] | None, runs: int, first_step_scenario: str
) -> tuple[dict, dict, list, float | None, dict]:
    """``(factors, step statistics, notes, episode length, CPU factors)`` of ``scenario`` per
    controller: the median real-time factor over ``runs`` fresh diagrams after a warm-up episode,
    the controller's full-step statistics with its first step in a fresh process (module-level
    function ``first_step_scenario``; see :func:`first_step_ms`), and the median of simulated
    time over this thread's CPU time in the same runs (what the factor would be on a machine
    whose other work never took the CPU)."""
    from maples_drake.assembly import controller_registry
    from maples_drake.assembly.diagram import build_diagram, make_controller, simulate
    from maples_drake.base.errors import InputError

    factors: dict[str, float | None] = {}
    cpu_factors: dict[str, float | None] = {}
    steps: dict[str, dict[str, float] | None] = {}
    errors: list[str] = []
    episode_s = None
    for name in controllers or controller_registry.names():
        try:
            make_controller(scenario, name)
        except InputError as error:
            if controllers:
                raise
            errors.append(f"{name} omitted: {error}")
            continue
        try:
            simulate(build_diagram(scenario, controller=name))  # warm-up
            results, step_ms, cpu_s = [], [], []
            for _ in range(runs):
                maples = build_diagram(scenario, controller=name)
                cpu = time.thread_time()
                results.append(simulate(maples))
                cpu_s.append(time.thread_time() - cpu)
                timer = getattr(maples.controller, "step_timer", None)
                if timer is not None:  # optional in the controller contract
                    step_ms.append(timer.step_ms)
            steps[name] = None
            if step_ms:
                steps[name] = {**step_statistics(np.concatenate(step_ms)), "first": None}
                steps[name]["first"] = first_step_ms(name, first_step_scenario)
        except Exception as error:  # another module's failure: report it, time the rest
            factors[name] = cpu_factors[name] = None
            errors.append(f"{name}: {error!r}")
            continue
        factors[name] = statistics.median(r.realtime_factor for r in results)
        cpu_factors[name] = statistics.median(
            r.simulated_time_s / max(c, 1e-9) for r, c in zip(results, cpu_s, strict=True)
        )
        episode_s = results[0].simulated_time_s
    return factors, steps, errors, episode_s, cpu_factors


# ---------------------------------------------------------------------------------------------
# 500 Hz: the real-time factor and the distribution of step times (issue 15)
# ---------------------------------------------------------------------------------------------

#: Episodes of ``diagrams/pick_500hz.yaml`` per controller for its real-time factor (median).
REALTIME_500HZ_RUNS = 3
#: Control steps of the step-time figure, per controller (at least; 2 ms each).
STEP_TIME_STEPS = 20_000
#: A step whose wall time exceeds its CPU time by more than this waited for the CPU (ms).
PREEMPTED_MS = 0.05
#: Samples of the fixed workload that measures the machine's own timing noise.
NOISE_FLOOR_SAMPLES = 20_000
#: The solver's time budget of the step-time section's third run (``mpc.time_budget_ms``, ms).
STEP_TIME_BUDGET_MS = 0.3
#: Controllers that solve the MPC, timed a third time with :data:`STEP_TIME_BUDGET_MS` and a
#: fourth with ``mpc.penalty_scaling`` = :data:`STEP_TIME_PENALTY_SCALING` (no budget).
BUDGETED_CONTROLLERS = ("mpc", "guarded")
#: The gentler penalty growth φ of the step-time runs' fourth mode (the method's is 10).
STEP_TIME_PENALTY_SCALING = 2.0
#: Issue 20's targets for the MPC's step without a budget: p99.9 and max over p50.
STEP_TIME_TAIL_TARGETS = {"p99.9": 4.0, "max": 10.0}


def scenario_500hz():
    """``diagrams/pick_500hz.yaml``: the pick task with a 2 ms control loop."""
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.evaluation.experiments import repository_diagrams

    return load_scenario(repository_diagrams() / "pick_500hz.yaml")


def step_time_scenario():
    """The 500 Hz pick task with the table and the 5 cm sphere of ``diagrams/obstacle.yaml``
    (its operator start too): the scene of the step-time figure."""
    import copy

    from maples_drake.evaluation.experiments import default_obstacle_scenario

    scenario = scenario_500hz()
    obstacle = default_obstacle_scenario()
    scenario.name = "pick_500hz_obstacle"
    scenario.constraints.ellipsoids = copy.deepcopy(obstacle.constraints.ellipsoids)
    scenario.operator.synthetic.start = list(obstacle.operator.synthetic.start)
    return scenario


def obstacle_round_trips(scenario, duration: float, seed: int = 0):
    """An operator that reaches, again and again, from the scenario's start through its obstacle
    to goal 1 (the obstacle scene's operator: nearly straight) and back, for ``duration`` s."""
    from maples_drake.assembly import arguments
    from maples_drake.model.operators import OperatorTrajectory, synthetic_reach

    rng = np.random.default_rng(seed)
    start = np.array(scenario.operator.synthetic.start, dtype=float)
    goal = arguments.goal_positions(scenario)[1]
    times, points, here, clock = [np.zeros(1)], [start[None]], start, 0.0
    while clock < duration:
        for target in (goal, start):
            reach = synthetic_reach(
                here,
                target,
                rng=rng,
                mean_speed=scenario.operator.synthetic.mean_speed,
                stop_distance=(0.01, 0.04),
                curvature=(0.0, 0.05),
                lead_time=0.3,
                hold_time=0.8,
                tremor_std=scenario.operator.synthetic.tremor_std,
                start_time=clock,
            )
            times.append(reach.t[1:])
            points.append(reach.positions[1:])
            clock, here = float(reach.t[-1]), reach.positions[-1].copy()
    return OperatorTrajectory(np.concatenate(times), np.concatenate(points))


def _step_cell(step: dict, key: str) -> str:
    """A step-time statistic of ``step`` (ms), 7 wide (the real-time tables' columns; the mpc
    table's :func:`_ms_cell` is 8 wide), or n/a when the block has none."""
    value = step.get(key)
    return "    n/a" if value is None else f"{value:7.3f}"


def _render_realtime_500hz(part: dict[str, Any]) -> str:
    settings = part["realtime_500hz_settings"]
    lines = [
        f"Real-time factor at 500 Hz ({settings['scenario']}; median of {settings['runs']}"
        f" episodes of {settings['episode_s'] or float('nan'):.2f} s, after a warm-up episode;"
        f" target ≥ {settings['target']:g}x)",
        "  controller   real-time factor (CPU time)   step p50     p99      max   first step",
    ]
    steps = part["controller_step_ms_500hz"]
    cpu_factors = part.get("realtime_factor_500hz_cpu", {})
    for name, factor in part["realtime_factor_500hz"].items():
        step = steps.get(name) or {}
        cpu = cpu_factors.get(name)

        lines.append(
            f"  {name:<10}   {'n/a' if factor is None else f'{factor:7.2f}x':>16}"
            f" {'(n/a)' if cpu is None else f'({cpu:.2f}x)':>10}  "
            f"{_step_cell(step, 'p50')}  {_step_cell(step, 'p99')}  {_step_cell(step, 'max')}   {_step_cell(step, 'first')} ms"
        )
    for error in part.get("realtime_500hz_notes", []):
        lines.append(f"note: {error}")
    return "\n".join(lines)


@bench_section("realtime_500hz", render=_render_realtime_500hz, takes_controllers=True)
def realtime_500hz_section(
    repeats: int, controllers: Sequence[str] | None = None
) -> dict[str, Any]:
    """``{"realtime_factor_500hz": {controller: factor}, "controller_step_ms_500hz": ...}``: as
    the ``realtime_factor`` section, on ``diagrams/pick_500hz.yaml`` (2 ms control period and
    plant step, seed 0) with :data:`REALTIME_500HZ_RUNS` episodes per controller.

    Raises:
        InputError: a controller of ``controllers`` cannot be built.
    """
    del repeats
    return _scenario_realtime_part(
        "scenario_500hz", controllers, REALTIME_500HZ_RUNS, "500hz", "pick_500hz.yaml", 2.0
    )


def _scenario_realtime_part(
    make_scenario: str, controllers, runs: int, key: str, file: str, target: float
) -> dict[str, Any]:
    """A real-time-factor section's figures on one scenario file (:func:`_realtime_factors`),
    the scenario made by the module-level function named ``make_scenario`` (a fresh process
    makes it again for the first step): ``realtime_factor_<key>``, its ``_cpu`` twin,
    ``controller_step_ms_<key>``, the settings and any notes."""
    scenario = globals()[make_scenario]()
    factors, steps, errors, episode_s, cpu_factors = _realtime_factors(
        scenario, controllers, runs, make_scenario
    )
    part: dict[str, Any] = {
        f"realtime_factor_{key}": factors,
        f"realtime_factor_{key}_cpu": cpu_factors,
        f"controller_step_ms_{key}": steps,
        f"realtime_{key}_settings": {
            "scenario": f"diagrams/{file}, seed 0",
            "control_period_s": scenario.control_period,
            "plant_time_step_s": scenario.robot.plant_time_step,
            "episode_s": episode_s,
            "runs": runs,
            "target": target,
        },
    }
    if errors:
        part[f"realtime_{key}_notes"] = errors
    return part


# ---------------------------------------------------------------------------------------------
# Pick and place: the real-time factor with a gripper and free blocks (issue 22)
# ---------------------------------------------------------------------------------------------

#: Episodes of ``diagrams/pick_and_place.yaml`` per controller for its real-time factor (median).
REALTIME_PICK_RUNS = 3
#: The real-time factor every controller should reach on the pick-and-place scenario.
REALTIME_PICK_TARGET = 5.0


def pick_and_place_scenario():
    """``diagrams/pick_and_place.yaml``: the UR5 with the 2F-85 gripper, free blocks, the goal
    set following the task's phase; its synthetic operator picks a block into the box."""
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.evaluation.experiments import repository_diagrams

    return load_scenario(repository_diagrams() / "pick_and_place.yaml")


def _render_realtime_pick(part: dict[str, Any]) -> str:
    settings = part["realtime_pick_and_place_settings"]
    episode = "n/a" if settings["episode_s"] is None else f"{settings['episode_s']:.2f}"
    lines = [
        f"Pick-and-place real-time factor ({settings['scenario']}: plant step"
        f" {settings['plant_time_step_s']} s, control {1.0 / settings['control_period_s']:.0f} Hz;"
        f" median of {settings['runs']} episodes of {episode} s; build excluded; target"
        f" {settings['target']:g}x)",
        "  controller   real-time factor   CPU-time factor   step p50     p99",
    ]
    steps = part["controller_step_ms_pick_and_place"]
    cpu = part.get("realtime_factor_pick_and_place_cpu", {})
    for name, factor in part["realtime_factor_pick_and_place"].items():
        step = steps.get(name) or {}

        cpu_factor = cpu.get(name)
        lines.append(
            f"  {name:<10}   {'n/a' if factor is None else f'{factor:7.1f}x':>16}  "
            f"{'n/a' if cpu_factor is None else f'{cpu_factor:7.1f}x':>16}  "
            f"{_step_cell(step, 'p50')}  {_step_cell(step, 'p99')} ms"
        )
    for error in part.get("realtime_pick_and_place_notes", []):
        lines.append(f"note: {error}")
    return "\n".join(lines)


@bench_section("realtime_pick_and_place", render=_render_realtime_pick, takes_controllers=True)
def realtime_pick_and_place_section(
    repeats: int, controllers: Sequence[str] | None = None
) -> dict[str, Any]:
    """``{"realtime_factor_pick_and_place": {controller: factor}, ...}``: as the
    ``realtime_factor`` section, on ``diagrams/pick_and_place.yaml`` (a gripper, free blocks in
    contact, the pick-and-place phase; the paper's 50 Hz control and a 20 ms plant step; seed 0)
    with :data:`REALTIME_PICK_RUNS` episodes per controller; target
    :data:`REALTIME_PICK_TARGET`.

    Raises:
        InputError: a controller of ``controllers`` cannot be built.
    """
    del repeats
    return _scenario_realtime_part(
        "pick_and_place_scenario",
        controllers,
        REALTIME_PICK_RUNS,
        "pick_and_place",
        "pick_and_place.yaml",
        REALTIME_PICK_TARGET,
    )


def noise_floor_ms(samples: int = NOISE_FLOOR_SAMPLES) -> dict[str, float]:
    """The machine's own timing noise: :func:`step_statistics` of the thread CPU time of one
    fixed piece of work (ten forwards of a 9-128-3 tanh network on the same input) repeated
    ``samples`` times. Whatever spread it shows beyond its median no code change removes."""
    from maples_drake.policy.network import NumpyPolicy, PolicyWeights

    rng = np.random.default_rng(0)
    policy = NumpyPolicy(
        PolicyWeights(
            W1=rng.standard_normal((128, 9)),
            b1=np.zeros(128),
            W2=rng.standard_normal((3, 128)),
            b2=np.zeros(3),
        )
    )
    features = np.full(9, 0.01)
    times = np.empty(samples)
    clock = time.thread_time
    for k in range(samples):
        start = clock()
        for _ in range(10):
            policy(features)
        times[k] = clock() - start
    return step_statistics(1e3 * times)


class ColdRetryCounter:
    """Counts the MPC's cold retries while installed (:data:`~maples_drake.systems.controllers.mpc.COLD_RETRY_MESSAGE`,
    logged at debug level): a filter on the controllers' logger, set to debug level meanwhile,
    that counts and drops those records and passes every other (the logger's level and filters
    are restored on exit)."""

    def __init__(self) -> None:
        self.count = 0

    def filter(self, record: logging.LogRecord) -> bool:
        if record.msg == self._message:
            self.count += 1
            return False
        return record.levelno >= self._level

    def __enter__(self) -> ColdRetryCounter:
        from maples_drake.systems.controllers.mpc import COLD_RETRY_MESSAGE, LOG

        self._logger, self._message = LOG, COLD_RETRY_MESSAGE
        self._level = self._logger.getEffectiveLevel()
        self._saved = self._logger.level
        self._logger.setLevel(logging.DEBUG)
        self._logger.addFilter(self)
        return self

    def __exit__(self, *exc) -> None:
        self._logger.removeFilter(self)
        self._logger.setLevel(self._saved)


class GcProbe:
    """Every run of the cyclic garbage collector while installed (``gc.callbacks``): its
    generation and pause (ms)."""

    def __init__(self) -> None:
        self.pauses: list[tuple[int, float]] = []
        self._start = 0.0

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._start = time.perf_counter()
        else:
            self.pauses.append((int(info["generation"]), 1e3 * (time.perf_counter() - self._start)))

    def __enter__(self) -> GcProbe:
        import gc

        gc.callbacks.append(self._callback)
        return self

    def __exit__(self, *exc) -> None:
        import gc

        gc.callbacks.remove(self._callback)

    def summary(self) -> dict[str, Any]:
        by_generation = [[p for g, p in self.pauses if g == k] for k in range(3)]
        return {
            "collections": [len(p) for p in by_generation],
            "max_pause_ms": [max(p) if p else None for p in by_generation],
            "total_pause_ms": float(sum(p for _, p in self.pauses)),
        }


def tail_attribution(step_ms: np.ndarray, step_cpu_ms: np.ndarray) -> dict[str, Any]:
    """Where a run's slow steps came from: ``preempted_steps`` (wall − CPU > :data:`PREEMPTED_MS`:
    the thread waited for the CPU), ``tail_steps`` (steps at or above the wall time's p99.9) and
    ``tail_preempted`` (how many of those waited), and the CPU time's statistics alone."""
    waited = (step_ms - step_cpu_ms) > PREEMPTED_MS
    tail = step_ms >= np.percentile(step_ms, 99.9)
    return {
        "cpu": step_statistics(step_cpu_ms),
        "preempted_steps": int(waited.sum()),
        "tail_steps": int(tail.sum()),
        "tail_preempted": int((tail & waited).sum()),
    }


def solver_attribution(solver_status: np.ndarray, step_cpu_ms: np.ndarray) -> dict[str, Any]:
    """How a solver's work explains its slow steps: the inner (Newton) iterations of each update
    (``solver_status[:, 2]``; the log's row 0 is from before any update, row k + 1 from after
    update k, whose CPU time is ``step_cpu_ms[k]``), their median over all solved steps and over
    the steps at or above the CPU time's p99.9, and the CPU p99.9 of the steps that took at most
    the median number of iterations."""
    updates = min(len(solver_status) - 1, len(step_cpu_ms))
    inner = np.asarray(solver_status, dtype=float)[1 : updates + 1, 2]
    cpu = np.asarray(step_cpu_ms, dtype=float)[:updates]
    solved = inner > 0
    if not solved.any():
        return {"solved_steps": 0}
    inner, cpu = inner[solved], cpu[solved]
    slow = cpu >= np.percentile(cpu, 99.9)
    typical = inner <= np.median(inner)
    return {
        "solved_steps": int(solved.sum()),
        "inner_iterations_median": float(np.median(inner)),
        "inner_iterations_median_of_slowest": float(np.median(inner[slow])),
        "inner_iterations_max": int(inner.max()),
        "cpu_p99.9_at_median_iterations_or_fewer": float(np.percentile(cpu[typical], 99.9)),
    }


def tail_gap(run: dict[str, Any]) -> str | None:
    """For a run without a budget (its ``cpu`` statistics and ``solver`` attribution): None when
    its CPU tail meets :data:`STEP_TIME_TAIL_TARGETS`, else which target it misses and the
    measured cause, from the run's own iteration counts: how many more inner iterations the
    slowest steps took, and how flat the steps that took at most the median number are."""
    cpu, solver = run.get("cpu"), run.get("solver") or {}
    if not cpu or not solver.get("solved_steps"):
        return None
    p50 = cpu["p50"]
    missed = [
        f"{key} / p50 {cpu[key] / p50:.1f} > {target:g}"
        for key, target in STEP_TIME_TAIL_TARGETS.items()
        if cpu[key] / p50 > target
    ]
    if not missed:
        return None
    flat = solver["cpu_p99.9_at_median_iterations_or_fewer"] / p50
    return (
        f"target missed ({', '.join(missed)}). Measured cause: the steps at or above the CPU"
        f" p99.9 take a median {solver['inner_iterations_median_of_slowest']:g} inner"
        f" iterations against {solver['inner_iterations_median']:g} over all steps, while the"
        f" steps with at most the median take a CPU p99.9 of {flat:.1f}× p50: the tail is the"
        " iteration count of rare solves, not the cost of any stage (those solves' plans move"
        " far from their warm starts, round the sphere: docs/solver_performance.md)"
    )


def _mode_label(mode: str) -> str:
    """A step-times run's name as the table prints it."""
    if mode == "budget":
        return f"{STEP_TIME_BUDGET_MS:g} ms"
    if mode == "penalty":
        return f"φ = {STEP_TIME_PENALTY_SCALING:g}"
    return mode


def _render_step_times(part: dict[str, Any]) -> str:
    settings = part["step_times_settings"]
    floor = part["noise_floor_ms"]
    lines = [
        f"Controller step at 500 Hz with the table and an obstacle ({settings['scenario']};"
        f" {settings['steps']} steps per run, {settings['operator']}): the block's whole update"
        " in the diagram, inputs included (ms); 'cpu': the same steps' thread CPU time",
        "  controller  run          p50     p99   p99.9     max | cpu p99.9    max | waited"
        " (tail)  gc runs  first",
    ]
    for name, runs in part["step_times"].items():
        if runs is None:
            lines.append(f"  {name:<10}  n/a (no step timer)")
            continue
        for mode, run in runs["runs"].items():
            wall, cpu = run["wall"], run["cpu"]
            first = runs.get("first")
            mode = _mode_label(mode)
            lines.append(
                f"  {name:<10}  {mode:<10} {wall['p50']:7.3f} {wall['p99']:7.3f}"
                f" {wall['p99.9']:7.3f} {wall['max']:7.3f} |   {cpu['p99.9']:7.3f} {cpu['max']:7.3f}"
                f" | {run['preempted_steps']:5d} ({run['tail_preempted']}/{run['tail_steps']})"
                f"  {sum(run['gc']['collections']):5d}"
                f"  {'' if first is None or mode != 'default' else f'{first:.3f}'}"
            )
    for name, runs in part["step_times"].items():
        solver = ((runs or {}).get("runs", {}).get("default") or {}).get("solver")
        if solver and solver.get("solved_steps"):
            lines.append(
                f"  {name}: inner iterations per solved step median"
                f" {solver['inner_iterations_median']:g}, of the 0.1 % slowest (CPU)"
                f" {solver['inner_iterations_median_of_slowest']:g}, max"
                f" {solver['inner_iterations_max']}; CPU p99.9 of the steps with at most the"
                f" median: {solver['cpu_p99.9_at_median_iterations_or_fewer']:.3f} ms"
            )
    lines.append(
        f"  machine noise floor (a fixed 20 µs workload, thread CPU time): p50 {floor['p50']:.4f},"
        f" p99.9 {floor['p99.9']:.4f}, max {floor['max']:.4f} ms"
    )
    for name, runs in part["step_times"].items():
        budget = ((runs or {}).get("runs", {}).get("budget") or {}).get("deadline_steps")
        if budget is not None:
            lines.append(
                f"  {name} with mpc.time_budget_ms = {STEP_TIME_BUDGET_MS:g}: {budget} steps"
                " ran out of the budget (status deadline: the best iterate, feasible)"
            )
    for name, runs in part["step_times"].items():
        retried = [
            f"{_mode_label(mode)} {run['cold_retries']}"
            for mode, run in ((runs or {}).get("runs") or {}).items()
            if "cold_retries" in run
        ]
        if retried:
            lines.append(
                f"  {name}: warm solves that did not converge and were solved again cold:"
                f" {', '.join(retried)} (of {settings['steps']} steps per run)"
            )
    for name, runs in part["step_times"].items():
        if name not in BUDGETED_CONTROLLERS or runs is None:
            continue
        ratios = []
        for mode, label in (
            ("default", "φ = 10"),
            ("penalty", f"φ = {STEP_TIME_PENALTY_SCALING:g}"),
        ):
            cpu = runs["runs"].get(mode, {}).get("cpu")
            if cpu:
                ratios.append(
                    f"{label} p99.9 / p50 {cpu['p99.9'] / cpu['p50']:.1f}, max / p50"
                    f" {cpu['max'] / cpu['p50']:.1f}"
                )
        if ratios:
            lines.append(
                f"  {name} tail without a budget (CPU): {'; '.join(ratios)} (targets"
                f" ≤ {STEP_TIME_TAIL_TARGETS['p99.9']:g} and ≤ {STEP_TIME_TAIL_TARGETS['max']:g})"
            )
        gap = tail_gap(runs["runs"].get("default", {}))
        if gap:
            lines.append(f"  {name} tail: {gap}")
    lines.append(
        "  targets: MPC p99.9 ≤ 1.0 ms, policy p99.9 ≤ 0.1 ms; 'waited': steps whose wall time"
        f" exceeds their CPU time by > {PREEMPTED_MS} ms (tail: of the steps ≥ p99.9)"
    )
    for note in part.get("step_times_notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


@bench_section("step_times", render=_render_step_times, takes_controllers=True)
def step_times_section(repeats: int, controllers: Sequence[str] | None = None) -> dict[str, Any]:
    """``{"step_times": {controller: {"runs": {mode: ...}, "first": ms}}, "noise_floor_ms"}``.

    Per controller (default: every controller of the registry), the block's full update
    (:attr:`~maples_drake.systems.controllers.base.StepTimer.step_ms`) over at least
    :data:`STEP_TIME_STEPS` control steps of :func:`step_time_scenario` (500 Hz, table and
    obstacle) driven by :func:`obstacle_round_trips`, in one freshly built diagram after a
    warm-up episode, twice in the same process: ``default`` (the collector as Python runs it)
    and ``gc_paused`` (:func:`maples_drake.base.gc_pause.garbage_collector_paused` around the run),
    and the MPC's controllers a third time, ``budget``: with ``mpc.time_budget_ms`` =
    :data:`STEP_TIME_BUDGET_MS` (``deadline_steps``: how many ran out of it), and a fourth,
    ``penalty``: with ``mpc.penalty_scaling`` = :data:`STEP_TIME_PENALTY_SCALING`, no budget.
    Each run: :func:`step_statistics` of the wall times, :func:`tail_attribution` (CPU time,
    steps that waited for the CPU) and the collector's runs (:class:`GcProbe`). ``first``: the
    first update in a fresh process (:func:`first_step_ms` on this scene). ``noise_floor_ms``:
    :func:`noise_floor_ms`.

    Raises:
        InputError: a controller of ``controllers`` cannot be built.
    """
    import copy

    from pydrake.systems.analysis import Simulator

    from maples_drake.assembly import controller_registry
    from maples_drake.assembly.diagram import build_diagram, make_controller, simulate
    from maples_drake.base.errors import InputError
    from maples_drake.base.gc_pause import garbage_collector_paused
    from maples_drake.systems.safety import OBSTACLE

    del repeats
    scenario = step_time_scenario()
    duration = STEP_TIME_STEPS * scenario.control_period
    operator = obstacle_round_trips(scenario, duration)
    results: dict[str, Any] = {}
    notes: list[str] = []
    for name in controllers or controller_registry.names():
        try:
            make_controller(scenario, name)
        except InputError as error:
            if controllers:
                raise
            notes.append(f"{name} omitted: {error}")
            continue
        simulate(build_diagram(scenario, controller=name), duration=0.5)  # warm-up
        runs: dict[str, Any] = {}
        modes = ["default", "gc_paused"]
        if name in BUDGETED_CONTROLLERS:  # and with the solver's budget, and gentler penalties
            modes += ["budget", "penalty"]
        for mode in modes:
            timed = scenario
            if mode == "budget":
                timed = copy.deepcopy(scenario)
                timed.mpc.time_budget_ms = STEP_TIME_BUDGET_MS
            elif mode == "penalty":
                timed = copy.deepcopy(scenario)
                timed.mpc.penalty_scaling = STEP_TIME_PENALTY_SCALING
            maples = build_diagram(timed, controller=name, operator=operator)
            timer = getattr(maples.controller, "step_timer", None)
            if timer is None:
                break
            simulator = Simulator(maples.diagram)
            simulator.Initialize()
            pause = garbage_collector_paused() if mode == "gc_paused" else _no_pause()
            with pause as report, GcProbe() as probe, ColdRetryCounter() as retries:
                simulator.AdvanceTo(duration)
            step_ms, step_cpu_ms = timer.step_ms, timer.step_cpu_ms
            safety = maples.diagram.GetSubsystemByName("safety")
            sent = safety.GetOutputPort("safety_counts").Eval(
                safety.GetMyContextFromRoot(simulator.get_context())
            )
            runs[mode] = {
                "wall": step_statistics(step_ms),
                **tail_attribution(step_ms, step_cpu_ms),
                "gc": {**probe.summary(), "collected_after": report.get("collected")},
                "obstacle_limited_steps": int(sent[OBSTACLE]),
            }
            logged = maples.logs.data(simulator.get_context())
            if "solver_status" in logged:  # a solver's iterations against its CPU time
                runs[mode]["solver"] = solver_attribution(logged["solver_status"], step_cpu_ms)
                runs[mode]["deadline_steps"] = int(logged["solver_status"][-1, 6])
                runs[mode]["cold_retries"] = retries.count
        results[name] = None if not runs else {"runs": runs, "first": None}
        if runs:
            results[name]["first"] = first_step_ms(name, "step_time_scenario")
    part: dict[str, Any] = {
        "step_times": results,
        "noise_floor_ms": noise_floor_ms(),
        "step_times_settings": {
            "scenario": "diagrams/pick_500hz.yaml + the sphere of diagrams/obstacle.yaml",
            "operator": "round trips through the sphere to block 1 and back",
            "steps": int(round(duration / scenario.control_period)),
            "preempted_ms": PREEMPTED_MS,
        },
    }
    if notes:
        part["step_times_notes"] = notes
    return part


class _no_pause:
    """The collector left as it is (the ``default`` run)."""

    def __enter__(self) -> dict[str, Any]:
        return {"collected": None}

    def __exit__(self, *exc) -> None:
        return None


# ---------------------------------------------------------------------------------------------
# The learned policy and its training data (issue 4)
# ---------------------------------------------------------------------------------------------

#: Demonstrations run in one lock-step batch for the data-generation figure.
DATA_DEMOS = 256
#: Forward calls per timed repeat of the policy figures (a single call is ~µs).
POLICY_CALLS = 2000


def _render_policy(part: dict[str, Any]) -> str:
    def us(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.2f} µs"

    data = part["data_generation"]
    training = part["policy_training"]
    lines = [
        f"MAPLES policy ({part['policy_settings']['weights']}; median per call)",
        f"  numpy forward (9-128-3)      {us(part['policy_us'])}",
        f"  torch forward                {us(part['policy_torch_us'])}",
        f"Data generation (Algorithm 1, {data['demos']} demonstrations in lock-step):"
        f" {data['solves_per_s']:.0f} MPC solves/s, {data['samples_per_s']:.0f} samples/s",
    ]
    if training.get("wall_time_s") is not None:
        lines.append(
            f"Training (from the shipped card): {training['wall_time_s']:.0f} s,"
            f" {training.get('wall_time_with_evaluation_s', float('nan')):.0f} s with the gate"
        )
    lines.append(
        f"paper: policy {PAPER_POLICY_MS:g} ms per step, data ≈ {PAPER_SOLVES_PER_S} solves/s"
    )
    for note in part.get("policy_notes", []):
        lines.append(f"note: {note}")
    return "\n".join(lines)


#: The paper's policy time per step (Fig. 10), ms, and its MPC rate (1 / 43 ms), solves/s.
PAPER_POLICY_MS = 0.6
PAPER_SOLVES_PER_S = 23


def _per_call_us(call: Callable[[], Any], repeats: int, calls: int = POLICY_CALLS) -> float:
    """Median over ``repeats`` of the mean time of ``calls`` back-to-back calls, µs."""
    for _ in range(calls):
        call()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            call()
        times.append((time.perf_counter() - start) / calls)
    return 1e6 * statistics.median(times)


@bench_section("policy", render=_render_policy)
def policy_section(repeats: int) -> dict[str, Any]:
    """``{"policy_us", "policy_torch_us", "data_generation", "policy_training"}``.

    - ``policy_us``: :class:`~maples_drake.policy.network.NumpyPolicy` on one 9-vector;
    - ``policy_torch_us``: the same weights as a torch module (``no_grad``, a batch of one, one
      intra-op thread);
    (the policy block's whole step inside the diagram is in the ``realtime_factor`` section's
    ``controller_step_ms``, beside every other controller's);
    - ``data_generation``: :func:`~maples_drake.learning.generate.generate_dataset` of
      :data:`DATA_DEMOS` demonstrations in one lock-step batch (one batched AL-iLQR solve per
      step), after a small warm-up batch;
    - ``policy_training``: the documented training command's wall time, quoted from the shipped
      policy's card (it is not re-run here).
    """
    from maples_drake.assembly.schema import Scenario
    from maples_drake.learning.generate import generate_dataset
    from maples_drake.policy.network import (
        NumpyPolicy,
        PolicyWeights,
        load_policy,
        read_card,
        shipped_policy_path,
    )

    notes: list[str] = []
    scenario = Scenario(name="pick_four_blocks")
    try:
        path = shipped_policy_path()
        weights, card, label = load_policy(path), read_card(path), "shipped weights"
    except (OSError, ValueError) as error:
        rng = np.random.default_rng(0)
        weights = PolicyWeights(
            W1=rng.standard_normal((128, 9)),
            b1=rng.standard_normal(128),
            W2=0.01 * rng.standard_normal((3, 128)),
            b2=np.zeros(3),
        )
        card, label = {}, "random weights"
        notes.append(f"no shipped policy ({error}); timing random weights")

    features = np.random.default_rng(1).normal(scale=0.05, size=9)
    policy = NumpyPolicy(weights)
    policy_us = _per_call_us(lambda: policy(features), repeats)

    torch_us = None
    try:
        import torch

        from maples_drake.learning.train import torch_module

        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        module = torch_module(weights)
        batch = torch.from_numpy(features[None].copy())  # (1, 9)
        with torch.no_grad():
            torch_us = _per_call_us(lambda: module(batch), repeats)
        torch.set_num_threads(threads)
    except ImportError as error:
        notes.append(f"torch forward not timed: {error}")

    # Warm-up: the serial and the parallel (batches of 64 or more) compiled kernels, which after
    # a change of the kernels compile here (~15 s) and not inside the timed batch.
    generate_dataset(scenario, demos=8, seed=1, chunk=8)
    generate_dataset(scenario, demos=64, seed=1, chunk=64)
    _, stats = generate_dataset(scenario, demos=DATA_DEMOS, seed=0, chunk=DATA_DEMOS)
    training = card.get("training", {})
    part: dict[str, Any] = {
        "policy_us": policy_us,
        "policy_torch_us": torch_us,
        "data_generation": {
            "demos": stats["demos"],
            "samples": stats["samples"],
            "solves": stats["solves"],
            "seconds": stats["seconds"],
            "samples_per_s": stats["samples_per_s"],
            "solves_per_s": stats["solves_per_s"],
        },
        "policy_training": {
            "wall_time_s": training.get("wall_time_s"),
            "wall_time_with_evaluation_s": training.get("wall_time_with_evaluation_s"),
            "source": "shipped policy card" if training else None,
        },
        "policy_settings": {
            "weights": label,
            "timing": f"median over repeats of the mean of {POLICY_CALLS} calls, after warm-up",
            "paper_policy_ms": PAPER_POLICY_MS,
            "paper_solves_per_s": PAPER_SOLVES_PER_S,
        },
    }
    if notes:
        part["policy_notes"] = notes
    return part


# ---------------------------------------------------------------------------------------------
# Entry point
# ---------------------------------------------------------------------------------------------


def render_markdown(output: dict[str, Any], parts: dict[str, dict[str, Any]], command: str) -> str:
    """The tables bench prints, as a markdown page: one ``##`` heading per section (its name),
    its text in a fenced block, under a line naming the command and the machine."""
    info = output["machine"]
    lines = [
        "# maples-drake bench",
        "",
        f"Written by `{command}` on {info['platform']} ({info['cpu_count']} CPUs), "
        f"Python {info['python']}, drake {info['drake']}, {output['repeats']} repeats.",
    ]
    for name, part in parts.items():
        lines += ["", f"## {name}", "", "```text", SECTIONS[name].render(part), "```"]
    return "\n".join(lines) + "\n"


def _check_markdown_path(path: str) -> Path:
    """``--markdown PATH``: checked before anything is timed (its folder must exist)."""
    from maples_drake.base.errors import InputError

    target = Path(path)
    if target.is_dir():
        raise InputError(f"--markdown: {path} is a directory", source="arguments")
    if not target.parent.is_dir():
        raise InputError(f"--markdown: folder {target.parent} does not exist", source="arguments")
    return target


def run_bench(
    as_json: bool,
    repeats: int,
    only: str | None = None,
    controllers: Sequence[str] | None = None,
    markdown: str | None = None,
) -> int:
    """``maples-drake bench [--json] [--repeats R] [--only S,...] [--controller C ...]
    [--markdown PATH]``: runs the sections (every one, or those named), prints, returns 0.
    ``controllers`` go to the sections that time controllers; ``markdown`` also writes the
    printed tables to that file (:func:`render_markdown`, atomically)."""
    from maples_drake.base.errors import InputError
    from maples_drake.base.files import atomic_write_text

    if repeats < 1:
        raise InputError(f"--repeats must be ≥ 1, got {repeats}", source="arguments")
    markdown_path = _check_markdown_path(markdown) if markdown else None
    names = list(SECTIONS) if not only else [n.strip() for n in only.split(",") if n.strip()]
    unknown = [n for n in names if n not in SECTIONS]
    if unknown or not names:
        raise InputError(
            f"--only: unknown section {', '.join(unknown) or only!r} (sections: "
            f"{', '.join(SECTIONS)})",
            source="arguments",
        )
    output: dict[str, Any] = {"machine": machine_info(), "repeats": repeats}
    parts = {}
    for section in (SECTIONS[n] for n in names):
        if section.takes_controllers:
            parts[section.name] = section.run(repeats, controllers)
        else:
            parts[section.name] = section.run(repeats)
        output.update(parts[section.name])
    if as_json:
        print(json.dumps(output, allow_nan=False))
    else:
        info = output["machine"]
        print(
            f"maples-drake bench on {info['platform']} ({info['cpu_count']} CPUs), "
            f"Python {info['python']}, drake {info['drake']}, {repeats} repeats"
        )
        for name, part in parts.items():
            print()
            print(SECTIONS[name].render(part))
    sys.stdout.flush()
    if markdown_path is not None:
        command = "maples-drake bench" + "".join(
            [f" --only {','.join(names)}" if only else "", f" --repeats {repeats}"]
            + [f" --controller {c}" for c in controllers or ()]
            + [f" --markdown {markdown}"]
        )
        try:
            atomic_write_text(markdown_path, render_markdown(output, parts, command))
        except OSError as error:
            raise InputError(
                f"--markdown: cannot write {markdown}: {error}", source="arguments"
            ) from error
    return 0
