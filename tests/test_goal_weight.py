"""GoalWeight: paper eq. 2 per knot, against the closed form written out by hand."""

import math

import numpy as np
import pytest

from maples_drake.systems.goal_weight import GoalWeight

ALPHA, BETA = 60.0, 6.0
GOALS = np.array([[0.50, 0.20, 0.05], [0.45, -0.10, 0.05], [0.30, 0.00, 0.20]])


def rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


ROTATIONS = np.stack([rotation_z(0.3), rotation_z(-1.1), rotation_z(2.0)])


def by_hand(x_ref):
    """Per knot: min_j 1/(1+exp(β − α‖x − g_j‖)) and the j attaining it, one scalar at a time."""
    weights, indices = [], []
    for x in x_ref:
        candidates = []
        for j, g in enumerate(GOALS):
            d = math.sqrt(sum((x[k] - g[k]) ** 2 for k in range(3)))
            candidates.append((1.0 / (1.0 + math.exp(BETA - ALPHA * d)), j))
        w, j = min(candidates)
        weights.append(w)
        indices.append(j)
    return np.array(weights), np.array(indices)


def make_dut(horizon, rotations=ROTATIONS):
    return GoalWeight(
        goal_positions=GOALS, goal_rotations=rotations, alpha=ALPHA, beta=BETA, horizon=horizon
    )


def test_ports():
    dut = make_dut(horizon=10)
    assert dut.get_input_port().get_name() == "reference_positions"
    assert dut.get_input_port().size() == 33
    sizes = {dut.get_output_port(k).get_name(): dut.get_output_port(k).size() for k in range(4)}
    assert sizes == {
        "weight": 11,
        "nearest_goal": 33,
        "goal_index": 11,
        "nearest_goal_rotation": 99,
    }


def test_weight_nearest_goal_and_rotation_match_eq_2():
    horizon = 15
    dut = make_dut(horizon)
    context = dut.CreateDefaultContext()
    # A reference passing near each goal in turn, so every goal is selected somewhere.
    x_ref = np.linspace([0.55, 0.25, 0.06], [0.28, -0.02, 0.22], horizon + 1)
    x_ref[5:9] = np.linspace([0.47, -0.06, 0.06], [0.43, -0.12, 0.04], 4)
    dut.get_input_port().FixValue(context, x_ref.ravel())

    weight, index = by_hand(x_ref)
    assert set(index) == {0, 1, 2}
    np.testing.assert_allclose(dut.GetOutputPort("weight").Eval(context), weight, rtol=1e-12)
    np.testing.assert_array_equal(dut.GetOutputPort("goal_index").Eval(context), index)
    np.testing.assert_array_equal(
        dut.GetOutputPort("nearest_goal").Eval(context).reshape(-1, 3), GOALS[index]
    )
    np.testing.assert_array_equal(
        dut.GetOutputPort("nearest_goal_rotation").Eval(context).reshape(-1, 3, 3),
        ROTATIONS[index],
    )


def test_limits_far_from_and_at_a_goal():
    dut = make_dut(horizon=1)
    context = dut.CreateDefaultContext()
    far = np.array([2.0, 2.0, 2.0])
    dut.get_input_port().FixValue(context, np.concatenate([GOALS[2], far]))
    weight = dut.GetOutputPort("weight").Eval(context)
    np.testing.assert_allclose(weight[0], 1.0 / (1.0 + math.exp(BETA)), rtol=1e-12)
    assert 1.0 - weight[1] < 1e-40  # exp(6 − 60·3.0) is ~1e-76
    # The switch is centred at β/α = 0.10 m from the goal: w = ½ there.
    dut.get_input_port().FixValue(context, np.concatenate([GOALS[2] + [0, 0, 0.1], far]))
    np.testing.assert_allclose(dut.GetOutputPort("weight").Eval(context)[0], 0.5, rtol=1e-12)


def test_rotations_default_to_identity():
    dut = make_dut(horizon=2, rotations=None)
    context = dut.CreateDefaultContext()
    dut.get_input_port().FixValue(context, np.tile(GOALS[1], 3))
    np.testing.assert_array_equal(
        dut.GetOutputPort("nearest_goal_rotation").Eval(context), np.tile(np.eye(3).ravel(), 3)
    )


def test_outputs_follow_the_input():
    dut = make_dut(horizon=3)
    for k in range(dut.num_output_ports()):
        assert dut.HasDirectFeedthrough(0, k)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="goal_positions"):
        GoalWeight(goal_positions=np.zeros((0, 3)), alpha=ALPHA, beta=BETA, horizon=3)
    with pytest.raises(ValueError, match="goal_rotations"):
        GoalWeight(
            goal_positions=GOALS, goal_rotations=ROTATIONS[:2], alpha=ALPHA, beta=BETA, horizon=3
        )
    with pytest.raises(ValueError, match="horizon"):
        GoalWeight(goal_positions=GOALS, alpha=ALPHA, beta=BETA, horizon=0)
