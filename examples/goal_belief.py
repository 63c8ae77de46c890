"""Goal-belief assistance, in the style of Javdani, Srinivasa & Bagnell (2015), "Shared autonomy
via hindsight optimization" — a plug-in controller block, written outside the package.

Run it from the repository root like any controller::

    maples-drake simulate diagrams/pick_four_blocks.yaml --controller examples.goal_belief:make
    maples-drake evaluate --quick --controller mpc --controller examples.goal_belief:make

The idea: the robot does not know which goal the operator wants, so it keeps a probability
distribution over the goals (the *belief*), updates it from the operator's motion, and assists
towards each goal in proportion to how much more likely than chance it has become.

Notation (W frame, metres, seconds): goals ``g_1..g_G``; at the k-th update (every control period)
``x_k`` is the operator reference ``x_{d,0}`` (the Kalman estimate of the operator's hand, the
controller contract's ``reference_positions`` knot 0); ``x`` the measured tool position; ``b_k(g)``
the belief.

**Belief (maximum-entropy inverse optimal control).** Javdani et al. model the operator as
noisily optimal for a cost C_g that depends on the goal: ``p(ξ | g) ∝ exp(−η C_g(ξ))``. Take C_g =
path length, so that the cost-to-go is the distance ``V_g(x) = ‖x − g‖``. Then, as in their
eq. (4), the likelihood of the path so far ``x_0..x_k`` is ``exp(−η (C(x_0..x_k) + V_g(x_k) −
V_g(x_0)))``; the path length is the same for every goal and cancels in the normalisation, so
one update is the Boltzmann likelihood of the step given each goal, the decrease of that goal's
cost-to-go::

    log b_{k+1}(g) = log b_k(g) + η (‖x_k − g‖ − ‖x_{k+1} − g‖) − log Z_{k+1}

and, after K steps, in closed form ``b_K(g) ∝ p(g) exp(η (‖x_0 − g‖ − ‖x_K − g‖))``, with ``p(g)``
the prior. ``η`` (the *rationality*, 1/m) says how deliberate the operator is: the odds of two
goals change by a factor e for each ``1/η`` metres of extra progress towards one of them (the
default, 40 /m: e per 2.5 cm). The belief is kept as its logarithm, normalised every update, in
the block's Context (discrete state), never in the Python object.

**Assistance.** Each goal ``g`` gets the assistance weight ``a_g = a_max · clip((b(g) − 1/G) /
(1 − 1/G), 0, 1)``: nothing for a goal no more likely than chance (so a uniform belief gives plain
teleoperation), ``a_max`` for a certain one, and ``Σ a_g ≤ a_max``. The command blends the
operator's with a goal-directed command per goal::

    u_teleop = u_{d,0} + k (x_{d,0} − x),   u_g = clip(k_g (g − x), ±u_max)
    u = u_teleop + Σ_g a_g (u_g − u_teleop),   clipped to ±u_max per axis

This is a first-order stand-in for the paper's hindsight optimisation (which minimises the
belief-weighted cost-to-go over the robot's action), with the operator's own command blended in
as in policy blending (Dragan & Srinivasa 2013). A goal the operator turns away from loses belief
(its cost-to-go grows), and with it its pull: the operator keeps the last word by moving.

**Numbers.** Those the package already has are read from the scenario: the goals, the teleop gain
``k`` (``teleop.gain``), the speed limit (``constraints.u_max``) and the control period. The
others, which the package's scenario does not know, are this module's :class:`GoalBeliefConfig`
(each with its unit); to change them, give ``--controller`` another callable, e.g. one made by
:func:`make_with`.

The block declares only the three common inputs it uses (``tool_position``,
``reference_positions``, ``reference_velocities``) and, besides the required
``tool_velocity_command``, an output ``goal_belief`` (G) for plots. It times its updates in a
:class:`~maples_drake.systems.controllers.base.StepTimer` (optional in the contract; a profiler's log
beside the Context, not simulation state), so the evaluation reports its step time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from maples_drake.assembly import arguments
from maples_drake.assembly.schema import Scenario
from maples_drake.systems.controllers.base import StepTimer

# ---------------------------------------------------------------------------------------------
# The math (numpy only)
# ---------------------------------------------------------------------------------------------


def normalised_log(log_weights: np.ndarray) -> np.ndarray:
    """(G,) ``log_weights`` shifted so that their exponentials sum to 1 (a log-sum-exp)."""
    top = np.max(log_weights)
    return log_weights - (top + np.log(np.sum(np.exp(log_weights - top))))


def belief_update(
    log_belief: np.ndarray,
    x_before: np.ndarray,
    x_after: np.ndarray,
    goals: np.ndarray,
    rationality: float,
) -> np.ndarray:
    """One Bayes update of the goal belief from a step of the operator (module docstring).

    Args:
        log_belief: (G,) log b_k.
        x_before: (3,) operator position x_k, m.
        x_after: (3,) operator position x_{k+1}, m.
        goals: (G, 3) goal positions, m.
        rationality: η, 1/m.

    Returns:
        (G,) log b_{k+1}, normalised.
    """
    progress = np.linalg.norm(goals - x_before, axis=1) - np.linalg.norm(goals - x_after, axis=1)
    return normalised_log(log_belief + rationality * progress)


def assistance_weights(belief: np.ndarray, max_assistance: float) -> np.ndarray:
    """(G,) ``a_g = a_max · clip((b(g) − 1/G) / (1 − 1/G), 0, 1)`` (``a_max`` for a single goal)."""
    G = len(belief)
    if G == 1:
        return np.array([max_assistance])
    return max_assistance * np.clip((belief - 1.0 / G) / (1.0 - 1.0 / G), 0.0, 1.0)


def assisted_command(
    *,
    x: np.ndarray,
    x_ref: np.ndarray,
    u_ref: np.ndarray,
    goals: np.ndarray,
    weights: np.ndarray,
    teleop_gain: float,
    goal_gain: float,
    u_max: float | None,
) -> np.ndarray:
    """(3,) ``u = u_teleop + Σ_g a_g (u_g − u_teleop)`` (module docstring), clipped to ``u_max``.

    Args:
        x: (3,) tool position, m. x_ref: (3,) operator reference x_{d,0}, m. u_ref: (3,) u_{d,0}, m/s.
        goals: (G, 3), m. weights: (G,) assistance weights a_g.
        teleop_gain: k, 1/s. goal_gain: k_g, 1/s. u_max: per-axis limit, m/s (None: none).
    """
    teleop = u_ref + teleop_gain * (x_ref - x)
    towards = goal_gain * (goals - x)  # (G, 3)
    if u_max is not None:
        towards = np.clip(towards, -u_max, u_max)
    u = teleop + weights @ (towards - teleop)
    return u if u_max is None else np.clip(u, -u_max, u_max)


# ---------------------------------------------------------------------------------------------
# The block
# ---------------------------------------------------------------------------------------------


class GoalBeliefAssistance(LeafSystem):
    """Goal-belief assistance (module docstring); every ``period`` seconds it updates the belief
    from the operator reference and holds the assisted command.

    State: discrete ``[log b (G), x_k (3), started (1)]`` and the command (3). The first update
    only records ``x_0`` (the belief stays the prior).

    .. pydrake_system::
        name: GoalBeliefAssistance
        input_ports:
        - tool_position
        - reference_positions
        - reference_velocities
        output_ports:
        - tool_velocity_command
        - goal_belief
    """

    def __init__(
        self,
        *,
        goals: np.ndarray,
        horizon: int,
        rationality: float,
        teleop_gain: float,
        goal_gain: float,
        max_assistance: float,
        prior: np.ndarray | None = None,
        period: float = 0.02,
        u_max: float | None = None,
    ):
        """goals: (G, 3) m. horizon: N of the reference ports. rationality: η, 1/m.
        teleop_gain, goal_gain: 1/s. max_assistance: a_max in [0, 1]. prior: (G,) positive
        relative weights (default uniform). period: s. u_max: m/s per axis (None: none)."""
        super().__init__()
        self._goals = np.array(goals, dtype=float).reshape(-1, 3)
        G = len(self._goals)
        prior = np.ones(G) if prior is None or len(prior) == 0 else np.asarray(prior, float)
        if prior.shape != (G,) or not np.all(prior > 0.0):
            raise ValueError(f"prior: expected {G} positive weights, got {prior}")
        if not rationality >= 0.0 or not 0.0 <= max_assistance <= 1.0:
            raise ValueError("rationality must be ≥ 0 and max_assistance in [0, 1]")
        self._G, self._eta = G, float(rationality)
        self._k, self._k_goal = float(teleop_gain), float(goal_gain)
        self._a_max, self._u_max = float(max_assistance), u_max
        N = int(horizon)
        self._x = self.DeclareVectorInputPort("tool_position", 3)
        self._x_ref = self.DeclareVectorInputPort("reference_positions", (N + 1) * 3)
        self._u_ref = self.DeclareVectorInputPort("reference_velocities", N * 3)
        initial = np.concatenate([normalised_log(np.log(prior)), np.zeros(3), [0.0]])
        self._belief_index = self.DeclareDiscreteState(BasicVector(initial))
        self._command_index = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(float(period), 0.0, self._update)
        self.DeclareStateOutputPort("tool_velocity_command", self._command_index)
        self.DeclareVectorOutputPort("goal_belief", G, self._calc_belief)
        self.step_timer = StepTimer()  # wall times only; the simulation state is in the Context

    def _update(self, context: Context, state: DiscreteValues) -> None:
        start = time.perf_counter()
        memory = context.get_discrete_state(self._belief_index).get_value()
        G = self._G
        log_belief, x_before, started = memory[:G], memory[G : G + 3], memory[G + 3]
        x, x_ref = self._x.Eval(context), self._x_ref.Eval(context)[:3]
        u_ref = self._u_ref.Eval(context)[:3]
        computing = time.perf_counter()
        if started:
            log_belief = belief_update(log_belief, x_before, x_ref, self._goals, self._eta)
        u = assisted_command(
            x=x,
            x_ref=x_ref,
            u_ref=u_ref,
            goals=self._goals,
            weights=assistance_weights(np.exp(log_belief), self._a_max),
            teleop_gain=self._k,
            goal_gain=self._k_goal,
            u_max=self._u_max,
        )
        compute_ms = 1e3 * (time.perf_counter() - computing)
        state.get_mutable_vector(self._belief_index).SetFromVector(
            np.concatenate([log_belief, x_ref, [1.0]])
        )
        state.get_mutable_vector(self._command_index).SetFromVector(u)
        step_ms = 1e3 * (time.perf_counter() - start)
        self.step_timer.record(context.get_time(), compute_ms, step_ms)

    def _calc_belief(self, context: Context, output: BasicVector) -> None:
        memory = context.get_discrete_state(self._belief_index).get_value()
        output.SetFromVector(np.exp(memory[: self._G]))


# ---------------------------------------------------------------------------------------------
# CALLABLE(scenario): what --controller examples.goal_belief:make calls
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class GoalBeliefConfig:
    """The numbers of the goal-belief assistance that the package's scenario does not have."""

    rationality: float = 40.0
    """η (1/m): the odds of two goals change by e per 1/η metres of extra progress to one."""
    prior: tuple[float, ...] = ()
    """Relative prior weight of each goal (positive, one per goal); empty = uniform."""
    goal_gain: float = 4.0
    """Gain k_g of the goal-directed command ``k_g (g − x)`` (1/s)."""
    max_assistance: float = 1.0
    """Assistance weight a_max of a goal whose belief is 1 (0..1)."""


def make_with(config: GoalBeliefConfig) -> Callable[[Scenario], GoalBeliefAssistance]:
    """A ``CALLABLE(scenario)`` building the block with ``config`` (e.g. for a module of your own:
    ``make_sharp = make_with(GoalBeliefConfig(rationality=80.0))``)."""

    def make(scenario: Scenario) -> GoalBeliefAssistance:
        """Goal-belief assistance (Javdani et al. 2015 style), configured from the scenario."""
        return GoalBeliefAssistance(
            goals=arguments.goal_positions(scenario),
            horizon=scenario.mpc.horizon,
            rationality=config.rationality,
            teleop_gain=scenario.teleop.gain,
            goal_gain=config.goal_gain,
            max_assistance=config.max_assistance,
            prior=np.array(config.prior) if config.prior else None,
            period=scenario.control_period,
            u_max=scenario.constraints.u_max,
        )

    make.label = "goal-belief assistance"  # how the evaluation's report and figures name it
    make.colour = "tab:red"
    return make


make = make_with(GoalBeliefConfig())
"""``--controller examples.goal_belief:make``: the block with :class:`GoalBeliefConfig`'s defaults."""
