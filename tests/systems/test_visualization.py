"""MaplesVisualizer alone: what it puts in the Meshcat scene for fixed inputs, the yaw bars of
yaw mode included."""

import math

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from maples_drake.model.goals import goals_vector
from maples_drake.systems.visualization import (
    ALIGNED_RGB,
    GOAL_ACTIVE,
    GOAL_IDLE,
    TOOL_YAW_RGB,
    MaplesVisualizer,
    YawOverlay,
    goal_colour,
)
from tests.support import cursor_in_scene, packed_floats, position_in_scene

GOALS = np.array([[0.4, 0.2, 0.05], [0.5, -0.2, 0.05]])
N = 4
BETA = 6.0
W_MIN = 1.0 / (1.0 + np.exp(BETA))


def test_goal_colour_runs_from_idle_to_active_with_the_weight():
    np.testing.assert_allclose(goal_colour(1.0, weight_min=W_MIN), GOAL_IDLE)
    np.testing.assert_allclose(goal_colour(W_MIN, weight_min=W_MIN), GOAL_ACTIVE)
    halfway = 0.5 * (1.0 + W_MIN)
    np.testing.assert_allclose(
        goal_colour(halfway, weight_min=W_MIN), 0.5 * (np.array(GOAL_IDLE) + GOAL_ACTIVE)
    )


def test_scene_has_goals_cursor_and_trail():
    meshcat = Meshcat()
    dut = MaplesVisualizer(meshcat=meshcat, num_goals=len(GOALS), horizon=N, beta=BETA)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("goals").FixValue(context, goals_vector(GOALS))
    cursor = np.array([0.42, 0.1, 0.2])
    dut.GetInputPort("operator_position").FixValue(context, cursor)
    dut.GetInputPort("tool_position").FixValue(context, [0.45, 0.0, 0.3])
    dut.GetInputPort("weight").FixValue(context, np.full(N + 1, 0.5))
    dut.GetInputPort("goal_index").FixValue(context, np.zeros(N + 1))
    simulator = Simulator(dut, context)
    simulator.Initialize()
    simulator.AdvanceTo(0.5)
    for path in ("goals/0", "goals/1", "cursor", "cursor_shadow", "trail", "trail_dots/0"):
        assert meshcat.HasPath(f"/maples/{path}"), path
    np.testing.assert_allclose(cursor_in_scene(meshcat), cursor, atol=1e-12)
    np.testing.assert_allclose(position_in_scene(meshcat, "/maples/goals/1"), GOALS[1])
    np.testing.assert_allclose(
        position_in_scene(meshcat, "/maples/cursor_shadow"), [0.42, 0.1, 0.001]
    )
    # The nearest goal (0) at w = 0.5 is half-way to the active colour; the other one is idle.
    colour0 = packed_floats(meshcat._GetPackedProperty("/maples/goals/0", "color"), "value")
    colour1 = packed_floats(meshcat._GetPackedProperty("/maples/goals/1", "color"), "value")
    np.testing.assert_allclose(colour0[:3], goal_colour(0.5, weight_min=W_MIN))
    np.testing.assert_allclose(colour1[:3], GOAL_IDLE)


def test_goal_spheres_follow_moving_goals_and_hide_masked_ones():
    meshcat = Meshcat()
    dut = MaplesVisualizer(meshcat=meshcat, num_goals=len(GOALS), horizon=N, beta=BETA)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("operator_position").FixValue(context, [0.42, 0.1, 0.2])
    dut.GetInputPort("tool_position").FixValue(context, [0.45, 0.0, 0.3])
    dut.GetInputPort("weight").FixValue(context, np.ones(N + 1))
    dut.GetInputPort("goal_index").FixValue(context, np.full(N + 1, -1.0))
    goals = dut.GetInputPort("goals")
    goals.FixValue(context, goals_vector(GOALS))
    simulator = Simulator(dut, context)
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    moved = GOALS + [[0.0, 0.05, 0.0], [0.01, 0.0, 0.0]]
    goals.FixValue(context, goals_vector(moved, valid=[True, False]))
    simulator.AdvanceTo(0.2)
    np.testing.assert_allclose(position_in_scene(meshcat, "/maples/goals/0"), moved[0])
    visible = meshcat._GetPackedProperty("/maples/goals/1", "visible")
    assert b"visible" in visible and visible.endswith(b"\xc2")  # msgpack False


def test_the_visualizer_shows_grasp_bars_and_colours_the_aligned_tool(meshcat):
    goals = np.array([[0.4, 0.2, 0.05], [0.5, -0.2, 0.05]])
    overlay = YawOverlay(
        goal_yaws=np.radians([30.0, 0.0]),
        goal_symmetries=np.array([4, 1]),
        align_tolerance=math.radians(5.0),
    )
    dut = MaplesVisualizer(meshcat=meshcat, num_goals=2, horizon=2, beta=6.0, yaw=overlay)
    context = dut.CreateDefaultContext()
    dut.GetInputPort("goals").FixValue(context, goals_vector(goals))
    dut.GetInputPort("operator_position").FixValue(context, [0.42, 0.1, 0.2])
    dut.GetInputPort("operator_yaw").FixValue(context, [math.nan])
    tool = dut.GetInputPort("tool_position")
    tool.FixValue(context, [0.41, 0.2, 0.06])  # nearest goal 0
    psi = dut.GetInputPort("tool_yaw")
    psi.FixValue(context, [math.radians(-58.0)])  # 2° from its grasp yaw −60°
    dut.GetInputPort("weight").FixValue(context, np.ones(3))
    dut.GetInputPort("goal_index").FixValue(context, np.zeros(3))
    simulator = Simulator(dut, context)
    simulator.Initialize()
    simulator.AdvanceTo(0.1)
    for k in range(4):
        assert meshcat.HasPath(f"/maples/grasp_yaws/0/{k}")
    assert meshcat.HasPath("/maples/grasp_yaws/1/0") and not meshcat.HasPath(
        "/maples/grasp_yaws/1/1"
    )
    np.testing.assert_allclose(position_in_scene(meshcat, "/maples/grasp_yaws/0"), goals[0])
    # The bar of grasp yaw 30° + 0: from the goal along the home x axis (−W y) turned by 30°.
    bar = np.array(position_in_scene(meshcat, "/maples/grasp_yaws/0/0"))
    angle = -math.pi / 2 + math.radians(30.0)
    np.testing.assert_allclose(bar, 0.03 * np.array([math.cos(angle), math.sin(angle), 0.0]))
    colour = packed_floats(meshcat._GetPackedProperty("/maples/tool_yaw", "color"), "value")
    np.testing.assert_allclose(colour[:3], ALIGNED_RGB)
    assert dut.tool_aligned is True
    psi.FixValue(context, [math.radians(-50.0)])  # 10° off
    simulator.AdvanceTo(0.2)
    colour = packed_floats(meshcat._GetPackedProperty("/maples/tool_yaw", "color"), "value")
    np.testing.assert_allclose(colour[:3], TOOL_YAW_RGB)
    visible = meshcat._GetPackedProperty("/maples/cursor_yaw", "visible")
    assert visible.endswith(b"\xc2")  # no yaw input: the cursor's bar is hidden
