"""The shipped Panda in the whole diagram: every controller on ``diagrams/panda_pick.yaml`` through
``maples-drake simulate``, the evaluation's experiments on its robot (``--scenario``), and pick
and place with the 2F-85 on its flange.

Success is judged from the log against the goal the synthetic operator was built to reach; turned
start poses against Franka's published DH table (``support.panda_dh_pose``).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import (
    build_diagram,
    episode_pick_and_place,
    intended_goal_index,
    make_operator_trajectory,
    simulate,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.evaluation import experiments
from maples_drake.systems.task_phase import HOLD
from tests.support import PANDA_PICK, panda_dh_pose, scripted_pick


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(PANDA_PICK)


@pytest.mark.parametrize("controller", ["mpc", "policy", "blend", "teleop"])
def test_every_controller_reaches_the_goal_with_the_panda(scenario, controller, tmp_path, capsys):
    """docs/robots.md's example for each controller: the assisting ones end within the success radius
    of the operator's goal; direct teleop ends where the operator stopped (1-4 cm short)."""
    out = tmp_path / controller
    assert main(["simulate", str(PANDA_PICK), "--controller", controller, "--out", str(out)]) == 0
    assert "panda_pick" in capsys.readouterr().out
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    goal = arguments.goal_positions(scenario)[intended_goal_index(scenario)]
    robot, operator = rows[-1, 7:10], rows[-1, 1:4]
    if controller == "teleop":
        np.testing.assert_allclose(robot, operator, atol=3e-3)
    else:
        assert np.linalg.norm(robot - goal) < scenario.success_radius
        assert json.loads((out / "metrics.json").read_text())["success"] is True
    assert np.min(rows[:, 9]) >= -1e-6  # above the table throughout


def test_the_synthetic_operator_starts_at_the_pandas_home_tool_position(scenario):
    start = make_operator_trajectory(scenario).positions[0]
    np.testing.assert_allclose(
        start, panda_dh_pose(scenario.robot.home_positions)[:3, 3], atol=1e-12
    )


@pytest.mark.parametrize("angle", [90.0, -45.0, -180.0])
def test_rotated_start_turns_the_home_pose_about_the_base_axis(scenario, angle):
    """The Panda's joint 1 turns by the angle and joint 7 back, within the limits; its base
    cannot turn by 180° (±166°), so that angle has no start."""
    q = experiments.rotated_home(angle, scenario)
    if abs(angle) > 166.0:
        assert q is None
        return
    X = panda_dh_pose(np.array(q))
    c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    home = panda_dh_pose(scenario.robot.home_positions)
    np.testing.assert_allclose(X[:3, 3], np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ home[:3, 3])
    np.testing.assert_allclose(X[:3, :3], home[:3, :3], atol=1e-12)  # orientation kept


def test_evaluation_plan_runs_on_the_scenarios_robot(scenario):
    pick, packed = experiments.default_scenarios(PANDA_PICK)
    assert pick.robot == scenario.robot and packed.robot == scenario.robot
    assert packed.name == "packed_goals"
    planned = experiments.plan(
        ("mpc",), sizes=experiments.QUICK, scenario=pick, packed_scenario=packed
    )
    angles = {spec.rotation_deg for spec in planned["rotated"]}
    assert angles == {0.0, 90.0}  # QUICK's -180° is beyond the Panda's base joint
    for spec in planned["rotated"]:
        assert len(spec.robot_positions) == 7
    assert all(
        spec.scenario.robot.model == scenario.robot.model
        for specs in planned.values()
        for spec in specs
    )


# The drop box of models/scene/pick_scene.sdf: centred at (0.10, -0.45) for a home tool position
# at (0.45, 0), 0.20 m square outside with 0.01 m walls and floor; a 0.05 m block at rest on its
# floor has its centre 0.035 m up.
BOX_CENTRE, BOX_INSIDE_HALF, BLOCK, ON_THE_FLOOR = np.array([0.10, -0.45]), 0.09, 0.05, 0.035


@pytest.fixture(scope="module")
def panda_pick_and_place():
    """The pick-and-place experiment's scenario on the Panda: diagrams/pick_and_place.yaml (the
    2F-85, the place goal inside the drop box) with panda_pick.yaml's robot: section."""
    return experiments.default_pick_and_place_scenario(load_scenario(PANDA_PICK))


def test_the_grippers_fingers_close_square_to_the_blocks_on_the_panda(panda_pick_and_place):
    """Drake's own kinematics of the built diagram at home: the line between the two finger
    bodies runs along W x or W y, square to the blocks' faces, not across their corners (the
    Panda's flange frame has its x axis at -45°)."""
    maples = build_diagram(panda_pick_and_place, controller="teleop")
    plant = maples.robot.plant
    context = plant.CreateDefaultContext()
    instance = maples.robot.gripper_instance
    left, right = (
        plant.GetBodyByName(name, instance).EvalPoseInWorld(context).translation()
        for name in ("left_finger", "right_finger")
    )
    across = (right - left) / np.linalg.norm(right - left)
    assert np.max(np.abs(across[:2])) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("controller", ["mpc", "teleop", "policy"])
def test_the_panda_places_a_block_in_the_box(panda_pick_and_place, controller):
    """A scripted pick of block 1 carried over the box's wall at 0.20 m and let go inside it:
    the Panda's pads hold the block across two faces (the width is the block's 0.05 m, not its
    0.064-0.071 m across the corners, which slipped out on the way), and the block ends at rest
    on the box's floor."""
    scenario = copy.deepcopy(panda_pick_and_place)
    scenario.duration = 10.5
    operator = scripted_pick(scenario, carry_height=0.20)
    log = simulate(build_diagram(scenario, controller=controller, operator=operator)).log
    metrics = episode_pick_and_place(log, scenario)
    first = metrics["objects"][0]
    assert first["picked"] and first["placed"] and first["dropped"] == 0, first
    held = log.phase[:, 0] == HOLD
    assert np.abs(log.gripper_width[held] - BLOCK).max() < 0.002  # face to face
    end = log.objects[-1, 0]
    # The scene lies under the home tool position (Franka's DH product), as under the UR5's.
    box = BOX_CENTRE + panda_dh_pose(scenario.robot.home_positions)[:2, 3] - [0.45, 0.0]
    assert np.all(np.abs(end[:2] - box) < BOX_INSIDE_HALF - BLOCK / 2)
    assert end[2] == pytest.approx(ON_THE_FLOOR, abs=0.003)


def test_the_pick_and_place_files_goals_move_with_the_scene_on_the_panda(panda_pick_and_place):
    """The experiment files write their place goal and (rotated scene) grasp points in W for the
    UR5's scene; on the Panda they move with its scene, by its home's offset from (0.45, 0)
    (Franka's DH product), and so still lie over the drop box and on the blocks."""
    home = panda_dh_pose(panda_pick_and_place.robot.home_positions)[:3, 3]
    shift = np.array([home[0] - 0.45, home[1], 0.0])
    ur5 = experiments.default_pick_and_place_scenario()
    np.testing.assert_allclose(
        arguments.place_goals(panda_pick_and_place), arguments.place_goals(ur5) + shift, atol=1e-12
    )
    rotated = experiments.default_pick_and_place_yaw_scenario(load_scenario(PANDA_PICK))
    on_ur5 = experiments.default_pick_and_place_yaw_scenario()
    np.testing.assert_allclose(
        arguments.goal_positions(rotated), arguments.goal_positions(on_ur5) + shift, atol=1e-12
    )
    lower, upper = arguments.place_region(panda_pick_and_place)
    place = arguments.place_goals(panda_pick_and_place)[0]
    assert np.all(place[:2] > lower[:2]) and np.all(place[:2] < upper[:2])


def test_every_carry_to_the_box_stays_clear_of_the_pandas_joint_limits(panda_pick_and_place):
    """Along the straight line at the carry height (0.20 m) from over each block to over the
    place goal, followed continuously (each point's IK started from the last, checked with
    Franka's DH product), every joint keeps 0.2 rad from its limits. Under a 0.45 m home the
    elbow came within 0.16 rad on block 4's line, and a hand's few centimetres of curve took it
    to the limit, where the tool stopped."""
    scenario = panda_pick_and_place
    arm = arguments.tool_arm(scenario)
    flange = arguments.arm(scenario.robot)
    X_FT = flange.tool_pose(arm.home_positions).inverse() @ arm.tool_pose(arm.home_positions)
    lower, upper = arm.position_lower, arm.position_upper
    place = arguments.place_goals(scenario)[0]
    height = scenario.operator.synthetic.carry_height
    for block in arguments.goal_positions(scenario):
        q = arm.home_positions
        start, end = np.array([*block[:2], height]), np.array([*place[:2], height])
        for s in np.linspace(0.0, 1.0, 21):
            target = start + s * (end - start)
            q = arm.solve_ik(target, starts=[q], random_starts=0)
            assert q is not None, target
            X = panda_dh_pose(q) @ X_FT.GetAsMatrix4()  # the TCP by Franka's DH product
            np.testing.assert_allclose(X[:3, 3], target, atol=1e-8)
            assert np.min(np.minimum(q - lower, upper - q)) > 0.2, (target, q)


def test_the_pandas_servos_are_critically_damped_for_the_gripper_they_carry(panda_pick_and_place):
    """The PD gains installed on the simulated plant's arm actuators are ``M_ii ω²`` and
    ``2 M_ii ω`` with ``M_ii`` Drake's mass matrix of that plant (arm, mounted 2F-85, blocks) at
    home: each servo is critically damped for what it moves, the gripper included (16-117 %
    more than the bare arm's, which left the tool overshooting the speed limit by up to 17 %)."""
    maples = build_diagram(panda_pick_and_place, controller="teleop")
    plant, arm = maples.robot.plant, maples.robot.instance
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, arm, panda_pick_and_place.robot.home_positions)
    for name in ("left_finger_joint", "right_finger_joint"):  # open, as at the start
        joint = plant.GetJointByName(name, maples.robot.gripper_instance)
        joint.set_translation(context, panda_pick_and_place.gripper.max_width / 2)
    M = plant.CalcMassMatrix(context)
    omega = panda_pick_and_place.robot.servo_frequency
    bare = arguments.arm(panda_pick_and_place.robot).joint_inertias
    for index in plant.GetJointActuatorIndices(arm):
        actuator = plant.get_joint_actuator(index)
        i = actuator.joint().velocity_start()
        gains = actuator.get_controller_gains()
        assert gains.p == pytest.approx(M[i, i] * omega**2, rel=1e-9)
        assert gains.d == pytest.approx(2 * M[i, i] * omega, rel=1e-9)
        assert M[i, i] > 1.1 * bare[actuator.joint().velocity_start()]
