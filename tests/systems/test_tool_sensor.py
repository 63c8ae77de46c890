"""ToolSensor against the closed-form DH forward kinematics and its finite difference."""

from __future__ import annotations

import numpy as np

from maples_drake.model import robot
from maples_drake.systems.robot_plant import ToolSensor
from tests.support import dh_tool_position, dh_tool_velocity


def test_tool_position_and_velocity():
    plant, _ = robot.make_ur5_kinematics_plant()
    dut = ToolSensor(plant=plant)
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
