"""The arm plant with a gripper and free blocks (add_robot): a closed grasp holds a block, an open
one leaves it, the grip force stays at the force limit, and the bit-for-bit arm without them."""

import numpy as np
import pytest
from pydrake.multibody.plant import ContactResults
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from maples_drake.model.gripper import load_gripper
from maples_drake.model.robot import block_centres, load_arm, with_tool_point
from maples_drake.systems.robot_plant import add_robot

PLANT_TIME_STEP = 0.02  # the scenario default: one plant step per 50 Hz control step
MAX_FORCE = 60.0  # N, within the 2F-85's 20-235 N
# Close (0-0.6 s), lift 6 cm (0.6-0.9 s at 0.2 m/s), hold (0.9-2.9 s).
CLOSE, LIFT_END, HOLD_END = 0.6, 0.9, 2.9


def grasp_episode(grip: float):
    """Starts with the TCP at block 1's centre, the gripper open; commands ``grip`` from t = 0 and
    lifts. Returns (plant, context, robot, diagram context, simulator, block 1's pose in the TCP
    frame at the start of the hold)."""
    arm = load_arm()
    gripper = load_gripper(max_force=MAX_FORCE, speed=0.1)
    q0 = with_tool_point(arm, gripper.X_AC).solve_ik(block_centres()[0])
    stiffness, damping = arm.default_gains(50.0)
    builder = DiagramBuilder()
    robot = add_robot(
        builder,
        arm=arm,
        stiffness=stiffness,
        damping=damping,
        control_period=0.02,
        plant_time_step=PLANT_TIME_STEP,
        orientation_gain=5.0,
        joint_centering_gain=1.0,
        max_tracking_error=0.2,
        initial_positions=q0,
        gripper=gripper,
        free_blocks=True,
    )
    velocity = np.array([[0, 0, 0], [0, 0, 0.2], [0, 0, 0], [0, 0, 0]], dtype=float).T
    lift = builder.AddSystem(
        TrajectorySource(
            PiecewisePolynomial.ZeroOrderHold([0, CLOSE, LIFT_END, HOLD_END + 1], velocity)
        )
    )
    grip_source = builder.AddSystem(
        TrajectorySource(PiecewisePolynomial.ZeroOrderHold([0, HOLD_END + 1], [[grip, grip]]))
    )
    builder.Connect(lift.get_output_port(), robot.tool_velocity_command)
    builder.Connect(grip_source.get_output_port(), robot.grip_command)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    plant_context = robot.plant.GetMyContextFromRoot(context)
    simulator.AdvanceTo(LIFT_END + 0.05)
    return robot, context, plant_context, simulator


def block_in_tcp(robot, plant_context):
    tcp = robot.plant.GetFrameByName("tcp", robot.gripper_instance)
    X_WC = tcp.CalcPoseInWorld(plant_context)
    return X_WC.inverse() @ robot.blocks[0].EvalPoseInWorld(plant_context)


@pytest.fixture(scope="module")
def closed():
    robot, context, plant_context, simulator = grasp_episode(grip=1.0)
    X_start = block_in_tcp(robot, plant_context)
    simulator.AdvanceTo(HOLD_END)
    return robot, context, plant_context, X_start


def test_a_closed_grasp_holds_the_block_with_under_2_mm_slip_over_2_s(closed):
    robot, _, plant_context, X_start = closed
    X_end = block_in_tcp(robot, plant_context)
    slip = np.linalg.norm(X_end.translation() - X_start.translation())
    assert slip < 2e-3
    # Lifted with the TCP: 6 cm above its resting height (the block's centre at 0.025 m).
    assert robot.blocks[0].EvalPoseInWorld(plant_context).translation()[2] > 0.025 + 0.05


def test_the_grip_force_is_the_force_limit_and_never_more(closed):
    robot, context, plant_context, _ = closed
    # Independent of the servo: the contact force from each pad on the block.
    results = robot.plant.get_contact_results_output_port().Eval(plant_context)
    assert isinstance(results, ContactResults)
    inspector = robot.scene_graph.model_inspector()
    block_body = robot.blocks[0]
    normal_forces = []
    for i in range(results.num_hydroelastic_contacts()):
        info = results.hydroelastic_contact_info(i)
        surface = info.contact_surface()
        bodies = {
            robot.plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name()
            for g in (surface.id_M(), surface.id_N())
        }
        if block_body.name() in bodies and bodies & {"left_finger", "right_finger"}:
            # The closing axis is the TCP's x: the squeeze is the force's component along it.
            X_WC = robot.plant.GetFrameByName("tcp", robot.gripper_instance).CalcPoseInWorld(
                plant_context
            )
            normal_forces.append(abs(X_WC.rotation().col(0) @ info.F_Ac_W().translational()))
    assert len(normal_forces) == 2
    for force in normal_forces:
        assert 0.95 * MAX_FORCE < force <= MAX_FORCE * 1.001
    # The actuators' net force, which the plant clamps: at the limit, never past it.
    actuation = robot.plant.get_net_actuation_output_port(robot.gripper_instance).Eval(
        plant_context
    )
    assert np.all(np.abs(actuation) <= MAX_FORCE * (1 + 1e-12))
    gripper_context = robot.gripper.GetMyContextFromRoot(context)
    np.testing.assert_allclose(robot.grip_force.Eval(gripper_context), [MAX_FORCE], rtol=1e-9)


def test_the_closed_fingers_stop_at_the_block_width(closed):
    robot, context, plant_context, _ = closed
    width = robot.gripper_width.Eval(robot.gripper.GetMyContextFromRoot(context))[0]
    assert 0.048 < width < 0.050  # the 5 cm block, squeezed by the compliant pads


def test_an_open_gripper_does_not_carry_the_block():
    robot, _, plant_context, simulator = grasp_episode(grip=0.0)
    simulator.AdvanceTo(LIFT_END + 0.5)
    p_WB = robot.blocks[0].EvalPoseInWorld(plant_context).translation()
    np.testing.assert_allclose(p_WB, block_centres()[0], atol=2e-3)  # still on the table
    tcp = robot.plant.GetFrameByName("tcp", robot.gripper_instance)
    assert tcp.CalcPoseInWorld(plant_context).translation()[2] > 0.025 + 0.05  # the TCP rose


def test_the_free_blocks_rest_on_the_table():
    robot, _, plant_context, simulator = grasp_episode(grip=0.0)
    for block, centre in zip(robot.blocks, block_centres(), strict=True):
        np.testing.assert_allclose(
            block.EvalPoseInWorld(plant_context).translation(), centre, atol=1e-3
        )


def test_turned_free_blocks_rest_turned_where_the_scene_stands_them():
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

    from maples_drake.systems.robot_plant import add_scene_with_free_blocks

    yaws = np.radians([25.0, -35.0, 40.0, -20.0])  # diagrams/pick_rotated_blocks.yaml
    builder = DiagramBuilder()
    config = MultibodyPlantConfig(
        time_step=PLANT_TIME_STEP,
        discrete_contact_approximation="lagged",
        contact_model="hydroelastic_with_fallback",
    )
    plant, _ = AddMultibodyPlant(config, builder)
    blocks = add_scene_with_free_blocks(plant, block_yaws=yaws)
    plant.Finalize()
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.5)
    context = plant.GetMyContextFromRoot(simulator.get_context())
    for block, centre, yaw in zip(blocks, block_centres(), yaws, strict=True):
        X_WB = block.EvalPoseInWorld(context)
        np.testing.assert_allclose(X_WB.translation(), centre, atol=1e-3)
        R = X_WB.rotation().matrix()
        assert np.arctan2(R[1, 0], R[0, 0]) == pytest.approx(yaw, abs=1e-3)
        assert R[2, 2] == pytest.approx(1.0, abs=1e-6)  # still upright
