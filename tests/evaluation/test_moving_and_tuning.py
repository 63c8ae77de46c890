"""The evaluation's moving-goals and tuning experiments (issues 24 item 4 and 25 item 4).

- ``moving``: the conveyor's blocks at each velocity of ``GOAL_MOTIONS`` (5 and 10 cm/s along the
  conveyor, 5 cm/s towards the base and up), every controller on the same operators, who follow
  their block after reaching it (at the end the operator is 1-4 cm off the block's position at the
  final time, not where it started);
- ``tuning``: 20 tunings inside the declared range and 3 outside, α, β = (β/α) α and P = (P/Q) Q
  as drawn; every controller on the same tuned scenario, the MPC of that tuning its reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import make_operator_trajectory
from maples_drake.evaluation import experiments


def test_moving_goals_move_at_each_velocity_and_the_operator_follows():
    planned = experiments.plan(("mpc", "policy"), sizes=experiments.QUICK, only=["moving"])
    assert list(planned) == ["moving"]
    specs = planned["moving"]
    assert len(specs) == 2 * len(experiments.GOAL_MOTIONS)
    for spec in specs:
        motion = {name: v for name, v, _ in experiments.GOAL_MOTIONS}[spec.group]
        velocities = [g.velocity for g in spec.scenario.goals]
        assert velocities == [list(motion)] * 3
        end = spec.operator.t[-1]
        block = arguments.goal_motion(spec.scenario).at(end)[0][spec.target_goal]
        start = arguments.goal_positions(spec.scenario)[spec.target_goal]
        # the operator ends near where the block is then (1-4 cm), far from where it started
        assert 0.005 <= np.linalg.norm(spec.operator.positions[-1] - block) <= 0.06
        assert np.linalg.norm(block - start) == pytest.approx(
            np.linalg.norm(motion) * (end - spec.operator.t[0]), rel=0.05
        )
    mpc = [s for s in specs if s.controller == "mpc"]
    policy = [s for s in specs if s.controller == "policy"]
    for a, b in zip(mpc, policy, strict=True):  # the same operators for every controller
        np.testing.assert_array_equal(a.operator.positions, b.operator.positions)


def test_tunings_inside_and_outside_the_range_set_alpha_beta_and_p():
    planned = experiments.plan(("mpc",), sizes=experiments.FULL, only=["tuning"])["tuning"]
    inside = [s for s in planned if s.group == "inside"]
    outside = [s for s in planned if s.group == "outside"]
    assert (len(inside), len(outside)) == (20, 3)
    ranges = experiments.TUNING_RANGE
    for spec in inside:
        w = spec.scenario.weights
        distance, pull = w.beta / w.alpha, w.P[0] / w.Q[0]
        assert ranges["takeover_distance"][0] <= distance <= ranges["takeover_distance"][1]
        assert ranges["alpha"][0] <= w.alpha <= ranges["alpha"][1]
        assert ranges["goal_pull"][0] <= pull <= ranges["goal_pull"][1]
        assert w.P == [pull * q for q in w.Q] and w.Q == [100.0] * 3
    for spec, (distance, alpha, pull) in zip(outside, experiments.OUTSIDE_TUNINGS, strict=True):
        w = spec.scenario.weights
        assert (w.alpha, w.beta, w.P) == (alpha, pytest.approx(distance * alpha), [pull * 100] * 3)
        tuning = dict(
            zip(("takeover_distance", "alpha", "goal_pull"), (distance, alpha, pull), strict=True)
        )
        assert any(not lo <= tuning[k] <= hi for k, (lo, hi) in ranges.items())
    # The tunings are spread over the range, not one value.
    alphas = [s.scenario.weights.alpha for s in inside]
    assert max(alphas) - min(alphas) > 40.0
    # The tuned scenario's operator is the scenario's own synthetic reach.
    spec = inside[0]
    np.testing.assert_array_equal(
        make_operator_trajectory(spec.scenario).positions, spec.operator.positions
    )


def test_an_unknown_experiment_is_an_input_error():
    from maples_drake.base.errors import InputError

    with pytest.raises(InputError, match="--experiment.*unknown experiment 'movin'"):
        experiments.plan(("mpc",), sizes=experiments.QUICK, only=["movin"])


def test_evaluate_warns_of_each_tuned_policy_episode_before_running_any():
    import warnings

    from maples_drake.assembly.arguments import PolicyMismatchWarning
    from maples_drake.evaluation.pipeline import warn_policy_mismatches

    specs = experiments.plan(("policy", "mpc"), sizes=experiments.QUICK, only=["tuning"])["tuning"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        warn_policy_mismatches(specs)
    texts = [str(w.message) for w in caught if issubclass(w.category, PolicyMismatchWarning)]
    policy_specs = [s for s in specs if s.controller == "policy"]
    assert len(texts) == len(policy_specs) == 4  # one per tuning, none for the MPC
    for text, spec in zip(texts, policy_specs, strict=True):
        w = spec.scenario.weights
        assert f"weights.P: trained [200, 200, 200] -> scenario [{w.P[0]:g}" in text
