"""The guarded policy: the MAPLES policy, a run-time monitor, and the AL-iLQR MPC as fallback.

Every update the monitor (:mod:`maples_drake.policy.monitor`) looks at the step:

- **out of distribution**: the policy's input ``f = [x − x_{d,0}, u_{d,0}, x − g*_0]`` is
  farther than the card's threshold from the training inputs (Mahalanobis distance in the
  scaled input space, ``d > d_max``);
- **unseen constraint near**: the tool ``x`` or the operator reference ``x_{d,0}`` is within
  ``constraint_distance`` of a constraint the policy was not trained with (any ellipsoid
  obstacle, any plane other than the table).

Either flag puts the block in **fallback**: the MPC drives. It leaves fallback (the policy
drives again) once the monitor has been clear for ``clear_time`` seconds without a break
(hysteresis: a flag that flickers does not make the command switch back and forth every step).

**The MPC solves only while it drives.** It starts cold when the fallback begins (the solver's
own cold start: the operator's velocity rolled out from ``x``; 0.3–0.5 ms at N = 50 next to the
obstacle, measured) and is warm-started from its previous step's solution for as long as the
fallback lasts; when the policy takes over again the solution is dropped (by the next fallback it
would be stale). So a policy step costs a policy step plus the monitor, and the fallback costs
what the MPC costs. A solve that does not converge holds (zero command), as the MPC block does.

**State.** Everything lives in the Context: the command (discrete), the MPC's solution and the
fallback mode with the time the monitor became clear (the abstract state, one immutable
:class:`GuardMemory`, written only while the MPC drives and when it hands back), and the outputs
``solver_status`` and ``guard_status`` (discrete, the latter with the count of fallback steps).
Two runs end in identical Contexts; a cloned Context continues as the original. While the policy
drives, an update reads only knot 0 of its inputs, as the plain policy block does.

Outputs beyond the common ``tool_velocity_command``:

- ``solver_status`` (7): the MPC's (:class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc`) for the
  steps it solved; status 0 and no iterations on policy steps; the counts accumulate;
- ``guard_status`` (6): ``[fallback (0/1), out of distribution (0/1), unseen constraint near
  (0/1), d / d_max, clearance from the nearest unseen constraint (m; 1e3 without one), steps in
  fallback so far]``.

.. pydrake_system::
    name: GuardedPolicy
    input_ports:
    - tool_position
    - reference_positions
    - reference_velocities
    - weight
    - nearest_goal
    - nearest_goal_rotation
    output_ports:
    - tool_velocity_command
    - solver_status
    - guard_status
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Context, State

from maples_drake.policy.monitor import InputMonitor
from maples_drake.policy.network import NumpyPolicy, PolicyWeights
from maples_drake.solver import al_ilqr
from maples_drake.systems.controllers.base import Controller
from maples_drake.systems.controllers.mpc import (
    SOLVER_STATUS_SIZE,
    USABLE,
    AlIlqrMpc,
    update_solver_status,
)
from maples_drake.systems.scratch import declare_scratch

#: Clearance reported on ``guard_status`` when there is no unseen constraint (m).
NO_CONSTRAINT_CLEARANCE = 1e3
#: Size of the ``guard_status`` output.
GUARD_STATUS_SIZE = 6


@dataclass(frozen=True)
class GuardMemory:
    """The guard's abstract state: immutable, so Drake's copies of the state share it.

    Attributes:
        fallback: whether the MPC drives.
        clear_since: simulation time (s) from which the monitor has been clear while in
            fallback; NaN while it is flagged or out of fallback.
        solution: the MPC's solution of the last fallback step (None out of fallback).
    """

    fallback: bool = False
    clear_since: float = math.nan
    solution: al_ilqr.BatchSolution | None = None

    def __deepcopy__(self, memo: dict) -> GuardMemory:
        return self

    def __copy__(self) -> GuardMemory:
        return self


#: The memory of a block that has not fallen back yet (its abstract state starts as None).
POLICY_DRIVES = GuardMemory()


def hysteresis(
    fallback: bool, clear_since: float, flagged: bool, time: float, clear_time: float
) -> tuple[bool, float]:
    """The fallback mode after one update: ``(fallback, clear_since)``.

    Enter (or stay in) fallback whenever the step is flagged; out of fallback, stay out while it
    is not; in fallback and clear, leave once it has been clear for ``clear_time`` seconds
    (``time − clear_since ≥ clear_time``, ``clear_since`` the time of the first clear update).
    """
    if flagged:
        return True, math.nan
    if not fallback:
        return False, math.nan
    since = time if math.isnan(clear_since) else clear_since
    if time - since >= clear_time - 1e-9:
        return False, math.nan
    return True, since


class GuardedPolicy(Controller):
    """The MAPLES policy with a run-time monitor and the AL-iLQR MPC as fallback (module
    docstring).

    .. pydrake_system::
        name: GuardedPolicy
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        - weight
        - nearest_goal
        - nearest_goal_rotation
        output_ports:
        - tool_velocity_command
        - solver_status
        - guard_status
    """

    def __init__(
        self,
        *,
        weights: PolicyWeights,
        monitor: InputMonitor,
        mpc: AlIlqrMpc,
        constraint_distance: float,
        clear_time: float,
        plane_normals: np.ndarray,
        plane_offsets: np.ndarray,
        ellipsoid_centers: np.ndarray,
        ellipsoid_radii: np.ndarray,
        horizon: int,
        period: float = 0.02,
        tuning: np.ndarray | None = None,
        dt: float | None = None,
    ):
        """
        Args:
            weights: the policy network (the paper's 9 inputs or the conditioned 15).
            tuning, dt: the conditioned policy's tuning ``[β/α, α, P/Q]`` (None for the paper's
                policy) and the knot spacing of ``nearest_goal`` (s; None: goals at rest), as
                :class:`~maples_drake.systems.controllers.maples_policy.MaplesPolicy` takes them.
            monitor: the out-of-distribution test (from the policy card).
            mpc: the fallback controller, used as a law (its :meth:`AlIlqrMpc.solve`), not as
                a block of the diagram; same horizon and period.
            constraint_distance: clearance (m) from an unseen constraint below which the step is
                flagged.
            clear_time: how long the monitor must be clear before the policy drives again (s).
            plane_normals, plane_offsets: (K, 3) unit normals and (K,) offsets of the planes the
                policy never saw (``nᵀx ≥ d``; not the table).
            ellipsoid_centers, ellipsoid_radii: (E, 3) each, the obstacles (m).
            horizon: N. period: the control period (s).
        """
        super().__init__(horizon=horizon, period=period, u_max=None)  # the safety stage limits
        if mpc.horizon != horizon or mpc.period != period:
            raise ValueError("GuardedPolicy: the MPC must have the same horizon and period")
        if not constraint_distance >= 0.0:
            raise ValueError(
                f"GuardedPolicy: constraint_distance must be >= 0, got {constraint_distance}"
            )
        if not clear_time >= 0.0:
            raise ValueError(f"GuardedPolicy: clear_time must be >= 0, got {clear_time}")
        if weights.yaw:
            raise ValueError("GuardedPolicy: the guarded policy is position-only")
        if monitor.input_size != weights.input_size:
            raise ValueError(
                f"GuardedPolicy: the monitor tests {monitor.input_size} inputs, the policy has"
                f" {weights.input_size}"
            )
        if weights.conditioned and (tuning is None or dt is None or not dt > 0.0):
            raise ValueError("GuardedPolicy: a conditioned policy needs its tuning and dt > 0")
        if dt is not None and not dt > 0.0:
            raise ValueError(f"GuardedPolicy: dt must be positive, got {dt}")
        self._dt = None if dt is None else float(dt)
        tuning = tuning if weights.conditioned else None
        # The policy's forward, one per context (systems/scratch).
        self._networks = declare_scratch(self, lambda: NumpyPolicy(weights, tuning), "the forward")
        self._scratch_network = NumpyPolicy(weights, tuning)  # for distance() outside a context
        self._monitor = monitor
        self._mpc = mpc
        self._constraint_distance = float(constraint_distance)
        self._clear_time = float(clear_time)
        # d(f) = ‖L⁻¹(f/s − μ)‖ = ‖W f − c‖ with W = L⁻¹ diag(1/s), c = L⁻¹ μ (computed once).
        inverse = np.linalg.inv(monitor.cholesky)
        self._whiten = np.ascontiguousarray(inverse / monitor.input_scale[None, :])  # (n, n)
        self._centre = inverse @ monitor.mean  # (n,)
        self._threshold = float(monitor.threshold)
        self._planes = [
            (n.tolist(), float(d))
            for n, d in zip(
                np.reshape(plane_normals, (-1, 3)), np.reshape(plane_offsets, -1), strict=True
            )
        ]
        self._ellipsoids = [
            (o.tolist(), (1.0 / r).tolist(), float(r.min()))
            for o, r in zip(
                np.reshape(ellipsoid_centers, (-1, 3)),
                np.reshape(ellipsoid_radii, (-1, 3)),
                strict=True,
            )
        ]
        self._solver_status_index = self.DeclareDiscreteState(SOLVER_STATUS_SIZE)
        self._guard_index = self.DeclareDiscreteState(GUARD_STATUS_SIZE)
        self.DeclareStateOutputPort("solver_status", self._solver_status_index)
        self.DeclareStateOutputPort("guard_status", self._guard_index)

    @property
    def monitor(self) -> InputMonitor:
        return self._monitor

    # --- the monitor ------------------------------------------------------------------------

    def distance(self, x, x_ref0, u_ref0, goal0, goal_velocity=None, horizon_goal=None) -> float:
        """``d(f)`` of the policy input at these (3,) vectors (the monitor's statistic), in the
        frame of a goal moving at ``goal_velocity`` (3,) (None: at rest); the conditioned
        policy's also with the horizon's goal ``ĝ_N`` (3,) (None: ``goal0``)."""
        f = self._scratch_network.fill(x, x_ref0, u_ref0, goal0, goal_velocity, horizon_goal)
        return self._distance_of(f)

    def _distance_of(self, f: np.ndarray) -> float:
        whitened = np.dot(self._whiten, f)
        whitened -= self._centre
        return math.sqrt(float(np.dot(whitened, whitened)))

    def clearance(self, point: list[float]) -> float:
        """The smallest clearance (m) of a point from the unseen constraints
        (:func:`maples_drake.policy.monitor.unseen_constraint_clearance`, in Python floats)."""
        best = math.inf
        px, py, pz = point
        for (nx, ny, nz), d in self._planes:
            best = min(best, nx * px + ny * py + nz * pz - d)
        for (ox, oy, oz), (ix, iy, iz), r_min in self._ellipsoids:
            scaled = math.sqrt(
                ((px - ox) * ix) ** 2 + ((py - oy) * iy) ** 2 + ((pz - oz) * iz) ** 2
            )
            best = min(best, (scaled - 1.0) * r_min)
        return best

    # --- the update ------------------------------------------------------------------------

    def _update(self, context: Context, state: State) -> float:
        """The periodic update (module docstring), lean while the policy drives: only knot 0 of
        the inputs is read, and the abstract state is written only when the MPC drives or hands
        back. Returns the compute time (ms) for the step timer (the MPC's remaining inputs are
        read outside it)."""
        x = self._x.Eval(context)
        x_ref0 = self._x_ref.Eval(context)[:3]
        u_ref0 = self._u_ref.Eval(context)[:3]
        goals = self._goal.Eval(context)
        network = self._networks.Eval(context)
        start = time.perf_counter()
        features = network.fill_knots(x, x_ref0, u_ref0, goals, self._dt)
        distance = self._distance_of(features)
        clearance = math.inf
        if self._planes or self._ellipsoids:
            clearance = min(self.clearance(x.tolist()), self.clearance(x_ref0.tolist()))
        out_of_distribution = not distance <= self._threshold  # NaN flags too
        near = not clearance > self._constraint_distance
        memory = context.get_abstract_state(self._memory_index).get_value()
        before = memory if isinstance(memory, GuardMemory) else POLICY_DRIVES
        fallback, clear_since = hysteresis(
            before.fallback,
            before.clear_since,
            out_of_distribution or near,
            context.get_time(),
            self._clear_time,
        )
        reading = 0.0
        solution = None
        if fallback:
            tic = time.perf_counter()
            inputs = self.read_inputs(context)  # every knot (the four above are cached)
            reading = time.perf_counter() - tic
            warm = before.solution if before.fallback else None  # cold at the start
            solution = self._mpc.solve(inputs, warm)
            usable = solution.status[0] in USABLE  # converged, or feasible at the deadline
            u = solution.u[0, 0] if usable else np.zeros(3)  # a failure: hold, as the MPC
        else:
            u = network.forward_filled()
        elapsed = 1e3 * (time.perf_counter() - start - reading)
        state.get_mutable_discrete_state(self._command_index).SetFromVector(u)
        if fallback or before.fallback:
            memory = GuardMemory(fallback, clear_since, solution) if fallback else POLICY_DRIVES
            state.get_mutable_abstract_state(self._memory_index).set_value(memory)
        steps = context.get_discrete_state(self._guard_index).get_value()[5]
        state.get_mutable_discrete_state(self._guard_index).SetFromVector(
            [
                float(fallback),
                float(out_of_distribution),
                float(near),
                distance / self._threshold,
                min(clearance, NO_CONSTRAINT_CLEARANCE),
                steps + fallback,
            ]
        )
        if solution is not None or before.fallback:
            self._write_solver_status(context, state, solution)
        return elapsed

    def _write_solver_status(self, context: Context, state: State, solution) -> None:
        """``solver_status`` as the MPC block writes it for a solved step; status 0 and no
        iterations (the counts kept) for a step it did not solve."""
        status = state.get_mutable_discrete_state().get_mutable_value(self._solver_status_index)
        if solution is None:
            status[:4] = 0.0
        else:
            update_solver_status(status, context.get_time(), solution)
