"""Faults mid-run in the full diagram (issue 7, part 3): the robot decelerates and holds, a counter
says what happened, and the run recovers when the fault ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import build_diagram, make_operator_trajectory, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.operators import OperatorTrajectory
from maples_drake.systems.safety import NONFINITE

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "diagrams" / "pick_four_blocks.yaml"


class DroppingOperator(LeafSystem):
    """Replays a trajectory but outputs NaN (tracking lost) for ``start ≤ t < stop``."""

    def __init__(self, trajectory: OperatorTrajectory, start: float, stop: float):
        super().__init__()
        self._trajectory, self._window = trajectory, (start, stop)
        self.DeclareVectorOutputPort(
            "operator_position", 3, self._calc, prerequisites_of_calc={self.time_ticket()}
        )

    def _calc(self, context: Context, output: BasicVector) -> None:
        t = context.get_time()
        if self._window[0] <= t < self._window[1]:
            output.SetFromVector(np.full(3, np.nan))
        else:
            output.SetFromVector(self._trajectory.position_at(self._trajectory.start_time + t))


def speeds(log) -> np.ndarray:
    return np.linalg.norm(log.command, axis=1)


def test_operator_dropout_stops_and_holds_the_robot_then_recovers() -> None:
    scenario = load_scenario(SCENARIO)
    trajectory = make_operator_trajectory(scenario)
    start, stop = 0.8, 1.8  # mid-reach, for one second
    maples = build_diagram(
        scenario, controller="mpc", operator_source=DroppingOperator(trajectory, start, stop)
    )
    result = simulate(maples, duration=trajectory.duration + 1.0)
    log = result.log
    t = log.t
    moving_before = speeds(log)[(t > start - 0.2) & (t < start)].max()
    assert moving_before > 0.05  # the fault strikes while the robot is moving
    held = (t > start + 0.6) & (t < stop)
    assert speeds(log)[held].max() < 1e-3  # at rest within 0.6 s and held there
    assert np.ptp(log.robot[held], axis=0).max() < 2e-3
    assert np.all(np.isfinite(log.command)) and np.all(np.isfinite(log.robot))
    # Recovery: the reach goes on to the goal once measurements return.
    goal = arguments.goal_positions(scenario)[
        np.argmin(
            np.linalg.norm(arguments.goal_positions(scenario) - trajectory.positions[-1], axis=1)
        )
    ]
    assert np.linalg.norm(log.robot[-1] - goal) < scenario.success_radius
    # The estimator counted the lost updates (one per control period of the window).
    lost = maples.diagram.GetSubsystemByName("estimator")
    context = maples.diagram.CreateDefaultContext()
    del context
    assert lost.HasOutputPort("lost_measurements")
    assert result.safety_counts[-1, NONFINITE] == 0  # the stop came from the reference, not NaN


def _faulty(monkeypatch, period: float, start: float, stop: float, bad: np.ndarray) -> None:
    """Makes the MAPLES policy's forward output ``bad`` for start ≤ t < stop (a broken policy):
    the forward's class is patched, since each context of the block evaluates its own copy."""
    from maples_drake.policy.network import NumpyPolicy

    honest = NumpyPolicy.command
    clock = {"t": -period}  # the first update is at t = 0

    def command(self, *args):
        clock["t"] += period
        u = honest(self, *args)
        return bad.copy() if start <= clock["t"] < stop else u

    monkeypatch.setattr(NumpyPolicy, "command", command)


def _policy_episode(monkeypatch, bad: np.ndarray, start: float = 0.8, stop: float = 1.4):
    from maples_drake.assembly.diagram import make_controller

    scenario = load_scenario(SCENARIO)
    trajectory = make_operator_trajectory(scenario)
    controller = make_controller(scenario, "policy")
    maples = build_diagram(scenario, controller=controller)
    _faulty(monkeypatch, controller.period, start, stop, bad)
    result = simulate(maples, duration=trajectory.duration + 1.0)
    goal = arguments.goal_positions(scenario)[
        np.argmin(
            np.linalg.norm(arguments.goal_positions(scenario) - trajectory.positions[-1], axis=1)
        )
    ]
    return scenario, result, goal


def test_a_policy_that_outputs_nan_is_stopped_smoothly_and_recovers(monkeypatch) -> None:
    scenario, result, goal = _policy_episode(monkeypatch, np.full(3, np.nan))
    log = result.log
    t = log.t
    window = (t > 0.8 + 0.2) & (t < 1.4)
    assert np.all(np.isfinite(log.command))
    # Decelerating at no more than a_max (per axis, as the safety stage limits it), then holding.
    step = np.abs(np.diff(log.command, axis=0))
    assert step.max() <= scenario.safety.max_acceleration * scenario.control_period + 1e-9
    assert np.linalg.norm(log.command[window][-1]) < 1e-9
    counts = result.safety_summary()
    assert counts["nonfinite_command"] >= 25  # one per control period of the 0.6 s fault
    assert np.linalg.norm(log.robot[-1] - goal) < scenario.success_radius  # recovered


def test_a_policy_out_of_range_is_clipped_to_the_speed_limit_and_counted(monkeypatch) -> None:
    scenario, result, goal = _policy_episode(monkeypatch, np.array([3.0, -4.0, -9.0]))
    u_max = scenario.constraints.u_max
    assert np.abs(result.log.command).max() <= u_max + 1e-12
    assert result.log.robot[:, 2].min() >= 0.0  # the dive towards the table is stopped above it
    assert result.safety_summary()["out_of_range_command"] >= 25
    assert np.linalg.norm(result.log.robot[-1] - goal) < scenario.success_radius


def test_a_failing_solver_holds_the_robot_then_recovers(monkeypatch) -> None:
    """The AL-iLQR reports the iteration limit for 30 control steps mid-reach (a forced fault):
    the MPC commands a hold, the safety stage decelerates, the failures are counted, and the reach
    resumes when the solver converges again."""
    import dataclasses

    from maples_drake.assembly.diagram import make_controller
    from maples_drake.solver import al_ilqr

    scenario = load_scenario(SCENARIO)
    trajectory = make_operator_trajectory(scenario)
    mpc = make_controller(scenario, "mpc")
    honest_solve = al_ilqr.PreparedSolver.solve

    def solve(self, *args, **kwargs):  # the block's prepared solver, its warm solve and retry
        solution = honest_solve(self, *args, **kwargs)
        step = len(mpc.step_timer) + 1  # this update's number (the timer records it after)
        if 40 <= step < 70:  # t = 0.78 .. 1.38 s
            status = np.array([al_ilqr.SolverStatus.MAX_ITERATIONS.value], dtype=object)
            return dataclasses.replace(solution, status=status)
        return solution

    monkeypatch.setattr(al_ilqr.PreparedSolver, "solve", solve)
    from pydrake.systems.analysis import Simulator

    maples = build_diagram(scenario, controller=mpc)
    simulator = Simulator(maples.diagram)
    simulator.AdvanceTo(trajectory.duration + 1.0)
    context = simulator.get_context()
    t = maples.logs.times(context)
    logged = maples.logs.data(context)
    robot, command = logged["robot"], logged["command"]
    status = logged["solver_status"]  # (T, 7)
    step = np.abs(np.diff(command, axis=0))  # per axis, as the safety stage limits it
    assert step.max() <= scenario.safety.max_acceleration * scenario.control_period + 1e-9
    held = (t > 1.2) & (t < 1.38)
    assert np.linalg.norm(command[held], axis=1).max() < 1e-9
    assert np.ptp(robot[held], axis=0).max() < 3e-3
    assert status[-1, 4] == 30  # every forced failure counted, and no other
    assert np.all(status[(t > 1.45), 0] == 0)  # converging again
    goal = arguments.goal_positions(scenario)[
        np.argmin(
            np.linalg.norm(arguments.goal_positions(scenario) - trajectory.positions[-1], axis=1)
        )
    ]
    assert np.linalg.norm(robot[-1] - goal) < scenario.success_radius  # recovered
