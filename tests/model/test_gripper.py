"""The gripper model: the shipped 2F-85's frames and figures, and bad models or settings."""

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model.gripper import FULL_FORCE_TRAVEL, load_gripper
from maples_drake.model.robot import load_arm, with_tool_point


def test_the_shipped_gripper_has_its_published_figures():
    gripper = load_gripper()
    assert gripper.finger_joints == ("left_finger_joint", "right_finger_joint")
    np.testing.assert_allclose(gripper.X_AC.translation(), [0, 0, 0.145], atol=1e-15)
    assert gripper.max_width == 0.085  # the 2F-85's stroke
    # The pads (0.038 m tall, centred on the TCP) reach 0.019 m past it.
    assert gripper.fingertip_reach == pytest.approx(0.019, abs=1e-12)
    assert gripper.stiffness == pytest.approx(gripper.max_force / FULL_FORCE_TRAVEL)


def test_the_tool_point_of_an_arm_with_a_gripper_is_the_tcp():
    arm = load_arm()
    gripper = load_gripper()
    tool = with_tool_point(arm, gripper.X_AC)
    # Pointing down: the TCP is 0.145 m below the flange, straight down.
    np.testing.assert_allclose(tool.p_WT_home, arm.p_WT_home - [0, 0, 0.145], atol=1e-12)
    np.testing.assert_allclose(tool.R_WT_home.matrix(), arm.R_WT_home.matrix(), atol=1e-12)
    q = tool.solve_ik(np.array([0.4, -0.2, 0.025]))
    np.testing.assert_allclose(tool.tool_pose(q).translation(), [0.4, -0.2, 0.025], atol=1e-9)
    assert with_tool_point(arm, gripper.X_AC) is tool  # cached


GRIPPER_WITHOUT_FINGERS = """<?xml version="1.0"?>
<sdf version="1.9"><model name="paddle">
  <link name="base"><collision name="c"><geometry><box><size>0.1 0.1 0.1</size></box></geometry></collision></link>
  <frame name="tip" attached_to="base"><pose>0 0 0.1 0 0 0</pose></frame>
</model></sdf>
"""


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"tcp_frame": "fingertips"}, "gripper.tcp_frame"),
        ({"attach_frame": "flange"}, "gripper.attach_frame"),
        ({"model": "/no/such/gripper.sdf"}, "gripper.model"),
        ({"max_width": 0.2}, "gripper.max_width"),
        ({"max_force": 0.0}, "gripper.max_force"),
        ({"speed": float("nan")}, "gripper.speed"),
    ],
)
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(InputError) as raised:
        load_gripper(**kwargs)
    assert raised.value.field == field
    assert "\n" not in str(raised.value)


def test_a_model_without_the_named_frames_or_two_fingers_is_refused(tmp_path):
    path = tmp_path / "paddle.sdf"
    path.write_text(GRIPPER_WITHOUT_FINGERS)
    with pytest.raises(InputError, match="no frame 'tcp'") as raised:
        load_gripper(str(path), attach_frame="base", tcp_frame="tcp")
    assert raised.value.field == "gripper.tcp_frame"
    with pytest.raises(InputError, match="two prismatic finger joints") as raised:
        load_gripper(str(path), attach_frame="base", tcp_frame="tip")
    assert raised.value.field == "gripper.model"
    with pytest.raises(InputError, match="name the frame") as raised:
        load_gripper(str(path))
    assert raised.value.field == "gripper.attach_frame"
