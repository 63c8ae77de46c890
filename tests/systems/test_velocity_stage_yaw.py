"""DifferentialIkVelocityStage in yaw mode: its joint velocities against Drake's
DoDifferentialInverseKinematics for the spatial velocity ``(ω e_z + k_R·(orientation error),
u)`` built here from the angle-axis of ``R_z(ψ_d) R_home R_WTᵀ``, the held yaw's integration,
and the tool's turn in closed loop against UR's DH table."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.math import SpatialVelocity
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from maples_drake.assembly.diagram import add_scenario_robot
from maples_drake.assembly.schema import Scenario
from maples_drake.model import robot
from maples_drake.systems.velocity_stage import DifferentialIkVelocityStage
from tests.support import dh_pose

PERIOD = 0.02
K_R = 5.0
HOME = robot.UR5_HOME_POSITIONS


def dh_yaw(q):
    """The tool's twist about W z from home, from the DH product (pointing down: exact)."""
    R = dh_pose(q)[:3, :3] @ robot.R_WT_DOWN.matrix().T
    return math.atan2(R[1, 0] - R[0, 1], R[0, 0] + R[1, 1])


def drake_qp_velocity(q, psi_d, omega, u):
    """Drake's differential-IK answer for the target spatial velocity of the yaw-mode stage."""
    plant, _ = robot.make_ur5_kinematics_plant()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    frame = plant.GetFrameByName(robot.TOOL_FRAME)
    R_WT = frame.CalcRotationMatrixInWorld(context)
    R_d = RotationMatrix.MakeZRotation(psi_d) @ robot.R_WT_DOWN
    error = AngleAxis((R_d @ R_WT.inverse()).matrix())
    feedback = K_R * math.sin(error.angle()) * error.axis()  # k_R · vee of the antisymmetric part
    V = SpatialVelocity(w=np.array([0.0, 0.0, omega]) + feedback, v=np.asarray(u, float))
    params = DifferentialInverseKinematicsParameters(6, 6)
    params.set_time_step(PERIOD)
    params.set_joint_position_limits(
        (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
    )
    params.set_joint_velocity_limits(
        (plant.GetVelocityLowerLimits(), plant.GetVelocityUpperLimits())
    )
    result = DoDifferentialInverseKinematics(plant, context, V.get_coeffs(), frame, params)
    return result.joint_velocities.reshape(6), V.get_coeffs()


def stage_step(dut, context, q, psi_d, omega, u):
    dut.SetDesiredPositions(context, q)
    dut.SetDesiredYaw(context, psi_d)
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.asarray(u, float))
    dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [omega])
    dut.ExecuteForcedEvents(context)
    x = dut.GetOutputPort("desired_state").Eval(context)
    return x[:6].copy(), x[6:].copy(), dut.desired_yaw(context)


@pytest.fixture(scope="module", params=[True, False], ids=["closed_form", "qp_always"])
def stage(request):
    dut = DifferentialIkVelocityStage(
        period=PERIOD, orientation_gain=K_R, yaw=True, use_closed_form=request.param
    )
    return dut, dut.CreateDefaultContext()


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6),
    st.floats(-math.pi, math.pi),
    st.floats(-2.0, 2.0),
    st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3),
)
def test_joint_velocities_are_drakes_differential_ik_of_the_yaw_target(stage, dq, psi_d, w, u):
    dut, context = stage
    q = HOME + np.array(dq)
    q_next, v, psi_next = stage_step(dut, context, q, psi_d, w, u)
    expected, V = drake_qp_velocity(q, psi_d, w, u)
    np.testing.assert_allclose(v, expected, atol=1e-9)
    np.testing.assert_allclose(q_next, q + PERIOD * v, atol=1e-15)
    # J(q) v is the target scaled by α (1 unless a joint speed limit binds; a large yaw error
    # such as ψ_d − ψ = 3 rad asks for more): the DH product's finite difference along v.
    scale = dut.GetOutputPort("status").Eval(context)[0]
    eps = 1e-6
    twist = (dh_pose(q + eps * v)[:3, :3] @ dh_pose(q - eps * v)[:3, :3].T - np.eye(3)) / (2 * eps)
    omega = np.array([twist[2, 1], twist[0, 2], twist[1, 0]])
    np.testing.assert_allclose(omega, scale * V[:3], atol=1e-5)
    expected_yaw = math.remainder(psi_d + scale * PERIOD * w, 2 * math.pi)
    assert math.remainder(psi_next - expected_yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def test_a_constant_yaw_rate_turns_the_tool_about_the_vertical():
    dut = DifferentialIkVelocityStage(period=PERIOD, orientation_gain=K_R, yaw=True)
    context = dut.CreateDefaultContext()
    dut.SetDesiredPositions(context, HOME)
    q, psi = HOME, 0.0
    for _ in range(100):  # 2 s at 1.2 rad/s: through +π
        q, _, psi = stage_step(dut, context, q, psi, 1.2, np.zeros(3))
    X = dh_pose(q)
    assert math.remainder(dh_yaw(q) - 2.4, 2 * math.pi) == pytest.approx(0.0, abs=1e-3)
    assert psi == pytest.approx(math.remainder(2.4, 2 * math.pi), abs=1e-12)
    np.testing.assert_allclose(X[:3, 2], [0.0, 0.0, -1.0], atol=1e-4)  # still pointing down
    np.testing.assert_allclose(X[:3, 3], robot.p_WT_HOME, atol=1e-4)  # and in place


def test_held_yaw_starts_and_restarts_from_the_measured_joints():
    dut = DifferentialIkVelocityStage(period=PERIOD, yaw=True, max_tracking_error=0.2)
    context = dut.CreateDefaultContext()
    turned = HOME + np.array([0.4, 0, 0, 0, 0, 0])  # pan: the tool turned by +0.4 about W z
    dut.GetInputPort("joint_position_measured").FixValue(context, turned)
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [0.0])
    dut.ExecuteInitializationEvents(context)
    assert dut.desired_yaw(context) == pytest.approx(0.4, abs=1e-12)
    far = HOME + np.array([0, 0, 0, 0, 0, -0.5])  # wrist 3: a yaw of +0.5, 0.5 rad behind
    dut.GetInputPort("joint_position_measured").FixValue(context, far)
    dut.ExecuteForcedEvents(context)  # restarts from the arm
    assert dut.desired_yaw(context) == pytest.approx(0.5, abs=1e-9)


def test_position_only_stage_has_no_yaw_input():
    dut = DifferentialIkVelocityStage(period=PERIOD)
    names = [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())]
    assert names == ["tool_velocity_command", "joint_position_measured"]
    assert dut.num_discrete_state_groups() == 2


def test_closed_loop_plant_turns_at_the_commanded_yaw_rate():
    builder = DiagramBuilder()
    scenario = Scenario(control_period=PERIOD)
    scenario.yaw.enabled = True
    ur5 = add_scenario_robot(builder, scenario)
    builder.Connect(
        builder.AddSystem(ConstantVectorSource([0.03, 0.0, 0.0])).get_output_port(),
        ur5.tool_velocity_command,
    )
    builder.Connect(
        builder.AddSystem(ConstantVectorSource([0.8])).get_output_port(),
        ur5.tool_yaw_rate_command,
    )
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    root = simulator.get_context()
    q = ur5.plant.GetPositions(ur5.plant.GetMyContextFromRoot(root))
    assert dh_yaw(q) == pytest.approx(0.8, abs=0.03)  # ~one step of lag
    np.testing.assert_allclose(dh_pose(q)[:3, 2], [0, 0, -1], atol=1e-3)
    np.testing.assert_allclose(dh_pose(q)[:3, 3], robot.p_WT_HOME + [0.03, 0, 0], atol=2e-3)
    measured = ur5.tool_yaw.Eval(ur5.tool_sensor.GetMyContextFromRoot(root))[0]
    assert measured == pytest.approx(dh_yaw(q), abs=1e-12)
