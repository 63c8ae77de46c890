"""The operator driven live from the Meshcat page: keyboard, gamepad, or sliders."""

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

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
) -> list[tuple[str, str]]:
    """Problems with the settings of a :class:`MeshcatOperatorSource` as ``(argument, message)``
    pairs; empty when they are usable (the scenario's ``live_input`` check uses it too)."""
    problems = []
    for name, value in (("speed", speed), ("key_step", key_step), ("slider_step", slider_step)):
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

    .. pydrake_system::
        name: MeshcatOperatorSource
        output_ports:
        - operator_position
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
        )
        if problems:
            name, message = problems[0]
            raise ValueError(f"MeshcatOperatorSource: {name}: {message}")
        if not period > 0.0:
            raise ValueError(f"MeshcatOperatorSource: period must be positive, got {period}")
        if initial_position is None:
            from maples_drake.robot import p_WT_HOME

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

    def remove_controls(self) -> None:
        """Deletes this source's buttons and sliders from the Meshcat page."""
        for name, *_ in KEYS:
            self._meshcat.DeleteButton(name, strict=False)
        for name in SLIDERS:
            self._meshcat.DeleteSlider(name, strict=False)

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

    def _calc_position(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[_CURSOR])
