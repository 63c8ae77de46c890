"""The shipped UR5 and pick scene against UR's published parameters and a closed-form DH product.

The forward kinematics (``support.dh_pose``) is the standard Denavit-Hartenberg product written
from the published table, independently of the URDF's link frames.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.parsing import PackageMap, Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from maples_drake.model import robot
from tests.support import dh_pose

# Universal Robots' published UR5 (CB3) link masses (the DH table is in support.py).
LINK_MASSES = {
    "shoulder_link": 3.7,
    "upper_arm_link": 8.393,
    "forearm_link": 2.275,
    "wrist_1_link": 1.219,
    "wrist_2_link": 1.219,
    "wrist_3_link": 0.1879,
}
MODELS = Path(__file__).resolve().parents[2] / "models"


@pytest.fixture(scope="module")
def ur5():
    plant, instance = robot.make_ur5_kinematics_plant()
    return plant, instance, plant.CreateDefaultContext()


def test_ur5_loads_offline_from_its_package():
    plant = MultibodyPlant(time_step=0.0)
    parser = Parser(plant)
    parser.package_map().AddMap(robot.make_package_map())
    (instance,) = parser.AddModels(url="package://maples_drake_models/ur5/ur5.urdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", instance))
    plant.Finalize()
    assert plant.num_positions() == 6
    assert plant.HasFrameNamed("tool0")
    assert robot.make_package_map().GetPackageNames() == ["maples_drake_models"]


def test_package_map_points_at_the_models_folder():
    package_map = PackageMap.MakeEmpty()
    package_map.Add("maples_drake_models", str(robot.models_directory()))
    assert Path(package_map.GetPath("maples_drake_models")).resolve() == MODELS.resolve()


def test_models_folder_can_be_overridden(tmp_path, monkeypatch):
    copy = tmp_path / "models"
    shutil.copytree(MODELS, copy)
    monkeypatch.setenv("MAPLES_DRAKE_MODELS", str(copy))
    assert robot.models_directory() == copy
    plant = MultibodyPlant(time_step=0.0)
    robot.add_ur5(plant)
    plant.Finalize()
    assert plant.num_positions() == 6


def test_model_files_name_no_network_package():
    files = [p for p in MODELS.rglob("*") if p.suffix in {".urdf", ".sdf", ".xml", ".yaml"}]
    assert len(files) >= 3
    for path in files:
        text = path.read_text()
        assert "package://drake_models" not in text, path
        for url in text.split("package://")[1:]:
            assert url.startswith("maples_drake_models/"), path


def test_tool0_pose_equals_the_dh_product(ur5):
    plant, _, context = ur5
    rng = np.random.default_rng(7)
    for q in [np.zeros(6), *rng.uniform(-np.pi, np.pi, size=(10, 6))]:
        plant.SetPositions(context, q)
        X_WT = robot.tool_pose(plant, context).GetAsMatrix4()
        np.testing.assert_allclose(X_WT, dh_pose(q), atol=1e-9)
        np.testing.assert_allclose(
            robot.tool_position(plant, context), dh_pose(q)[:3, 3], atol=1e-9
        )


def test_masses_and_limits_are_the_published_ones(ur5):
    plant, instance, _ = ur5
    for name, mass in LINK_MASSES.items():
        assert plant.GetBodyByName(name, instance).default_mass() == pytest.approx(mass, abs=1e-12)
    moving = sum(plant.GetBodyByName(n, instance).default_mass() for n in LINK_MASSES)
    assert moving == pytest.approx(16.9939, abs=1e-9)
    assert plant.CalcTotalMass(plant.CreateDefaultContext(), [instance]) == pytest.approx(
        16.9939 + 4.0, abs=1e-9
    )  # plus the 4 kg base
    np.testing.assert_array_equal(plant.GetPositionLowerLimits(), np.full(6, -2 * np.pi))
    np.testing.assert_array_equal(plant.GetPositionUpperLimits(), np.full(6, 2 * np.pi))
    np.testing.assert_array_equal(plant.GetVelocityUpperLimits(), np.full(6, 3.15))
    np.testing.assert_array_equal(plant.GetVelocityLowerLimits(), np.full(6, -3.15))
    np.testing.assert_array_equal(plant.GetEffortUpperLimits(), [150, 150, 150, 28, 28, 28])
    assert [plant.get_joint(j).name() for j in plant.GetJointIndices(instance)][:6] == list(
        robot.UR5_JOINT_NAMES
    )


def test_home_points_the_tool_down_above_the_table():
    X = dh_pose(robot.UR5_HOME_POSITIONS)
    np.testing.assert_allclose(X[:3, 2], [0.0, 0.0, -1.0], atol=1e-12)  # tool z down
    np.testing.assert_allclose(X[:3, :3], robot.R_WT_DOWN.matrix(), atol=1e-12)
    np.testing.assert_allclose(X[:3, 3], robot.p_WT_HOME, atol=1e-12)
    n, d = robot.table_plane()
    assert n @ X[:3, 3] - d == pytest.approx(0.30)


def test_default_positions_are_home(ur5):
    plant, _, _ = ur5
    np.testing.assert_array_equal(plant.GetDefaultPositions(), robot.UR5_HOME_POSITIONS)


def test_table_plane_is_the_base_plane():
    n, d = robot.table_plane()
    np.testing.assert_allclose(n, [0.0, 0.0, 1.0], atol=1e-15)
    assert d == pytest.approx(0.0, abs=1e-15)


def test_four_goals_rest_on_the_table_in_front_and_apart():
    goals = robot.pick_goals()
    assert goals.shape == (4, 3)
    n, d = robot.table_plane()
    np.testing.assert_allclose(goals @ n - d, 0.05, atol=1e-12)  # tops of 5 cm cubes
    assert np.all(goals[:, 0] > 0.3)  # in front of the robot
    gaps = np.linalg.norm(goals[:, None] - goals[None], axis=-1)[np.triu_indices(4, 1)]
    assert gaps.min() > 0.1  # farther apart than the goal-weight switch radius
    drop = robot.drop_box_position()
    assert np.linalg.norm(goals - drop, axis=1).min() > 0.2


def test_each_goal_is_reachable_with_the_tool_down(ur5):
    """Newton's method on the pose error from home converges at every goal, within the limits."""
    plant, _, context = ur5
    frame_T, frame_W = plant.GetFrameByName("tool0"), plant.world_frame()
    R_d = robot.R_WT_DOWN.matrix()
    for goal in robot.pick_goals():
        q = robot.UR5_HOME_POSITIONS.copy()
        for _ in range(30):
            X = dh_pose(q)
            E = R_d @ X[:3, :3].T
            theta = 0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
            error = np.concatenate([theta, goal - X[:3, 3]])
            plant.SetPositions(context, q)
            J = plant.CalcJacobianSpatialVelocity(
                context, JacobianWrtVariable.kV, frame_T, np.zeros(3), frame_W, frame_W
            )
            q = q + np.linalg.solve(J, error)
        X = dh_pose(q)
        np.testing.assert_allclose(X[:3, 3], goal, atol=1e-9)
        np.testing.assert_allclose(X[:3, 2], [0, 0, -1], atol=1e-9)
        assert np.all(np.abs(q) < 2 * np.pi)
        assert np.min(np.linalg.svd(J, compute_uv=False)) > 0.01  # not at a singularity


def test_pick_scene_is_static():
    plant = MultibodyPlant(time_step=0.01)
    robot.add_ur5(plant)
    robot.add_pick_scene(plant)
    plant.Finalize()
    assert plant.num_positions() == 6  # only the arm moves


def test_diagram_plant_shows_the_scene_as_world_geometry_with_nothing_to_collide():
    """add_robot copies the scene's visual geometry onto the world body, at the scene's poses."""
    from pydrake.geometry import Role
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from maples_drake.assembly.diagram import add_scenario_robot
    from maples_drake.assembly.schema import Scenario

    robot_plant = add_scenario_robot(DiagramBuilder(), Scenario())
    plant, inspector = robot_plant.plant, robot_plant.scene_graph.model_inspector()
    assert plant.num_bodies() == robot.make_ur5_kinematics_plant()[0].num_bodies()  # no scene
    assert inspector.GetAllGeometryIds(Role.kProximity) == []
    world = plant.GetBodyFrameIdOrThrow(plant.world_body().index())
    shown = {
        inspector.GetName(g): inspector.GetPoseInFrame(g).GetAsMatrix4()
        for g in inspector.GetAllGeometryIds(Role.kIllustration)
        if inspector.GetFrameId(g) == world
    }

    builder = DiagramBuilder()
    scene_plant, scene_graph = AddMultibodyPlantSceneGraph(builder, time_step=0.0)
    scene = robot.add_pick_scene(scene_plant)
    scene_plant.Finalize()
    context = scene_plant.CreateDefaultContext()
    expected = {}
    for index in scene_plant.GetBodyIndices(scene):
        body = scene_plant.get_body(index)
        for g in scene_plant.GetVisualGeometriesForBody(body):
            name = f"pick_scene::{body.name()}::{scene_graph.model_inspector().GetName(g)}"
            X_WG = body.EvalPoseInWorld(context) @ scene_graph.model_inspector().GetPoseInFrame(g)
            expected[name] = X_WG.GetAsMatrix4()
    assert len(expected) >= 10 and shown.keys() == expected.keys()
    for name, X_WG in expected.items():
        np.testing.assert_allclose(shown[name], X_WG, atol=1e-15)
