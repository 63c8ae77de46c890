"""The scenario's ``robot:`` section: a model file by path or package, its frames, home and gains,
and the model-derived reach check; bad settings fail naming the field (exit 2 on the command
line, nothing written).

Independent answers: the Panda's published DH product (``support.panda_dh_pose``) and the UR5's
(``support.dh_pose``) with its link lengths.
"""

from __future__ import annotations

import math
import re
import shutil

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.framework import DiagramBuilder

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import add_scenario_robot
from maples_drake.assembly.scenario import load_scenario, validate_scenario
from maples_drake.assembly.schema import Goal, RobotConfig, Scenario
from maples_drake.base.errors import InputError
from tests.support import PANDA_PICK, REPO, dh_pose, panda_dh_pose

PANDA_URDF = REPO / "models" / "panda" / "panda.urdf"
PANDA_HOME = yaml.safe_load(PANDA_PICK.read_text())["robot"]["home_positions"]
UR5_SHOULDER = np.array([0.0, 0.0, 0.089159])  # (0, 0, d1) of UR's published DH table


def write_scenario(path, robot: dict, **extra) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({"name": "byo", "robot": robot, **extra}))


def without_transmissions(text: str) -> str:
    return re.sub(r"<transmission.*?</transmission>", "", text, flags=re.DOTALL)


# ---------------------------------------------------------------------------------------------
# A model by path or through a package map
# ---------------------------------------------------------------------------------------------


def test_relative_model_path_is_relative_to_the_scenario_file(tmp_path):
    """A copy of the Panda without <transmission> elements, two folders away: it loads, every
    joint gets an actuator, and the tool is where the published DH table puts it."""
    model = tmp_path / "robots" / "arm.urdf"
    model.parent.mkdir()
    model.write_text(without_transmissions(PANDA_URDF.read_text()))
    path = tmp_path / "scenarios" / "s.yaml"
    write_scenario(path, {"model": "../robots/arm.urdf", "home_positions": PANDA_HOME})
    robot = load_scenario(path).robot
    assert robot.model == str(model.resolve())
    arm = arguments.arm(robot)
    assert (arm.base_frame, arm.tool_frame) == ("panda_link0", "panda_link8")  # root and end link
    assert arm.plant.num_actuators() == 7
    np.testing.assert_allclose(arm.p_WT_home, panda_dh_pose(PANDA_HOME)[:3, 3], atol=1e-12)
    stiffness, damping = arguments.servo_gains(robot)
    np.testing.assert_allclose(stiffness, arm.joint_inertias * 50.0**2)
    added = add_scenario_robot(DiagramBuilder(), Scenario(robot=robot))
    assert added.plant.num_actuators() == 7


def test_package_map_resolves_the_model_and_the_files_it_uses(tmp_path):
    """``packages: {my_arm: ../pkgs/my_arm}``: the model is ``package://my_arm/...`` and its
    visual mesh is ``package://my_arm/meshes/...`` too."""
    package = tmp_path / "pkgs" / "my_arm"
    (package / "meshes").mkdir(parents=True)
    (package / "meshes" / "cube.obj").write_text(
        "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    )
    mesh = (
        '<visual><geometry><mesh filename="package://my_arm/meshes/cube.obj"/></geometry>'
        "</visual>\n  </link>"
    )
    text = PANDA_URDF.read_text().replace(
        "</link>", mesh, 1
    )  # the first link (panda_link0) gets the mesh
    (package / "arm.urdf").write_text(text)
    path = tmp_path / "scenarios" / "s.yaml"
    write_scenario(
        path,
        {
            "model": "package://my_arm/arm.urdf",
            "packages": {"my_arm": "../pkgs/my_arm"},
            "base_frame": "panda_link0",
            "tool_frame": "panda_link8",
            "home_positions": PANDA_HOME,
        },
    )
    robot = load_scenario(path).robot
    assert robot.packages == {"my_arm": str(package.resolve())}
    added = add_scenario_robot(DiagramBuilder(), Scenario(robot=robot))
    inspector = added.scene_graph.model_inspector()
    link0 = added.plant.GetBodyFrameIdOrThrow(added.plant.GetBodyByName("panda_link0").index())
    shapes = [type(inspector.GetShape(g)).__name__ for g in inspector.GetGeometries(link0)]
    assert "Mesh" in shapes
    q = np.array(PANDA_HOME) + 0.1
    np.testing.assert_allclose(
        arguments.arm(robot).tool_pose(q).GetAsMatrix4(), panda_dh_pose(q), atol=1e-9
    )


def test_default_robot_is_the_shipped_ur5():
    arm = arguments.arm(RobotConfig())
    assert arm.is_shipped_ur5 and arm.num_joints == 6
    np.testing.assert_allclose(arm.p_WT_home, dh_pose(arm.home_positions)[:3, 3], atol=1e-12)
    np.testing.assert_array_equal(arm.scene_offset, 0.0)  # the scene where it always was


# ---------------------------------------------------------------------------------------------
# Bad robot settings: InputError naming the field, exit 2 on the command line
# ---------------------------------------------------------------------------------------------

PANDA = {"model": str(PANDA_URDF), "home_positions": PANDA_HOME}
TWO_LINKS = """<robot name="two"><link name="a"/><link name="b"/>
<joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"""

BAD = {
    "missing model file": ({"model": "nowhere.urdf"}, "robot.model", "no model file"),
    "model that does not parse": ({"model": "broken.urdf"}, "robot.model", "cannot load"),
    "unknown package": (
        {"model": "package://no_such_package/arm.urdf"},
        "robot.model",
        "no_such_package",
    ),
    "missing package folder": (
        {"model": "package://p/arm.urdf", "packages": {"p": "gone"}},
        "robot.packages.p",
        "does not exist",
    ),
    "too few joints": ({"model": "two.urdf", "home_positions": [0.0]}, "robot.model", "at least 6"),
    "unknown tool frame": ({**PANDA, "tool_frame": "gripper"}, "robot.tool_frame", "panda_link8"),
    "unknown base frame": ({**PANDA, "base_frame": "floor"}, "robot.base_frame", "no frame"),
    "no home for a model": ({"model": str(PANDA_URDF)}, "robot.home_positions", "needs 7"),
    "too few home positions": (
        {**PANDA, "home_positions": PANDA_HOME[:6]},
        "robot.home_positions",
        "needs 7 joint angles",
    ),
    "home outside a limit": (
        {**PANDA, "home_positions": [0.0] * 7},
        "robot.home_positions",
        "panda_joint4",
    ),
    "too few gains": ({**PANDA, "stiffness": [100.0] * 6}, "robot.stiffness", "needs 7"),
    "too many gains": ({"damping": [10.0] * 7}, "robot.damping", "needs 6"),
    "negative gain": ({"stiffness": [100.0] * 5 + [-1.0]}, "robot.stiffness", "positive"),
    "zero servo frequency": ({"servo_frequency": 0.0}, "robot.servo_frequency", "positive"),
    "packages not a mapping": ({"packages": ["a"]}, "robot.packages", "mapping"),
}


@pytest.fixture
def bad_files(tmp_path):
    (tmp_path / "broken.urdf").write_text("<robot name='x'><link name='a'>")
    (tmp_path / "two.urdf").write_text(TWO_LINKS)
    return tmp_path


@pytest.mark.parametrize("name", list(BAD))
def test_bad_robot_setting_names_the_field(name, bad_files, capsys):
    robot, field, words = BAD[name]
    path = bad_files / "s.yaml"
    write_scenario(path, robot)
    with pytest.raises(InputError) as error:
        load_scenario(path)
    message = str(error.value)
    assert message.startswith(f"{path}: field '{field}':"), message
    assert words in message and "\n" not in message
    # The command line: exit 2, one line on stderr, nothing written.
    out = bad_files / "out"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.count("\n") == 1
    assert f"field '{field}'" in captured.err and not out.exists()


def test_evaluate_with_a_bad_scenario_exits_2(bad_files, capsys):
    path = bad_files / "s.yaml"
    write_scenario(path, {**PANDA, "tool_frame": "gripper"})
    out = bad_files / "evaluation"
    assert main(["evaluate", "--quick", "--scenario", str(path), "--out", str(out)]) == 2
    assert "field 'robot.tool_frame'" in capsys.readouterr().err and not out.exists()


# ---------------------------------------------------------------------------------------------
# The reach check: inverse kinematics at the home orientation
# ---------------------------------------------------------------------------------------------


def ur5_pointing_down(q1: float, q2: float, q3: float) -> np.ndarray:
    """UR5 joint positions with tool0 pointing down as at home (q2 + q3 + q4 = −π/2, q5 = −π/2,
    q6 = q1 − π), from UR's DH table."""
    return np.array([q1, q2, q3, -math.pi / 2 - q2 - q3, -math.pi / 2, q1 - math.pi])


@settings(max_examples=30, deadline=None)
@given(
    st.floats(-math.pi, math.pi),
    st.floats(-math.pi, 0.0),
    st.floats(0.3, 2.6),
)
def test_goals_the_ur5_reaches_pointing_down_pass(q1, q2, q3):
    """Any tool position of a pointing-down configuration (DH product) above the table passes."""
    goal = dh_pose(ur5_pointing_down(q1, q2, q3))[:3, 3]
    if goal[2] < 0.01 or np.linalg.norm(goal[:2]) < 0.15:  # below the table / inside the
        return  # wrist-offset cylinder around the base axis, where pointing down is singular
    validate_scenario(Scenario(goals=[Goal(position=list(goal))]))


#: An upper bound on the distance from the UR5's shoulder to tool0 in any configuration: the sum
#: of the lengths between consecutive DH frame origins after the shoulder, |a2| + |a3| + d4 + d5 +
#: d6 (UR's published 850 mm reach is conservative: pointing down it reaches ~0.9 m sideways).
UR5_LINKS_M = 0.425 + 0.39225 + 0.10915 + 0.09465 + 0.0823


@settings(max_examples=30, deadline=None)
@given(
    st.floats(UR5_LINKS_M + 0.01, 2.0),
    st.floats(-math.pi, math.pi),
    st.floats(0.0, 1.4),
)
def test_goals_beyond_every_ur5_configuration_fail(radius, azimuth, elevation):
    goal = UR5_SHOULDER + radius * np.array(
        [
            math.cos(elevation) * math.cos(azimuth),
            math.cos(elevation) * math.sin(azimuth),
            math.sin(elevation),
        ]
    )
    with pytest.raises(
        InputError, match=r"field 'goals\[0\]\.position': .* out of the arm's reach"
    ):
        validate_scenario(Scenario(goals=[Goal(position=list(goal))]))


def test_the_reach_check_is_the_arms_not_a_sphere():
    """Inside the old 0.85 m sphere but where tool0 cannot point down (on the base axis, inside
    the wrist-offset cylinder): rejected; outside it, sideways at shoulder height: accepted."""
    with pytest.raises(InputError, match="out of the arm's reach"):
        validate_scenario(Scenario(goals=[Goal(position=[0.0, 0.0, 0.3])]))
    validate_scenario(Scenario(goals=[Goal(position=[0.87, 0.0, 0.089159])]))


def test_a_goal_the_panda_cannot_reach_fails_naming_it(tmp_path):
    data = yaml.safe_load(PANDA_PICK.read_text())
    data["goals"] = [{"position": [0.5, 0.0, 0.05]}, {"position": [1.0, 0.0, 0.05]}]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(
        InputError, match=r"field 'goals\[1\]\.position': .* out of the arm's reach"
    ):
        load_scenario(path)


def test_shipped_panda_scenario_copy_loads_from_elsewhere(tmp_path):
    """The shipped scenario names its model by package URL, so a copy works anywhere."""
    shutil.copy(PANDA_PICK, tmp_path / "panda.yaml")
    assert arguments.arm(load_scenario(tmp_path / "panda.yaml").robot).num_joints == 7
