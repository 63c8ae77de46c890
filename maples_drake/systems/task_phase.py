"""Pick and place: which phase the task is in, and the goal set of that phase.

The assistance of a reach knows one goal set: the blocks. A pick-and-place task has two. While
the operator reaches for a block the goals are the blocks still on the table (where they lie
now); once a block is held, the goals are the place targets and the held block is out of the set
(it must stop pulling the tool back); after the release the blocks left to pick are the goals
again. :class:`PickPlacePhase` decides which phase it is from what a real robot measures — the
grip command and the gripper's own finger width, never the simulator's contact state — and
writes the goal set on a ``goals`` port of the layout of :func:`maples_drake.model.goals.goals_vector`,
so every controller (plug-ins included) sees the phase through the ports it already has.

:class:`ObjectPositionSource` is the stand-in for perception: the free bodies' positions (and
yaws) read from the plant's body poses, with optional noise and a latency of whole control
periods, so a block that slips or is knocked over is a goal where it now lies.

The grasp rule (all from measurements):

- *closing*: the grip command is at least ``grip_threshold`` (0.5: the command runs from 0 open
  to 1 closed);
- *holding* once the command has been closing for ``settle_time``, the fingers have stopped (the
  width changed by at most ``still_width`` in one update) and the width is above
  ``closed_width + width_margin`` — the fingers stopped short of closed, on something.
  The held object is the one nearest the tool centre point, if it is within ``grasp_radius``;
- *closed on nothing* when, after ``settle_time``, the fingers stopped at or below that width:
  counted, the phase stays *reach*, and it is not an error;
- *dropped* when, while holding, the width falls to ``closed_width + width_margin`` with the
  command still closing (the object slipped out): counted, back to *reach*;
- *released* when the command opens while holding: back to *reach*.

In yaw mode (``grasp_yaws`` given) the block also writes each slot's grasp yaw on ``goal_yaws``:
an object's build-time grasp yaw turned by as much as the object has turned about W z since the
start (its measured yaw on ``object_yaws`` minus ``start_yaws``), so a block knocked round is a
goal at the yaw it now lies at; the place targets keep theirs.

An object that lies in the ``place_region`` box and is not held counts as placed and is out of
the goal set while it stays there (one released above the box counts once it has fallen in; one
knocked out of it is a goal again, where it now lies).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from maples_drake.base.yaw import wrap
from maples_drake.model.goals import GOAL_ROW, goals_vector

#: Phase codes on the ``phase`` output.
REACH, HOLD = 0.0, 1.0

#: Entries of the ``phase`` output: the phase code, the held object (−1 none), then counters.
PHASE_NAMES = ("phase", "held", "grasps", "releases", "drops", "empty_closes", "placed")


class PickPlacePhase(LeafSystem):
    """The task's phase from the grip command and the measured finger width, and its goal set.

    Inputs:

    - ``object_positions`` (B·3, m): where the B pickable objects are (their grasp points);
    - ``tool_position`` (3, m): the tool centre point (between the fingertips);
    - ``gripper_width`` (1, m): the measured finger opening;
    - ``grip_command`` (1, –): the operator's grip, 0 open … 1 closed;
    - ``object_yaws`` (B, rad; with ``grasp_yaws``): the objects' yaws about W z.

    Outputs:

    - ``goals`` ((B+P)·7): slots 0..B−1 the objects (valid in the *reach* phase unless placed),
      slots B..B+P−1 the place targets (valid while an object is held);
    - ``phase`` (7): :data:`PHASE_NAMES` — phase code (0 reach, 1 hold), held object (−1 none),
      and the counts of grasps, releases, drops, closes on nothing and objects placed;
    - ``goal_yaws`` (B+P, rad; with ``grasp_yaws``): the grasp yaw ψ_g of every slot, objects
      ``wrap(grasp_yaws[i] + object_yaws[i] − start_yaws[i])``, place targets ``grasp_yaws``.

    The state (discrete, updated every ``period`` s) holds the phase, the held object, the time
    the command started closing, the counters, one "placed" flag per object and the last width: a cloned Context
    continues exactly, and two Contexts never share anything.

    .. pydrake_system::
        name: PickPlacePhase
        input_ports:
        - object_positions
        - tool_position
        - gripper_width
        - grip_command
        - object_yaws (with grasp_yaws)
        output_ports:
        - goals
        - phase
        - goal_yaws (with grasp_yaws)
    """

    def __init__(
        self,
        *,
        num_objects: int,
        place_goals: np.ndarray,
        period: float,
        closed_width: float,
        width_margin: float = 0.004,
        settle_time: float = 0.3,
        grip_threshold: float = 0.5,
        grasp_radius: float = 0.05,
        place_region: tuple[np.ndarray, np.ndarray] | None = None,
        still_width: float = 0.0005,
        grasp_yaws: np.ndarray | None = None,
        start_yaws: np.ndarray | None = None,
    ):
        """
        Args:
            num_objects: B, the pickable objects (≥ 1).
            place_goals: (P, 3) where a held object is to go (m, W); P ≥ 1.
            period: update period (s), the control period.
            closed_width: the finger width when fully closed on nothing (m).
            width_margin: a width above ``closed_width + width_margin`` while closing means
                something is between the fingers (m).
            settle_time: how long the command must have been closing before the width is read
                (s): the fingers' travel time.
            grip_threshold: a command at or above this is "closing".
            grasp_radius: the held object is the nearest one within this distance of the tool
                centre point (m); none beyond it.
            place_region: ``(lower, upper)`` corners (m, W) of the box in which a released object
                counts as placed; None = within ``grasp_radius`` of a place goal.
            still_width: the fingers have stopped when the width changed by at most this much
                (m) since the last update; the width is read only then.
            grasp_yaws: (B+P,) yaw mode: each slot's grasp yaw at the start (rad); declares
                ``object_yaws`` and ``goal_yaws``. None: no yaw ports.
            start_yaws: (B,) the objects' yaws at the start (rad), which ``grasp_yaws`` go
                with; zeros if None.
        """
        super().__init__()
        place_goals = np.asarray(place_goals, dtype=float).reshape(-1, 3)
        if num_objects < 1 or len(place_goals) < 1:
            raise ValueError("PickPlacePhase: needs at least one object and one place goal")
        if not period > 0.0 or not settle_time >= 0.0 or not closed_width >= 0.0:
            raise ValueError("PickPlacePhase: period > 0, settle_time ≥ 0, closed_width ≥ 0")
        self._B = int(num_objects)
        self._place = place_goals
        self._closed = float(closed_width) + float(width_margin)
        self._settle = float(settle_time)
        self._threshold = float(grip_threshold)
        self._radius = float(grasp_radius)
        self._still = float(still_width)
        self._region = None
        if place_region is not None:
            lower, upper = (np.asarray(c, dtype=float).reshape(3) for c in place_region)
            self._region = (lower, upper)
        B = self._B
        self._objects = self.DeclareVectorInputPort("object_positions", 3 * B)
        self._tool = self.DeclareVectorInputPort("tool_position", 3)
        self._width = self.DeclareVectorInputPort("gripper_width", 1)
        self._grip = self.DeclareVectorInputPort("grip_command", 1)
        # State: [phase, held, closing_since (NaN = open), 5 counters, placed flags (B)].
        initial = np.concatenate([[REACH, -1.0, np.nan], np.zeros(5), np.zeros(B)])
        self._state = self.DeclareDiscreteState(initial)
        self._last_width = self.DeclareDiscreteState([np.nan])  # the width one update ago
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "goals",
            (B + len(place_goals)) * GOAL_ROW,
            self._calc_goals,
            prerequisites_of_calc={self.xd_ticket(), self._objects.ticket()},
        )
        self.DeclareVectorOutputPort(
            "phase", len(PHASE_NAMES), self._calc_phase, prerequisites_of_calc={self.xd_ticket()}
        )
        if grasp_yaws is not None:
            grasp = np.asarray(grasp_yaws, dtype=float).reshape(-1)
            start = np.zeros(B) if start_yaws is None else np.asarray(start_yaws, float)
            if grasp.shape != (B + len(place_goals),) or start.shape != (B,):
                raise ValueError("PickPlacePhase: grasp_yaws is (B+P,), start_yaws (B,)")
            self._grasp_yaws, self._start_yaws = grasp, start.reshape(-1)
            self._yaws = self.DeclareVectorInputPort("object_yaws", B)
            self.DeclareVectorOutputPort(
                "goal_yaws",
                B + len(place_goals),
                self._calc_goal_yaws,
                prerequisites_of_calc={self._yaws.ticket()},
            )

    @property
    def num_goals(self) -> int:
        """B + P goal slots on ``goals``."""
        return self._B + len(self._place)

    def _placed_now(self, position: np.ndarray) -> bool:
        if self._region is not None:
            lower, upper = self._region
            return bool(np.all(position >= lower) and np.all(position <= upper))
        distances = np.linalg.norm(self._place - position, axis=1)
        return bool(distances.min() <= self._radius)

    def _update(self, context: Context, discrete: DiscreteValues) -> None:
        x = np.array(context.get_discrete_state(self._state).value())
        B = self._B
        objects = np.asarray(self._objects.Eval(context), dtype=float).reshape(B, 3)
        tool = np.asarray(self._tool.Eval(context), dtype=float)
        width = float(self._width.Eval(context)[0])
        closing = float(self._grip.Eval(context)[0]) >= self._threshold
        t = context.get_time()
        previous = float(context.get_discrete_state(self._last_width).value()[0])
        discrete.get_mutable_vector(self._last_width).SetAtIndex(0, width)
        phase, held = x[0], int(x[1])
        grasps, releases, drops, empty, _ = x[3:8]
        if not closing:
            x[2] = np.nan
            if phase == HOLD:  # released
                releases += 1
                phase, held = REACH, -1
        else:
            if np.isnan(x[2]):
                x[2] = t
            settled = t - x[2] >= self._settle - 1e-12 and abs(width - previous) <= self._still
            if phase == REACH and settled and np.isfinite(x[2]):
                if width > self._closed:
                    distances = np.linalg.norm(objects - tool, axis=1)
                    nearest = int(np.argmin(distances))
                    phase = HOLD
                    held = nearest if distances[nearest] <= self._radius else -1
                    grasps += 1
                else:
                    empty += 1
                    x[2] = np.inf  # counted once per close: nothing more until it opens
            elif phase == HOLD and width <= self._closed:  # slipped out
                drops += 1
                phase, held = REACH, -1
                x[2] = np.inf
        # An object counts as placed while it lies in the place region and is not held (one
        # released above the box counts once it has fallen in; knocked out: a goal again).
        for i in range(B):
            x[8 + i] = float(i != held and self._placed_now(objects[i]))
        x[0], x[1] = phase, held
        x[3:7] = grasps, releases, drops, empty
        x[7] = float(np.sum(x[8:]))
        discrete.get_mutable_vector(self._state).SetFromVector(x)

    def _calc_goals(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).value()
        B = self._B
        objects = np.asarray(self._objects.Eval(context), dtype=float).reshape(B, 3)
        holding = x[0] == HOLD
        valid_objects = np.logical_and(not holding, x[8:] < 0.5)
        valid_place = np.full(len(self._place), holding)
        positions = np.vstack([objects, self._place])
        output.set_value(
            goals_vector(positions, None, np.concatenate([valid_objects, valid_place]))
        )

    def _calc_goal_yaws(self, context: Context, output: BasicVector) -> None:
        turned = np.asarray(self._yaws.Eval(context), dtype=float) - self._start_yaws
        yaws = self._grasp_yaws.copy()
        yaws[: self._B] = wrap(yaws[: self._B] + turned)
        output.set_value(yaws)

    def _calc_phase(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).value()
        output.set_value(np.concatenate([x[0:2], x[3:8]]))  # without the closing time


class ObjectPositionSource(LeafSystem):
    """Perception's stand-in: the positions (and yaws about W z) of chosen bodies of a plant.

    Input ``body_poses``: the plant's body poses (``MultibodyPlant.get_body_poses_output_port()``,
    an abstract list of ``RigidTransform`` indexed by body index). Outputs ``object_positions``
    (B·3, m: each body's origin plus ``offset`` expressed in W) and ``object_yaws`` (B, rad: the
    yaw of each body's x axis about W z). With ``latency_steps`` k > 0 the outputs are what was
    seen k control periods ago; with ``noise_std`` σ > 0 each sample gets N(0, σ²) on every
    position coordinate, drawn from ``seed`` and the sample's step index (reruns are identical,
    and so are cloned Contexts). Both are held in the block's discrete state.

    .. pydrake_system::
        name: ObjectPositionSource
        input_ports:
        - body_poses
        output_ports:
        - object_positions
        - object_yaws
    """

    def __init__(
        self,
        *,
        body_indices: list[int],
        period: float,
        offset: np.ndarray | None = None,
        latency_steps: int = 0,
        noise_std: float = 0.0,
        seed: int = 0,
    ):
        super().__init__()
        from pydrake.math import RigidTransform

        if not body_indices:
            raise ValueError("ObjectPositionSource: at least one body")
        if latency_steps < 0 or not noise_std >= 0.0 or not period > 0.0:
            raise ValueError("ObjectPositionSource: latency_steps ≥ 0, noise_std ≥ 0, period > 0")
        self._bodies = [int(b) for b in body_indices]
        self._offset = np.zeros(3) if offset is None else np.asarray(offset, float).reshape(3)
        self._k = int(latency_steps)
        self._std = float(noise_std)
        self._seed = int(seed)
        B = len(self._bodies)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()])
        )
        # State: (k + 1) samples of [positions (3B), yaws (B)], newest first, then the step count.
        self._row = 4 * B
        self._state = self.DeclareDiscreteState(np.zeros((self._k + 1) * self._row + 1))
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "object_positions", 3 * B, self._calc_positions, {self.xd_ticket()}
        )
        self.DeclareVectorOutputPort("object_yaws", B, self._calc_yaws, {self.xd_ticket()})

    def _sample(self, context: Context, step: int) -> np.ndarray:
        poses = self._poses.Eval(context)
        positions, yaws = [], []
        for b in self._bodies:
            X = poses[b]
            R = X.rotation().matrix()
            positions.append(X.translation() + R @ self._offset)
            yaws.append(np.arctan2(R[1, 0], R[0, 0]))
        positions = np.concatenate(positions)
        if self._std > 0.0:
            rng = np.random.default_rng([self._seed, step])
            positions = positions + rng.normal(0.0, self._std, positions.shape)
        return np.concatenate([positions, yaws])

    def _initialize(self, context: Context, discrete: DiscreteValues) -> None:
        sample = self._sample(context, 0)
        x = np.concatenate([np.tile(sample, self._k + 1), [1.0]])
        discrete.get_mutable_vector(self._state).SetFromVector(x)

    def _update(self, context: Context, discrete: DiscreteValues) -> None:
        x = np.array(context.get_discrete_state(self._state).value())
        step = int(x[-1])
        history = x[:-1].reshape(self._k + 1, self._row)
        history = np.vstack([self._sample(context, step)[None], history[:-1]])
        discrete.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([history.reshape(-1), [step + 1]])
        )

    def _oldest(self, context: Context) -> np.ndarray:
        x = context.get_discrete_state(self._state).value()
        return x[:-1].reshape(self._k + 1, self._row)[-1]

    def _calc_positions(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._oldest(context)[: 3 * len(self._bodies)])

    def _calc_yaws(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._oldest(context)[3 * len(self._bodies) :])
