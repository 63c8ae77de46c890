"""The diagram data driver: the full Drake diagram (arm, differential IK) with the MPC inside
Algorithm 1's mixing block.

- :class:`BehaviourController`: the AL-iLQR MPC mixed with the policy, ``α u_mpc + (1 − α) π_θ``
  plus noise (paper eq. 7 / Algorithm 1), with the common controller ports of
  :mod:`maples_drake.systems.controllers.base` (a controller block like the package's own);
- :func:`make_behaviour_controller`: that block from a scenario;
- :func:`run_diagram`: one episode of the full diagram with it, turned into Hamiltonian samples by
  :func:`~maples_drake.learning.samples.samples_from_solution` (the fast driver's code path).
"""

from __future__ import annotations

import math
import time

import numpy as np
from pydrake.systems.framework import Context, State

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import build_diagram
from maples_drake.assembly.schema import Scenario
from maples_drake.learning.samples import (
    HamiltonianSamples,
    Rollout,
    count_invalid,
    samples_from_solution,
)
from maples_drake.model.operators import OperatorTrajectory
from maples_drake.policy.network import (
    NumpyPolicy,
    PolicyWeights,
    goal_velocity_feature,
    horizon_goal_feature,
)
from maples_drake.solver import al_ilqr
from maples_drake.systems.controllers.base import ControllerInputs
from maples_drake.systems.controllers.mpc import AlIlqrMpc
from maples_drake.systems.scratch import declare_scratch


class BehaviourController(AlIlqrMpc):
    """Algorithm 1's behaviour policy: ``u = α u*_0 + (1 − α) π_θ(f) + ε``, clipped to ``u_max``.

    ``u*_0`` is the AL-iLQR MPC's command (warm-started as in :class:`AlIlqrMpc`, whose
    diagnostics ports it keeps), ``π_θ`` the policy's command (clipped to ``u_max``) and ``ε``
    Gaussian command noise of standard deviation ``noise_std / period`` per axis, a pure function
    of ``(noise_seed, update index)`` with the index ``round(t / period)`` of the update's time. The MPC's solution of the last update is in the abstract
    state (:meth:`last_solution`), from which the data driver builds samples.

    Extra output: ``mpc_command`` (3, the MPC's ``u*_0``).

    .. pydrake_system::
        name: BehaviourController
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
        - mpc_command
    """

    def __init__(
        self,
        *,
        policy: PolicyWeights | None,
        alpha: float,
        noise_std: float = 0.0,
        noise_seed: int = 0,
        u_max: float | None = None,
        tuning: np.ndarray | None = None,
        **mpc,
    ):
        """
        Args:
            policy: the current policy (None only with ``alpha = 1``).
            alpha: weight of the MPC in [0, 1].
            noise_std: state noise per step it stands for, m (command noise ``noise_std/period``).
            noise_seed: seed of that noise.
            u_max: per-axis speed limit of the mixed command (m/s), or None.
            tuning: a conditioned policy's tuning inputs ``[β/α, α, P/Q]`` (3,), None for the
                other formats.
            **mpc: the :class:`AlIlqrMpc` arguments.
        """
        super().__init__(**mpc)
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"BehaviourController: alpha must be in [0, 1], got {alpha}")
        if alpha < 1.0 and policy is None:
            raise ValueError("BehaviourController: alpha < 1 needs a policy")
        self._u_max = u_max
        self._alpha = float(alpha)
        self._policy = NumpyPolicy(policy, tuning) if policy is not None else None
        """The policy's forward for :meth:`command`; in a simulation each context evaluates its
        own copy (:mod:`maples_drake.systems.scratch`)."""
        self._policies = declare_scratch(
            self,
            lambda: NumpyPolicy(policy, tuning) if policy is not None else None,
            "the forward",
        )
        self._noise_std = float(noise_std)
        self._noise_seed = int(noise_seed)
        self._mpc_index = self.DeclareDiscreteState(3)
        self.DeclareStateOutputPort("mpc_command", self._mpc_index)

    def command(self, inputs: ControllerInputs, memory: object) -> tuple[np.ndarray, object]:
        return self._mix(self._policy, inputs, memory)

    def command_in_context(
        self, context: Context, inputs: ControllerInputs, memory: object
    ) -> tuple[np.ndarray, object]:
        return self._mix(self._policies.Eval(context), inputs, memory)

    def _mix(
        self, network: NumpyPolicy | None, inputs: ControllerInputs, memory: object
    ) -> tuple[np.ndarray, object]:
        """The mixed command with the policy forward ``network``, and the MPC's solution."""
        solution = self.solve(inputs, memory)
        u = solution.u[0, 0].copy()
        if solution.status[0] == al_ilqr.SolverStatus.INVALID_INPUT:
            u[:] = 0.0  # nothing was solved (a NaN or infinity in the inputs): hold, as the MPC
        if self._alpha < 1.0:  # in the selected goal's moving frame, as the policy block runs
            goals = inputs.goal.reshape(-1)
            u_policy = self.limit(
                network.command_knots(inputs.x, inputs.x_ref[0], inputs.u_ref[0], goals, self._dt)
            )
            u = self._alpha * u + (1.0 - self._alpha) * u_policy
        if self._noise_std > 0.0:
            update_index = round(inputs.time / self.period)
            rng = np.random.default_rng([self._noise_seed, update_index])
            u += (self._noise_std / self.period) * rng.standard_normal(3)
        return u, solution

    def _update(self, context: Context, state: State) -> float:
        compute_ms = super()._update(context, state)
        solution = state.get_abstract_state(self._memory_index).get_value()
        state.get_mutable_discrete_state(self._mpc_index).SetFromVector(solution.u[0, 0])
        return compute_ms

    def last_solution(self, context: Context) -> al_ilqr.BatchSolution:
        """The MPC's solution at the last update (a batch of one)."""
        return context.get_abstract_state(self._memory_index).get_value()

    def last_command(self, context: Context) -> np.ndarray:
        """(3,) the mixed command of the last update."""
        return context.get_discrete_state(self._command_index).get_value().copy()


def make_behaviour_controller(
    scenario: Scenario,
    *,
    policy: PolicyWeights | None,
    alpha: float,
    noise_std: float = 0.0,
    noise_seed: int = 0,
) -> BehaviourController:
    """The scenario's MPC (as the controller registry builds it, :func:`maples_drake.assembly.diagram.make_controller`)
    mixed with ``policy`` by ``alpha``."""
    return BehaviourController(
        policy=policy,
        alpha=alpha,
        noise_std=noise_std,
        noise_seed=noise_seed,
        u_max=arguments.command_limit(scenario),
        tuning=arguments.policy_tuning(scenario)
        if policy is not None and policy.conditioned
        else None,
        **arguments.mpc_arguments(scenario),
    )


def run_diagram(
    scenario: Scenario,
    *,
    policy: PolicyWeights | None = None,
    alpha: float = 1.0,
    noise_std: float = 0.0,
    seed: int = 0,
    operator: OperatorTrajectory | None = None,
    with_hessian: bool = True,
    demo_label: int = 0,
    conditioned: bool = False,
) -> Rollout:
    """One episode of the full diagram (UR5, differential IK) with Algorithm 1's behaviour policy.

    The controller block is a :class:`BehaviourController`:
    the scenario's AL-iLQR MPC mixed with the policy, ``α u_mpc + (1 − α) π_θ`` plus command noise
    of ``noise_std / period`` (m/s, i.e. ``noise_std`` metres per step). The simulator advances one
    control period at a time; before each controller update the driver reads the inputs the
    controller is about to see, after it the solution the MPC computed from them (the state the
    block's ``value_gradient``/``speed_multipliers``/``solver_status`` ports show), and turns the
    pair into a sample with :func:`samples_from_solution`.

    Moving goals (the scenario's ``velocity`` or ``goals_csv``) move as the diagram moves them,
    ``g(t) = position + t·velocity`` from the episode's start, the fast driver's definition; the
    samples then carry the selected goal's velocity ``v̂`` from the MPC's goal knots
    (:func:`~maples_drake.policy.network.goal_velocity_feature`) and the policy part of the
    behaviour runs in the goal's moving frame, as the run-time block does. ``conditioned``: the
    conditioned policy's samples, with the goal velocity and the scenario's tuning
    (:func:`~maples_drake.assembly.arguments.policy_tuning`) whether or not the goals move.
    """
    from pydrake.systems.analysis import Simulator

    start = time.perf_counter()
    block = make_behaviour_controller(
        scenario, policy=policy, alpha=alpha, noise_std=noise_std, noise_seed=seed
    )
    maples = build_diagram(scenario, controller=block, operator=operator)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    context = block.GetMyContextFromRoot(simulator.get_context())
    period = scenario.control_period
    moving = conditioned or arguments.goals_move(scenario)  # samples carry the goal velocity v̂
    tuning = {"tuning0": arguments.policy_tuning(scenario)[None]} if conditioned else {}
    steps = int(math.floor(maples.duration() / period + 1e-9))
    parts, states, commands = [], [], []
    solves, solve_seconds, unconverged, invalid = 0, 0.0, 0, 0
    for k in range(steps + 1):
        simulator.AdvanceTo(k * period)  # stops before the controller's update at k·period
        inputs = block.read_inputs(context)
        states.append(inputs.x.copy())
        if k == steps:
            break
        simulator.AdvanceTo((k + 0.5) * period)  # runs the update at k·period
        solution = block.last_solution(context)
        if not np.array_equal(solution.x[0, 0], inputs.x):
            raise RuntimeError("run_diagram: the MPC solved at another state than was read")
        solves += 1
        solve_seconds += 1e-3 * solution.solve_ms
        problem = block.problem(inputs)
        part = samples_from_solution(
            problem,
            solution,
            u_max=arguments.command_limit(scenario),
            demo=demo_label,
            step=k,
            with_hessian=with_hessian,
            conditioning={
                "goal_velocity0": goal_velocity_feature(problem.goal, problem.dt),
                **(
                    {
                        "horizon_goal0": horizon_goal_feature(
                            problem.goal,
                            problem.dt,
                            goal_velocity_feature(problem.goal, problem.dt),
                        ),
                        **tuning,
                    }
                    if conditioned
                    else {}
                ),
            }
            if moving
            else None,
        )
        invalid_now = count_invalid(solution)
        invalid += invalid_now
        unconverged += 1 - len(part) - invalid_now
        parts.append(part)
        commands.append(block.last_command(context))
    return Rollout(
        states=np.array(states)[None],
        commands=np.array(commands)[None],
        samples=HamiltonianSamples.concatenate(parts),
        solves=solves,
        unconverged=unconverged,
        invalid_input=invalid,
        solve_seconds=solve_seconds,
        seconds=time.perf_counter() - start,
    )
