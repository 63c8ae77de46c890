"""ToolSensor against the closed-form DH forward kinematics and its finite difference, and its
tool_yaw (yaw mode) against the closed form of the UR5's joints and the DH table.

For the UR5 pointing down (``q2 + q3 + q4 = −π/2``, ``q5 = −π/2``) the shoulder pan turns the tool
about W z and wrist 3 turns it about its own axis, −W z, so its yaw from home is
``wrap((q1 − q1_home) − (q6 − q6_home))``; for any configuration it is the twist about W z of the
rotation from the home orientation, here computed from UR's published DH table (support.dh_pose)
by way of a quaternion's ``2 atan2(q_z, q_w)``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydrake.common.eigen_geometry import Quaternion

from maples_drake.model import robot
from maples_drake.systems.robot_plant import ToolSensor
from tests.support import dh_pose, dh_tool_position, dh_tool_velocity

HOME = robot.UR5_HOME_POSITIONS
joint = st.floats(-math.pi, math.pi)


def make_sensor(yaw: bool) -> ToolSensor:
    """The UR5's sensor; in yaw mode it also measures the yaw from the tool-down home."""
    plant, _ = robot.make_ur5_kinematics_plant()
    return ToolSensor(plant=plant, **(dict(R_WT_home=robot.R_WT_DOWN) if yaw else {}))


@pytest.mark.parametrize("yaw", [False, True])
def test_output_ports(yaw):
    dut = make_sensor(yaw)
    names = [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())]
    assert names == ["tool_position", "tool_velocity"] + ["tool_yaw"] * yaw


@pytest.mark.parametrize("yaw", [False, True])
def test_tool_position_and_velocity(yaw):
    dut = make_sensor(yaw)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-1.0, 1.0, 6)
        dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, v]))
        np.testing.assert_allclose(
            dut.GetOutputPort("tool_position").Eval(context), dh_tool_position(q), atol=1e-12
        )
        np.testing.assert_allclose(
            dut.GetOutputPort("tool_velocity").Eval(context), dh_tool_velocity(q, v), atol=1e-8
        )


# ---------------------------------------------------------------------------------------------
# Yaw mode: tool_yaw
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sensor():
    dut = make_sensor(yaw=True)
    return dut, dut.CreateDefaultContext()


def measured_yaw(sensor, q):
    dut, context = sensor
    dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, np.zeros(6)]))
    return float(dut.GetOutputPort("tool_yaw").Eval(context)[0])


@given(joint, st.floats(-2.5, -0.5), st.floats(0.5, 2.5), joint)
def test_pointing_down_the_yaw_is_pan_minus_wrist_3(sensor, q1, q2, q3, q6):
    q = np.array([q1, q2, q3, -math.pi / 2 - q2 - q3, -math.pi / 2, q6])
    expected = math.remainder((q1 - HOME[0]) - (q6 - HOME[5]), 2 * math.pi)
    psi = measured_yaw(sensor, q)
    assert -math.pi < psi <= math.pi
    assert math.remainder(psi - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


@given(st.lists(joint, min_size=6, max_size=6))
def test_any_configuration_gives_the_twist_of_the_dh_rotation_from_home(sensor, q):
    q = np.array(q)
    R = dh_pose(q)[:3, :3] @ dh_pose(HOME)[:3, :3].T
    quaternion = Quaternion(R / np.cbrt(np.linalg.det(R)))
    if math.hypot(quaternion.w(), quaternion.z()) < 1e-6:
        return  # a half turn about a horizontal axis: no twist is defined
    expected = 2.0 * math.atan2(quaternion.z(), quaternion.w())
    psi = measured_yaw(sensor, q)
    assert math.remainder(psi - expected, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
