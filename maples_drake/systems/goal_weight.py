"""Goal weight and nearest goal along the reference horizon (paper eq. 2, spec section 2)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.ocp import select_goals_into


class GoalWeight(LeafSystem):
    """Blends operator tracking and goal tracking (paper eq. 2).

    For every knot ``i = 0..N`` of the reference ``x_{d,i}``: ``w_i = min_j w(x_{d,i}, g_j)`` with
    ``w(x_d, g) = 1 / (1 + exp(β − α ‖x_d − g‖))``, and ``g*_i`` the goal attaining it (the
    nearest goal). Far from every goal ``w → 1`` (follow the operator); at a goal
    ``w → 1 / (1 + e^β)`` (go to the goal).

    Outputs (all direct feedthrough of ``reference_positions``, ((N+1)·3), x_d row-major, m):

    - ``weight`` (N+1): ``w_i``,
    - ``nearest_goal`` ((N+1)·3): ``g*_i`` row-major, m,
    - ``goal_index`` (N+1): index ``j`` of ``g*_i`` in ``goal_positions`` (as a float),
    - ``nearest_goal_rotation`` ((N+1)·9): ``R*_i = ᵍR_b`` of ``g*_i``, each 3×3 row-major.

    .. pydrake_system::
        name: GoalWeight
        input_ports:
        - reference_positions
        output_ports:
        - weight
        - nearest_goal
        - goal_index
        - nearest_goal_rotation
    """

    def __init__(
        self,
        *,
        goal_positions: np.ndarray,
        goal_rotations: np.ndarray | None = None,
        alpha: float,
        beta: float,
        horizon: int,
    ):
        """
        Args:
            goal_positions: (G, 3) goal positions ``g_j`` in W, m; ``G ≥ 1``.
            goal_rotations: (G, 3, 3) rotations ``R_j = ᵍR_b`` (base → goal frame); identity if
                ``None``.
            alpha: slope ``α`` in 1/m (spec default 60).
            beta: offset ``β``, dimensionless (spec default 6).
            horizon: number of reference steps ``N ≥ 1`` (the input has N+1 knots).
        """
        super().__init__()
        goals = np.array(goal_positions, dtype=float)
        if goals.ndim != 2 or goals.shape[1] != 3 or len(goals) == 0:
            raise ValueError(
                f"GoalWeight: goal_positions must be (G, 3), G >= 1; got {goals.shape}"
            )
        if goal_rotations is None:
            rotations = np.broadcast_to(np.eye(3), (len(goals), 3, 3)).copy()
        else:
            rotations = np.array(goal_rotations, dtype=float)
            if rotations.shape != (len(goals), 3, 3):
                raise ValueError(
                    f"GoalWeight: goal_rotations must be ({len(goals)}, 3, 3); got "
                    f"{rotations.shape}"
                )
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"GoalWeight: horizon must be an integer >= 1, got {horizon}")
        self._goals = goals
        self._rotations = rotations.reshape(len(goals), 9)
        self._alpha = float(alpha)
        self._beta = float(beta)
        self._knots = int(horizon) + 1
        self._memo_key: bytes | None = None
        self._goal_sets = np.ascontiguousarray(goals[None], dtype=float)  # (1, G, 3)
        self._weight = np.empty((1, self._knots))  # eq. 2 of the last input, per knot
        self._index = np.empty((1, self._knots), dtype=np.int64)
        self._goal = np.empty((1, self._knots, 3))
        self._select_at(np.zeros((1, self._knots, 3)))  # numba loads the kernel now, not in a step

        self._reference = self.DeclareVectorInputPort(
            name="reference_positions", size=self._knots * 3
        )
        self.DeclareVectorOutputPort(name="weight", size=self._knots, calc=self._calc_weight)
        self.DeclareVectorOutputPort(
            name="nearest_goal", size=self._knots * 3, calc=self._calc_nearest_goal
        )
        self.DeclareVectorOutputPort(
            name="goal_index", size=self._knots, calc=self._calc_goal_index
        )
        self.DeclareVectorOutputPort(
            name="nearest_goal_rotation", size=self._knots * 9, calc=self._calc_rotation
        )

    @property
    def goal_positions(self) -> np.ndarray:
        """(G, 3) goal positions, m."""
        return self._goals.copy()

    def _select(self, context: Context) -> None:
        # The four outputs share one evaluation of eq. 2 per distinct input (a pure function of
        # the input, so the memo cannot mix contexts up), into this system's buffers.
        x_ref = self._reference.Eval(context)
        key = x_ref.tobytes()
        if key != self._memo_key:
            self._select_at(x_ref.reshape(1, self._knots, 3))
            self._memo_key = key

    def _select_at(self, points: np.ndarray) -> None:
        select_goals_into(
            points,
            self._goal_sets,
            self._alpha,
            self._beta,
            self._weight,
            self._index,
            self._goal,
        )

    def _calc_weight(self, context: Context, output: BasicVector) -> None:
        self._select(context)
        output.set_value(self._weight[0])

    def _calc_nearest_goal(self, context: Context, output: BasicVector) -> None:
        self._select(context)
        output.set_value(self._goal.reshape(-1))

    def _calc_goal_index(self, context: Context, output: BasicVector) -> None:
        self._select(context)
        output.set_value(self._index[0].astype(float))

    def _calc_rotation(self, context: Context, output: BasicVector) -> None:
        self._select(context)
        output.set_value(self._rotations[self._index[0]].ravel())
