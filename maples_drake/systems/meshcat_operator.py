"""The operator driven live from the Meshcat page: keyboard, gamepad, or sliders."""

import math

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from maples_drake.base.yaw import wrap

#: (button label, keycode, axis, direction) of the six keyboard buttons. W/S move along ±x (away
#: from / towards the base), A/D along ±y (left / right seen from behind the robot), E/Q up/down.
KEYS = (
    ("operator +x [W]", "KeyW", 0, +1.0),
    ("operator -x [S]", "KeyS", 0, -1.0),
    ("operator +y [A]", "KeyA", 1, +1.0),
    ("operator -y [D]", "KeyD", 1, -1.0),
    ("operator +z [E]", "KeyE", 2, +1.0),
    ("operator -z [Q]", "KeyQ", 2, -1.0),
)
#: Labels of the three position sliders (x, y, z).
SLIDERS = ("operator x (m)", "operator y (m)", "operator z (m)")
#: Yaw mode: (button label, keycode, direction) of the two yaw keys. Z turns the cursor
#: counter-clockwise seen from above (+yaw about W z), C clockwise.
YAW_KEYS = (
    ("operator yaw + [Z]", "KeyZ", +1.0),
    ("operator yaw - [C]", "KeyC", -1.0),
)
#: Yaw mode: the label of the yaw slider (degrees, the cursor's yaw wrapped to (−180, 180]).
YAW_SLIDER = "operator yaw (deg)"
#: Grip mode: (button label, keycode) of the key that toggles the grip, the space bar.
GRIP_KEY = ("operator grip open/close [Space]", "Space")
#: Grip mode: the gamepad button whose analog value sets the grip: the right trigger (RT / R2,
#: button 7 of the browser's standard gamepad mapping; 0 released … 1 fully pulled).
GRIP_TRIGGER = 7

# Discrete state layout: cursor (3), target (3), button clicks seen (6), slider values seen (3).
_CURSOR = slice(0, 3)
_TARGET = slice(3, 6)
_CLICKS = slice(6, 12)
_SLIDERS = slice(12, 15)
_STATE_SIZE = 15


def settings_problems(
    *,
    speed: float,
    key_step: float,
    gamepad_deadzone: float,
    workspace_min: list[float],
    workspace_max: list[float],
    slider_step: float,
    yaw_speed: float = 1.5,
    key_yaw_step_deg: float = 5.0,
) -> list[tuple[str, str]]:
    """Problems with the settings of a :class:`MeshcatOperatorSource` as ``(argument, message)``
    pairs; empty when they are usable (the scenario's ``live_input`` check uses it too)."""
    problems = []
    positive = (
        ("speed", speed),
        ("key_step", key_step),
        ("slider_step", slider_step),
        ("yaw_speed", yaw_speed),
        ("key_yaw_step_deg", key_yaw_step_deg),
    )
    for name, value in positive:
        if not value > 0.0:
            problems.append((name, f"must be positive, got {value}"))
    if not 0.0 <= gamepad_deadzone < 1.0:
        problems.append(("gamepad_deadzone", f"must be in [0, 1), got {gamepad_deadzone}"))
    for name, value in (("workspace_min", workspace_min), ("workspace_max", workspace_max)):
        if len(value) != 3:
            problems.append((name, f"expected 3 numbers, got {len(value)}"))
    if not problems and not np.all(np.less(workspace_min, workspace_max)):
        problems.append(("workspace_max", "must exceed workspace_min on every axis"))
    return problems


def gamepad_velocity(axes: list[float], *, speed: float, deadzone: float) -> np.ndarray:
    """(3) target velocity in W (m/s) from a standard-mapping gamepad's axes.

    Left stick up/down (axis 1, up negative) → ±x, left stick left/right (axis 0) → ∓y, right
    stick up/down (axis 3, up negative) → ±z. Deflections inside the deadzone count as zero; the
    rest is rescaled so that motion starts from zero at the deadzone's edge.
    """

    def stick(i: int) -> float:
        if i >= len(axes):
            return 0.0
        a = float(np.clip(axes[i], -1.0, 1.0))
        if abs(a) <= deadzone:
            return 0.0
        return float(np.sign(a)) * (abs(a) - deadzone) / (1.0 - deadzone)

    return speed * np.array([-stick(1), -stick(0), -stick(3)])


def toggled_grip(grip: float, presses: int) -> float:
    """The grip command after ``presses`` presses of the grip key: each press closes (1) a
    gripper commanded less than half closed and opens (0) one commanded at least half closed."""
    for _ in range(presses):
        grip = 0.0 if grip >= 0.5 else 1.0
    return grip


def gamepad_yaw_rate(axes: list[float], *, speed: float, deadzone: float) -> float:
    """Target yaw rate (rad/s, about W z) from a standard-mapping gamepad's axes: the right stick
    left/right (axis 2, left negative) turns left (+yaw, counter-clockwise from above) / right,
    with the deadzone of :func:`gamepad_velocity`."""
    if len(axes) <= 2:
        return 0.0
    a = float(np.clip(axes[2], -1.0, 1.0))
    if abs(a) <= deadzone:
        return 0.0
    return -speed * float(np.sign(a)) * (abs(a) - deadzone) / (1.0 - deadzone)


class MeshcatOperatorSource(LeafSystem):
    """A cursor the person moves from the Meshcat page, as the operator's measured position.

    The constructor adds six buttons bound to the keys W/S, A/D, E/Q (:data:`KEYS`) and three
    position sliders (:data:`SLIDERS`) to the Meshcat controls. Every ``period`` seconds, from
    ``t = 0``, a discrete update reads them and moves a *target*:

    - each key press since the last update moves the target ``key_step`` along its axis (holding
      a key repeats it),
    - a connected gamepad (``Meshcat.GetGamepad()``) moves it at ``speed`` × stick deflection
      (:func:`gamepad_velocity`),
    - a slider the person dragged sets that coordinate of the target;

    the target is kept in the workspace box, the sliders are set to follow it, and the cursor
    moves towards it at no more than ``speed`` (velocity-integrated, so it never jumps). The output
    is the cursor.

    Reading Meshcat is a side effect: run one simulation at a time per source (the state holds
    the click counts and slider values already seen, so a new context starts fresh only if the
    controls are reset).

    **Yaw mode** (``yaw=True``): the cursor also has a yaw (rad, about W z, 0 at start: the
    robot's home yaw), turned the same way — two more keys, Z (+yaw, counter-clockwise seen from
    above) and C (−yaw), ``key_yaw_step_deg`` per press (:data:`YAW_KEYS`); the gamepad's right
    stick left/right at up to ``yaw_speed`` (:func:`gamepad_yaw_rate`); and a slider
    (:data:`YAW_SLIDER`, degrees) — and the cursor's yaw follows its target at no more than
    ``yaw_speed``. The target yaw is unbounded (it can turn past ±180°; the slider shows it
    wrapped and sets the branch nearest the target). Output ``operator_yaw`` (1, rad): the
    cursor's yaw wrapped to (−π, π].

    .. pydrake_system::
        name: MeshcatOperatorSource
        output_ports:
        - operator_position
        - operator_yaw (yaw mode)
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        speed: float,
        key_step: float,
        gamepad_deadzone: float,
        workspace_min: list[float],
        workspace_max: list[float],
        slider_step: float,
        period: float = 0.02,
        initial_position: np.ndarray | None = None,
        yaw: bool = False,
        yaw_speed: float = 1.5,
        key_yaw_step_deg: float = 5.0,
        grip: bool = False,
    ):
        """
        Args:
            meshcat: the Meshcat whose page the person uses.
            speed: top cursor speed (m/s); a full stick deflection moves the target this fast.
            key_step: how far one key press (or auto-repeat) moves the target (m).
            gamepad_deadzone: stick deflections below this fraction are ignored.
            workspace_min, workspace_max: (3) corners of the box the cursor is kept in (m, W);
                also the sliders' ranges.
            slider_step: resolution of the position sliders (m).
            period: update period in seconds (the control period).
            initial_position: (3) starting cursor position, m (default: the home tool position).
            yaw: yaw mode (the yaw keys, stick axis, slider and the ``operator_yaw`` output).
            yaw_speed: yaw mode, top cursor yaw rate (rad/s); a full deflection of the right
                stick's horizontal axis turns the target at this rate.
            key_yaw_step_deg: yaw mode, how far one press of Z or C turns the target (degrees).
            grip: grip mode (the space bar, the right trigger and the ``grip_command`` output).

        Raises:
            ValueError: naming the first unusable argument (:func:`settings_problems`).
        """
        super().__init__()
        problems = settings_problems(
            speed=speed,
            key_step=key_step,
            gamepad_deadzone=gamepad_deadzone,
            workspace_min=workspace_min,
            workspace_max=workspace_max,
            slider_step=slider_step,
            yaw_speed=yaw_speed,
            key_yaw_step_deg=key_yaw_step_deg,
        )
        if problems:
            name, message = problems[0]
            raise ValueError(f"MeshcatOperatorSource: {name}: {message}")
        if not period > 0.0:
            raise ValueError(f"MeshcatOperatorSource: period must be positive, got {period}")
        if initial_position is None:
            from maples_drake.model.robot import p_WT_HOME

            initial_position = p_WT_HOME
        self._meshcat = meshcat
        self._speed, self._key_step = float(speed), float(key_step)
        self._deadzone, self._slider_step = float(gamepad_deadzone), float(slider_step)
        self._period = float(period)
        self._lo = np.array(workspace_min, dtype=float)
        self._hi = np.array(workspace_max, dtype=float)
        start = np.clip(np.asarray(initial_position, dtype=float), self._lo, self._hi)

        initial = np.zeros(_STATE_SIZE)
        initial[_CURSOR] = start
        initial[_TARGET] = start
        for name, keycode, _, _ in KEYS:
            meshcat.AddButton(name, keycode)  # (re)sets its click count to zero
        for i, name in enumerate(SLIDERS):
            if name in meshcat.GetSliderNames():
                meshcat.DeleteSlider(name)
            initial[_SLIDERS][i] = meshcat.AddSlider(
                name, self._lo[i], self._hi[i], self._slider_step, start[i]
            )
        self._state_index = self.DeclareDiscreteState(initial)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=self._period, offset_sec=0.0, update=self._update
        )
        self.DeclareVectorOutputPort(
            "operator_position",
            3,
            self._calc_position,
            prerequisites_of_calc={self.xd_ticket()},
        )
        self._yaw = bool(yaw)
        if self._yaw:
            self._yaw_speed = float(yaw_speed)
            self._key_yaw_step = math.radians(key_yaw_step_deg)
            for name, keycode, _ in YAW_KEYS:
                meshcat.AddButton(name, keycode)
            if YAW_SLIDER in meshcat.GetSliderNames():
                meshcat.DeleteSlider(YAW_SLIDER)
            slider = meshcat.AddSlider(YAW_SLIDER, -180.0, 180.0, 1.0, 0.0)
            # [cursor yaw, target yaw (rad), clicks seen (2), slider value seen (deg)]
            self._yaw_index = self.DeclareDiscreteState([0.0, 0.0, 0.0, 0.0, slider])
            self.DeclareVectorOutputPort(
                "operator_yaw",
                1,
                self._calc_yaw,
                prerequisites_of_calc={self.xd_ticket()},
            )
        self._grip = bool(grip)
        if self._grip:
            meshcat.AddButton(*GRIP_KEY)
            self._grip_index = self.DeclareDiscreteState([0.0, 0.0, 0.0])
            self.DeclareVectorOutputPort(
                "grip_command",
                1,
                self._calc_grip,
                prerequisites_of_calc={self.xd_ticket()},
            )

    def remove_controls(self) -> None:
        """Deletes this source's buttons and sliders from the Meshcat page."""
        for name, *_ in KEYS:
            self._meshcat.DeleteButton(name, strict=False)
        for name in SLIDERS:
            self._meshcat.DeleteSlider(name, strict=False)
        if self._yaw:
            for name, *_ in YAW_KEYS:
                self._meshcat.DeleteButton(name, strict=False)
            self._meshcat.DeleteSlider(YAW_SLIDER, strict=False)
        if self._grip:
            self._meshcat.DeleteButton(GRIP_KEY[0], strict=False)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = discrete_state.get_mutable_value(self._state_index)  # pre-filled with the state
        meshcat, h, speed = self._meshcat, self._period, self._speed
        target = x[_TARGET].copy()
        # Keys: clicks since the last update.
        for i, (name, _, axis, direction) in enumerate(KEYS):
            clicks = meshcat.GetButtonClicks(name)
            presses = clicks - x[_CLICKS][i]
            if presses < 0:  # the button was reset
                presses = clicks
            target[axis] += direction * self._key_step * presses
            x[_CLICKS][i] = clicks
        # Gamepad: a velocity.
        gamepad = meshcat.GetGamepad()
        if gamepad.index is not None:
            target += h * gamepad_velocity(gamepad.axes, speed=speed, deadzone=self._deadzone)
        # Sliders: a coordinate the person dragged.
        for i, name in enumerate(SLIDERS):
            value = meshcat.GetSliderValue(name)
            if abs(value - x[_SLIDERS][i]) > 1e-12:
                target[i] = value
        target = np.clip(target, self._lo, self._hi)
        for i, name in enumerate(SLIDERS):
            if abs(target[i] - x[_SLIDERS][i]) >= 0.5 * self._slider_step:
                x[_SLIDERS][i] = meshcat.SetSliderValue(name, target[i])
        # The cursor follows the target at no more than `speed`.
        step = target - x[_CURSOR]
        distance = float(np.linalg.norm(step))
        if distance > speed * h:
            step *= speed * h / distance
        x[_CURSOR] = x[_CURSOR] + step
        x[_TARGET] = target
        if self._yaw:
            self._update_yaw(discrete_state.get_mutable_value(self._yaw_index), gamepad)
        if self._grip:
            self._update_grip(discrete_state.get_mutable_value(self._grip_index), gamepad)

    def _update_grip(self, g: np.ndarray, gamepad) -> None:
        """The grip part of the update (class docstring); ``g`` is the grip state group."""
        if gamepad.index is not None and GRIP_TRIGGER < len(gamepad.button_values):
            trigger = min(max(float(gamepad.button_values[GRIP_TRIGGER]), 0.0), 1.0)
            if abs(trigger - g[2]) > 1e-12:
                g[0], g[2] = trigger, trigger
        clicks = self._meshcat.GetButtonClicks(GRIP_KEY[0])
        presses = clicks - g[1]
        if presses < 0:  # the button was reset
            presses = clicks
        g[0] = toggled_grip(g[0], int(presses))
        g[1] = clicks

    def _update_yaw(self, y: np.ndarray, gamepad) -> None:
        """The yaw part of the update (class docstring); ``y`` is the yaw state group."""
        meshcat, h = self._meshcat, self._period
        target = y[1]
        for i, (name, _, direction) in enumerate(YAW_KEYS):
            clicks = meshcat.GetButtonClicks(name)
            presses = clicks - y[2 + i]
            if presses < 0:  # the button was reset
                presses = clicks
            target += direction * self._key_yaw_step * presses
            y[2 + i] = clicks
        if gamepad.index is not None:
            target += h * gamepad_yaw_rate(
                gamepad.axes, speed=self._yaw_speed, deadzone=self._deadzone
            )
        value = meshcat.GetSliderValue(YAW_SLIDER)
        if abs(value - y[4]) > 1e-12:  # dragged: that yaw, on the branch nearest the target
            target += wrap(math.radians(value) - target)
        shown = math.degrees(wrap(target))
        if abs(shown - y[4]) >= 0.5:
            y[4] = meshcat.SetSliderValue(YAW_SLIDER, shown)
        step = target - y[0]
        limit = self._yaw_speed * h
        y[0] += min(max(step, -limit), limit)
        y[1] = target

    def _calc_yaw(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, wrap(context.get_discrete_state(self._yaw_index).get_value()[0]))

    def _calc_grip(self, context: Context, output: BasicVector) -> None:
        output.SetAtIndex(0, context.get_discrete_state(self._grip_index).get_value()[0])

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[_CURSOR])
