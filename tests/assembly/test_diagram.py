"""The full diagram (spec section 6) and ``maples-drake simulate`` (spec sections 7 and 8).

- every controller swapped in by name runs on the default scenario;
- assistance does something: on 16 seeded synthetic operators (who stop 1–4 cm short of their
  goal) the AL-iLQR MPC ends within 1 cm of the operator's goal in at least 15, direct teleop in
  at most a few;
- with packed goals the MPC ends at the goal the operator stopped nearest to;
- ``simulate --operator-csv`` writes every metric, the exact trajectory.csv and four figures;
- the committed diagram pictures show every block.

The goal an episode is judged against is computed here from the operator trajectory (or is the
one the synthetic operator was built to reach), not taken from the metrics under test.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import (
    build_diagram,
    intended_goal_index,
    render_diagram_svg,
    simulate,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.metrics import episode_metrics
from maples_drake.model.operators import synthetic_reach, write_operator_csv
from maples_drake.model.robot import p_WT_HOME, pick_goals
from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from maples_drake.systems.controllers.linear_blending import LinearBlending
from maples_drake.systems.controllers.mpc import AlIlqrMpc
from tests.support import SPEC_METRIC_KEYS

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
PACKED = REPO / "diagrams" / "packed_goals.yaml"

CONTROLLER_TYPES = {"mpc": AlIlqrMpc, "teleop": DirectTeleop, "blend": LinearBlending}
BLOCKS = ("operator", "estimator", "goal_weight", "controller", "velocity_stage", "plant")
SEEDS = range(16)
#: Radius around a goal that counts as reached (spec section 8), m.
SUCCESS_RADIUS = 0.01

TRAJECTORY_HEADER = "t,op_x,op_y,op_z,ref_x,ref_y,ref_z,robot_x,robot_y,robot_z,u_x,u_y,u_z,w"
FIGURES = ("xy.png", "3d.png", "xyz_time.png", "goal_distances.png")


@pytest.fixture(scope="module")
def pick():
    return load_scenario(PICK)


def control_steps(duration: float, period: float) -> int:
    """Control steps in ``[0, duration]``: one at each ``k · period``."""
    return math.floor(duration / period + 1e-9) + 1


# ---------------------------------------------------------------------------------------------
# One diagram, each controller swapped in by name
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CONTROLLER_TYPES)
def test_every_controller_runs_in_the_diagram(pick, name):
    maples = build_diagram(pick, controller=name)
    assert isinstance(maples.controller, CONTROLLER_TYPES[name])
    for block in BLOCKS:
        assert maples.diagram.HasSubsystemNamed(block), block
    assert maples.diagram.GetSubsystemByName("controller") is maples.controller

    result = simulate(maples)
    log = result.log
    period = pick.control_period
    T = control_steps(maples.operator.duration, period)
    assert len(log.t) == T
    np.testing.assert_allclose(log.t, period * np.arange(T), atol=1e-9)
    for field in ("operator", "reference", "robot", "command"):
        assert np.all(np.isfinite(getattr(log, field))), field
    assert np.abs(log.command).max() <= pick.constraints.u_max + 1e-9
    assert np.abs(log.command).max() > 0.05  # the robot was commanded to move
    assert result.realtime_factor > 0.0


def test_teleop_ends_where_the_operator_stopped(pick):
    maples = build_diagram(pick, controller="teleop")
    log = simulate(maples).log
    operator_stop = maples.operator.positions[-1]
    assert np.linalg.norm(log.robot[-1] - operator_stop) < 0.005
    # ... which is not the goal: the synthetic operator stops 1–4 cm short of it.
    goal = arguments.goal_positions(pick)[intended_goal_index(pick)]
    assert np.linalg.norm(operator_stop - goal) > SUCCESS_RADIUS


# ---------------------------------------------------------------------------------------------
# Assistance does something: MPC against direct teleop on 16 seeded operators
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def final_goal_errors(pick) -> dict[str, np.ndarray]:
    """Controller -> (16,) distance of the robot's final position to the operator's goal, m."""
    errors: dict[str, list[float]] = {"mpc": [], "teleop": []}
    for seed in SEEDS:
        scenario = dataclasses.replace(pick, seed=seed)
        goal = arguments.goal_positions(scenario)[intended_goal_index(scenario)]
        for name, values in errors.items():
            log = simulate(build_diagram(scenario, controller=name)).log
            values.append(float(np.linalg.norm(log.robot[-1] - goal)))
    return {name: np.array(values) for name, values in errors.items()}


def test_mpc_reaches_the_operators_goal_in_15_of_16_seeds(final_goal_errors):
    errors = final_goal_errors["mpc"]
    assert np.count_nonzero(errors <= SUCCESS_RADIUS) >= 15, np.round(1e3 * errors, 1)


def test_direct_teleop_stops_short_in_most_seeds(final_goal_errors):
    errors = final_goal_errors["teleop"]
    assert np.count_nonzero(errors <= SUCCESS_RADIUS) <= 3, np.round(1e3 * errors, 1)


# ---------------------------------------------------------------------------------------------
# Packed goals (paper Fig. 8): the MPC picks the goal the operator stopped nearest to
# ---------------------------------------------------------------------------------------------


def test_packed_goals_mpc_ends_at_the_goal_the_operator_stopped_nearest_to():
    scenario = load_scenario(PACKED)
    maples = build_diagram(scenario, controller="mpc")
    log = simulate(maples).log
    goals = arguments.goal_positions(scenario)
    nearest = int(np.argmin(np.linalg.norm(goals - maples.operator.positions[-1], axis=1)))
    assert nearest == scenario.operator.synthetic.goal
    assert np.linalg.norm(log.robot[-1] - goals[nearest]) <= scenario.success_radius
    metrics = episode_metrics(log, success_radius=scenario.success_radius)
    assert metrics["intended_goal"] == nearest
    assert metrics["reached_goal"] == nearest
    assert metrics["success"] is True


# ---------------------------------------------------------------------------------------------
# `maples-drake simulate --operator-csv` end to end
# ---------------------------------------------------------------------------------------------


def test_simulate_with_operator_csv_writes_metrics_trajectory_and_figures(tmp_path, pick):
    goal = 1  # not the default scenario's own goal (seed 0 draws goal 3)
    assert intended_goal_index(pick) != goal
    reach = synthetic_reach(p_WT_HOME, pick_goals()[goal], seed=5, lead_time=0.3, hold_time=1.0)
    csv_path = tmp_path / "reach.csv"
    write_operator_csv(csv_path, reach)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "maples_drake.apps.cli", "simulate", str(PICK)]
    command += ["--operator-csv", str(csv_path), "--out", str(out)]
    process = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert process.returncode == 0, process.stderr

    metrics = json.loads((out / "metrics.json").read_text())
    assert set(SPEC_METRIC_KEYS) <= metrics.keys()
    assert set(metrics["controller_ms"]) == {"median", "p99"}
    assert metrics["controller"] == "mpc"
    assert metrics["intended_goal"] == goal  # the CSV drove the operator, not the scenario

    with open(out / "trajectory.csv", newline="") as file:
        header = file.readline().rstrip("\n")
        rows = np.array([[float(v) for v in row] for row in csv.reader(file)])
    assert header == TRAJECTORY_HEADER
    period = pick.control_period
    T = control_steps(reach.duration, period)
    assert rows.shape == (T, 14)
    np.testing.assert_allclose(rows[:, 0], period * np.arange(T), atol=1e-9)
    # Operator columns: the CSV sampled (zero-order hold) at the control steps.
    np.testing.assert_allclose(rows[:, 1:4], reach.position_at(rows[:, 0]), atol=1e-12)

    for name in FIGURES:
        image = matplotlib.image.imread(out / name)  # (H, W, 3|4) in [0, 1]
        rgb = image[..., :3]
        assert image.shape[0] > 100 and image.shape[1] > 100, name
        not_white = np.any(rgb < 0.95, axis=-1)
        assert not_white.mean() > 0.01, f"{name} is blank"


# ---------------------------------------------------------------------------------------------
# Diagram pictures
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["pick_four_blocks", "packed_goals"])
def test_committed_diagram_svg_shows_every_block(name):
    svg = (REPO / "diagrams" / f"{name}.svg").read_text()
    assert svg.lstrip().startswith("<?xml") or "<svg" in svg[:1000]
    for block in BLOCKS:
        assert f">name={block}<" in svg, block


@pytest.mark.skipif(shutil.which("dot") is None, reason="needs Graphviz's dot")
def test_render_diagram_svg(tmp_path, pick):
    path = render_diagram_svg(build_diagram(pick, controller="teleop"), tmp_path / "d.svg")
    svg = path.read_text()
    for block in BLOCKS:
        assert f">name={block}<" in svg, block
