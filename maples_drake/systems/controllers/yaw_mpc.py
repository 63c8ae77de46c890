"""The 4-D MPC in yaw mode (issue 14): the MAPLES problem with state ``(x, ψ)`` and control
``(u, ω)`` solved at every update; the commands are ``u*_0`` and ``ω*_0``.

The position half is :class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc`'s own solve (warm start,
cold retry); the yaw half is the scalar LQ of :mod:`maples_drake.solver.yaw_lq`, in the solver's
coordinate (:func:`maples_drake.solver.ocp_yaw.fix_branches`: the operator's reference moved by whole
turns to the current yaw, the grasp yaw of each knot's nearest goal that is nearest the current
yaw), warm-started from its shifted previous solution. Together they are the 4-D problem's
solution (:mod:`maples_drake.solver.ocp_yaw`).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues

from maples_drake.solver import al_ilqr, yaw_lq
from maples_drake.solver.ocp import Constraints
from maples_drake.solver.ocp_yaw import YawWeights, fix_branches
from maples_drake.systems.controllers.base import ControllerInputs
from maples_drake.systems.controllers.mpc import USABLE, AlIlqrMpc, record_outcome


class SharedYawSolution(yaw_lq.YawBatchSolution):
    """A :class:`~maples_drake.solver.yaw_lq.YawBatchSolution` with read-only arrays, shared (not deep
    copied) when a Drake state holding it is copied (as ``controllers.SharedSolution``)."""

    @classmethod
    def of(cls, solution: yaw_lq.YawBatchSolution) -> SharedYawSolution:
        if isinstance(solution, cls):
            return solution
        fields = vars(solution)
        for value in fields.values():
            if type(value) is np.ndarray:
                value.setflags(write=False)
        shared = object.__new__(cls)
        vars(shared).update(fields)
        return shared

    def __deepcopy__(self, memo: dict) -> SharedYawSolution:
        return self

    def __copy__(self) -> SharedYawSolution:
        return self


class PoseMemory:
    """What the 4-D MPC remembers between updates: the position's and the yaw's last solutions
    (a value nobody changes: copies share it)."""

    __slots__ = ("position", "yaw")

    def __init__(self, position: al_ilqr.BatchSolution, yaw: yaw_lq.YawBatchSolution):
        self.position = position
        self.yaw = yaw

    def __deepcopy__(self, memo: dict) -> PoseMemory:
        return self

    def __copy__(self) -> PoseMemory:
        return self


class AlIlqrYawMpc(AlIlqrMpc):
    """The 4-D MPC (module docstring): :class:`AlIlqrMpc`'s ports and behaviour plus the yaw.

    In yaw mode it declares the contract's yaw inputs and the output ``tool_yaw_rate_command``
    (1, rad/s, ``ω*_0``), and for data generation ``yaw_value_gradient`` (N+1, ``V_ψ``) and
    ``yaw_rate_multipliers`` (2, ``λ_{ω,0}`` of ``[ω − ω_max, −ω − ω_max]``). ``solver_status``
    is the 4-D problem's: the status code of
    :func:`~maples_drake.solver.yaw_lq.combined_status` (the position's unless it converged, then the
    yaw's; invalid input if either's was), the position's outer iterations, its inner iterations
    plus the yaw's Riccati passes, the larger violation, and the failure counters. A 4-D solve
    that does not converge holds like the position MPC: ``u = 0`` and ``ω = 0`` (the safety stage
    brings both to rest smoothly).

    .. pydrake_system::
        name: AlIlqrYawMpc
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        - tool_yaw
        - reference_yaws
        - reference_yaw_rates
        - nearest_goal_yaw
        - nearest_goal_symmetry
        output_ports:
        - tool_velocity_command
        - tool_yaw_rate_command
        - value_gradient
        - speed_multipliers
        - solver_status
        - yaw_value_gradient
        - yaw_rate_multipliers
    """

    def __init__(
        self,
        *,
        horizon: int,
        dt: float,
        Q: np.ndarray,
        R: np.ndarray,
        P: np.ndarray,
        constraints: Constraints,
        yaw: YawWeights,
        options: al_ilqr.SolverOptions | None = None,
        period: float = 0.02,
    ):
        """yaw: the yaw half's weights q, p, r and the yaw-rate box ω_max (rad/s)."""
        super().__init__(
            horizon=horizon,
            dt=dt,
            Q=Q,
            R=R,
            P=P,
            constraints=constraints,
            options=options,
            period=period,
            yaw=True,
        )
        self._yaw_weights = yaw
        N = self._N
        solution = {self.abstract_state_ticket(self._memory_index)}  # read when a port is
        self.DeclareVectorOutputPort(
            "yaw_value_gradient", N + 1, self._calc_yaw_value_gradient, solution
        )
        self.DeclareVectorOutputPort(
            "yaw_rate_multipliers", 2, self._calc_yaw_rate_multipliers, solution
        )

    @property
    def yaw_weights(self) -> YawWeights:
        return self._yaw_weights

    def yaw_problem(self, inputs: ControllerInputs) -> yaw_lq.YawBatch:
        """The yaw half of the MPC problem at these inputs (a batch of one), branch fixed."""
        psi_ref, goal = fix_branches(
            np.array([inputs.psi]),
            inputs.psi_ref[None],
            inputs.goal_yaw[None],
            inputs.goal_symmetry[None],
        )
        return yaw_lq.YawBatch(
            dt=self._dt,
            psi0=np.array([inputs.psi]),
            psi_ref=psi_ref,
            omega_ref=inputs.omega_ref[None],
            weight=inputs.weight[None],
            goal=goal,
            weights=self._yaw_weights,
        )

    def solve_yaw(self, inputs: ControllerInputs, memory: object) -> yaw_lq.YawBatchSolution:
        """The yaw half's solution, warm-started from the previous one (a cold retry if that does
        not converge), as a :class:`SharedYawSolution`."""
        warm = memory.shifted() if isinstance(memory, yaw_lq.YawBatchSolution) else None
        problem = self.yaw_problem(inputs)
        solution = yaw_lq.solve_yaw_batch(problem, self._options, warm)
        status = solution.status[0]
        retry = (al_ilqr.SolverStatus.CONVERGED, al_ilqr.SolverStatus.INVALID_INPUT)
        if status not in retry and warm is not None:
            solution = yaw_lq.solve_yaw_batch(problem, self._options)
        return SharedYawSolution.of(solution)

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        previous = memory if isinstance(memory, PoseMemory) else None
        position = self.solve(inputs, previous.position if previous else None)
        yaw = self.solve_yaw(inputs, previous.yaw if previous else None)
        memory = PoseMemory(position, yaw)
        if not _usable(position.status[0], yaw.status[0]):
            return np.zeros(4), memory  # hold (see the class docstring)
        return np.append(position.u[0, 0], yaw.omega[0, 0]), memory

    def position_solution(self, memory: object) -> al_ilqr.BatchSolution | None:
        return memory.position if isinstance(memory, PoseMemory) else None

    @staticmethod
    def yaw_solution(memory: object) -> yaw_lq.YawBatchSolution | None:
        """The yaw half's last solution in the block's memory (None before the first update)."""
        return memory.yaw if isinstance(memory, PoseMemory) else None

    def _calc_yaw_value_gradient(self, context: Context, output: BasicVector) -> None:
        self._output_from_memory(context, output, self.yaw_solution, lambda s: s.value_gradient[0])

    def _calc_yaw_rate_multipliers(self, context: Context, output: BasicVector) -> None:
        self._output_from_memory(
            context, output, self.yaw_solution, lambda s: s.rate_multipliers[0, 0]
        )

    def _write_state(self, context: Context, discrete: DiscreteValues, memory: object) -> None:
        position, yaw = memory.position, memory.yaw
        record_outcome(
            discrete.get_mutable_value(self._status_index),
            context.get_time(),
            yaw_lq.combined_status(position.status[0], yaw.status[0]),
            usable=_usable(position.status[0], yaw.status[0]),
            deadline=position.status[0] == al_ilqr.SolverStatus.DEADLINE,
            outer=position.outer_iterations[0],
            inner=position.inner_iterations[0] + yaw.iterations[0],
            violation=max(position.max_violation[0], yaw.max_violation[0]),
            solver="4-D MPC",
        )


def _usable(position: str, yaw: str) -> bool:
    """Whether the 4-D command is sent: the position half converged or ran out of its time budget
    (its best feasible iterate, as the position MPC sends it) and the yaw half converged."""
    return position in USABLE and yaw == al_ilqr.SolverStatus.CONVERGED
