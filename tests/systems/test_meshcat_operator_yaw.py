"""The live operator's yaw (MeshcatOperatorSource in yaw mode) and the visualizer's yaw bars:
Meshcat input simulated through Meshcat's own websocket handler (key presses, the yaw slider, a
gamepad), the cursor's yaw compared with the documented rules worked out here."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from maples_drake.assembly.schema import LiveInput
from maples_drake.model.goals import goals_vector
from maples_drake.systems.meshcat_operator import (
    YAW_KEYS,
    YAW_SLIDER,
    MeshcatOperatorSource,
    gamepad_yaw_rate,
)
from maples_drake.systems.visualization import (
    ALIGNED_RGB,
    TOOL_YAW_RGB,
    MaplesVisualizer,
    YawOverlay,
)
from tests.support import packb, packed_floats, position_in_scene

H = 0.02
START = np.array([0.45, 0.0, 0.30])
CONFIG = LiveInput(yaw_speed=1.5, key_yaw_step_deg=5.0)
KEY = {keycode: name for name, keycode, _ in YAW_KEYS}
LIMIT = CONFIG.yaw_speed * H  # most the cursor turns per update, rad


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


class Rig:
    def __init__(self, meshcat, yaw=True):
        meshcat.DeleteAddedControls()
        self.meshcat = meshcat
        self.dut = MeshcatOperatorSource(
            meshcat=meshcat,
            **dataclasses.asdict(CONFIG),  # the live_input section's settings, as arguments
            period=H,
            initial_position=START,
            yaw=yaw,
        )
        self.simulator = Simulator(self.dut)
        self.simulator.Initialize()
        self.k = -1

    def update(self, n=1):
        self.k += n
        self.simulator.AdvanceTo((self.k + 0.5) * H)
        return float(self.dut.GetOutputPort("operator_yaw").Eval(self.simulator.get_context())[0])

    def press(self, keycode, times=1):
        for _ in range(times):
            self.meshcat._InjectWebsocketMessage(packb({"type": "button", "name": KEY[keycode]}))


def test_position_only_source_has_no_yaw_controls(meshcat):
    rig = Rig(meshcat, yaw=False)
    assert rig.dut.num_output_ports() == 1
    assert YAW_SLIDER not in meshcat.GetSliderNames()
    assert not {name for name, *_ in YAW_KEYS} & set(meshcat.GetButtonNames())


def test_z_and_c_turn_the_cursor_at_no_more_than_the_yaw_speed(meshcat):
    rig = Rig(meshcat)
    assert rig.update() == 0.0
    rig.press("KeyZ", 4)  # +20°
    target = math.radians(20.0)
    expected = 0.0
    for _ in range(15):
        expected = min(target, expected + LIMIT)
        assert rig.update() == pytest.approx(expected, abs=1e-12)
    rig.press("KeyC", 10)  # −50°: target −30°
    for _ in range(5):
        expected = max(math.radians(-30.0), expected - LIMIT)
        assert rig.update() == pytest.approx(expected, abs=1e-12)
    rig.update(40)
    assert rig.update() == pytest.approx(math.radians(-30.0), abs=1e-12)
    assert meshcat.GetSliderValue(YAW_SLIDER) == pytest.approx(-30.0)


def test_the_slider_sets_the_yaw_on_the_branch_nearest_the_target(meshcat):
    rig = Rig(meshcat)
    rig.press("KeyZ", 34)  # target 170°
    rig.update(150)
    assert rig.update() == pytest.approx(math.radians(170.0), abs=1e-12)
    # Dragging to −170° turns 20° further through 180°, not 340° back.
    meshcat._InjectWebsocketMessage(packb({"type": "slider", "name": YAW_SLIDER, "value": -170.0}))
    yaws = [rig.update() for _ in range(30)]
    assert yaws[-1] == pytest.approx(math.radians(-170.0), abs=1e-12)
    steps = np.abs(np.diff(np.unwrap([math.radians(170.0), *yaws])))
    assert steps.max() <= LIMIT + 1e-12 and np.unwrap(yaws)[-1] > math.pi  # went through +180°


def test_the_right_stick_turns_the_target():
    assert gamepad_yaw_rate([0, 0, -1.0, 0], speed=1.5, deadzone=0.1) == pytest.approx(1.5)
    assert gamepad_yaw_rate([0, 0, 0.55, 0], speed=1.5, deadzone=0.1) == pytest.approx(-0.75)
    assert gamepad_yaw_rate([0, 0, 0.05, 0], speed=1.5, deadzone=0.1) == 0.0
    assert gamepad_yaw_rate([0, 0], speed=1.5, deadzone=0.1) == 0.0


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
