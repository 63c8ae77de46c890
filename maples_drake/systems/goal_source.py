"""The goal source: the goal set at run time, on the ``goals`` port of the goal-weight block."""

from __future__ import annotations

from pydrake.systems.framework import BasicVector, Context, LeafSystem

from maples_drake.model.goals import GOAL_ROW, ConstantVelocityGoals, GoalMotion, goals_vector


class GoalSource(LeafSystem):
    """Replays a goal motion: at simulation time ``t`` the output is the motion's goals at ``t``.

    Output ``goals`` (G·7): per goal slot ``[g_x, g_y, g_z, v_x, v_y, v_z, valid]`` (m, m/s, 1 or
    0; the layout of :func:`maples_drake.model.goals.goals_vector`). The motion is one of
    :mod:`maples_drake.model.goals`: :class:`~maples_drake.model.goals.ConstantVelocityGoals` (static goals
    are the special case ``v = 0``) or :class:`~maples_drake.model.goals.GoalPaths` (a goal-path CSV,
    linear interpolation), or any object with ``num_goals``, ``is_static`` and ``at(t)``.

    The output is a function of time only, with no state (contexts are independent); for a static
    motion it depends on nothing and is computed once per context. A perception system replaces
    this block by any system with a ``goals`` output of the same layout
    (``build_diagram(..., goal_source=...)``).

    .. pydrake_system::
        name: GoalSource
        output_ports:
        - goals
    """

    def __init__(self, *, motion: GoalMotion):
        """motion: what to replay (see the class docstring)."""
        super().__init__()
        if motion.num_goals < 1:
            raise ValueError("GoalSource: the motion needs at least one goal slot")
        self._motion = motion
        ticket = self.nothing_ticket() if motion.is_static else self.time_ticket()
        self.DeclareVectorOutputPort(
            name="goals",
            size=motion.num_goals * GOAL_ROW,
            calc=self._calc_goals,
            prerequisites_of_calc={ticket},
        )

    @classmethod
    def static(cls, positions) -> GoalSource:
        """Goals at rest at ``positions`` (G, 3), m, always valid."""
        return cls(motion=ConstantVelocityGoals.static(positions))

    @property
    def motion(self) -> GoalMotion:
        return self._motion

    @property
    def num_goals(self) -> int:
        return self._motion.num_goals

    def _calc_goals(self, context: Context, output: BasicVector) -> None:
        output.set_value(goals_vector(*self._motion.at(context.get_time())))
