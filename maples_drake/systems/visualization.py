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

In yaw mode (:class:`YawOverlay`; :mod:`maples_drake.base.yaw`) short bars show yaws, each from its
point along the tool's x axis turned by that yaw (the direction the tool's x axis points at home,
projected on the table, turned about W z):

- ``/maples/grasp_yaws/<j>/<k>``: one bar per grasp yaw ``ψ_g + k·2π/n`` of goal j (a cube's four
  make a cross), moving and hiding with the goal;
- ``/maples/cursor_yaw``: the operator's yaw at the cursor (hidden while there is no yaw input);
- ``/maples/tool_yaw``: the robot's yaw at the tool, white, turning green (:data:`ALIGNED_RGB`)
  while it is within the align tolerance of a grasp yaw of the goal nearest the tool.

When Meshcat records (``Meshcat.StartRecording``), the cursor, the dots, the goals' positions and
visibility and their colours go into the animation too, so a saved replay (``Meshcat.StaticHtml``) shows them move and change.
Meshcat animations cannot change a line's vertices, so replays show the trail as the dots only
(the line is hidden in the animation).

What the block keeps in ``self``: it has no outputs and no state, and draws on its Meshcat, an
external scene that every context of the block shares (as Drake's own ``MeshcatVisualizer``
does). It remembers what it last drew there — the trail's recent points, each goal's colour,
position and visibility, the tool bar's colour — so that it sends Meshcat only what changed; the
initialization event clears that memo. Nothing in a simulation reads it, so clones of a context
and several simulators give the same results with or without the visualizer; two simulators
drawing into one Meshcat at once draw one scene (run them with a Meshcat each). The trail's
cadence comes from the context's time, not from a counter.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, OutputPort

from maples_drake.base.yaw import grasp_yaw_error, grasp_yaws
from maples_drake.model.goals import GOAL_ROW, split_goals_vector

PREFIX = "/maples"

#: Goal colour while the robot follows the operator (w = 1) and at full assistance (w = w_min).
GOAL_IDLE = (0.45, 0.55, 0.75)
GOAL_ACTIVE = (0.1, 0.95, 0.2)
GOAL_OPACITY = 0.5
CURSOR_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)
SHADOW_RGBA = Rgba(0.6, 0.3, 0.0, 0.8)
TRAIL_RGBA = Rgba(0.85, 0.1, 0.6, 1.0)
#: Yaw mode: the bars of the grasp yaws, of the cursor's yaw, and of the tool's yaw (not aligned,
#: aligned).
GRASP_RGBA = Rgba(0.15, 0.35, 0.9, 1.0)
CURSOR_YAW_RGBA = Rgba(1.0, 0.55, 0.0, 1.0)
TOOL_YAW_RGB = (0.95, 0.95, 0.95)
ALIGNED_RGB = (0.1, 0.95, 0.2)
#: Where the default camera looks from and at (m, W): in front of and to the right of the robot.
CAMERA_POSITION = np.array([1.25, -0.85, 0.75])
CAMERA_TARGET = np.array([0.35, 0.0, 0.1])


def goal_colour(weight: float, *, weight_min: float) -> np.ndarray:
    """(3) RGB of the nearest goal at goal weight ``w`` (see the module docstring)."""
    a = float(np.clip((1.0 - weight) / (1.0 - weight_min), 0.0, 1.0))
    return (1.0 - a) * np.array(GOAL_IDLE) + a * np.array(GOAL_ACTIVE)


@dataclass(frozen=True)
class YawOverlay:
    """What the yaw mode's bars need (module docstring)."""

    goal_yaws: np.ndarray
    """(G,) grasp yaw ψ_g per goal slot, rad."""
    goal_symmetries: np.ndarray
    """(G,) n-fold symmetry per slot (integers ≥ 1)."""
    align_tolerance: float
    """The tool counts as aligned within this yaw of a grasp yaw, rad."""
    zero_direction: float = -math.pi / 2
    """Angle (rad, about W z from W x) of the bar of yaw 0: the tool's x axis at home projected
    on the table (−W y for the shipped arms, pointing down)."""
    bar_length: float = 0.06
    """Bar length, m."""

    @staticmethod
    def home_direction(R_WT_home: np.ndarray) -> float:
        """:attr:`zero_direction` of a home tool orientation (3, 3): its x axis on the table
        (its y axis if x is vertical)."""
        R = np.asarray(R_WT_home, dtype=float)
        axis = R[:, 0] if math.hypot(R[0, 0], R[1, 0]) > 1e-6 else R[:, 1]
        return math.atan2(axis[1], axis[0])


def _bar_pose(p: np.ndarray, angle: float, length: float) -> RigidTransform:
    """The pose of a bar (a box, long along its x) starting at ``p`` along ``angle`` (rad about
    W z from W x)."""
    direction = np.array([math.cos(angle), math.sin(angle), 0.0])
    return RigidTransform(RotationMatrix.MakeZRotation(angle), p + 0.5 * length * direction)


class MaplesVisualizer(LeafSystem):
    """Publishes the MAPLES overlay (module docstring) to Meshcat every ``period`` seconds.

    Inputs: ``operator_position`` (3, m), ``tool_position`` (3, m), ``weight`` (N+1; uses
    ``w_0``), ``goal_index`` (N+1; uses the nearest goal of knot 0; −1 = none), ``goals`` (G·7,
    the goal weight's ``goals`` input: positions and validity per slot); in yaw mode (``yaw``
    given) also ``operator_yaw`` (1, rad; NaN = none) and ``tool_yaw`` (1, rad). The scene is
    (re)created by an initialization event; the trail and what was last drawn live in the
    visualizer (a publish-only system, like Drake's MeshcatVisualizer), so one simulation at a
    time per visualizer.

    .. pydrake_system::
        name: MaplesVisualizer
        input_ports:
        - operator_position
        - tool_position
        - weight
        - goal_index
        - goals
        - operator_yaw (yaw mode)
        - tool_yaw (yaw mode)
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
        yaw: YawOverlay | None = None,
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
            yaw: yaw mode's bars (module docstring), or None.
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
        self._yaw = yaw
        if yaw is not None:
            self._operator_yaw = self.DeclareVectorInputPort("operator_yaw", 1)
            self._tool_yaw = self.DeclareVectorInputPort("tool_yaw", 1)
            self._aligned: bool | None = None
        self.DeclareInitializationPublishEvent(self._initialize)
        self.DeclarePeriodicPublishEvent(self._period, 0.0, self._publish)
        # The memo of what was drawn on the Meshcat (module docstring), reset at initialization.
        self._trail: collections.deque[np.ndarray] = collections.deque(maxlen=self._dots)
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
        self._colours = [None] * self._num_goals
        self._shown = [None] * self._num_goals
        for j in range(self._num_goals):
            path = f"{PREFIX}/goals/{j}"
            m.SetObject(path, Sphere(self._goal_radius), Rgba(*GOAL_IDLE, GOAL_OPACITY))
        if self._yaw is not None:
            self._initialize_yaw(context)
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

    def _initialize_yaw(self, context: Context) -> None:
        """The yaw mode's bars: per goal a frame with a bar per grasp yaw; cursor and tool."""
        m, yaw = self._meshcat, self._yaw
        length = yaw.bar_length
        shape = Box(length, 0.006, 0.006)
        for j in range(self._num_goals):
            for k, psi in enumerate(grasp_yaws(yaw.goal_yaws[j], int(yaw.goal_symmetries[j]))):
                path = f"{PREFIX}/grasp_yaws/{j}/{k}"
                m.SetObject(path, shape, GRASP_RGBA)
                m.SetTransform(path, _bar_pose(np.zeros(3), yaw.zero_direction + psi, length))
        m.SetObject(f"{PREFIX}/cursor_yaw", shape, CURSOR_YAW_RGBA)
        m.SetObject(f"{PREFIX}/tool_yaw", Box(length, 0.01, 0.004), Rgba(*TOOL_YAW_RGB, 1.0))
        self._aligned = None
        self._cursor_yaw_shown: bool | None = None
        self._publish_yaw(context)

    def _publish_yaw(self, context: Context) -> None:
        """Turns the cursor's and the tool's bars; colours the tool's when it is aligned."""
        m, yaw, t = self._meshcat, self._yaw, context.get_time()
        psi_operator = float(self._operator_yaw.Eval(context)[0])
        shown = math.isfinite(psi_operator)
        if shown:
            cursor = np.array(self._operator.Eval(context))
            m.SetTransform(
                f"{PREFIX}/cursor_yaw",
                _bar_pose(cursor, yaw.zero_direction + psi_operator, yaw.bar_length),
                t,
            )
        if shown != self._cursor_yaw_shown:
            m.SetProperty(f"{PREFIX}/cursor_yaw", "visible", shown, t)
            self._cursor_yaw_shown = shown
        psi = float(self._tool_yaw.Eval(context)[0])
        tool = np.array(self._tool.Eval(context))
        m.SetTransform(
            f"{PREFIX}/tool_yaw", _bar_pose(tool, yaw.zero_direction + psi, yaw.bar_length), t
        )
        positions, _, valid = split_goals_vector(self._goal_rows.Eval(context))
        distances = np.where(valid > 0.5, np.linalg.norm(positions - tool, axis=1), np.inf)
        aligned = False
        if np.isfinite(distances).any():
            j = int(np.argmin(distances))
            error = grasp_yaw_error(psi, yaw.goal_yaws[j], yaw.goal_symmetries[j])
            aligned = abs(error) <= yaw.align_tolerance
        if aligned != self._aligned:
            colour = list(ALIGNED_RGB if aligned else TOOL_YAW_RGB)
            m.SetProperty(f"{PREFIX}/tool_yaw", "color", [*colour, 1.0])
            recording = m.get_mutable_recording()
            recording.SetProperty(
                recording.frame(t), f"{PREFIX}/tool_yaw/<object>", "material.color", colour
            )
            self._aligned = aligned

    @property
    def tool_aligned(self) -> bool | None:
        """Yaw mode: whether the tool's bar shows "aligned" now (None before the first draw or
        without yaw)."""
        return None if self._yaw is None else self._aligned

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
            if self._yaw is not None:  # the grasp bars move and hide with their goal
                m.SetTransform(f"{PREFIX}/grasp_yaws/{j}", RigidTransform(p), t)
                if shown is None or shown[1] != visible:
                    m.SetProperty(f"{PREFIX}/grasp_yaws/{j}", "visible", visible, t)
            self._shown[j] = (p, visible)

    def _publish(self, context: Context) -> None:
        m, t = self._meshcat, context.get_time()
        self._publish_cursor(context)
        self._publish_goals(context)
        if self._yaw is not None:
            self._publish_yaw(context)
        # The trail: every step on the line, every few steps a dot (a ring of dot objects).
        tool = np.array(self._tool.Eval(context))
        step = round(t / self._period)  # this publish's control step
        if step % self._steps_per_dot == 0:
            k = (step // self._steps_per_dot) % self._dots
            path = f"{PREFIX}/trail_dots/{k}"
            m.SetTransform(path, RigidTransform(tool), t)
            m.SetProperty(path, "visible", True, t)
            self._trail.append(tool)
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
    yaw: YawOverlay | None = None,
    operator_yaw: OutputPort | None = None,
    tool_yaw: OutputPort | None = None,
) -> MaplesVisualizer:
    """Adds a :class:`MaplesVisualizer` wired to the given ports (in yaw mode, ``yaw`` with the
    ``operator_yaw`` and ``tool_yaw`` ports too); returns it."""
    visualizer = builder.AddNamedSystem(
        "maples_visualizer",
        MaplesVisualizer(
            meshcat=meshcat,
            num_goals=goals.size() // GOAL_ROW,
            horizon=horizon,
            beta=beta,
            period=period,
            yaw=yaw,
        ),
    )
    if yaw is not None:
        builder.Connect(operator_yaw, visualizer.GetInputPort("operator_yaw"))
        builder.Connect(tool_yaw, visualizer.GetInputPort("tool_yaw"))
    builder.Connect(operator_position, visualizer.GetInputPort("operator_position"))
    builder.Connect(tool_position, visualizer.GetInputPort("tool_position"))
    builder.Connect(weight, visualizer.GetInputPort("weight"))
    builder.Connect(goal_index, visualizer.GetInputPort("goal_index"))
    builder.Connect(goals, visualizer.GetInputPort("goals"))
    return visualizer
