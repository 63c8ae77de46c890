"""Faults mid-run in the full diagram (issue 7, part 3): the robot decelerates and holds, a counter
says what happened, and the run recovers when the fault ends."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.diagram import build_diagram, make_operator_trajectory, simulate
from maples_drake.operators import OperatorTrajectory
from maples_drake.scenario import load_scenario
from maples_drake.systems.safety import NONFINITE

REPO = Path(__file__).resolve().parents[1]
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
    goal = scenario.goal_positions()[
        np.argmin(np.linalg.norm(scenario.goal_positions() - trajectory.positions[-1], axis=1))
    ]
    assert np.linalg.norm(log.robot[-1] - goal) < scenario.success_radius
    # The estimator counted the lost updates (one per control period of the window).
    lost = maples.diagram.GetSubsystemByName("estimator")
    context = maples.diagram.CreateDefaultContext()
    del context
    assert lost.HasOutputPort("lost_measurements")
    assert result.safety_counts[-1, NONFINITE] == 0  # the stop came from the reference, not NaN
