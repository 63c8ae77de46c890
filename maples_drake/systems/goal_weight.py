"""Goal weight and nearest goal along the reference horizon (paper eq. 2; docs/solver.md, 'The problem'), for
goals given at run time and predicted over the horizon at constant velocity."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, ValueProducer

from maples_drake.model.goals import GOAL_ROW, select_predicted_goals_into


class _Selection:
    """Eq. 2 at every knot for one context (the value of the goal weight's cache entry; Drake
    deep-copies it into each new context, so it holds no views of its own arrays)."""

    __slots__ = ("weight", "index", "goal")

    def __init__(self, knots: int):
        self.weight = np.empty((1, knots))  # w_i
        self.index = np.empty((1, knots), dtype=np.int64)  # selected slot, -1 if none
        self.goal = np.empty((1, knots, 3))  # g*_i (predicted), m


class GoalWeight(LeafSystem):
    """Blends operator tracking and goal tracking (paper eq. 2) on the goals of its ``goals``
    input, each predicted over the horizon at its constant velocity.

    For every knot ``i = 0..N`` of the reference ``x_{d,i}`` (knot ``i`` lies ``i·dt`` ahead):
    the predicted goals ``ĝ_{j,i} = g_j + i·dt·v_j``, ``w_i = min_j w(x_{d,i}, ĝ_{j,i})`` over the
    valid goals with ``w(x_d, g) = 1 / (1 + exp(β − α ‖x_d − g‖))``, and ``g*_i`` the predicted
    goal attaining it (the nearest). Far from every goal ``w → 1`` (follow the operator); at a goal
    ``w → 1 / (1 + e^β)`` (go to the goal). Masked goals are never selected; with no valid goal
    ``w_i = 1`` (pure tracking), ``g*_i = x_{d,i}`` and the index is −1. Static goals (``v = 0``)
    give exactly the weights of fixed goals.

    Inputs:

    - ``reference_positions`` ((N+1)·3): ``x_d`` row-major, m;
    - ``goals`` (G·7): per goal slot ``[g_x, g_y, g_z, v_x, v_y, v_z, valid]`` (m, m/s, 1 or 0;
      :func:`maples_drake.model.goals.goals_vector`), from a
      :class:`~maples_drake.systems.goal_source.GoalSource` or a perception system.

    Outputs (direct feedthrough of both inputs):

    - ``weight`` (N+1): ``w_i``,
    - ``nearest_goal`` ((N+1)·3): ``g*_i`` row-major, m (predicted: the MPC's goal per knot),
    - ``goal_index`` (N+1): slot ``j`` of ``g*_i`` (as a float; −1 when no goal is valid),
    - ``nearest_goal_rotation`` ((N+1)·9): ``R*_i = ᵍR_b`` of slot ``j``, each 3×3 row-major
      (identity when no goal is valid).

    In yaw mode (``yaw=True``) two more outputs carry the grasp of ``g*_i``
    (:mod:`maples_drake.base.yaw`):

    - ``nearest_goal_yaw`` (N+1): its grasp yaw ψ_g (rad; 0 when no goal is valid),
    - ``nearest_goal_symmetry`` (N+1): its n-fold symmetry n as a float (1 when no goal is valid).

    With ``goal_yaw_input`` the grasp yaws are not fixed: an input ``goal_yaws`` (G, rad) gives
    each slot's ψ_g now (a pick-and-place phase block's, from the blocks' measured yaws), and
    ``goal_yaws`` of the constructor is not used.

    Eq. 2 is evaluated once per change of the inputs in each Context (a Drake cache entry shared
    by the outputs); the system keeps nothing of a simulation in itself.

    .. pydrake_system::
        name: GoalWeight
        input_ports:
        - reference_positions
        - goals
        - goal_yaws (yaw mode, with goal_yaw_input)
        output_ports:
        - weight
        - nearest_goal
        - goal_index
        - nearest_goal_rotation
        - nearest_goal_yaw (yaw mode)
        - nearest_goal_symmetry (yaw mode)
    """

    def __init__(
        self,
        *,
        num_goals: int,
        goal_rotations: np.ndarray | None = None,
        alpha: float,
        beta: float,
        horizon: int,
        dt: float,
        yaw: bool = False,
        goal_yaws: np.ndarray | None = None,
        goal_symmetries: np.ndarray | None = None,
        goal_yaw_input: bool = False,
    ):
        """
        Args:
            num_goals: number of goal slots ``G ≥ 1`` on the ``goals`` input.
            goal_rotations: (G, 3, 3) rotations ``R_j = ᵍR_b`` (base → goal frame) per slot;
                identity if ``None``.
            yaw: yaw mode: declare ``nearest_goal_yaw`` and ``nearest_goal_symmetry``.
            goal_yaws: (G,) grasp yaw ψ_g per slot (rad); zeros if ``None``.
            goal_symmetries: (G,) n-fold symmetry per slot (integers ≥ 1); ones if ``None``.
            goal_yaw_input: yaw mode: declare the ``goal_yaws`` input, whose ψ_g per slot
                replaces ``goal_yaws`` (the grasp of a goal that turns).
            alpha: slope ``α`` in 1/m (spec default 60).
            beta: offset ``β``, dimensionless (spec default 6).
            horizon: number of reference steps ``N ≥ 1`` (the reference has N+1 knots).
            dt: time between reference knots ``δt`` (s), over which goals are predicted.
        """
        super().__init__()
        if int(num_goals) != num_goals or num_goals < 1:
            raise ValueError(f"GoalWeight: num_goals must be an integer >= 1, got {num_goals}")
        count = int(num_goals)
        if goal_rotations is None:
            rotations = np.broadcast_to(np.eye(3), (count, 3, 3)).copy()
        else:
            rotations = np.array(goal_rotations, dtype=float)
            if rotations.shape != (count, 3, 3):
                raise ValueError(
                    f"GoalWeight: goal_rotations must be ({count}, 3, 3); got {rotations.shape}"
                )
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"GoalWeight: horizon must be an integer >= 1, got {horizon}")
        if not dt > 0.0:
            raise ValueError(f"GoalWeight: dt must be positive, got {dt}")
        self._num_goals = count
        # Row G is the identity: the "rotation" of index -1 (no valid goal).
        self._rotations = np.concatenate([rotations.reshape(count, 9), np.eye(3).reshape(1, 9)])
        self._alpha = float(alpha)
        self._beta = float(beta)
        self._dt = float(dt)
        self._knots = knots = int(horizon) + 1
        # numba loads the compiled kernel now, not in the first simulated step:
        self._select_into(
            np.zeros((1, knots, 3)), np.zeros((1, count, GOAL_ROW)), _Selection(knots)
        )

        self._reference = self.DeclareVectorInputPort(name="reference_positions", size=knots * 3)
        self._goals = self.DeclareVectorInputPort(name="goals", size=count * GOAL_ROW)
        self._selection = self.DeclareCacheEntry(
            description="eq. 2 per knot",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(_Selection(knots)), calc=self._calc_selection
            ),
            prerequisites_of_calc={
                self.input_port_ticket(self._reference.get_index()),
                self.input_port_ticket(self._goals.get_index()),
            },
        )
        after = {self._selection.ticket()}
        self.DeclareVectorOutputPort(
            name="weight", size=knots, calc=self._calc_weight, prerequisites_of_calc=after
        )
        self.DeclareVectorOutputPort(
            name="nearest_goal",
            size=knots * 3,
            calc=self._calc_nearest_goal,
            prerequisites_of_calc=after,
        )
        self.DeclareVectorOutputPort(
            name="goal_index", size=knots, calc=self._calc_goal_index, prerequisites_of_calc=after
        )
        self.DeclareVectorOutputPort(
            name="nearest_goal_rotation",
            size=knots * 9,
            calc=self._calc_rotation,
            prerequisites_of_calc=after,
        )
        if yaw:
            yaws = np.zeros(count) if goal_yaws is None else np.array(goal_yaws, dtype=float)
            symmetries = (
                np.ones(count) if goal_symmetries is None else np.array(goal_symmetries, float)
            )
            if yaws.shape != (count,) or symmetries.shape != (count,):
                raise ValueError(
                    f"GoalWeight: goal_yaws and goal_symmetries must be ({count},); got"
                    f" {yaws.shape} and {symmetries.shape}"
                )
            if not np.all(np.isfinite(yaws)) or np.any(symmetries < 1.0):
                raise ValueError("GoalWeight: goal yaws must be finite and symmetries >= 1")
            if np.any(symmetries != np.round(symmetries)):
                raise ValueError("GoalWeight: goal symmetries must be integers")
            # Row G (index -1, no valid goal): yaw 0, symmetry 1.
            self._yaws = np.concatenate([yaws, [0.0]])
            self._symmetries = np.concatenate([symmetries, [1.0]])
            self._yaw_input = None
            yaw_after = after
            if goal_yaw_input:
                self._yaw_input = self.DeclareVectorInputPort(name="goal_yaws", size=count)
                yaw_after = after | {self.input_port_ticket(self._yaw_input.get_index())}
            self.DeclareVectorOutputPort(
                name="nearest_goal_yaw",
                size=knots,
                calc=self._calc_goal_yaw,
                prerequisites_of_calc=yaw_after,
            )
            self.DeclareVectorOutputPort(
                name="nearest_goal_symmetry",
                size=knots,
                calc=self._calc_goal_symmetry,
                prerequisites_of_calc=after,
            )

    @property
    def num_goals(self) -> int:
        """Number of goal slots ``G`` of the ``goals`` input."""
        return self._num_goals

    @property
    def dt(self) -> float:
        """Time between reference knots (s)."""
        return self._dt

    def _select_into(self, points: np.ndarray, goals: np.ndarray, value: _Selection) -> None:
        select_predicted_goals_into(
            points,
            goals,
            self._dt,
            self._alpha,
            self._beta,
            value.weight,
            value.index,
            value.goal,
        )

    def _calc_selection(self, context: Context, value: AbstractValue) -> None:
        points = self._reference.Eval(context).reshape(1, self._knots, 3)
        goals = self._goals.Eval(context).reshape(1, self._num_goals, GOAL_ROW)
        self._select_into(points, goals, value.get_mutable_value())

    def _selected(self, context: Context) -> _Selection:
        # EvalAbstract + get_value: the same value as Eval, in half its binding overhead.
        return self._selection.EvalAbstract(context).get_value()

    def _calc_weight(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._selected(context).weight[0])

    def _calc_nearest_goal(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._selected(context).goal.reshape(-1))

    def _calc_goal_index(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._selected(context).index[0].astype(float))

    def _calc_rotation(self, context: Context, output: BasicVector) -> None:
        index = self._selected(context).index[0]  # -1 (no valid goal) is the identity row
        output.set_value(self._rotations[index].ravel())

    def _calc_goal_yaw(self, context: Context, output: BasicVector) -> None:
        yaws = self._yaws
        if self._yaw_input is not None:  # row G (no valid goal) stays 0
            yaws = np.concatenate([self._yaw_input.Eval(context), [0.0]])
        output.set_value(yaws[self._selected(context).index[0]])

    def _calc_goal_symmetry(self, context: Context, output: BasicVector) -> None:
        output.set_value(self._symmetries[self._selected(context).index[0]])
