"""GoalSource and the goal motions: positions against the closed form (constant velocity) and
against linear interpolation written out here (goal-path CSV); bad CSVs and scenario keys."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.model.goals import (
    ConstantVelocityGoals,
    GoalPaths,
    predict_goals,
    read_goals_csv,
    split_goals_vector,
    write_goals_csv,
)
from maples_drake.systems.goal_source import GoalSource

REPO = Path(__file__).resolve().parents[2]


def goals_at(dut: GoalSource, t: float):
    context = dut.CreateDefaultContext()
    context.SetTime(t)
    return split_goals_vector(dut.GetOutputPort("goals").Eval(context))


vectors = arrays(np.float64, (3, 3), elements=st.floats(-0.5, 0.5))


@settings(max_examples=50, deadline=None)
@given(p0=vectors, v=vectors, t=st.floats(0.0, 30.0))
def test_constant_velocity_goals_are_at_p0_plus_t_v(p0, v, t):
    dut = GoalSource(motion=ConstantVelocityGoals(p0, v))
    assert dut.get_output_port().size() == 3 * 7
    positions, velocities, valid = goals_at(dut, t)
    for j in range(3):
        for k in range(3):
            assert positions[j, k] == pytest.approx(p0[j, k] + t * v[j, k], abs=1e-15)
    np.testing.assert_array_equal(velocities, v)
    assert valid.all()


def test_static_goals_depend_on_nothing():
    goals = np.array([[0.4, 0.2, 0.05], [0.5, -0.1, 0.05]])
    dut = GoalSource.static(goals)
    assert dut.motion.is_static
    context = dut.CreateDefaultContext()
    first = dut.get_output_port().Eval(context).copy()
    context.SetTime(12.5)  # a static output is not recomputed for a new time, and need not be
    np.testing.assert_array_equal(dut.get_output_port().Eval(context), first)
    positions, velocities, valid = split_goals_vector(first)
    np.testing.assert_array_equal(positions, goals)
    assert not velocities.any() and valid.all()


def test_prediction_is_constant_velocity_over_the_knots():
    p = np.array([[0.1, 0.2, 0.3]])
    v = np.array([[0.0, 0.05, -0.01]])
    predicted = predict_goals(p, v, knots=21, dt=0.02)  # (21, 1, 3)
    np.testing.assert_allclose(predicted[:, 0], p + 0.02 * np.arange(21)[:, None] * v, atol=1e-16)
    # The prediction at knot i is the motion at t + i·dt (exact for constant velocity).
    motion = ConstantVelocityGoals(p, v)
    np.testing.assert_allclose(predicted[7], motion.at(3.0 + 0.14)[0] - 3.0 * v, atol=1e-15)


# ---------------------------------------------------------------------------------------------
# Goal paths (CSV): linear interpolation, masked before the first sample, at rest after the last
# ---------------------------------------------------------------------------------------------


def interpolate(times, samples, t):
    """Position and velocity at t by linear interpolation of one goal's samples, by hand."""
    for a in range(len(times) - 1):
        if times[a] <= t < times[a + 1]:
            f = (t - times[a]) / (times[a + 1] - times[a])
            slope = (samples[a + 1] - samples[a]) / (times[a + 1] - times[a])
            return samples[a] + f * (samples[a + 1] - samples[a]), slope
    return samples[-1], np.zeros(3)


paths = st.integers(1, 3).flatmap(
    lambda count: st.tuples(
        *[
            st.integers(1, 6).flatmap(
                lambda n: st.tuples(
                    st.lists(st.floats(0.01, 2.0), min_size=n, max_size=n),
                    arrays(np.float64, (n, 3), elements=st.floats(-0.6, 0.6)),
                    st.floats(0.0, 1.0),
                )
            )
            for _ in range(count)
        ]
    )
)


@settings(max_examples=40, deadline=None)
@given(goal_paths=paths, fractions=st.lists(st.floats(-0.1, 1.1), min_size=1, max_size=8))
def test_csv_paths_interpolate_linearly(tmp_path_factory, goal_paths, fractions):
    times = [(start + np.cumsum(steps)).tolist() for steps, _, start in goal_paths]
    rows = [
        (t, j, *p)
        for j, (ts, (_, samples, _)) in enumerate(zip(times, goal_paths, strict=True))
        for t, p in zip(ts, samples, strict=True)
    ]
    rows.sort(key=lambda row: (row[0], row[1]))  # goals interleaved in time order
    path = tmp_path_factory.mktemp("goals") / "goals.csv"
    text = "".join(",".join(repr(float(v)) for v in row) + "\n" for row in rows)
    path.write_text("t,goal,x,y,z\n" + text.replace(".0,", ",", 1))  # an integer time too
    motion = read_goals_csv(path)
    dut = GoalSource(motion=motion)
    assert dut.num_goals == len(goal_paths)
    span = max(ts[-1] for ts in times) + 0.2
    for fraction in fractions:
        t = fraction * span
        positions, velocities, valid = goals_at(dut, t)
        for j, (ts, (_, samples, _)) in enumerate(zip(times, goal_paths, strict=True)):
            if t < ts[0]:  # not seen yet: masked (held at its first sample)
                assert not valid[j]
                np.testing.assert_array_equal(positions[j], samples[0])
                continue
            assert valid[j]
            expected, slope = interpolate(ts, samples, t)
            np.testing.assert_allclose(positions[j], expected, atol=1e-12)
            np.testing.assert_allclose(velocities[j], slope, rtol=1e-9, atol=1e-9)


def test_csv_round_trip_of_a_logged_goal_path(tmp_path):
    t = 0.02 * np.arange(50)
    motion = ConstantVelocityGoals(
        np.array([[0.6, -0.3, 0.05], [0.6, 0.0, 0.05]]), [[0, 0.05, 0]] * 2
    )
    positions = np.array([motion.at(time)[0] for time in t])  # (T, G, 3)
    valid = np.ones((50, 2), dtype=bool)
    valid[:10, 1] = False  # goal 1 appears at t = 0.2 s
    write_goals_csv(tmp_path / "g.csv", t, positions, valid)
    paths = read_goals_csv(tmp_path / "g.csv")
    assert isinstance(paths, GoalPaths)
    np.testing.assert_array_equal(paths.times[1], t[10:])
    for time in (0.1, 0.31, 0.97):
        p, v, ok = paths.at(time)
        assert ok.tolist() == [True, time >= 0.2]
        np.testing.assert_allclose(p[ok], motion.at(time)[0][ok], atol=1e-12)
        np.testing.assert_allclose(v[ok], motion.velocities[ok], atol=1e-9)


BAD_CSVS = {
    "header": ("t,x,y,z\n0,0.5,0,0.05\n", "line 1", "header"),
    "values": ("t,goal,x,y,z\n0,0,0.5,0,0.05\n0.1,0,0.5,0\n", "line 3", None),
    "number": ("t,goal,x,y,z\n0,0,0.5,zero,0.05\n", "line 2", "y"),
    "finite": ("t,goal,x,y,z\n0,0,0.5,0,0.05\n\n0.1,0,nan,0,0.05\n", "line 4", "x"),
    "fraction": ("t,goal,x,y,z\n0,0.5,0.5,0,0.05\n", "line 2", "goal"),
    "negative": ("t,goal,x,y,z\n0,-1,0.5,0,0.05\n", "line 2", "goal"),
    "order": (
        "t,goal,x,y,z\n0,0,0.5,0,0.05\n0,1,0.4,0,0.05\n0.2,0,0.5,0.01,0.05\n0.1,0,0.5,0,0.05\n",
        "line 5",
        "t",
    ),
    "missing goal": (
        "t,goal,x,y,z\n0,0,0.5,0,0.05\n0,2,0.5,0,0.05\n",
        "goal 1 has no rows",
        "goal",
    ),
    "millimetres": ("t,goal,x,y,z\n0,0,500,0,50\n", "line 2", "x"),
    "empty": ("", "empty", None),
    "no rows": ("t,goal,x,y,z\n", "no rows", None),
}


@pytest.mark.parametrize("case", BAD_CSVS)
def test_bad_goal_csv_names_the_line_and_field(tmp_path, case):
    text, where, field = BAD_CSVS[case]
    path = tmp_path / "goals.csv"
    path.write_text(text)
    with pytest.raises(InputError) as error:
        read_goals_csv(path)
    message = str(error.value)
    assert str(path) in message and where in message, message
    if field is not None:
        assert f"field '{field}'" in message, message


def test_goal_index_out_of_the_scenarios_range(tmp_path):
    path = tmp_path / "goals.csv"
    path.write_text("t,goal,x,y,z\n0,0,0.5,0,0.05\n0,2,0.5,0,0.05\n")
    with pytest.raises(InputError, match=r"line 3: goal index must be a whole number in 0\.\.1"):
        read_goals_csv(path, num_goals=2)


# ---------------------------------------------------------------------------------------------
# Scenario keys
# ---------------------------------------------------------------------------------------------


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_scenario_goal_velocities_and_goals_csv(tmp_path):
    scenario = load_scenario(REPO / "diagrams" / "conveyor.yaml")
    assert arguments.goals_move(scenario)
    motion = arguments.goal_motion(scenario)
    np.testing.assert_array_equal(motion.velocities, [[0.0, 0.05, 0.0]] * 3)
    assert not arguments.goals_move(load_scenario(REPO / "diagrams" / "pick_four_blocks.yaml"))

    (tmp_path / "paths").mkdir()
    write(
        tmp_path / "paths" / "g.csv",
        "t,goal,x,y,z\n0,0,0.5,0,0.05\n2,0,0.5,0.1,0.05\n1,1,0.4,0,0.05\n",
    )
    yaml = "goals_csv: paths/g.csv\ngoals:\n  - rpy_deg: [0, 0, 90]\n  - {}\n"
    scenario = load_scenario(write(tmp_path / "s.yaml", yaml))
    assert Path(scenario.goals_csv).is_absolute()  # relative to the scenario file
    np.testing.assert_array_equal(
        arguments.goal_positions(scenario), [[0.5, 0, 0.05], [0.4, 0, 0.05]]
    )
    assert arguments.goal_rotations(scenario).shape == (2, 3, 3)
    p, v, valid = arguments.goal_motion(scenario).at(1.0)
    np.testing.assert_allclose(p[0], [0.5, 0.05, 0.05])
    np.testing.assert_allclose(v[0], [0.0, 0.05, 0.0])
    assert valid.tolist() == [True, True]


BAD_SCENARIOS = {
    "velocity size": (
        "goals:\n  - {position: [0.5, 0, 0.05], velocity: [0, 1]}\n",
        "goals[0].velocity",
    ),
    "velocity type": (
        "goals:\n  - {position: [0.5, 0, 0.05], velocity: [0, fast, 0]}\n",
        "goals[0].velocity[1]",
    ),
    "out of reach later": (
        "duration: 10\ngoals:\n  - {position: [0.5, 0, 0.05], velocity: [0, 0.1, 0]}\n",
        "goals[0].velocity",
    ),
    "position with csv": ("goals_csv: g.csv\ngoals:\n  - {position: [0.5, 0, 0.05]}\n", "goals[0]"),
    "csv index": ("goals_csv: g.csv\ngoals:\n  - {}\n", "line 3"),
    "csv missing": ("goals_csv: nowhere.csv\n", "nowhere.csv"),
    "csv below table": ("goals_csv: low.csv\n", "goals_csv"),
}


@pytest.mark.parametrize("case", BAD_SCENARIOS)
def test_bad_goal_keys_name_the_field(tmp_path, case):
    write(tmp_path / "g.csv", "t,goal,x,y,z\n0,0,0.5,0,0.05\n0,1,0.4,0,0.05\n")
    write(tmp_path / "low.csv", "t,goal,x,y,z\n0,0,0.5,0,0.05\n1,0,0.5,0,-0.05\n")
    text, where = BAD_SCENARIOS[case]
    with pytest.raises(InputError) as error:
        load_scenario(write(tmp_path / "s.yaml", text))
    assert where in str(error.value), str(error.value)


def test_simulate_with_a_bad_goals_csv_exits_2_naming_the_line(tmp_path, capsys):
    from maples_drake.apps.cli import main

    write(tmp_path / "g.csv", "t,goal,x,y,z\n0,0,0.5,0,0.05\n0,0,0.5,0.1,0.05\n")
    scenario = write(tmp_path / "s.yaml", "goals_csv: g.csv\n")
    out = tmp_path / "out"
    # In-process (the exit code of a real process is tests/apps/test_bad_inputs.py's).
    assert main(["simulate", str(scenario), "--out", str(out)]) == 2
    stderr = capsys.readouterr().err
    assert "g.csv" in stderr and "line 3" in stderr, stderr
    assert not out.exists()
