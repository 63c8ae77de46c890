"""GoalWeight in yaw mode: the grasp yaw and symmetry of the goal nearest each knot, against the
nearest goal found by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.model.goals import goals_vector
from maples_drake.systems.goal_weight import GoalWeight

GOALS = np.array([[0.50, 0.20, 0.05], [0.45, -0.10, 0.05], [0.30, 0.00, 0.20]])
YAWS = np.array([0.3, -1.2, 2.5])
SYMMETRIES = np.array([4, 1, 2])
N, DT = 5, 0.02


def make(**kwargs):
    return GoalWeight(
        num_goals=3,
        alpha=60.0,
        beta=6.0,
        horizon=N,
        dt=DT,
        yaw=True,
        goal_yaws=YAWS,
        goal_symmetries=SYMMETRIES,
        **kwargs,
    )


@settings(max_examples=50, deadline=None)
@given(
    st.lists(
        st.lists(st.floats(-0.2, 0.8), min_size=3, max_size=3), min_size=N + 1, max_size=N + 1
    ),
    st.lists(st.booleans(), min_size=3, max_size=3),
)
def test_each_knot_gets_its_nearest_goals_grasp(points, valid):
    dut = make()
    context = dut.CreateDefaultContext()
    x_ref = np.array(points)
    dut.GetInputPort("reference_positions").FixValue(context, x_ref.ravel())
    dut.GetInputPort("goals").FixValue(context, goals_vector(GOALS, valid=valid))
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


def test_position_only_goal_weight_has_no_yaw_outputs():
    dut = GoalWeight(num_goals=3, alpha=60.0, beta=6.0, horizon=N, dt=DT)
    names = [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())]
    assert names == ["weight", "nearest_goal", "goal_index", "nearest_goal_rotation"]


def test_bad_grasps_are_refused():
    with pytest.raises(ValueError, match="symmetries"):
        GoalWeight(
            num_goals=3, alpha=60.0, beta=6.0, horizon=N, dt=DT, yaw=True,
            goal_yaws=YAWS, goal_symmetries=[4, 0, 2],
        )  # fmt: skip
    with pytest.raises(ValueError, match="integers"):
        GoalWeight(
            num_goals=3, alpha=60.0, beta=6.0, horizon=N, dt=DT, yaw=True,
            goal_yaws=YAWS, goal_symmetries=[4, 1.5, 2],
        )  # fmt: skip
