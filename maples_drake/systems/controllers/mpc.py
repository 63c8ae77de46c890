"""The AL-iLQR MPC as a controller block: one receding-horizon solve per control period."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, State

from maples_drake.solver import al_ilqr
from maples_drake.solver.ocp import Constraints
from maples_drake.solver.warm_start import WarmStartShift
from maples_drake.systems.controllers.base import LOG, Controller, ControllerInputs


class SharedSolution(al_ilqr.BatchSolution):
    """A :class:`~maples_drake.solver.al_ilqr.BatchSolution` with read-only arrays, shared (not deep
    copied) when a Drake state holding it is copied.

    Drake copies a Python object in an abstract state with ``copy.deepcopy`` whenever the state is
    copied, twice per unrestricted update; for a solution that is ~100 µs per MPC step. A solution
    is a value nobody changes, so sharing it between copies is safe; its arrays are made read-only
    to keep it so.
    """

    @classmethod
    def of(cls, solution: al_ilqr.BatchSolution) -> SharedSolution:
        if isinstance(solution, cls):
            return solution
        fields = vars(solution)
        for value in fields.values():
            if type(value) is np.ndarray:
                value.setflags(write=False)
        shared = object.__new__(cls)
        vars(shared).update(fields)  # the same field values (a frozen dataclass has no setter)
        return shared

    def __deepcopy__(self, memo: dict) -> SharedSolution:
        return self

    def __copy__(self) -> SharedSolution:
        return self


#: Statuses a cold retry cannot change: a solution, or input that is not finite.
_NO_RETRY = (
    al_ilqr.SolverStatus.CONVERGED,
    al_ilqr.SolverStatus.INVALID_INPUT,
    al_ilqr.SolverStatus.DEADLINE,  # no time left for another solve
)
#: The debug log line (logger ``maples_drake.controllers``) of each cold retry, with the warm
#: solve's status.
COLD_RETRY_MESSAGE = "AL-iLQR warm solve ended %s; solving again cold"
#: Statuses whose ``u*_0`` the MPC sends: a solution, or the best feasible iterate at the deadline.
USABLE = (al_ilqr.SolverStatus.CONVERGED, al_ilqr.SolverStatus.DEADLINE)
#: ``solver_status[0]`` of each :class:`~maples_drake.solver.al_ilqr.SolverStatus`, in its order.
STATUS_CODES = {s.value: i for i, s in enumerate(al_ilqr.SolverStatus)}
#: Size of ``solver_status``: code, outer and inner iterations, violation, failures, invalid
#: inputs, deadline steps (the counts so far).
SOLVER_STATUS_SIZE = 7


def update_solver_status(
    status: np.ndarray, time_s: float, solution: al_ilqr.BatchSolution
) -> None:
    """Writes the ``solver_status`` after a solve (the MPC block's layout,
    :data:`SOLVER_STATUS_SIZE`) into ``status``, which holds the one before it (its counts are
    carried on); logs as :func:`record_outcome` does."""
    result = solution.status[0]
    record_outcome(
        status,
        time_s,
        result,
        usable=result in USABLE,
        deadline=result == al_ilqr.SolverStatus.DEADLINE,
        outer=solution.outer_iterations[0],
        inner=solution.inner_iterations[0],
        violation=solution.max_violation[0],
    )


def record_outcome(
    status: np.ndarray,
    time_s: float,
    result: str,
    *,
    usable: bool,
    deadline: bool,
    outer: float,
    inner: float,
    violation: float,
    solver: str = "AL-iLQR",
) -> None:
    """One solve's outcome into the ``solver_status`` row ``status`` (in place; it holds the row
    before it): code of ``result`` (a :class:`~maples_drake.solver.al_ilqr.SolverStatus`), outer
    and inner iterations, violation, and the counts carried on (failures: not ``usable``;
    invalid inputs; ``deadline`` steps). Logs (logger ``maples_drake.controllers``, naming
    ``solver``) when failures start and end (a step out of its time budget holds if it is not
    ``usable`` but does not count as converging again), and the 1st, 10th, 100th, … step that
    runs out of the time budget (such steps come and go with the problem; the count is in
    ``status[6]``)."""
    was = int(status[0])
    if deadline:
        count = int(status[6]) + 1
        if count == 10 ** round(math.log10(count)):
            LOG.warning(
                "t = %.2f s: %s out of its time budget (%d steps so far); sending its best"
                " iterate, feasible for the planes and the speed box",
                time_s,
                solver,
                count,
            )
        status[6] = count
    if not usable and was in _USABLE_CODES:
        LOG.warning("t = %.2f s: %s %s; holding", time_s, solver, result)
    elif usable and not deadline and was not in _USABLE_CODES:
        LOG.warning("t = %.2f s: %s converges again; resuming", time_s, solver)
    status[0] = STATUS_CODES[result]
    status[1] = outer
    status[2] = inner
    status[3] = violation
    if not usable:
        status[4] += 1.0
        if result == al_ilqr.SolverStatus.INVALID_INPUT:
            status[5] += 1.0


#: ``solver_status[0]`` of the statuses whose command is sent (:data:`USABLE`).
_USABLE_CODES = tuple(STATUS_CODES[s] for s in USABLE)
#: The command while a failed solve holds, as the lean update writes it (read-only).
_HOLD = np.zeros(3)
_HOLD.setflags(write=False)


class AlIlqrMpc(Controller):
    """The MAPLES optimal control problem solved by AL-iLQR at every update, warm-started from the
    previous solution advanced by one control period (which need not be the MPC's ``dt``); the
    command is ``u*_0``.

    Extra outputs for data generation: ``value_gradient`` ((N+1)·3, the costate ``V_x``),
    ``speed_multipliers`` (6, ``λ_0`` of the speed box) and ``solver_status`` (7: status code
    0 converged / 1 max iterations / 2 not feasible / 3 line search failed / 4 invalid input /
    5 numerical failure / 6 deadline (:class:`~maples_drake.solver.al_ilqr.SolverStatus`, in order),
    outer and inner iterations, max violation, the number of failed solves so far, how many of
    those were invalid input, and the number of steps that ran out of the time budget).
    ``value_gradient`` and ``speed_multipliers`` are computed from the remembered solution when
    they are read (zero before the first update), so an update that nobody reads them after
    does not write them; ``solver_status`` is discrete state (its counts carry on).

    With a time budget (``options.time_budget_ms``) a solve that runs out of it returns its
    best iterate made feasible for the planes and the speed box (status ``deadline``): the MPC
    sends its ``u_0`` (no cold retry: there is no time left), counts the step in
    ``solver_status[6]`` (not among the failures) and logs the 1st, 10th, 100th, … of them.

    A solve that does not converge (even after a cold retry) is a fault: the command is zero, so
    the safety stage brings the robot to rest smoothly and it holds until the solver converges
    again; the failure is counted in ``solver_status`` and logged (logger
    ``maples_drake.controllers``) when it starts and when it ends. A step whose inputs hold a NaN
    or infinity is not solved at all (``invalid_input``, no cold retry): it holds likewise and is
    counted in both counters. Each solve starts from the penalty ``penalty_initial`` (the warm
    start carries states and multipliers only), so no answer depends on earlier steps' penalty.

    .. pydrake_system::
        name: AlIlqrMpc
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        output_ports:
        - tool_velocity_command
        - value_gradient
        - speed_multipliers
        - solver_status
    """

    STATUS_CODES = STATUS_CODES
    reads_every_input = True  # for a subclass's command (the lean update reads them itself)

    def __init__(
        self,
        *,
        horizon: int,
        dt: float,
        Q: np.ndarray,
        R: np.ndarray,
        P: np.ndarray,
        constraints: Constraints,
        options: al_ilqr.SolverOptions | None = None,
        period: float = 0.02,
        yaw: bool = False,
    ):
        """yaw: declare the yaw ports (for the 4-D MPC, :mod:`maples_drake.systems.controllers.yaw_mpc`)."""
        super().__init__(horizon=horizon, period=period, u_max=None, yaw=yaw)  # box: in the MPC
        self._dt = float(dt)
        self._Q, self._R, self._P = (np.asarray(M, dtype=float) for M in (Q, R, P))
        self._constraints = constraints
        self._options = options or al_ilqr.SolverOptions()
        self._shift = WarmStartShift(horizon=horizon, dt=self._dt, period=period)
        N = self._N
        # The compiled solver loads (from numba's on-disk cache, ~70 ms) now, when the block is
        # built, not in its first control steps: a solve of a problem at rest, cold and warm.
        rest = ControllerInputs(
            x=np.zeros(3),
            x_ref=np.zeros((N + 1, 3)),
            u_ref=np.zeros((N, 3)),
            weight=np.ones(N + 1),
            goal=np.zeros((N + 1, 3)),
            goal_rotation=np.broadcast_to(np.eye(3), (N + 1, 3, 3)),
        )
        self._threads = threading.local()  # each thread's prepared solver (see _prepared)
        # The lean update (_update) is the plain MPC's; a subclass with its own command (the yaw
        # MPC, the data drivers' behaviour controller) runs the base update around it.
        self._lean = all(
            getattr(type(self), name) is getattr(AlIlqrMpc, name)
            for name in ("command", "command_in_context", "solve")
        )
        self.solve(rest, self.solve(rest, None))
        # The costate and the box's multipliers are the remembered solution's, computed when a
        # port is read (data generation), not written at every update.
        solution = {self.abstract_state_ticket(self._memory_index)}
        self.DeclareVectorOutputPort(
            "value_gradient", (N + 1) * 3, self._calc_value_gradient, solution
        )
        self.DeclareVectorOutputPort("speed_multipliers", 6, self._calc_speed_multipliers, solution)
        self._status_index = self.DeclareDiscreteState(SOLVER_STATUS_SIZE)
        self.DeclareStateOutputPort("solver_status", self._status_index)

    def problem(self, inputs: ControllerInputs) -> al_ilqr.ProblemBatch:
        """The MPC problem at these inputs (a batch of one)."""
        return al_ilqr.ProblemBatch(
            dt=self._dt,
            x0=inputs.x[None],
            x_ref=inputs.x_ref[None],
            u_ref=inputs.u_ref[None],
            weight=inputs.weight[None],
            goal=inputs.goal[None],
            goal_metric=self._goal_metric(inputs.goal_rotation),
            Q=self._Q,
            R=self._R,
            constraints=self._constraints,
        )

    def _goal_metric(self, R_star: np.ndarray) -> np.ndarray:
        """(1, N+1, 3, 3) ``R*ᵀ P R*`` per knot."""
        return (np.swapaxes(R_star, -1, -2) @ self._P @ R_star)[None]

    def _prepared(self) -> al_ilqr.PreparedSolver:
        """This thread's :class:`~maples_drake.solver.al_ilqr.PreparedSolver` for the block's
        problem shape. A solve writes every array it reads first (inputs and guess), so the
        contexts a thread advances in turn may share it; threads (the kernels release the GIL)
        may not."""
        solver = getattr(self._threads, "solver", None)
        if solver is None:
            solver = al_ilqr.PreparedSolver(
                horizon=self._N,
                dt=self._dt,
                Q=self._Q,
                R=self._R,
                constraints=self._constraints,
                options=self._options,
            )
            self._threads.solver = solver
            self._threads.views = [  # each port's flat values: a view of the solver's array
                (port, array[0].reshape(-1))
                for port, array in (
                    (self._x, solver.x0),
                    (self._x_ref, solver.x_ref),
                    (self._u_ref, solver.u_ref),
                    (self._weight, solver.weight),
                    (self._goal, solver.goal),
                )
            ]
        return solver

    def solve(self, inputs: ControllerInputs, memory: object) -> al_ilqr.BatchSolution:
        """The solution at these inputs, warm-started from ``memory`` (the previous solution)
        advanced by one control period (:class:`~maples_drake.solver.warm_start.WarmStartShift`: one
        knot when the period is ``dt``, else interpolated along the previous solution), with a
        cold retry when the warm solve does not converge (:data:`_NO_RETRY`; each retry logs
        :data:`COLD_RETRY_MESSAGE` at debug level).

        The inputs and the warm start are written into the prepared solver's arrays (the same
        problem as :meth:`problem`, bit for bit; the goal metric ``R*ᵀ P R*`` computed again only
        when the nearest goals' rotations change). The solution is returned as a
        :class:`SharedSolution`, whose arrays are read-only, so that keeping it in the abstract
        state costs no deep copy per update.
        """
        solver = self._prepared()
        solver.x0[0] = inputs.x
        solver.x_ref[0] = inputs.x_ref
        solver.u_ref[0] = inputs.u_ref
        solver.weight[0] = inputs.weight
        solver.goal[0] = inputs.goal
        return self._solve_written(solver, inputs.goal_rotation, memory)

    def _solve_written(
        self, solver: al_ilqr.PreparedSolver, R_star: np.ndarray, memory: object
    ) -> SharedSolution:
        """:meth:`solve` once the inputs but the goal rotations ``R_star`` ((N+1)·9 values, any
        shape) are in ``solver``'s arrays."""
        key = R_star.tobytes()  # the nearest goal's rotation changes rarely: its metric is kept
        if key != getattr(self._threads, "rotations", None):
            R_star = R_star.reshape(-1, 3, 3)
            np.matmul(np.swapaxes(R_star, -1, -2) @ self._P, R_star, out=solver.goal_metric[0])
            self._threads.rotations = key
        warm = isinstance(memory, al_ilqr.BatchSolution)
        if warm:
            self._shift.into(memory, solver)
        else:
            solver.set_cold()
        solution = solver.solve(SharedSolution, read_only=True)
        status = solution.status[0]
        if status not in _NO_RETRY and warm:
            LOG.debug(COLD_RETRY_MESSAGE, status)  # counted by bench (no cost when not shown)
            solver.set_cold()
            solution = solver.solve(SharedSolution, read_only=True)  # cold retry
        return solution

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        solution = self.solve(inputs, memory)
        if solution.status[0] not in USABLE:
            return np.zeros(3), solution  # hold (see the class docstring)
        return solution.u[0, 0], solution

    def position_solution(self, memory: object) -> al_ilqr.BatchSolution | None:
        """The position problem's last solution in the block's memory (None before the first
        update)."""
        return memory if isinstance(memory, al_ilqr.BatchSolution) else None

    def _calc_value_gradient(self, context: Context, output: BasicVector) -> None:
        self._output_from_memory(
            context, output, self.position_solution, lambda s: s.value_gradient[0].reshape(-1)
        )

    def _calc_speed_multipliers(self, context: Context, output: BasicVector) -> None:
        self._output_from_memory(
            context, output, self.position_solution, lambda s: s.speed_multipliers[0, 0]
        )

    def _output_from_memory(self, context: Context, output: BasicVector, select, part) -> None:
        """``part(select(memory))`` of the block's memory on ``output``; zero where ``select``
        gives None (before the first update)."""
        chosen = select(context.get_abstract_state(self._memory_index).get_value())
        if chosen is None:
            output.SetZero()
        else:
            output.SetFromVector(part(chosen))

    def _write_state(self, context: Context, discrete: DiscreteValues, memory: object) -> None:
        update_solver_status(
            discrete.get_mutable_value(self._status_index), context.get_time(), memory
        )

    def _update(self, context: Context, state: State) -> float:
        """The base update, lean: the input ports are read straight into the prepared solver's
        arrays (the problem :meth:`solve` writes from :class:`ControllerInputs`, bit for bit),
        and the command is ``u*_0`` or the hold (no speed limit: the box is in the problem). A
        subclass that changes the command gets the base update instead."""
        if not self._lean:
            return Controller._update(self, context, state)
        solver, views = self._prepared(), self._threads.views
        for port, view in views:
            view[:] = port.Eval(context)
        R_star = self._rotation.Eval(context)
        memory = context.get_abstract_state(self._memory_index).get_value()
        start = time.perf_counter()
        solution = self._solve_written(solver, R_star, memory)
        u = solution.u[0, 0] if solution.status[0] in USABLE else _HOLD
        elapsed = 1e3 * (time.perf_counter() - start)
        discrete = state.get_mutable_discrete_state()
        discrete.set_value(self._command_index, u)
        state.get_mutable_abstract_state(self._memory_index).set_value(solution)
        self._write_state(context, discrete, solution)
        return elapsed
