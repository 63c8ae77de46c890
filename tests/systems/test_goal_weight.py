"""GoalWeight: paper eq. 2 per knot on goals given at run time and predicted over the horizon,
against eq. 2 written out by hand (scalar Python / numpy here, not the compiled kernel); in yaw
mode, the grasp yaw and symmetry of the goal nearest each knot, against the nearest goal found by
hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from maples_drake.model.goals import goals_vector
from maples_drake.systems.goal_weight import GoalWeight

ALPHA, BETA = 60.0, 6.0
DT = 0.02
GOALS = np.array([[0.50, 0.20, 0.05], [0.45, -0.10, 0.05], [0.30, 0.00, 0.20]])


def rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


ROTATIONS = np.stack([rotation_z(0.3), rotation_z(-1.1), rotation_z(2.0)])
#: Yaw mode: each goal's grasp yaw (rad) and symmetry (the grasp repeats every 2π/symmetry).
YAWS = np.array([0.3, -1.2, 2.5])
SYMMETRIES = np.array([4, 1, 2])


def by_hand(x_ref, goals, velocities=None, valid=None, dt=DT):
    """Per knot i: the goals predicted to i·dt at constant velocity, then
    min_j 1/(1+exp(β − α‖x_i − ĝ_j‖)) over the valid j, the j attaining it (the nearest: far
    from every goal all weights round to 1) and ĝ_j; with no valid goal (1, -1, x_i). One scalar
    at a time."""
    velocities = np.zeros_like(goals) if velocities is None else velocities
    valid = np.ones(len(goals), dtype=bool) if valid is None else valid
    weights, indices, nearest = [], [], []
    for i, x in enumerate(x_ref):
        candidates = []
        for j, (g, v) in enumerate(zip(goals, velocities, strict=True)):
            if not valid[j]:
                continue
            predicted = [g[k] + i * dt * v[k] for k in range(3)]
            d = math.sqrt(sum((x[k] - predicted[k]) ** 2 for k in range(3)))
            candidates.append((d, j, 1.0 / (1.0 + math.exp(BETA - ALPHA * d)), predicted))
        if candidates:
            _, j, _, predicted = min(candidates, key=lambda c: c[:2])
            w = min(c[2] for c in candidates)
        else:
            w, j, predicted = 1.0, -1, x
        weights.append(w)
        indices.append(j)
        nearest.append(predicted)
    return np.array(weights), np.array(indices), np.array(nearest, dtype=float)


def make_dut(horizon, rotations=ROTATIONS, num_goals=3, yaw=False):
    grasps = dict(yaw=True, goal_yaws=YAWS, goal_symmetries=SYMMETRIES) if yaw else {}
    return GoalWeight(
        num_goals=num_goals,
        goal_rotations=rotations,
        alpha=ALPHA,
        beta=BETA,
        horizon=horizon,
        dt=DT,
        **grasps,
    )


def fix(dut, context, x_ref, goals, velocities=None, valid=None):
    dut.GetInputPort("reference_positions").FixValue(context, np.ravel(x_ref))
    dut.GetInputPort("goals").FixValue(context, goals_vector(goals, velocities, valid))


def outputs(dut, context):
    return {
        name: dut.GetOutputPort(name).Eval(context).copy()
        for name in ("weight", "nearest_goal", "goal_index", "nearest_goal_rotation")
    }


@pytest.mark.parametrize("yaw", [False, True])
def test_ports(yaw):
    dut = make_dut(horizon=10, yaw=yaw)
    assert dut.num_input_ports() == 2
    inputs = {dut.get_input_port(k).get_name(): dut.get_input_port(k).size() for k in range(2)}
    assert inputs == {"reference_positions": 33, "goals": 21}  # goals: 3 slots of 7
    sizes = {
        dut.get_output_port(k).get_name(): dut.get_output_port(k).size()
        for k in range(dut.num_output_ports())
    }
    expected = {"weight": 11, "nearest_goal": 33, "goal_index": 11, "nearest_goal_rotation": 99}
    if yaw:  # only in yaw mode: the nearest goal's grasp yaw and symmetry per knot
        expected |= {"nearest_goal_yaw": 11, "nearest_goal_symmetry": 11}
    assert sizes == expected


def test_static_goals_weight_nearest_goal_and_rotation_match_eq_2():
    horizon = 15
    dut = make_dut(horizon)
    context = dut.CreateDefaultContext()
    # A reference passing near each goal in turn, so every goal is selected somewhere.
    x_ref = np.linspace([0.55, 0.25, 0.06], [0.28, -0.02, 0.22], horizon + 1)
    x_ref[5:9] = np.linspace([0.47, -0.06, 0.06], [0.43, -0.12, 0.04], 4)
    fix(dut, context, x_ref, GOALS)

    weight, index, _ = by_hand(x_ref, GOALS)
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


positions = arrays(np.float64, (4, 3), elements=st.floats(-0.6, 0.6))
velocities = arrays(np.float64, (4, 3), elements=st.floats(-0.3, 0.3))
masks = arrays(bool, 4).filter(lambda m: m.any())


@settings(max_examples=60, deadline=None)
@given(
    goals=positions,
    goal_velocities=velocities,
    valid=masks,
    start=arrays(np.float64, 3, elements=st.floats(-0.6, 0.6)),
    step=arrays(np.float64, 3, elements=st.floats(-0.02, 0.02)),
)
def test_moving_goals_match_eq_2_on_the_predicted_positions(
    goals, goal_velocities, valid, start, step
):
    horizon = 12
    dut = make_dut(horizon, rotations=None, num_goals=4)
    context = dut.CreateDefaultContext()
    x_ref = start + np.arange(horizon + 1)[:, None] * step  # a straight reference
    fix(dut, context, x_ref, goals, goal_velocities, valid)
    weight, index, nearest = by_hand(x_ref, goals, goal_velocities, valid)
    np.testing.assert_allclose(
        dut.GetOutputPort("weight").Eval(context), weight, rtol=1e-12, atol=1e-300
    )
    np.testing.assert_array_equal(dut.GetOutputPort("goal_index").Eval(context), index)
    np.testing.assert_allclose(
        dut.GetOutputPort("nearest_goal").Eval(context).reshape(-1, 3), nearest, atol=1e-15
    )


@settings(max_examples=60, deadline=None)
@given(goals=positions, goal_velocities=velocities, valid=arrays(bool, 4))
def test_masked_goals_are_never_selected(goals, goal_velocities, valid):
    horizon = 6
    dut = make_dut(horizon, rotations=None, num_goals=4)
    context = dut.CreateDefaultContext()
    # The reference runs along the first masked goal's predicted path (or goal 0's): were it
    # selectable it would be the nearest at every knot (distance 0).
    target = int(np.flatnonzero(~valid)[0]) if not valid.all() else 0
    x_ref = goals[target] + DT * np.arange(horizon + 1)[:, None] * goal_velocities[target]
    fix(dut, context, x_ref, goals, goal_velocities, valid)
    index = dut.GetOutputPort("goal_index").Eval(context)
    weight = dut.GetOutputPort("weight").Eval(context)
    assert set(index.astype(int)) <= set(np.flatnonzero(valid)) | (
        {-1} if not valid.any() else set()
    )
    if not valid.any():  # pure tracking: w = 1, g* = x_d, identity rotation
        np.testing.assert_array_equal(weight, np.ones(horizon + 1))
        np.testing.assert_array_equal(index, -np.ones(horizon + 1))
        np.testing.assert_array_equal(
            dut.GetOutputPort("nearest_goal").Eval(context), x_ref.ravel()
        )
        np.testing.assert_array_equal(
            dut.GetOutputPort("nearest_goal_rotation").Eval(context),
            np.tile(np.eye(3).ravel(), horizon + 1),
        )


def test_limits_far_from_and_at_a_goal():
    dut = make_dut(horizon=1)
    context = dut.CreateDefaultContext()
    far = np.array([2.0, 2.0, 2.0])
    fix(dut, context, np.concatenate([GOALS[2], far]), GOALS)
    weight = dut.GetOutputPort("weight").Eval(context)
    np.testing.assert_allclose(weight[0], 1.0 / (1.0 + math.exp(BETA)), rtol=1e-12)
    assert 1.0 - weight[1] < 1e-40  # exp(6 − 60·3.0) is ~1e-76
    # The switch is centred at β/α = 0.10 m from a goal: w = ½ there.
    fix(dut, context, np.concatenate([GOALS[2] + [0, 0, 0.1], far]), GOALS)
    np.testing.assert_allclose(dut.GetOutputPort("weight").Eval(context)[0], 0.5, rtol=1e-12)


def test_a_moving_goal_is_met_where_it_will_be():
    """A reference that waits where goal 0 will be at knot 10 is at the goal there (w_min), not
    at knot 0, where the goal is 0.1 m away (w = ½)."""
    horizon = 10
    dut = make_dut(horizon)
    context = dut.CreateDefaultContext()
    v = np.array([0.0, 0.5, 0.0])  # m/s: 0.1 m in 10 knots of 0.02 s
    x_ref = np.tile(GOALS[0] + horizon * DT * v, (horizon + 1, 1))
    fix(dut, context, x_ref, GOALS, np.array([v, np.zeros(3), np.zeros(3)]))
    weight = dut.GetOutputPort("weight").Eval(context)
    np.testing.assert_allclose(weight[0], 0.5, rtol=1e-12)
    np.testing.assert_allclose(weight[-1], 1.0 / (1.0 + math.exp(BETA)), rtol=1e-12)


def test_rotations_default_to_identity():
    dut = make_dut(horizon=2, rotations=None)
    context = dut.CreateDefaultContext()
    fix(dut, context, np.tile(GOALS[1], 3), GOALS)
    np.testing.assert_array_equal(
        dut.GetOutputPort("nearest_goal_rotation").Eval(context), np.tile(np.eye(3).ravel(), 3)
    )


def test_two_contexts_interleaved_give_the_outputs_of_each_alone():
    horizon = 8
    dut = make_dut(horizon)
    rng = np.random.default_rng(4)

    def inputs():
        x_ref = rng.uniform(-0.2, 0.6, size=(horizon + 1, 3))
        return x_ref, GOALS + rng.uniform(-0.05, 0.05, size=(3, 3)), rng.uniform(-0.2, 0.2, (3, 3))

    sequences = [[inputs() for _ in range(5)] for _ in range(2)]
    alone = []
    for sequence in sequences:
        context = dut.CreateDefaultContext()
        values = []
        for x_ref, goals, v in sequence:
            fix(dut, context, x_ref, goals, v)
            values.append(outputs(dut, context))
        alone.append(values)
    contexts = [dut.CreateDefaultContext() for _ in range(2)]
    for step in range(5):
        for which in (0, 1):
            fix(dut, contexts[which], *sequences[which][step])
        for which in (1, 0):  # evaluate in the other order than set, twice
            for _ in range(2):
                for name, value in outputs(dut, contexts[which]).items():
                    np.testing.assert_array_equal(value, alone[which][step][name], err_msg=name)


@pytest.mark.parametrize("yaw", [False, True])
def test_outputs_follow_both_inputs(yaw):
    dut = make_dut(horizon=3, yaw=yaw)
    for k in range(dut.num_output_ports()):
        for i in range(dut.num_input_ports()):
            assert dut.HasDirectFeedthrough(i, k)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="num_goals"):
        GoalWeight(num_goals=0, alpha=ALPHA, beta=BETA, horizon=3, dt=DT)
    with pytest.raises(ValueError, match="goal_rotations"):
        GoalWeight(
            num_goals=3, goal_rotations=ROTATIONS[:2], alpha=ALPHA, beta=BETA, horizon=3, dt=DT
        )
    with pytest.raises(ValueError, match="horizon"):
        GoalWeight(num_goals=3, alpha=ALPHA, beta=BETA, horizon=0, dt=DT)
    with pytest.raises(ValueError, match="dt"):
        GoalWeight(num_goals=3, alpha=ALPHA, beta=BETA, horizon=3, dt=0.0)
    with pytest.raises(ValueError, match="symmetries"):
        GoalWeight(
            num_goals=3, alpha=ALPHA, beta=BETA, horizon=3, dt=DT, yaw=True,
            goal_yaws=YAWS, goal_symmetries=[4, 0, 2],
        )  # fmt: skip
    with pytest.raises(ValueError, match="integers"):
        GoalWeight(
            num_goals=3, alpha=ALPHA, beta=BETA, horizon=3, dt=DT, yaw=True,
            goal_yaws=YAWS, goal_symmetries=[4, 1.5, 2],
        )  # fmt: skip


# ---------------------------------------------------------------------------------------------
# Yaw mode: the nearest goal's grasp
# ---------------------------------------------------------------------------------------------


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.lists(st.floats(-0.2, 0.8), min_size=3, max_size=3), min_size=6, max_size=6),
    st.lists(st.booleans(), min_size=3, max_size=3),
)
def test_each_knot_gets_its_nearest_goals_grasp(points, valid):
    dut = make_dut(horizon=5, yaw=True)
    context = dut.CreateDefaultContext()
    x_ref = np.array(points)
    fix(dut, context, x_ref, GOALS, valid=valid)
    yaws = dut.GetOutputPort("nearest_goal_yaw").Eval(context)
    symmetries = dut.GetOutputPort("nearest_goal_symmetry").Eval(context)
    for i, x in enumerate(x_ref):
        distances = [
            math.dist(x, g) if ok else math.inf for g, ok in zip(GOALS, valid, strict=True)
        ]
        if not any(valid):  # no goal: yaw 0, symmetry 1
            assert (yaws[i], symmetries[i]) == (0.0, 1.0)
            continue
        j = int(np.argmin(distances))
        assert (yaws[i], symmetries[i]) == (YAWS[j], SYMMETRIES[j])


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.lists(st.floats(-0.2, 0.8), min_size=3, max_size=3), min_size=6, max_size=6),
    st.lists(st.booleans(), min_size=3, max_size=3),
    st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3),
)
def test_a_goal_yaws_input_gives_each_knot_the_yaw_of_its_nearest_goal_now(points, valid, now):
    """With ``goal_yaw_input`` the grasp yaw per knot is the input's entry of the nearest valid
    goal (found by hand), not the constructor's; the symmetry stays the constructor's."""
    dut = GoalWeight(
        num_goals=3, alpha=ALPHA, beta=BETA, horizon=5, dt=DT, yaw=True,
        goal_yaws=YAWS, goal_symmetries=SYMMETRIES, goal_yaw_input=True,
    )  # fmt: skip
    context = dut.CreateDefaultContext()
    x_ref = np.array(points)
    fix(dut, context, x_ref, GOALS, valid=valid)
    dut.GetInputPort("goal_yaws").FixValue(context, now)
    yaws = dut.GetOutputPort("nearest_goal_yaw").Eval(context)
    symmetries = dut.GetOutputPort("nearest_goal_symmetry").Eval(context)
    for i, x in enumerate(x_ref):
        if not any(valid):
            assert (yaws[i], symmetries[i]) == (0.0, 1.0)
            continue
        distances = [
            math.dist(x, g) if ok else math.inf for g, ok in zip(GOALS, valid, strict=True)
        ]
        j = int(np.argmin(distances))
        assert (yaws[i], symmetries[i]) == (now[j], SYMMETRIES[j])
