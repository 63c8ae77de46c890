"""The 500 Hz loop (issue 15 items 1–2): diagrams/pick_500hz.yaml runs every stage at 2 ms with
the MPC's own 1 s look-ahead, every controller reaches the operator's goal there, and the
step-time tools of bench (tail attribution, the garbage-collector probe and pause) measure what
they say."""

import gc
import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from maples_drake.apps import bench
from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.diagram import build_diagram, intended_goal_index, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.gc_pause import garbage_collector_paused
from maples_drake.evaluation.experiments import TOOL_SPEED_WINDOW_S, max_tool_speed
from maples_drake.systems.controllers.base import StepTimer
from tests.support import REPO

SCENARIO = REPO / "diagrams" / "pick_500hz.yaml"


def test_every_stage_runs_at_2_ms_and_the_mpc_looks_1_s_ahead():
    scenario = load_scenario(SCENARIO)
    assert scenario.control_period == 0.002 and scenario.robot.plant_time_step == 0.002
    assert scenario.mpc.horizon * scenario.mpc.dt == pytest.approx(1.0)
    maples = build_diagram(scenario, controller="mpc")
    diagram = maples.diagram
    for name in ("operator", "estimator", "controller", "velocity_stage"):
        assert diagram.GetSubsystemByName(name).period == 0.002, name
    for name in ("plant", "velocity_stage", "estimator", "safety"):  # discrete updates
        system = diagram.GetSubsystemByName(name)
        assert system.GetUniquePeriodicDiscreteUpdateAttribute().period_sec() == 0.002, name
    # The estimator's filter steps at the period; its reference knots stay 0.02 s apart.
    context = diagram.CreateDefaultContext()
    estimator = diagram.GetSubsystemByName("estimator")
    reference = estimator.GetOutputPort("reference_positions").Eval(
        estimator.GetMyContextFromRoot(context)
    )
    assert reference.size == (scenario.mpc.horizon + 1) * 3
    weight = diagram.GetSubsystemByName("goal_weight")
    assert weight.dt == scenario.mpc.dt


# Every controller of the registry, one seed each, and the MPC and the policy on a second
# (the gate's seeds 0 and 1): the operator's goal within the 1 cm success radius, as at 50 Hz.
CASES = [(name, 0) for name in controller_registry.names() if name not in ("teleop", "blend")]
CASES += [("mpc", 1), ("policy", 1)]


@pytest.mark.parametrize(("controller", "seed"), CASES)
def test_the_assisted_controllers_reach_the_goal_at_500_hz(controller, seed):
    scenario = load_scenario(SCENARIO)
    scenario.seed = seed
    result = simulate(build_diagram(scenario, controller=controller))
    goal = arguments.goal_positions(scenario)[intended_goal_index(scenario)]
    error = np.linalg.norm(result.log.robot[-1] - goal)
    assert error < scenario.success_radius, (controller, seed, error)
    assert len(result.log.t) == pytest.approx(result.simulated_time_s / 0.002 + 1, abs=1)


@pytest.mark.parametrize("controller", ["teleop", "blend"])
def test_teleop_and_blending_follow_the_operator_at_500_hz(controller):
    """They do not take over (as at 50 Hz): they end where the operator's reference ends."""
    scenario = load_scenario(SCENARIO)
    result = simulate(build_diagram(scenario, controller=controller))
    log = result.log
    assert np.linalg.norm(log.robot[-1] - log.reference[-1]) < 0.01


def test_the_tool_speed_check_looks_over_20_ms_whatever_the_period():
    """Differences between logged steps 20 ms apart: one step at 50 Hz (as before), ten at
    500 Hz; a constant 0.3 m/s gives 0.3 either way, a 2 ms wiggle of the 500 Hz log is
    averaged out over the window."""
    from maples_drake.model.episode import EpisodeLog

    for period in (0.02, 0.002):
        t = np.arange(0.0, 1.0, period)
        robot = np.column_stack([0.3 * t, np.zeros_like(t), np.zeros_like(t)])
        if period == 0.002:
            robot[::2, 0] += 2e-5  # ±10 µm every other step: 0.31 m/s over one 2 ms step
        log = EpisodeLog(
            t=t,
            operator=robot,
            reference=robot,
            robot=robot,
            command=np.zeros_like(robot),
            weight=np.ones(len(t)),
            goals=np.zeros((1, 3)),
            dt=period,
        )
        assert max_tool_speed(log) == pytest.approx(0.3, abs=1e-3)
        one_step = np.abs(np.diff(robot[:, 0])).max() / period
        assert one_step > 0.309 if period == 0.002 else one_step == pytest.approx(0.3)
    assert TOOL_SPEED_WINDOW_S == 0.02


# ---------------------------------------------------------------------------------------------
# The step-time tools of bench
# ---------------------------------------------------------------------------------------------


def test_tail_attribution_counts_the_steps_that_waited():
    step = np.array([0.1, 0.1, 0.2, 5.0, 0.1, 0.3] * 200)
    cpu = np.array([0.1, 0.1, 0.2, 0.3, 0.1, 0.3] * 200)  # the 5 ms steps waited 4.7 ms
    part = bench.tail_attribution(step, cpu)
    assert part["preempted_steps"] == 200
    tail = step >= np.percentile(step, 99.9)
    assert part["tail_steps"] == int(tail.sum()) and part["tail_preempted"] == int(tail.sum())
    assert part["cpu"]["max"] == 0.3 and part["cpu"]["steps"] == len(step)


def test_the_gc_probe_sees_a_collection_and_the_pause_keeps_it_out():
    class Cycle:
        def __init__(self):
            self.me = self

    with bench.GcProbe() as probe:
        gc.collect(0)
    assert probe.summary()["collections"][0] >= 1
    with garbage_collector_paused() as report, bench.GcProbe() as quiet:
        assert not gc.isenabled() and gc.get_freeze_count() > 0
        for _ in range(5000):  # would trigger generation-0 runs with the collector on
            Cycle()
    assert sum(quiet.summary()["collections"]) == 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert report["collected"] >= 5000  # the manual collection after the section freed them


def test_the_step_timer_keeps_cpu_time_beside_wall_time():
    timer = StepTimer()
    timer.record(0.0, 0.1, 0.2, 0.15)
    timer.record(0.02, 0.1, 0.2)  # a plug-in that records no CPU time
    np.testing.assert_array_equal(timer.step_cpu_ms[:1], [0.15])
    assert math.isnan(timer.step_cpu_ms[1])


def test_bench_step_times_runs_on_the_500_hz_obstacle_scene(monkeypatch):
    """A shortened step-time section: 400 steps of teleop at 500 Hz with the table and the
    sphere, both runs, with the figures docs/deployment.md describes; the scene has the obstacle and the
    operator passes through it."""
    monkeypatch.setattr(bench, "STEP_TIME_STEPS", 400)
    monkeypatch.setattr(bench, "NOISE_FLOOR_SAMPLES", 100)
    part = bench.step_times_section(1, ["teleop"])
    runs = part["step_times"]["teleop"]["runs"]
    assert set(runs) == {"default", "gc_paused"}
    for run in runs.values():
        assert run["wall"]["steps"] == 400 and run["cpu"]["steps"] == 400
        assert run["wall"]["p50"] <= run["wall"]["p99.9"] <= run["wall"]["max"]
    assert part["step_times"]["teleop"]["first"] > 0.0
    scenario = bench.step_time_scenario()
    assert scenario.control_period == 0.002 and len(scenario.constraints.ellipsoids) == 1
    operator = bench.obstacle_round_trips(scenario, 8.0)
    from maples_drake.evaluation.experiments import obstacle_depths

    assert np.any(obstacle_depths(scenario, operator.positions) > 0.0)
    assert "p99.9" in bench.SECTIONS["step_times"].render(part)


def test_the_simulator_steps_once_per_2_ms():
    """No extra steps from misaligned event times: one simulator step per control period."""
    scenario = load_scenario(SCENARIO)
    maples = build_diagram(scenario, controller="teleop")
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.2)
    assert simulator.get_num_steps_taken() == pytest.approx(100, abs=1)
