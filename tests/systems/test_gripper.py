"""GripperController: the width set point's rule, and its ports against the plant's fingers."""

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant

from maples_drake.model.gripper import add_gripper, load_gripper
from maples_drake.systems.gripper import GripperController, width_set_point


def test_the_set_point_moves_at_the_speed_towards_the_commanded_width():
    # 0.085 m open, grip 1 → target 0: one 20 ms period at 0.1 m/s moves 2 mm.
    w, rate = width_set_point(0.085, 1.0, max_width=0.085, speed=0.1, period=0.02)
    assert (w, rate) == (pytest.approx(0.083), pytest.approx(-0.1))
    # Half grip → 0.0425 m; within one step of it, the set point lands on it.
    w, rate = width_set_point(0.0430, 0.5, max_width=0.085, speed=0.1, period=0.02)
    assert (w, rate) == (pytest.approx(0.0425), pytest.approx(-0.0005 / 0.02))
    # Out of range clips, NaN holds.
    assert width_set_point(0.01, 7.0, max_width=0.085, speed=0.1, period=0.02)[0] == 0.008
    assert width_set_point(0.01, -1.0, max_width=0.085, speed=0.1, period=0.02)[0] == 0.012
    assert width_set_point(0.01, np.nan, max_width=0.085, speed=0.1, period=0.02) == (0.01, 0.0)


def test_measured_width_and_force_through_the_ports_against_the_plant():
    gripper = load_gripper(max_force=50.0)
    plant = MultibodyPlant(time_step=0.01)
    instance = add_gripper(plant, gripper, frame_T=plant.world_frame())
    plant.Finalize()
    plant_context = plant.CreateDefaultContext()
    # The plant's default: open, both fingers at half the width.
    np.testing.assert_allclose(plant.GetPositions(plant_context, instance), [0.0425, 0.0425])
    left, right = (plant.GetJointByName(name, instance) for name in gripper.finger_joints)
    left.set_translation(plant_context, 0.011)
    right.set_translation(plant_context, 0.013)
    # Independent of the block: the distance between the pads' inner faces, from the geometry
    # (left pad inner face at x = −q₁ in the gripper frame, right at +q₂).
    X_GL = plant.GetBodyByName("left_finger", instance).EvalPoseInWorld(plant_context)
    X_GR = plant.GetBodyByName("right_finger", instance).EvalPoseInWorld(plant_context)
    expected = X_GR.translation()[0] - X_GL.translation()[0]

    dut = GripperController(gripper=gripper, period=0.02)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("grip_command").FixValue(context, [0.0])
    dut.GetInputPort("finger_state").FixValue(
        context, plant.GetPositionsAndVelocities(plant_context, instance)
    )
    dut.GetInputPort("finger_actuation").FixValue(context, [-50.0, -30.0])
    np.testing.assert_allclose(
        dut.GetOutputPort("measured_width").Eval(context), [expected], rtol=1e-12
    )
    np.testing.assert_allclose(
        dut.GetOutputPort("measured_width").Eval(context), [0.024], rtol=1e-12
    )
    np.testing.assert_allclose(dut.GetOutputPort("grip_force").Eval(context), [40.0])
    # Starts open and at rest: each finger's set point is half the open width.
    np.testing.assert_allclose(
        dut.GetOutputPort("finger_desired_state").Eval(context), [0.0425, 0.0425, 0, 0]
    )


def test_closing_the_desired_state_runs_midway_through_each_period():
    gripper = load_gripper(speed=0.1)
    dut = GripperController(gripper=gripper, period=0.02)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("grip_command").FixValue(context, [1.0])
    state = dut.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(state.get_vector().value())
    # The set point went 0.085 → 0.083 m over the period: its midpoint 0.084 m, 0.042 m a finger.
    np.testing.assert_allclose(
        dut.GetOutputPort("finger_desired_state").Eval(context),
        [0.042, 0.042, -0.05, -0.05],
        rtol=1e-12,
    )
