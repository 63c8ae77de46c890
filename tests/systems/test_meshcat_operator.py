"""The live operator (MeshcatOperatorSource) and ``teleop``: Meshcat input simulated through
Meshcat's own websocket handler (the messages a browser sends for a key press, a slider drag and a
gamepad), the cursor's motion (and in yaw mode its yaw) compared with the documented rules worked
out by hand."""

import dataclasses
import math

import numpy as np
import pytest
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator

from maples_drake.apps.teleop import run_teleop
from maples_drake.assembly.diagram import build_diagram
from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import LiveInput
from maples_drake.systems.meshcat_operator import (
    GRIP_KEY,
    GRIP_TRIGGER,
    KEYS,
    SLIDERS,
    YAW_KEYS,
    YAW_SLIDER,
    MeshcatOperatorSource,
    gamepad_velocity,
    gamepad_yaw_rate,
)
from tests.support import PICK, REPO, cursor_in_scene, packb, position_in_scene

H = 0.02
START = np.array([0.45, 0.0, 0.30])
CONFIG = LiveInput(
    speed=0.25, key_step=0.01, slider_step=0.005, yaw_speed=1.5, key_yaw_step_deg=5.0
)
SETTINGS = dataclasses.asdict(CONFIG)  # the source's plain arguments
STEP = CONFIG.speed * H  # most the cursor moves per update, m
YAW_LIMIT = CONFIG.yaw_speed * H  # most the cursor turns per update, rad
KEY = {keycode: name for name, keycode, *_ in (*KEYS, *YAW_KEYS)}
KEY[GRIP_KEY[1]] = GRIP_KEY[0]


def press(meshcat: Meshcat, keycode: str, times: int = 1) -> None:
    """What the page sends when the key bound to a button is pressed."""
    for _ in range(times):
        meshcat._InjectWebsocketMessage(packb({"type": "button", "name": KEY[keycode]}))


def drag(meshcat: Meshcat, slider: str, value: float) -> None:
    meshcat._InjectWebsocketMessage(packb({"type": "slider", "name": slider, "value": value}))


def gamepad(meshcat: Meshcat, axes: list[float], buttons: dict[int, float] | None = None) -> None:
    """What the page sends for a gamepad with these axes and button values (others 0)."""
    values = [float((buttons or {}).get(i, 0.0)) for i in range(17)]
    message = {"index": 0, "button_values": values, "axes": [float(a) for a in axes]}
    meshcat._InjectWebsocketMessage(packb({"type": "gamepad", "name": "", "gamepad": message}))


class Rig:
    def __init__(self, meshcat: Meshcat, yaw: bool = False, **options):
        meshcat.DeleteAddedControls()
        self.meshcat = meshcat
        self.dut = MeshcatOperatorSource(
            meshcat=meshcat, **SETTINGS, period=H, initial_position=START, yaw=yaw, **options
        )
        self.simulator = Simulator(self.dut)
        self.simulator.Initialize()
        self.k = -1

    def update(self, n: int = 1) -> np.ndarray:
        """Runs the next ``n`` control updates; returns the cursor after them."""
        self.k += n
        self.simulator.AdvanceTo((self.k + 0.5) * H)
        return self.cursor()

    def cursor(self) -> np.ndarray:
        return self.dut.GetOutputPort("operator_position").Eval(self.simulator.get_context())

    def grip(self) -> float:
        return float(self.dut.GetOutputPort("grip_command").Eval(self.simulator.get_context())[0])

    def yaw_after(self, n: int = 1) -> float:
        """Runs the next ``n`` control updates; returns the cursor's yaw after them (rad)."""
        self.update(n)
        return float(self.dut.GetOutputPort("operator_yaw").Eval(self.simulator.get_context())[0])


@pytest.mark.parametrize("yaw", [False, True])
def test_controls_and_start(meshcat, yaw):
    rig = Rig(meshcat, yaw=yaw)
    assert set(meshcat.GetButtonNames()) >= {name for name, *_ in KEYS}
    assert set(meshcat.GetSliderNames()) >= set(SLIDERS)
    assert [meshcat.GetSliderValue(s) for s in SLIDERS] == pytest.approx(START)
    # The yaw controls and output exist in yaw mode only.
    assert rig.dut.num_output_ports() == 1 + yaw
    assert (YAW_SLIDER in meshcat.GetSliderNames()) == yaw
    yaw_buttons = {name for name, *_ in YAW_KEYS} & set(meshcat.GetButtonNames())
    assert yaw_buttons == ({name for name, *_ in YAW_KEYS} if yaw else set())
    np.testing.assert_array_equal(rig.update(5), START)  # no input: the cursor rests


def test_key_presses_move_the_cursor_at_the_speed_limit(meshcat):
    rig = Rig(meshcat)
    press(meshcat, "KeyW", 3)  # +x, 3 × 1 cm
    for k in range(1, 9):
        x = rig.update()
        expected = START + [min(k * STEP, 0.03), 0.0, 0.0]
        np.testing.assert_allclose(x, expected, atol=1e-12)
    assert meshcat.GetSliderValue(SLIDERS[0]) == pytest.approx(0.48)  # the slider follows
    press(meshcat, "KeyQ", 2)  # -z, 2 cm
    press(meshcat, "KeyA")  # +y, 1 cm
    x = rig.update(20)
    np.testing.assert_allclose(x, START + [0.03, 0.01, -0.02], atol=1e-12)
    # The diagonal move was velocity-limited too: one update moves at most speed × period.
    press(meshcat, "KeyS", 5)
    before = rig.cursor()
    assert np.linalg.norm(rig.update() - before) == pytest.approx(STEP)


def test_slider_drag_moves_the_cursor(meshcat):
    rig = Rig(meshcat)
    drag(meshcat, SLIDERS[2], 0.2)  # z from 0.30 to 0.20 m: 20 updates at 5 mm
    for k in range(1, 25):
        x = rig.update()
        np.testing.assert_allclose(x, START + [0.0, 0.0, -min(k * STEP, 0.1)], atol=1e-12)


def test_gamepad_stick_moves_the_cursor_and_the_box_holds_it(meshcat):
    rig = Rig(meshcat)
    gamepad(meshcat, [0.0, -1.0, 0.0, 0.0])  # left stick fully up: +x at the full speed
    for k in range(1, 11):
        np.testing.assert_allclose(rig.update(), START + [k * STEP, 0.0, 0.0], atol=1e-12)
    gamepad(meshcat, [0.05, 0.0, 0.0, -0.05])  # inside the deadzone: rest
    np.testing.assert_allclose(rig.update(5), START + [10 * STEP, 0.0, 0.0], atol=1e-12)
    gamepad(meshcat, [0.0, 0.0, 0.0, -1.0])  # right stick up: +z until the box's top (0.6 m)
    x = rig.update(100)
    np.testing.assert_allclose(x, [START[0] + 10 * STEP, 0.0, CONFIG.workspace_max[2]], atol=1e-12)
    gamepad(meshcat, [0.0, 0.0, 0.0, 0.0])


def test_space_bar_toggles_the_grip(meshcat):
    rig = Rig(meshcat, grip=True)
    assert GRIP_KEY[0] in meshcat.GetButtonNames()  # the page's control names the key
    assert "[Space]" in GRIP_KEY[0] and GRIP_KEY[1] == "Space"  # KeyboardEvent.code
    rig.update(2)
    assert rig.grip() == 0.0  # open at start
    press(meshcat, "Space")
    assert rig.update() == pytest.approx(START) and rig.grip() == 1.0  # closed, cursor still
    rig.update(3)
    assert rig.grip() == 1.0  # held between presses
    press(meshcat, "Space")
    rig.update()
    assert rig.grip() == 0.0
    press(meshcat, "Space", 3)  # three presses within one update: closed
    rig.update()
    assert rig.grip() == 1.0
    press(meshcat, "Space", 2)  # two: unchanged
    rig.update()
    assert rig.grip() == 1.0


def test_gamepad_trigger_sets_the_grip_and_a_resting_trigger_keeps_the_space_bar(meshcat):
    rig = Rig(meshcat, grip=True)
    gamepad(meshcat, [0.0] * 4, {GRIP_TRIGGER: 0.4})
    rig.update()
    assert rig.grip() == pytest.approx(0.4)
    gamepad(meshcat, [0.0] * 4, {GRIP_TRIGGER: 1.0})
    rig.update()
    assert rig.grip() == 1.0
    gamepad(meshcat, [0.0] * 4, {GRIP_TRIGGER: 0.0, 6: 1.0})  # released (the left one pulled)
    rig.update()
    assert rig.grip() == 0.0
    press(meshcat, "Space")  # the trigger rests at 0: the space bar's close stays
    rig.update(5)
    assert rig.grip() == 1.0
    press(meshcat, "Space")  # 1.0 ≥ 0.5: opens
    rig.update()
    assert rig.grip() == 0.0
    gamepad(meshcat, [0.0] * 4, {GRIP_TRIGGER: 0.3})
    press(meshcat, "Space")  # same update: the trigger's 0.3, then the press closes
    rig.update()
    assert rig.grip() == 1.0
    gamepad(meshcat, [0.0] * 4)


def test_grip_lives_in_the_context(meshcat):
    rig = Rig(meshcat, grip=True)
    press(meshcat, "Space")
    rig.update()
    closed = rig.simulator.get_context().Clone()
    fresh = rig.dut.CreateDefaultContext()
    assert rig.dut.GetOutputPort("grip_command").Eval(closed)[0] == 1.0
    assert rig.dut.GetOutputPort("grip_command").Eval(fresh)[0] == 0.0


def test_without_grip_mode_there_is_no_grip_key_or_port(meshcat):
    rig = Rig(meshcat)
    assert not rig.dut.HasOutputPort("grip_command")
    assert GRIP_KEY[0] not in meshcat.GetButtonNames()


def test_gamepad_velocity_mapping():
    v = gamepad_velocity([0.0, -1.0, 0.0, 0.0], speed=0.2, deadzone=0.1)
    np.testing.assert_allclose(v, [0.2, 0.0, 0.0])
    v = gamepad_velocity([1.0, 0.0, 0.0, 1.0], speed=0.2, deadzone=0.1)
    np.testing.assert_allclose(v, [0.0, -0.2, -0.2])
    v = gamepad_velocity([0.55, 0.0, 0.0, 0.0], speed=0.2, deadzone=0.1)
    np.testing.assert_allclose(v, [0.0, -0.2 * 0.45 / 0.9, 0.0])  # rescaled from the edge
    np.testing.assert_array_equal(gamepad_velocity([0.09, -0.1], speed=0.2, deadzone=0.1), 0.0)
    np.testing.assert_array_equal(gamepad_velocity([], speed=0.2, deadzone=0.1), 0.0)


# ---------------------------------------------------------------------------------------------
# Yaw mode: the cursor's yaw
# ---------------------------------------------------------------------------------------------


def test_z_and_c_turn_the_cursor_at_no_more_than_the_yaw_speed(meshcat):
    rig = Rig(meshcat, yaw=True)
    assert rig.yaw_after() == 0.0
    press(meshcat, "KeyZ", 4)  # +20°
    target = math.radians(20.0)
    expected = 0.0
    for _ in range(15):
        expected = min(target, expected + YAW_LIMIT)
        assert rig.yaw_after() == pytest.approx(expected, abs=1e-12)
    press(meshcat, "KeyC", 10)  # −50°: target −30°
    for _ in range(5):
        expected = max(math.radians(-30.0), expected - YAW_LIMIT)
        assert rig.yaw_after() == pytest.approx(expected, abs=1e-12)
    rig.yaw_after(40)
    assert rig.yaw_after() == pytest.approx(math.radians(-30.0), abs=1e-12)
    assert meshcat.GetSliderValue(YAW_SLIDER) == pytest.approx(-30.0)


def test_the_slider_sets_the_yaw_on_the_branch_nearest_the_target(meshcat):
    rig = Rig(meshcat, yaw=True)
    press(meshcat, "KeyZ", 34)  # target 170°
    rig.yaw_after(150)
    assert rig.yaw_after() == pytest.approx(math.radians(170.0), abs=1e-12)
    # Dragging to −170° turns 20° further through 180°, not 340° back.
    drag(meshcat, YAW_SLIDER, -170.0)
    yaws = [rig.yaw_after() for _ in range(30)]
    assert yaws[-1] == pytest.approx(math.radians(-170.0), abs=1e-12)
    steps = np.abs(np.diff(np.unwrap([math.radians(170.0), *yaws])))
    assert steps.max() <= YAW_LIMIT + 1e-12 and np.unwrap(yaws)[-1] > math.pi  # went through +180°


def test_the_right_stick_turns_the_target():
    assert gamepad_yaw_rate([0, 0, -1.0, 0], speed=1.5, deadzone=0.1) == pytest.approx(1.5)
    assert gamepad_yaw_rate([0, 0, 0.55, 0], speed=1.5, deadzone=0.1) == pytest.approx(-0.75)
    assert gamepad_yaw_rate([0, 0, 0.05, 0], speed=1.5, deadzone=0.1) == 0.0
    assert gamepad_yaw_rate([0, 0], speed=1.5, deadzone=0.1) == 0.0


# ---------------------------------------------------------------------------------------------
# In the diagram and the app
# ---------------------------------------------------------------------------------------------


def test_keys_drive_the_cursor_and_the_robot_in_the_full_diagram(meshcat):
    scenario = load_scenario(PICK)
    meshcat.DeleteAddedControls()
    source = MeshcatOperatorSource(meshcat=meshcat, **SETTINGS, period=scenario.control_period)
    maples = build_diagram(scenario, controller="teleop", operator_source=source, meshcat=meshcat)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(0.2)
    start_scene = cursor_in_scene(meshcat)
    np.testing.assert_allclose(start_scene, START, atol=1e-12)
    press(meshcat, "KeyD", 8)  # -y, 8 cm
    simulator.AdvanceTo(1.5)
    context = simulator.get_context()
    logged = maples.logs.data(context)
    operator = logged["operator"][-1]
    np.testing.assert_allclose(operator, START + [0.0, -0.08, 0.0], atol=1e-12)
    np.testing.assert_allclose(cursor_in_scene(meshcat), operator, atol=1e-12)
    robot = logged["robot"][-1]
    assert np.linalg.norm(robot - operator) < 0.01  # teleop follows the cursor


def test_keys_pick_a_block_with_the_gripper_in_the_full_diagram(meshcat):
    # Block 2 of the pick scene stands at (0.55, -0.08), its centre 0.025 m up; the cursor starts
    # at the TCP's home (0.45, 0, 0.30): 10 cm forward (W), 8 cm right (D), 28 cm down (Q; the
    # table plane stops the TCP at the fingertips' reach, 0.019 m, above the table).
    scenario = load_scenario(REPO / "diagrams" / "pick_gripper.yaml")
    meshcat.DeleteAddedControls()
    source = MeshcatOperatorSource(
        meshcat=meshcat, **SETTINGS, period=scenario.control_period, grip=True
    )
    maples = build_diagram(scenario, controller="teleop", operator_source=source, meshcat=meshcat)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    context = simulator.get_context()
    gripper = maples.diagram.GetSubsystemContext(maples.robot.gripper, context)
    block = "/drake/illustration/block_2/block"
    simulator.AdvanceTo(0.1)
    press(meshcat, "KeyW", 10)
    press(meshcat, "KeyD", 8)
    press(meshcat, "KeyQ", 28)
    simulator.AdvanceTo(2.5)
    assert maples.robot.gripper_width.Eval(gripper)[0] == pytest.approx(0.085, abs=1e-4)  # open
    press(meshcat, "Space")
    simulator.AdvanceTo(3.5)
    assert maples.robot.grip_command.Eval(gripper)[0] == 1.0
    # Closed on the 50 mm block (the pads are compliant: they sink in a little), not on air.
    assert maples.robot.gripper_width.Eval(gripper)[0] == pytest.approx(0.050, abs=2e-3)
    press(meshcat, "KeyE", 6)  # lift 6 cm
    simulator.AdvanceTo(5.0)
    lifted = position_in_scene(meshcat, block)  # where the page draws the block
    assert lifted[2] == pytest.approx(0.025 + 0.06, abs=5e-3)
    np.testing.assert_allclose(lifted[:2], [0.55, -0.08], atol=5e-3)


def test_teleop_runs_in_real_time_and_writes_a_replay(meshcat, tmp_path):
    meshcat.DeleteAddedControls()
    html = tmp_path / "session.html"
    result = run_teleop(PICK, duration=0.3, meshcat=meshcat, html=html, quiet=True)
    assert result.simulated_time_s == pytest.approx(0.3)
    np.testing.assert_allclose(result.tool_position, START, atol=2e-3)  # nobody moved
    assert html.read_text().lstrip().lower().startswith("<!doctype html>")
