"""The shipped Panda against Franka's published kinematic table and limits, Gaz et al.'s inertial
parameters, and what the package derives from a model (home pose, joint inertias, gains).

The forward kinematics (``support.panda_dh_pose``) is the Craig (modified) DH product written out
from Franka's table, independently of the URDF's link frames; the joint inertias are summed body by body from Drake's
body poses and spatial inertias, independently of the mass matrix.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.multibody.tree import RevoluteJoint

from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model import robot
from tests.support import PANDA_PICK, panda_dh_pose

# Franka's published limits of the Panda.
Q_MIN = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
Q_MAX = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
DQ_MAX = [2.1750, 2.1750, 2.1750, 2.1750, 2.6100, 2.6100, 2.6100]
TAU_MAX = [87, 87, 87, 87, 12, 12, 12]
# Gaz et al. 2019 (RA-L), supplementary tables VIII-IX: link masses (kg).
MASSES = [4.970684, 0.646926, 3.228604, 3.587895, 1.225946, 1.666555, 0.735522]


@pytest.fixture(scope="module")
def panda() -> robot.Arm:
    return arguments.arm(load_scenario(PANDA_PICK).robot)


def test_panda_loads_offline_from_its_package(panda):
    assert panda.model == "package://maples_drake_models/panda/panda.urdf"
    assert panda.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert (panda.base_frame, panda.tool_frame) == ("panda_link0", "panda_link8")
    assert panda.plant.num_actuators() == 7


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=7, max_size=7))
def test_flange_pose_equals_the_published_dh_product(panda, fractions):
    """Random configurations across the joint limits: Drake's tool pose is the DH product."""
    lower, upper = np.array(Q_MIN), np.array(Q_MAX)
    q = 0.5 * (lower + upper) + 0.5 * (upper - lower) * np.array(fractions)
    np.testing.assert_allclose(panda.tool_pose(q).GetAsMatrix4(), panda_dh_pose(q), atol=1e-9)


def test_limits_and_masses_are_the_published_ones(panda):
    plant = panda.plant
    np.testing.assert_array_equal(panda.position_lower, Q_MIN)
    np.testing.assert_array_equal(panda.position_upper, Q_MAX)
    np.testing.assert_array_equal(panda.velocity_upper, DQ_MAX)
    np.testing.assert_array_equal(panda.velocity_lower, -np.array(DQ_MAX))
    np.testing.assert_array_equal(plant.GetEffortUpperLimits(), TAU_MAX)
    for i, mass in enumerate(MASSES, start=1):
        assert plant.GetBodyByName(f"panda_link{i}").default_mass() == pytest.approx(
            mass, abs=1e-12
        )


def test_home_points_the_flange_down_above_the_blocks(panda):
    X = panda_dh_pose(panda.home_positions)
    np.testing.assert_allclose(X[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)  # flange z down
    np.testing.assert_allclose(X[:3, 3], [0.55, 0.0, 0.30], atol=1e-12)
    np.testing.assert_allclose(panda.p_WT_home, X[:3, 3], atol=1e-12)
    np.testing.assert_allclose(panda.R_WT_home.matrix(), X[:3, :3], atol=1e-12)
    # The UR5's pick scene, 0.10 m further out: within the Panda's reach along every carry.
    np.testing.assert_allclose(panda.scene_offset, [0.10, 0.0, 0.0], atol=1e-12)


def test_home_tool_position_is_the_forward_kinematics_of_any_home(tmp_path):
    """``home_positions`` decide the operator's start and the held orientation."""
    q = [0.3, -0.5, 0.2, -2.2, 0.1, 1.9, 0.4]
    data = yaml.safe_load(PANDA_PICK.read_text())
    data["robot"]["home_positions"] = q
    data["goals"] = [{"position": [0.45, 0.1, 0.1]}]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    arm = arguments.arm(load_scenario(path).robot)
    X = panda_dh_pose(q)
    np.testing.assert_allclose(arm.p_WT_home, X[:3, 3], atol=1e-12)
    np.testing.assert_allclose(arm.R_WT_home.matrix(), X[:3, :3], atol=1e-12)
    np.testing.assert_allclose(arm.scene_offset, [X[0, 3] - 0.45, X[1, 3], 0.0], atol=1e-12)


def composite_joint_inertias(arm: robot.Arm, q: np.ndarray) -> np.ndarray:
    """(n,) each joint's inertia about its axis, everything outboard of it rigid: Σ over bodies
    of ``m |a × (p_com − p_joint)|² + aᵀ R I_com Rᵀ a``, plus the rotor's reflected inertia."""
    plant = arm.plant
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    joints = [plant.GetJointByName(name) for name in arm.joint_names]
    inertias = []
    for joint in joints:
        assert isinstance(joint, RevoluteJoint)
        X_WJ = joint.frame_on_child().CalcPoseInWorld(context)
        axis = X_WJ.rotation() @ joint.revolute_axis()
        outboard = plant.GetBodiesKinematicallyAffectedBy([joint.index()])
        total = 0.0
        for index in outboard:
            body = plant.get_body(index)
            M_BBo_B = body.CalcSpatialInertiaInBodyFrame(context)
            X_WB = body.EvalPoseInWorld(context)
            mass = M_BBo_B.get_mass()
            p_com = X_WB @ M_BBo_B.get_com()
            I_com = M_BBo_B.Shift(M_BBo_B.get_com()).CalcRotationalInertia().CopyToFullMatrix3()
            R = X_WB.rotation().matrix()
            r = np.cross(axis, p_com - X_WJ.translation())
            total += mass * r @ r + axis @ R @ I_com @ R.T @ axis
        (actuator,) = [
            plant.get_joint_actuator(a)
            for a in plant.GetJointActuatorIndices()
            if plant.get_joint_actuator(a).joint().name() == joint.name()
        ]
        total += actuator.default_rotor_inertia() * actuator.default_gear_ratio() ** 2
        inertias.append(total)
    return np.array(inertias)


@pytest.mark.parametrize("name", ["panda", "ur5"])
def test_default_gains_are_the_servo_law_of_the_home_inertias(panda, name):
    arm = panda if name == "panda" else robot.load_arm()
    inertias = composite_joint_inertias(arm, arm.home_positions)
    np.testing.assert_allclose(arm.joint_inertias, inertias, rtol=1e-12, atol=1e-15)
    omega = 40.0
    if name == "panda":
        kp, kd = arm.default_gains(omega)
        np.testing.assert_allclose(kp, inertias * omega**2, rtol=1e-12)
        np.testing.assert_allclose(kd, 2 * inertias * omega, rtol=1e-12)
    else:
        # The UR5 keeps its tuned gains; the derivation at ω = 50 rad/s agrees within 4 % for
        # joints 2-6, and the base joint's tuned gain is about twice its home inertia's.
        kp, kd = arm.default_gains(omega)
        np.testing.assert_array_equal(kp, robot.UR5_STIFFNESS)
        np.testing.assert_array_equal(kd, robot.UR5_DAMPING)
        derived = inertias * 50.0**2
        np.testing.assert_allclose(derived[1:], robot.UR5_STIFFNESS[1:], rtol=0.04)
        assert robot.UR5_STIFFNESS[0] / derived[0] == pytest.approx(2.0, rel=0.03)


def test_each_block_is_reachable_with_the_flange_down(panda):
    """The IK of each goal at the home orientation, checked with the DH product (the blocks of
    the pick scene, which lies 0.10 m further out for the Panda)."""
    goals = arguments.goal_positions(load_scenario(PANDA_PICK))
    np.testing.assert_allclose(goals, robot.pick_goals() + [0.10, 0.0, 0.0], atol=1e-12)
    for goal in goals:
        q = panda.solve_ik(goal)
        assert q is not None
        X = panda_dh_pose(q)
        np.testing.assert_allclose(X[:3, 3], goal, atol=1e-9)
        np.testing.assert_allclose(X[:3, :3], panda.R_WT_home.matrix(), atol=1e-9)
        assert np.all(np.array(Q_MIN) <= q) and np.all(q <= np.array(Q_MAX))
