"""DifferentialIkVelocityStage against closed-form DH kinematics, then in closed loop with the plant.

The expected tool motion comes from the standard DH product of UR's published table (not from
Drake) and its finite differences; for the redundant Panda from Franka's published Craig DH table
and against Drake's differential-IK QP with its nullspace objective. In yaw mode the joint
velocities are checked against Drake's DoDifferentialInverseKinematics for the spatial velocity
``(ω e_z + k_R·(orientation error), u)`` built here from the angle-axis of
``R_z(ψ_d) R_home R_WTᵀ``, with the held yaw's integration and the tool's turn in closed loop
against UR's DH table.
"""

from __future__ import annotations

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

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import add_scenario_robot
from maples_drake.assembly.schema import RobotConfig, Scenario
from maples_drake.model import robot
from maples_drake.systems.velocity_stage import DifferentialIkVelocityStage
from tests.support import dh_pose, dh_tool_velocity, panda_dh_pose

PERIOD = 0.02
V_MAX = 3.15
HOME = robot.UR5_HOME_POSITIONS


def rotation_angle(R: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def step(dut, context, command, q_d=None):
    """One update from desired positions ``q_d``; returns (q_d before, q_d after, v_d, status)."""
    if q_d is not None:
        dut.SetDesiredPositions(context, q_d)
    before = dut.GetOutputPort("desired_state").Eval(context)[:6].copy()
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.asarray(command, float))
    dut.ExecuteForcedEvents(context)
    after = dut.GetOutputPort("desired_state").Eval(context)
    return (
        before,
        after[:6].copy(),
        after[6:].copy(),
        dut.GetOutputPort("status").Eval(context).copy(),
    )


@pytest.fixture(params=[True, False], ids=["closed_form", "qp_always"])
def dut(request):
    return DifferentialIkVelocityStage(period=PERIOD, use_closed_form=request.param)


@pytest.mark.parametrize("yaw", [False, True])
def test_ports(yaw):
    dut = DifferentialIkVelocityStage(period=PERIOD, yaw=yaw)
    inputs = [(dut.get_input_port(i).get_name(), dut.get_input_port(i).size())
              for i in range(dut.num_input_ports())]  # fmt: skip
    assert (
        inputs
        == [("tool_velocity_command", 3), ("joint_position_measured", 6)]
        + [("tool_yaw_rate_command", 1)] * yaw
    )
    outputs = [(dut.get_output_port(i).get_name(), dut.get_output_port(i).size())
               for i in range(dut.num_output_ports())]  # fmt: skip
    assert outputs == [("desired_state", 12), ("status", 2)]
    assert dut.num_discrete_state_groups() == 2 + yaw  # yaw mode: the held yaw
    for name in ("desired_state", "status"):  # no algebraic loop through the stage
        for port in range(dut.num_input_ports()):
            assert not dut.HasDirectFeedthrough(port, dut.GetOutputPort(name).get_index())


def test_small_command_moves_the_tool_at_that_velocity(dut):
    context = dut.CreateDefaultContext()
    command = np.array([0.05, -0.03, 0.02])
    q0, q1, v, status = step(dut, context, command, q_d=HOME)
    np.testing.assert_allclose(dh_tool_velocity(q0, v), command, atol=1e-8)  # J(q0) v = command
    np.testing.assert_allclose(q1, q0 + PERIOD * v, atol=1e-15)
    # Over the whole update the integrated displacement matches to second order in the step.
    displacement = dh_pose(q1)[:3, 3] - dh_pose(q0)[:3, 3]
    np.testing.assert_allclose(displacement / PERIOD, command, atol=1e-4)
    np.testing.assert_allclose(dh_pose(q1)[:3, 2], [0, 0, -1], atol=1e-5)  # still pointing down
    np.testing.assert_allclose(status, [1.0, 0.0], atol=1e-9)


def test_many_updates_follow_a_straight_line(dut):
    context = dut.CreateDefaultContext()
    dut.SetDesiredPositions(context, HOME)
    command = np.array([-0.04, 0.06, -0.05])
    for _ in range(50):  # 1 s
        step(dut, context, command)
    q = dut.GetOutputPort("desired_state").Eval(context)[:6]
    X = dh_pose(q)
    np.testing.assert_allclose(X[:3, 3], robot.p_WT_HOME + 50 * PERIOD * command, atol=2e-4)
    np.testing.assert_allclose(X[:3, :3], robot.R_WT_DOWN.matrix(), atol=1e-4)


def test_zero_command_holds_still(dut):
    context = dut.CreateDefaultContext()
    q0, q1, v, status = step(dut, context, np.zeros(3), q_d=HOME)
    np.testing.assert_allclose(v, 0.0, atol=1e-9)
    np.testing.assert_allclose(q1, HOME, atol=1e-12)
    np.testing.assert_allclose(status, [1.0, 0.0])


def test_orientation_error_decays_at_the_feedback_rate():
    k_R = 5.0
    dut = DifferentialIkVelocityStage(period=PERIOD, orientation_gain=k_R)
    context = dut.CreateDefaultContext()
    q_twisted = HOME + np.array([0, 0, 0, 0, 0, 0.05])  # tool turned 0.05 rad about its axis
    R_d = robot.R_WT_DOWN.matrix()
    theta0 = rotation_angle(R_d @ dh_pose(q_twisted)[:3, :3].T)
    assert theta0 == pytest.approx(0.05, abs=1e-12)
    _, q1, _, _ = step(dut, context, np.zeros(3), q_d=q_twisted)
    theta1 = rotation_angle(R_d @ dh_pose(q1)[:3, :3].T)
    # ω = k_R sin θ about the error axis, integrated over one period
    assert theta1 == pytest.approx(theta0 - k_R * PERIOD * np.sin(theta0), abs=1e-5)
    np.testing.assert_allclose(dh_pose(q1)[:3, 3], dh_pose(q_twisted)[:3, 3], atol=1e-6)


def test_too_fast_a_command_is_scaled_along_its_direction(dut):
    context = dut.CreateDefaultContext()
    command = np.array([2.0, -1.0, 0.5])  # needs joint speeds beyond 3.15 rad/s
    _, _, v, status = step(dut, context, command, q_d=HOME)
    achieved = dh_tool_velocity(HOME, v)
    scale = np.linalg.norm(achieved) / np.linalg.norm(command)
    assert 0.1 < scale < 1.0
    np.testing.assert_allclose(achieved, scale * command, atol=1e-6)  # parallel, not larger
    assert np.max(np.abs(v)) <= V_MAX + 1e-9
    assert np.max(np.abs(v)) == pytest.approx(V_MAX, abs=1e-6)  # a speed limit is what binds
    assert status[0] == pytest.approx(scale, abs=1e-6)
    assert status[1] == 0.0


def test_joint_speeds_never_exceed_the_limit():
    dut = DifferentialIkVelocityStage(period=PERIOD)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(11)
    dut.SetDesiredPositions(context, HOME)
    for _ in range(40):
        _, _, v, status = step(dut, context, rng.normal(0.0, 1.0, 3))
        assert np.max(np.abs(v)) <= V_MAX + 1e-9
        assert 0.0 <= status[0] <= 1.0


@pytest.mark.parametrize("use_closed_form", [True, False])
def test_pushing_a_stretched_arm_outwards_reports_stuck(use_closed_form):
    q_stretched = np.array([np.pi, 0.0, 0.0, -np.pi / 2, -np.pi / 2, 0.0])  # arm straight along +x
    X = dh_pose(q_stretched)
    stage = DifferentialIkVelocityStage(
        period=PERIOD,
        R_WT_desired=RotationMatrix(X[:3, :3]),
        use_closed_form=use_closed_form,
    )
    context = stage.CreateDefaultContext()
    _, _, v, status = step(stage, context, [0.1, 0.0, 0.0], q_d=q_stretched)
    assert status[1] == 1.0
    assert status[0] < 0.01
    assert np.linalg.norm(dh_tool_velocity(q_stretched, v)) < 1e-3


def test_starts_from_the_measured_joints():
    dut = DifferentialIkVelocityStage(period=PERIOD)
    context = dut.CreateDefaultContext()
    q_measured = HOME + np.array([0.1, -0.05, 0.02, 0.0, 0.03, -0.1])
    dut.GetInputPort("joint_position_measured").FixValue(context, q_measured)
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.ExecuteInitializationEvents(context)
    np.testing.assert_array_equal(
        dut.GetOutputPort("desired_state").Eval(context), np.concatenate([q_measured, np.zeros(6)])
    )


def test_restarts_from_the_measurement_only_past_the_tracking_limit():
    dut = DifferentialIkVelocityStage(period=PERIOD, max_tracking_error=0.2)
    context = dut.CreateDefaultContext()
    command = np.array([0.02, 0.0, 0.0])
    near = HOME + np.array([0.1, 0, 0, 0, 0, 0])
    dut.GetInputPort("joint_position_measured").FixValue(context, near)
    q0, q1, v, _ = step(dut, context, command, q_d=HOME)
    np.testing.assert_allclose(q1 - PERIOD * v, HOME, atol=1e-15)  # kept its own q_d
    far = HOME + np.array([0.3, 0, 0, 0, 0, 0])
    dut.GetInputPort("joint_position_measured").FixValue(context, far)
    q0, q1, v, _ = step(dut, context, command, q_d=HOME)
    np.testing.assert_allclose(q1 - PERIOD * v, far, atol=1e-15)  # restarted from the arm


@pytest.mark.parametrize("plant_time_step", [0.01, 0.02])
def test_closed_loop_plant_follows_a_constant_tool_velocity(plant_time_step):
    builder = DiagramBuilder()
    config = RobotConfig(plant_time_step=plant_time_step)
    ur5 = add_scenario_robot(builder, Scenario(robot=config, control_period=PERIOD))
    command = np.array([0.06, -0.04, -0.05])
    source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(source.get_output_port(), ur5.tool_velocity_command)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    root = simulator.get_mutable_context()
    duration = 1.0
    simulator.AdvanceTo(duration)

    q = ur5.plant.GetPositions(ur5.plant.GetMyContextFromRoot(root))
    X = dh_pose(q)
    expected = robot.p_WT_HOME + duration * command
    np.testing.assert_allclose(X[:3, 3], expected, atol=2e-3)  # the arm got there (~1 step lag)
    np.testing.assert_allclose(X[:3, 2], [0, 0, -1], atol=1e-4)  # still pointing down
    sensor_context = ur5.tool_sensor.GetMyContextFromRoot(root)
    np.testing.assert_allclose(ur5.tool_position.Eval(sensor_context), X[:3, 3], atol=1e-12)
    np.testing.assert_allclose(ur5.tool_velocity.Eval(sensor_context), command, atol=5e-3)
    stage_context = ur5.velocity_stage.GetMyContextFromRoot(root)
    np.testing.assert_allclose(ur5.status.Eval(stage_context), [1.0, 0.0])


# ---------------------------------------------------------------------------------------------
# A redundant arm: the shipped Panda (7 joints)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def panda():
    from maples_drake.assembly.scenario import load_scenario
    from tests.support import PANDA_PICK

    return arguments.arm(load_scenario(PANDA_PICK).robot)


def panda_stage(panda, **kwargs):
    return DifferentialIkVelocityStage(
        plant=panda.plant,
        frame_name=panda.tool_frame,
        R_WT_desired=panda.R_WT_home,
        period=PERIOD,
        initial_positions=panda.home_positions,
        **kwargs,
    )


def panda_step(dut, context, command, q_d):
    dut.SetDesiredPositions(context, q_d)
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.asarray(command, float))
    dut.ExecuteForcedEvents(context)
    x = dut.GetOutputPort("desired_state").Eval(context)
    return x[:7].copy(), x[7:].copy(), dut.GetOutputPort("status").Eval(context).copy()


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(-0.5, 0.5), min_size=7, max_size=7),
    st.lists(st.floats(-0.5, 0.5), min_size=7, max_size=7),
    st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3),
    st.floats(0.0, 3.0),
)
def test_redundant_closed_form_is_drakes_qp_answer(panda, dq, dq_nominal, command, gain):
    """Closed form (least-norm + nullspace step) against DoDifferentialInverseKinematics with its
    nullspace objective, wherever the closed form was used (it never called the QP: about half
    of these cases; in the others a limit is active and the stage's answer is the QP's)."""
    from unittest import mock

    import maples_drake.systems.velocity_stage as velocity_stage

    q = panda.home_positions + np.array(dq)
    nominal = panda.home_positions + np.array(dq_nominal)
    closed = panda_stage(panda, nominal_positions=nominal, joint_centering_gain=gain)
    qp = panda_stage(
        panda, nominal_positions=nominal, joint_centering_gain=gain, use_closed_form=False
    )
    real_qp = velocity_stage.DoDifferentialInverseKinematics
    with mock.patch.object(velocity_stage, "DoDifferentialInverseKinematics") as called:
        called.side_effect = real_qp
        q1, v, status = panda_step(closed, closed.CreateDefaultContext(), command, q)
    q1_qp, v_qp, status_qp = panda_step(qp, qp.CreateDefaultContext(), command, q)
    if called.called:  # a limit was active: the update went to the QP itself
        np.testing.assert_allclose(v, v_qp, atol=1e-12)
        return
    np.testing.assert_allclose(status, [1.0, 0.0])
    if np.allclose(v, v_qp, atol=1e-9):  # (agrees to ~1e-14 in practice)
        np.testing.assert_allclose(q1, q1_qp, atol=1e-11)
        np.testing.assert_allclose(status_qp, [1.0, 0.0], atol=1e-6)
    else:  # Drake's QP stopped short of the optimum (near a joint speed limit, e.g.
        # v7 = -2.608 of 2.61 rad/s, J v off the target by 8e-3): the closed form is then checked
        # as the exact optimum instead. It meets every limit with α = 1 and has zero nullspace
        # cost, the least value the program's objective can take, so no answer is better.
        assert_exact_optimum(panda, q, nominal, gain, np.array(command), v)
    # The tool moves at the command (finite differences of the published DH product).
    eps = 1e-6
    tool = (panda_dh_pose(q + eps * v)[:3, 3] - panda_dh_pose(q - eps * v)[:3, 3]) / (2 * eps)
    R_d, R = panda.R_WT_home.matrix(), panda_dh_pose(q)[:3, :3]
    if np.allclose(R_d, R, atol=1e-12):
        np.testing.assert_allclose(tool, command, atol=1e-6)


def assert_exact_optimum(panda, q, nominal, gain, command, v):
    """``v`` is feasible with α = 1 (joint speed and next-position limits, ``J v = V`` for the
    target ``V = [k_R sin θ · axis; command]``, θ and axis those of ``R_home R_WTᵀ``, k_R = 5 /s
    the default) and its nullspace cost ``|P (v − K (q_nominal − q))|`` is zero (P from scipy's
    null_space of J)."""
    import scipy.linalg
    from pydrake.common.eigen_geometry import AngleAxis
    from pydrake.multibody.tree import JacobianWrtVariable

    plant = panda.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    frame = plant.GetFrameByName(panda.tool_frame)
    J = plant.CalcJacobianSpatialVelocity(
        context,
        JacobianWrtVariable.kV,
        frame,
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    R_WT = frame.CalcRotationMatrixInWorld(context)
    error = AngleAxis((panda.R_WT_home @ R_WT.inverse()).matrix())
    V = np.concatenate([5.0 * np.sin(error.angle()) * error.axis(), command])
    np.testing.assert_allclose(J @ v, V, atol=1e-12)  # the whole target, α = 1
    assert np.all(np.abs(v) <= plant.GetVelocityUpperLimits())
    q_next = q + PERIOD * v
    assert np.all(plant.GetPositionLowerLimits() <= q_next)
    assert np.all(q_next <= plant.GetPositionUpperLimits())
    P = scipy.linalg.null_space(J).T
    np.testing.assert_allclose(P @ (v - gain * (nominal - q)), 0.0, atol=1e-12)


def test_redundant_arm_moves_in_its_nullspace_towards_the_nominal_pose(panda):
    """A zero command from a pose off the nominal one in the nullspace: the tool stays, the
    joints approach the nominal pose."""
    dut = panda_stage(panda, joint_centering_gain=2.0)
    context = dut.CreateDefaultContext()
    q = panda.solve_ik(panda.p_WT_home, starts=[panda.home_positions + [0.3, 0, -0.3, 0, 0, 0, 0]])
    assert q is not None and np.linalg.norm(q - panda.home_positions) > 0.05
    eps = 1e-6
    for _ in range(25):
        q_next, v, _ = panda_step(dut, context, np.zeros(3), q)
        assert np.linalg.norm(v) > 1e-3  # it moves ...
        tool = (panda_dh_pose(q + eps * v)[:3, 3] - panda_dh_pose(q - eps * v)[:3, 3]) / (2 * eps)
        np.testing.assert_allclose(tool, 0.0, atol=1e-8)  # ... but not the tool ...
        assert np.linalg.norm(q_next - panda.home_positions) < np.linalg.norm(
            q - panda.home_positions
        )  # ... towards the nominal pose
        q = q_next
    np.testing.assert_allclose(panda_dh_pose(q)[:3, 3], panda.p_WT_home, atol=1e-4)  # Euler steps


@pytest.mark.parametrize(
    "joint, start, side", [(0, 2.80, "upper"), (5, 0.05, "lower")], ids=["joint1", "joint6"]
)
def test_joint_limits_read_from_the_model_hold_while_the_command_pushes_past_them(
    panda, joint, start, side
):
    """Franka's published limits, written out here. From a pose near one of them the tool is
    driven, for 2 s, the way that joint moves it: q_d reaches the limit and stays on it, every
    joint stays within its limits and speeds (the other joints take over or the arm stops)."""
    q_min = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
    q_max = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
    dq_max = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
    q = panda.home_positions.copy()
    q[joint] = start
    X = panda_dh_pose(q)
    eps = 1e-6  # the tool's velocity per unit speed of that joint (DH finite difference)
    e = np.eye(7)[joint] * (1.0 if side == "upper" else -1.0)
    direction = (panda_dh_pose(q + eps * e)[:3, 3] - panda_dh_pose(q - eps * e)[:3, 3]) / (2 * eps)
    command = 0.3 * direction / np.linalg.norm(direction)
    dut = DifferentialIkVelocityStage(
        plant=panda.plant,
        frame_name=panda.tool_frame,
        R_WT_desired=RotationMatrix(X[:3, :3]),
        period=PERIOD,
        initial_positions=q,
    )
    context = dut.CreateDefaultContext()
    limit = q_max[joint] if side == "upper" else q_min[joint]
    on_limit = 0
    for _ in range(100):
        q, v, _ = panda_step(dut, context, command, q)
        assert np.all(q_min <= q) and np.all(q <= q_max), q
        assert np.all(np.abs(v) <= dq_max + 1e-12)
        on_limit += abs(q[joint] - limit) < 1e-6
    assert on_limit > 20  # it got there and stayed
    assert q[joint] == pytest.approx(limit, abs=1e-6)


def test_closed_loop_panda_follows_a_constant_tool_velocity(panda):
    from maples_drake.assembly.scenario import load_scenario
    from tests.support import PANDA_PICK

    builder = DiagramBuilder()
    scenario = load_scenario(PANDA_PICK)
    assert scenario.control_period == PERIOD
    arm = add_scenario_robot(builder, scenario)
    command = np.array([0.06, -0.04, -0.05])
    source = builder.AddSystem(ConstantVectorSource(command))
    builder.Connect(source.get_output_port(), arm.tool_velocity_command)
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    simulator.AdvanceTo(1.0)
    root = simulator.get_mutable_context()
    q = arm.plant.GetPositions(arm.plant.GetMyContextFromRoot(root))
    X = panda_dh_pose(q)
    np.testing.assert_allclose(X[:3, 3], panda.p_WT_home + command, atol=2e-3)
    np.testing.assert_allclose(X[:3, :3], panda.R_WT_home.matrix(), atol=1e-3)
    sensor_context = arm.tool_sensor.GetMyContextFromRoot(root)
    np.testing.assert_allclose(arm.tool_position.Eval(sensor_context), X[:3, 3], atol=1e-12)
    np.testing.assert_allclose(arm.tool_velocity.Eval(sensor_context), command, atol=5e-3)


# ---------------------------------------------------------------------------------------------
# Yaw mode: the tool's turn about the vertical
# ---------------------------------------------------------------------------------------------


K_R = 5.0  # orientation gain of the yaw tests (1/s)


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
