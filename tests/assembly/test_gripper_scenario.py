"""A scenario with a ``gripper:`` section and free blocks: grasp-point goals, the fingertips' table
plane, the operator's grip into the gripper, and bad gripper settings through the command line."""

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.model.operators import OperatorTrajectory
from maples_drake.model.robot import block_centres, pick_goals
from maples_drake.systems.operator_source import OperatorSource
from tests.support import REPO

PICK_GRIPPER = REPO / "diagrams" / "pick_gripper.yaml"


def test_with_a_gripper_the_goals_are_the_block_centres_and_the_plane_guards_the_fingertips():
    scenario = load_scenario(PICK_GRIPPER)
    np.testing.assert_array_equal(arguments.goal_positions(scenario), block_centres())
    np.testing.assert_allclose(block_centres()[:, 2], pick_goals()[:, 2] - 0.025)
    constraints = arguments.mpc_constraints(scenario)
    # The 2F-85's pads reach 0.019 m below the TCP: the TCP's plane is 0.019 m above the table.
    np.testing.assert_allclose(constraints.plane_offsets[0], 0.019, atol=1e-12)
    home = arguments.tool_arm(scenario).p_WT_home
    np.testing.assert_allclose(home, [0.45, 0.0, 0.30 - 0.145], atol=1e-12)


def test_the_operator_source_holds_the_grip_samples_on_its_clock():
    """Simulation time 0 is the trajectory's first sample; each grip sample is held (sampled at
    the period, never blended); a trajectory without grip has no grip port (the gripper stays
    open: the diagram feeds it 0)."""
    operator = OperatorTrajectory(
        t=[2.0, 2.5, 3.0], positions=np.zeros((3, 3)) + [0.45, 0, 0.3], grip=[0.0, 1.0, 1.0]
    )
    source = OperatorSource(trajectory=operator, period=0.02)
    context = source.CreateDefaultContext()
    port = source.GetOutputPort("grip_command")
    for t, expected in ((0.0, 0.0), (0.49, 0.0), (0.5, 1.0), (0.9, 1.0), (5.0, 1.0)):
        context.SetTime(t)
        assert port.Eval(context)[0] == expected
    assert not OperatorSource(trajectory=operator.with_grip(None)).HasOutputPort("grip_command")


@pytest.mark.parametrize(
    "section, field",
    [
        ("  tcp_frame: fingertips\n", "gripper.tcp_frame"),
        ("  model: no_such_gripper.sdf\n", "gripper.model"),
        ("  max_force: -5.0\n", "gripper.max_force"),
        ("  grip_force: 5.0\n", "gripper.grip_force"),
    ],
)
def test_a_bad_gripper_setting_is_one_line_exit_2_nothing_written(tmp_path, capsys, section, field):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text("controller: teleop\nduration: 0.5\ngripper:\n" + section)
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and str(scenario) in lines[0] and f"'{field}'" in lines[0], lines
    assert captured.out == ""
    assert not out.exists()
