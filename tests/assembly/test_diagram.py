"""The full diagram (docs/architecture.md, 'The diagram') and ``maples-drake simulate`` (docs/evaluation.md, 'Files simulate writes' and 'Metrics').

- every controller swapped in by name runs on the default scenario;
- assistance does something: on 16 seeded synthetic operators (who stop 1–4 cm short of their
  goal) the AL-iLQR MPC ends within 1 cm of the operator's goal in at least 15, direct teleop in
  at most a few;
- with packed goals the MPC ends at the goal the operator stopped nearest to;
- ``simulate --operator-csv`` writes every metric, the exact trajectory.csv and four figures;
- the committed diagram pictures show every block;
- the position-only diagram's ports are as they were before yaw mode existed (the port list was
  printed from main at f30a90b); in yaw mode direct teleop with a recorded yaw turns the tool to
  the operator's yaw through ±180°, linear blending near a goal turns it to that goal's nearest
  grasp yaw (teleop then keeps it), and a controller without ``tool_yaw_rate_command`` leaves the
  yaw at rest.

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

import matplotlib.image
import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.diagram import (
    build_diagram,
    intended_goal_index,
    make_operator_trajectory,
    render_diagram_svg,
    simulate,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.yaw import grasp_yaw_error
from maples_drake.model.metrics import episode_metrics
from maples_drake.model.operators import (
    OperatorTrajectory,
    minimum_jerk,
    synthetic_reach,
    write_operator_csv,
)
from maples_drake.model.robot import p_WT_HOME, pick_goals
from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from maples_drake.systems.controllers.linear_blending import LinearBlending
from maples_drake.systems.controllers.mpc import AlIlqrMpc
from tests.support import PICK, REPO, SPEC_METRIC_KEYS

PACKED = REPO / "diagrams" / "packed_goals.yaml"

CONTROLLER_TYPES = {"mpc": AlIlqrMpc, "teleop": DirectTeleop, "blend": LinearBlending}
BLOCKS = ("operator", "estimator", "goal_weight", "controller", "velocity_stage", "plant")
SEEDS = range(16)
#: Radius around a goal that counts as reached (docs/evaluation.md, 'Metrics'), m.
SUCCESS_RADIUS = 0.01

TRAJECTORY_HEADER = "t,op_x,op_y,op_z,ref_x,ref_y,ref_z,robot_x,robot_y,robot_z,u_x,u_y,u_z,w"
FIGURES = ("xy.png", "3d.png", "xyz_time.png", "goal_distances.png")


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


# ---------------------------------------------------------------------------------------------
# Yaw mode, end to end; the position-only diagram's ports as they were before yaw
# ---------------------------------------------------------------------------------------------


PICK_YAW = REPO / "diagrams" / "pick_yaw.yaml"

#: The position-only pick diagram's systems and ports (name, size) on main before yaw mode.
MAIN_PORTS = {
    "operator": {"inputs": [], "outputs": [("operator_position", 3)]},
    "estimator": {
        "inputs": [("operator_position", 3)],
        "outputs": [
            ("reference_positions", 63),
            ("reference_velocities", 60),
            ("lost_measurements", 2),
            ("operator_state", 9),
        ],
    },
    "goals": {"inputs": [], "outputs": [("goals", 28)]},
    "goal_weight": {
        "inputs": [("reference_positions", 63), ("goals", 28)],
        "outputs": [
            ("weight", 21),
            ("nearest_goal", 63),
            ("goal_index", 21),
            ("nearest_goal_rotation", 189),
        ],
    },
    "safety": {
        "inputs": [("tool_velocity_command", 3), ("tool_position", 3)],
        "outputs": [
            ("safe_velocity_command", 3),
            ("sent_velocity_command", 3),
            ("safety_counts", 8),
        ],
    },
    "velocity_stage": {
        "inputs": [("tool_velocity_command", 3), ("joint_position_measured", 6)],
        "outputs": [("desired_state", 12), ("status", 2)],
    },
    "tool_sensor": {
        "inputs": [("plant_state", 12)],
        "outputs": [("tool_position", 3), ("tool_velocity", 3)],
    },
}
MAIN_CONTROLLER_INPUTS = [
    ("tool_position", 3),
    ("reference_positions", 63),
    ("reference_velocities", 60),
    ("weight", 21),
    ("nearest_goal", 63),
    ("nearest_goal_rotation", 189),
]
MAIN_CONTROLLER_OUTPUTS = {
    "mpc": [
        ("tool_velocity_command", 3),
        ("value_gradient", 63),
        ("speed_multipliers", 6),
        ("solver_status", 7),
    ],
    "teleop": [("tool_velocity_command", 3)],
    "blend": [("tool_velocity_command", 3)],
    "policy": [("tool_velocity_command", 3)],
}
MAIN_LOG_SIZES = [3, 63, 60, 3, 3, 2, 8]  # + solver_status (7) for the MPC
MAIN_SYSTEMS = {
    "controller", "estimator", "goal_weight", "goals", "gravity_compensation", "joint_positions",
    "log", "log_mux", "operator", "plant", "safety", "scene_graph", "tool_sensor",
    "velocity_stage",
}  # fmt: skip


def ports(system):
    inputs = [system.get_input_port(i) for i in range(system.num_input_ports())]
    outputs = [system.get_output_port(i) for i in range(system.num_output_ports())]
    return {
        "inputs": [(p.get_name(), p.size()) for p in inputs],
        "outputs": [(p.get_name(), p.size()) for p in outputs],
    }


@pytest.mark.parametrize("controller", ["mpc", "teleop", "blend", "policy"])
def test_position_only_diagrams_have_exactly_the_old_ports(controller):
    maples = build_diagram(load_scenario(PICK), controller=controller)
    systems = {s.get_name(): s for s in maples.diagram.GetSystems()}
    assert set(systems) == MAIN_SYSTEMS
    for name, expected in MAIN_PORTS.items():
        assert ports(systems[name]) == expected, name
    block = ports(systems["controller"])
    assert block == {
        "inputs": MAIN_CONTROLLER_INPUTS,
        "outputs": MAIN_CONTROLLER_OUTPUTS[controller],
    }
    sizes = [size for _, size in ports(systems["log_mux"])["inputs"]]
    assert sizes == MAIN_LOG_SIZES + ([7] if controller == "mpc" else [])


def yaw_scenario():
    scenario = load_scenario(PICK_YAW)
    scenario.operator.synthetic.goal = 0  # goal 0: grasp yaw 20°, 4-fold
    return scenario


def test_teleop_with_a_recorded_yaw_turns_the_tool_to_it_through_180_degrees(tmp_path):
    """The operator turns from 0 to 200° in 4 s (through +180°, where the recording wraps to
    −160°; peak 1.6 rad/s, within ω_max) while reaching; the CSV goes in as a file, and
    trajectory.csv comes out with the yaw columns."""
    scenario = yaw_scenario()
    reach = make_operator_trajectory(scenario)
    t = np.arange(0.0, 5.0, 1.0 / 90.0)
    turn = math.radians(200.0) * minimum_jerk((t - 0.3) / 4.0)
    recording = OperatorTrajectory(
        t=t,
        positions=reach.position_at(reach.t[0] + t),
        yaw=np.remainder(turn + math.pi, 2 * math.pi) - math.pi,
    )
    csv = tmp_path / "operator.csv"
    write_operator_csv(csv, recording)
    out = tmp_path / "out"
    code = main(["simulate", str(PICK_YAW), "--controller", "teleop",
                 "--operator-csv", str(csv), "--out", str(out)])  # fmt: skip
    assert code == 0
    header = (out / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert header[-4:] == ["op_yaw", "ref_yaw", "robot_yaw", "omega"]
    table = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    robot_yaw, op_yaw, omega = table[:, 16], table[:, 14], table[:, 17]
    final = math.remainder(robot_yaw[-1] - math.radians(200.0), 2 * math.pi)
    assert abs(math.degrees(final)) < 0.5
    assert np.all(np.abs(omega) <= scenario.yaw.omega_max + 1e-12)
    lag = np.abs(np.remainder(robot_yaw - op_yaw + math.pi, 2 * math.pi) - math.pi)
    assert math.degrees(lag.max()) < 20.0  # it follows the turn, never the long way round
    assert (out / "yaw_time.png").is_file()
    metrics = json.loads((out / "metrics.json").read_text())
    assert "final_yaw_error_deg" in metrics and "grasp_success" in metrics


def test_blending_turns_to_the_nearest_grasp_yaw_near_a_goal_and_teleop_keeps_its_yaw():
    scenario = yaw_scenario()  # no yaw input: the synthetic operator has none
    blend = simulate(build_diagram(scenario, controller="blend")).log
    assert np.isnan(blend.operator_yaw).all()
    # Goal 0's grasp yaws are 20° + k·90°; the nearest to the start (0°) is 20°.
    assert math.degrees(blend.robot_yaw[-1]) == pytest.approx(20.0, abs=1.0)
    far = np.linalg.norm(blend.reference - arguments.goal_positions(scenario)[0], axis=1) > 0.15
    assert np.abs(np.degrees(blend.robot_yaw[far])).max() < 0.5  # no pull far from the goal
    teleop = simulate(build_diagram(scenario, controller="teleop")).log
    assert np.abs(np.degrees(teleop.robot_yaw)).max() < 0.5
    error = grasp_yaw_error(teleop.robot_yaw[-1], math.radians(20.0), 4)
    assert math.degrees(abs(error)) > 15.0


def test_a_controller_without_a_yaw_rate_leaves_the_yaw_at_rest():
    scenario = yaw_scenario()
    # The position-only MPC (in yaw mode the registry's mpc is the 4-D one): no yaw-rate output.
    position = dataclasses.replace(scenario, yaw=dataclasses.replace(scenario.yaw, enabled=False))
    block = controller_registry.build_controller(position, "mpc")
    assert not block.HasOutputPort("tool_yaw_rate_command")
    result = simulate(build_diagram(scenario, controller=block))
    log = result.log
    assert np.all(log.yaw_rate_command == 0.0)
    assert np.abs(np.degrees(log.robot_yaw)).max() < 0.5
    assert (
        np.linalg.norm(log.robot[-1] - arguments.goal_positions(scenario)[0]) < 0.01
    )  # it still works
    assert result.safety_summary()["nonfinite_yaw_rate"] == 0
