"""ToolSensor against the closed-form DH forward kinematics and its finite difference."""

from __future__ import annotations

import numpy as np

from maples_drake import robot
from maples_drake.systems.robot_plant import ToolSensor

DH_D = np.array([0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823])
DH_A = np.array([0.0, -0.425, -0.39225, 0.0, 0.0, 0.0])
DH_ALPHA = np.array([np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0])


def dh_position(q: np.ndarray) -> np.ndarray:
    X = np.eye(4)
    for qi, d, a, alpha in zip(q, DH_D, DH_A, DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        X = X @ np.array(
            [
                [ct, -st * ca, st * sa, a * ct],
                [st, ct * ca, -ct * sa, a * st],
                [0, sa, ca, d],
                [0, 0, 0, 1],
            ]
        )
    return X[:3, 3]


def test_tool_position_and_velocity():
    plant, _ = robot.make_ur5_kinematics_plant()
    dut = ToolSensor(plant=plant)
    context = dut.CreateDefaultContext()
    rng = np.random.default_rng(3)
    for _ in range(5):
        q, v = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-1.0, 1.0, 6)
        dut.GetInputPort("plant_state").FixValue(context, np.concatenate([q, v]))
        np.testing.assert_allclose(
            dut.GetOutputPort("tool_position").Eval(context), dh_position(q), atol=1e-12
        )
        eps = 1e-6
        fd = (dh_position(q + eps * v) - dh_position(q - eps * v)) / (2 * eps)
        np.testing.assert_allclose(dut.GetOutputPort("tool_velocity").Eval(context), fd, atol=1e-8)
