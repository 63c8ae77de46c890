"""The diagram in yaw mode, end to end, and the position-only diagram's ports as they were before
yaw mode existed (the port list below was printed from main at the commit this branch started
from, f30a90b).

- Direct teleop with a recorded yaw turns the tool to the operator's yaw, through ±180°.
- Linear blending near a goal turns the tool to that goal's nearest grasp yaw (the operator
  giving no yaw input); teleop then keeps the tool's yaw.
- A controller without ``tool_yaw_rate_command`` (the position-only MPC) leaves the yaw at rest.
"""

import dataclasses
import json
import math

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.diagram import build_diagram, make_operator_trajectory, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.yaw import grasp_yaw_error
from maples_drake.model.operators import OperatorTrajectory, minimum_jerk, write_operator_csv
from tests.support import PICK, REPO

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
