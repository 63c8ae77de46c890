"""The Meshcat scene of a MAPLES diagram: goals, the operator's cursor, the robot's trail, w.

The UR5, the table, the blocks and the box come from Drake's ``AddDefaultVisualization`` (the
diagram builder adds it when given a Meshcat). :class:`MaplesVisualizer` draws the rest under
``/maples`` and publishes every control period:

- ``/maples/goals/<j>``: a translucent sphere per goal slot, where the goal is (it moves with a
  moving goal; hidden while the slot is not valid). The nearest goal's colour shifts from
  grey-blue (``w = 1``, the robot follows the operator) to bright green (``w → 1/(1+e^β)``, the
  assistance takes the robot to that goal), linearly in ``(1 − w) / (1 − w_min)``;
- ``/maples/cursor``: a small orange sphere at the operator's position (``operator_position``),
  and ``/maples/cursor_shadow``: a flat disc on the table top below it (a depth cue: the cursor
  itself is often inside the robot's wrist, which follows it);
- ``/maples/trail``: a line strip through the robot's recent tool positions, and
  ``/maples/trail_dots/<k>``: a ring of small dots dropped along the same path every
  ``trail_period`` seconds.

When Meshcat records (``Meshcat.StartRecording``), the cursor, the dots, the goals' positions and
visibility and their colours go into the animation too, so a saved replay (``Meshcat.StaticHtml``) shows them move and change.
Meshcat animations cannot change a line's vertices, so replays show the trail as the dots only
(the line is hidden in the animation).
"""

from __future__ import annotations

import collections

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort

from maples_drake.goals import GOAL_ROW, split_goals_vector

PREFIX = "/maples"

#: Goal colour while the robot follows the operator (w = 1) and at full assistance (w = w_min).
GOAL_IDLE = (0.45, 0.55, 0.75)
GOAL_ACTIVE = (0.1, 0.95, 0.2)
GOAL_OPACITY = 0.5
CURSOR_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)
SHADOW_RGBA = Rgba(0.6, 0.3, 0.0, 0.8)
TRAIL_RGBA = Rgba(0.85, 0.1, 0.6, 1.0)
#: Where the default camera looks from and at (m, W): in front of and to the right of the robot.
CAMERA_POSITION = np.array([1.25, -0.85, 0.75])
CAMERA_TARGET = np.array([0.35, 0.0, 0.1])


def goal_colour(weight: float, *, weight_min: float) -> np.ndarray:
    """(3) RGB of the nearest goal at goal weight ``w`` (see the module docstring)."""
    a = float(np.clip((1.0 - weight) / (1.0 - weight_min), 0.0, 1.0))
    return (1.0 - a) * np.array(GOAL_IDLE) + a * np.array(GOAL_ACTIVE)


class MaplesVisualizer(LeafSystem):
    """Publishes the MAPLES overlay (module docstring) to Meshcat every ``period`` seconds.

    Inputs: ``operator_position`` (3, m), ``tool_position`` (3, m), ``weight`` (N+1; uses
    ``w_0``), ``goal_index`` (N+1; uses the nearest goal of knot 0; −1 = none), ``goals`` (G·7,
    the goal weight's ``goals`` input: positions and validity per slot). The scene is (re)created
    by an initialization event; the trail and what was last drawn live in the visualizer (a
    publish-only system, like Drake's MeshcatVisualizer), so one simulation at a time per
    visualizer.

    .. pydrake_system::
        name: MaplesVisualizer
        input_ports:
        - operator_position
        - tool_position
        - weight
        - goal_index
        - goals
    """

    def __init__(
        self,
        *,
        meshcat: Meshcat,
        num_goals: int,
        horizon: int,
        beta: float,
        period: float = 0.02,
        goal_radius: float = 0.03,
        cursor_radius: float = 0.015,
        trail_period: float = 0.1,
        trail_dots: int = 100,
        dot_radius: float = 0.005,
    ):
        """
        Args:
            meshcat: where to draw.
            num_goals: goal slots G of the ``goals`` input.
            horizon: N of the weight and goal-index inputs (N+1 knots).
            beta: the goal weight's β; ``w_min = 1/(1+e^β)`` is the weight at a goal.
            period: publish period, s (the control period).
            goal_radius, cursor_radius, dot_radius: sphere radii, m.
            trail_period: time between trail dots, s; trail_dots: how many dots (and line
                vertices) the trail keeps.
        """
        super().__init__()
        self._meshcat = meshcat
        self._num_goals = int(num_goals)
        self._weight_min = 1.0 / (1.0 + np.exp(beta))
        self._period = float(period)
        self._goal_radius = float(goal_radius)
        self._cursor_radius = float(cursor_radius)
        self._dot_radius = float(dot_radius)
        self._dots = int(trail_dots)
        self._steps_per_dot = max(1, round(trail_period / period))
        knots = int(horizon) + 1
        self._operator = self.DeclareVectorInputPort("operator_position", 3)
        self._tool = self.DeclareVectorInputPort("tool_position", 3)
        self._weight = self.DeclareVectorInputPort("weight", knots)
        self._goal_index = self.DeclareVectorInputPort("goal_index", knots)
        self._goal_rows = self.DeclareVectorInputPort("goals", self._num_goals * GOAL_ROW)
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(self._period, 0.0, self._publish)
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=self._dots)
        self._step = 0
        self._colours: list[np.ndarray | None] = []
        self._shown: list[tuple[np.ndarray, bool] | None] = []  # goal position, visible
        meshcat.SetCameraPose(CAMERA_POSITION, CAMERA_TARGET)

    @property
    def prefix(self) -> str:
        return PREFIX

    def _initialize(self, context: Context) -> None:
        m, t = self._meshcat, context.get_time()
        m.Delete(PREFIX)
        self._trail.clear()
        self._step = 0
        self._colours = [None] * self._num_goals
        self._shown = [None] * self._num_goals
        for j in range(self._num_goals):
            path = f"{PREFIX}/goals/{j}"
            m.SetObject(path, Sphere(self._goal_radius), Rgba(*GOAL_IDLE, GOAL_OPACITY))
        self._publish_goals(context)
        m.SetObject(f"{PREFIX}/cursor", Sphere(self._cursor_radius), CURSOR_RGBA)
        m.SetObject(
            f"{PREFIX}/cursor_shadow", Cylinder(1.3 * self._cursor_radius, 0.001), SHADOW_RGBA
        )
        self._publish_cursor(context)
        for k in range(self._dots):
            path = f"{PREFIX}/trail_dots/{k}"
            m.SetObject(path, Sphere(self._dot_radius), TRAIL_RGBA)
            m.SetProperty(path, "visible", False, t)
        # Meshcat animations cannot move a line's vertices: hide the line in replays.
        recording = m.get_mutable_recording()
        recording.SetProperty(recording.frame(t), f"{PREFIX}/trail", "visible", False)

    def _publish_cursor(self, context: Context) -> None:
        m, t = self._meshcat, context.get_time()
        p = np.array(self._operator.Eval(context))
        m.SetTransform(f"{PREFIX}/cursor", RigidTransform(p), t)
        m.SetTransform(f"{PREFIX}/cursor_shadow", RigidTransform([p[0], p[1], 0.001]), t)

    def _publish_goals(self, context: Context) -> None:
        """Moves (and shows or hides) the goal spheres whose goal moved (or changed validity)."""
        m, t = self._meshcat, context.get_time()
        positions, _, valid = split_goals_vector(self._goal_rows.Eval(context))
        for j in range(self._num_goals):
            shown = self._shown[j]
            p, visible = positions[j], bool(valid[j])
            if shown is not None and shown[1] == visible and np.max(np.abs(shown[0] - p)) < 1e-6:
                continue
            path = f"{PREFIX}/goals/{j}"
            m.SetTransform(path, RigidTransform(p), t)
            if shown is None or shown[1] != visible:
                m.SetProperty(path, "visible", visible, t)
            self._shown[j] = (p, visible)

    def _publish(self, context: Context) -> None:
        m, t = self._meshcat, context.get_time()
        self._publish_cursor(context)
        self._publish_goals(context)
        # The trail: every step on the line, every few steps a dot (a ring of dot objects).
        tool = np.array(self._tool.Eval(context))
        if self._step % self._steps_per_dot == 0:
            k = (self._step // self._steps_per_dot) % self._dots
            path = f"{PREFIX}/trail_dots/{k}"
            m.SetTransform(path, RigidTransform(tool), t)
            m.SetProperty(path, "visible", True, t)
            self._trail.append(tool)
        self._step += 1
        vertices = np.array([*self._trail, tool]).T
        if vertices.shape[1] >= 2:
            m.SetLine(f"{PREFIX}/trail", vertices, 2.0, TRAIL_RGBA)
        # The goal weight: the nearest goal's colour.
        weight = float(self._weight.Eval(context)[0])
        nearest = int(round(self._goal_index.Eval(context)[0]))
        recording = None
        for j in range(self._num_goals):
            w = weight if j == nearest else 1.0
            colour = goal_colour(w, weight_min=self._weight_min)
            last = self._colours[j]
            if last is not None and np.max(np.abs(colour - last)) < 1e-3:
                continue
            self._colours[j] = colour
            path = f"{PREFIX}/goals/{j}"
            m.SetProperty(path, "color", [*colour, GOAL_OPACITY])
            # Colour tracks are recorded by hand: the live "color" property is not a three.js
            # property that an animation can drive, its material's colour is.
            recording = recording or m.get_mutable_recording()
            recording.SetProperty(
                recording.frame(t), f"{path}/<object>", "material.color", list(colour)
            )


def add_maples_visualization(
    builder: DiagramBuilder,
    meshcat: Meshcat,
    *,
    operator_position: OutputPort,
    tool_position: OutputPort,
    weight: OutputPort,
    goal_index: OutputPort,
    goals: OutputPort,
    horizon: int,
    beta: float,
    period: float,
) -> MaplesVisualizer:
    """Adds a :class:`MaplesVisualizer` wired to the given ports; returns it."""
    visualizer = builder.AddNamedSystem(
        "maples_visualizer",
        MaplesVisualizer(
            meshcat=meshcat,
            num_goals=goals.size() // GOAL_ROW,
            horizon=horizon,
            beta=beta,
            period=period,
        ),
    )
    builder.Connect(operator_position, visualizer.GetInputPort("operator_position"))
    builder.Connect(tool_position, visualizer.GetInputPort("tool_position"))
    builder.Connect(weight, visualizer.GetInputPort("weight"))
    builder.Connect(goal_index, visualizer.GetInputPort("goal_index"))
    builder.Connect(goals, visualizer.GetInputPort("goals"))
    return visualizer
