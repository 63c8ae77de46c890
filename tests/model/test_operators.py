"""Operator trajectories: CSV files (with and without the optional yaw column), interpolation (the
yaw the short way round), synthetic reaches and augmentation."""

import math
import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.base.errors import InputError
from maples_drake.model.operators import (
    OperatorTrajectory,
    axis_angle_rotation,
    minimum_jerk,
    read_operator_csv,
    rotate_about_goal,
    scale_about_goal,
    synthetic_pick_and_place,
    synthetic_reach,
    translate,
    write_operator_csv,
)

START = np.array([0.40, -0.30, 0.30])
GOAL = np.array([0.50, 0.20, 0.05])


def small_trajectory():
    return OperatorTrajectory(
        t=[0.0, 0.1, 0.25, 0.4],
        positions=[
            [0.4, 0.0, 0.3],
            [0.41, 0.02, 0.29],
            [0.43, 0.05, 0.27],
            [0.1 + 0.2, 1 / 3, 0.0],
        ],
    )


# --- the trajectory --------------------------------------------------------------------------


def test_position_at_interpolates_linearly_and_holds_the_ends():
    trajectory = small_trajectory()
    np.testing.assert_allclose(trajectory.position_at(0.05), [0.405, 0.01, 0.295], atol=1e-15)
    np.testing.assert_allclose(
        trajectory.position_at(0.2), [0.4233333333333333, 0.04, 0.2766666666666667], atol=1e-15
    )
    np.testing.assert_array_equal(trajectory.position_at(0.1), [0.41, 0.02, 0.29])
    np.testing.assert_array_equal(trajectory.position_at(9.0), trajectory.positions[-1])
    np.testing.assert_array_equal(trajectory.position_at(-1.0), trajectory.positions[0])
    batch = trajectory.position_at(np.array([0.05, 9.0]))
    assert batch.shape == (2, 3)
    np.testing.assert_allclose(batch[0], [0.405, 0.01, 0.295], atol=1e-15)


def test_position_at_of_one_time_is_bitwise_the_array_answer():
    reach = synthetic_reach(START, GOAL, seed=4, lead_time=0.1)
    times = np.concatenate(
        [np.linspace(-0.5, reach.end_time + 0.5, 1001), reach.t, [reach.t[0], reach.t[-1]]]
    )
    batch = reach.position_at(times)
    for t, expected in zip(times, batch, strict=True):
        for scalar in (float(t), np.float64(t), np.array(t)):
            position = reach.position_at(scalar)
            assert position.shape == (3,)
            np.testing.assert_array_equal(position, expected)
    assert np.isnan(reach.position_at(math.nan)).all()


def test_trajectory_is_immutable():
    trajectory = small_trajectory()
    with pytest.raises(ValueError):
        trajectory.positions[0, 0] = 1.0


@pytest.mark.parametrize(
    ("t", "positions", "field"),
    [
        ([0.0, 0.1], [[0.0, 0.0, 0.0]], "positions"),
        ([0.0], [[0.0, 0.0, 0.0]], "t"),
        ([0.0, 0.0], [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], "t"),
        ([0.0, 0.1], [[0.0, np.nan, 0.0], [0.1, 0.0, 0.0]], "y"),
        ([0.0, 0.1], [[0.0, 0.0, 0.0], [0.1, 0.0, 400.0]], "z"),
    ],
)
def test_malformed_arrays_raise_input_error(t, positions, field):
    with pytest.raises(InputError) as error:
        OperatorTrajectory(t=t, positions=positions)
    assert error.value.field == field


# --- CSV files -------------------------------------------------------------------------------


def test_csv_round_trip_is_exact(tmp_path):
    path = tmp_path / "demo.csv"
    trajectory = synthetic_reach(START, GOAL, seed=0)
    write_operator_csv(path, trajectory)
    assert path.read_text().splitlines()[0] == "t,x,y,z"
    assert len(path.read_text().splitlines()) == len(trajectory.t) + 1
    back = read_operator_csv(path)
    np.testing.assert_array_equal(back.t, trajectory.t)
    np.testing.assert_array_equal(back.positions, trajectory.positions)


def test_csv_reader_accepts_blank_lines_and_spaces(tmp_path):
    path = tmp_path / "spaced.csv"
    path.write_text("t, x, y, z\n0, 0.1, 0.2, 0.3\n\n0.5, 0.2, 0.2, 0.3\n\n")
    trajectory = read_operator_csv(path)
    np.testing.assert_array_equal(trajectory.t, [0.0, 0.5])
    np.testing.assert_array_equal(trajectory.positions[1], [0.2, 0.2, 0.3])


GOOD_ROWS = "0.0,0.4,0.0,0.3\n0.1,0.41,0.01,0.3\n0.2,0.42,0.02,0.3\n"


@pytest.mark.parametrize(
    ("text", "field", "words"),
    [
        ("", None, "empty"),
        ("\n\n", None, "empty"),
        ("time,x,y,z\n" + GOOD_ROWS, "header", "exactly 't,x,y,z'"),
        ("t,y,x,z\n" + GOOD_ROWS, "header", "exactly"),
        ("0.0,0.4,0.0,0.3\n" + GOOD_ROWS, "header", "exactly"),
        ("t,x,y,z\n", "t", "at least 2"),
        ("t,x,y,z\n0.0,0.4,0.0,0.3\n", "t", "at least 2"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,0.4,abc,0.3\n", "y", "line 5: not a number: 'abc'"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,0.4,,0.3\n", "y", "line 5: not a number"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,nan,0.0,0.3\n", "x", "line 5: not a finite"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,0.4,0.0,inf\n", "z", "line 5: not a finite"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.2,0.4,0.0,0.3\n", "t", "line 5: t = 0.2"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.15,0.4,0.0,0.3\n", "t", "strictly increasing"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,0.4,0.0\n", None, "line 5: expected 4 values"),
        ("t,x,y,z\n0.0,400.0,0.0,300.0\n0.1,410.0,10.0,300.0\n", "x", "millimetres"),
        ("t,x,y,z\n" + GOOD_ROWS + "0.3,0.4,0.0,-5.5\n", "z", "line 5: |z| = 5.5 > 5 m"),
    ],
)
def test_bad_csv_raises_input_error_naming_file_and_field(tmp_path, text, field, words):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as error:
        read_operator_csv(path)
    message = str(error.value)
    assert message.startswith(f"{path}:")
    assert "\n" not in message
    assert words in message
    assert error.value.field == field
    if field is not None:
        assert f"field '{field}'" in message


def test_missing_csv_raises_input_error(tmp_path):
    path = tmp_path / "nowhere.csv"
    with pytest.raises(InputError, match="cannot read"):
        read_operator_csv(path)


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    path = tmp_path / "demo.csv"
    write_operator_csv(path, small_trajectory())
    before = path.read_bytes()

    def broken_replace(source, destination):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", broken_replace)
    with pytest.raises(OSError, match="disk full"):
        write_operator_csv(path, synthetic_reach(START, GOAL, seed=1))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.csv"]


def test_invalid_trajectory_is_not_written(tmp_path):
    path = tmp_path / "demo.csv"
    trajectory = small_trajectory()
    object.__setattr__(trajectory, "positions", trajectory.positions * 1000.0)  # bypass checks
    with pytest.raises(InputError, match="millimetres"):
        write_operator_csv(path, trajectory)
    assert list(tmp_path.iterdir()) == []


# --- synthetic reaches -----------------------------------------------------------------------


def speeds(trajectory):
    """(T-1,) finite-difference speeds, m/s."""
    steps = np.diff(trajectory.positions, axis=0)
    return np.linalg.norm(steps, axis=1) / np.diff(trajectory.t)


def test_minimum_jerk_profile():
    np.testing.assert_array_equal(
        minimum_jerk(np.array([-1.0, 0.0, 0.5, 1.0, 2.0])), [0.0, 0.0, 0.5, 1.0, 1.0]
    )
    tau = np.linspace(0.0, 1.0, 100001)
    rate = np.gradient(minimum_jerk(tau), tau)
    assert abs(rate.max() - 15.0 / 8.0) < 1e-6


def test_seeded_reach_is_reproducible():
    a = synthetic_reach(START, GOAL, seed=5, pauses=1)
    b = synthetic_reach(START, GOAL, seed=5, pauses=1)
    c = synthetic_reach(START, GOAL, seed=6, pauses=1)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.t, b.t)
    assert a.positions.shape != c.positions.shape or not np.allclose(a.positions, c.positions)
    via_rng = synthetic_reach(START, GOAL, rng=np.random.default_rng(5), pauses=1)
    np.testing.assert_array_equal(via_rng.positions, a.positions)
    with pytest.raises(ValueError, match="exactly one"):
        synthetic_reach(START, GOAL)
    with pytest.raises(ValueError, match="sample_rate > 0"):
        synthetic_reach(START, GOAL, seed=1, sample_rate=0.0)


@pytest.mark.parametrize("seed", range(8))
def test_reach_starts_at_start_and_stops_1_to_4_cm_from_the_goal(seed):
    clean = synthetic_reach(START, GOAL, seed=seed, tremor_std=0.0, pauses=seed % 3)
    np.testing.assert_array_equal(clean.positions[0], START)
    final = np.linalg.norm(clean.positions[-1] - GOAL)
    assert 0.01 <= final <= 0.04
    assert (clean.positions[-1] - GOAL) @ (START - GOAL) >= 0.0  # stops short, on the start side
    assert speeds(clean)[-10:].max() < 1e-12  # resting during the hold

    noisy = synthetic_reach(START, GOAL, seed=seed, pauses=seed % 3)
    np.testing.assert_array_equal(noisy.positions[0], START)
    hold = noisy.t >= noisy.t[-1] - 0.3  # the last 0.3 s of the 0.5 s hold
    rest = noisy.positions[hold].mean(axis=0)
    assert 0.008 <= np.linalg.norm(rest - GOAL) <= 0.042  # tremor (1 mm) around 1-4 cm
    drift = np.linalg.norm(noisy.positions[hold][-1] - noisy.positions[hold][0]) / 0.3
    assert drift < 0.03  # m/s: at rest but for tremor


def test_straight_reach_has_the_minimum_jerk_timing_and_peak_speed():
    duration, rate = 2.0, 200.0
    reach = synthetic_reach(
        START,
        GOAL,
        seed=2,
        duration=duration,
        sample_rate=rate,
        curvature=(0.0, 0.0),
        tremor_std=0.0,
        lead_time=0.25,
        hold_time=0.5,
    )
    assert reach.t[-1] == pytest.approx(0.25 + duration + 0.5)
    assert len(reach.t) == round((0.25 + duration + 0.5) * rate) + 1
    distance = np.linalg.norm(reach.positions[-1] - START)
    assert speeds(reach).max() == pytest.approx(1.875 * distance / duration, rel=1e-3)
    halfway = reach.position_at(0.25 + duration / 2)  # minimum jerk is half way at half time
    np.testing.assert_allclose(halfway, (START + reach.positions[-1]) / 2, atol=1e-12)
    np.testing.assert_array_equal(reach.position_at(0.2), START)  # still during lead time


def test_curved_reach_is_curved_and_its_speed_bounded():
    duration, bump = 1.5, 0.2
    reach = synthetic_reach(
        START, GOAL, seed=4, duration=duration, curvature=(bump, bump), tremor_std=0.0
    )
    stop = reach.positions[-1]
    chord = (stop - START) / np.linalg.norm(stop - START)
    distance = np.linalg.norm(stop - START)
    offsets = reach.positions - START
    lateral = np.linalg.norm(offsets - np.outer(offsets @ chord, chord), axis=1)
    assert lateral.max() == pytest.approx(bump * distance, rel=1e-3)  # 4 h s (1 − s) peaks at h
    # |dp/ds| ≤ ‖chord‖ √(1 + 16 bump²) and ds/dt ≤ 15/(8 T).
    assert speeds(reach).max() <= distance * math.sqrt(1 + 16 * bump**2) * 1.875 / duration


def test_mean_speed_sets_the_duration():
    reach = synthetic_reach(
        START, GOAL, seed=3, mean_speed=0.2, curvature=(0.0, 0.0), tremor_std=0.0, hold_time=0.0
    )
    length = np.linalg.norm(reach.positions[-1] - START)
    assert reach.duration == pytest.approx(length / 0.2, abs=1.0 / 90.0)


def test_pauses_stop_the_hand_mid_reach():
    reach = synthetic_reach(
        START,
        GOAL,
        seed=8,
        pauses=2,
        pause_duration=(0.3, 0.3),
        tremor_std=0.0,
        hold_time=0.0,
        sample_rate=100.0,
    )
    still = speeds(reach) < 1e-9
    # Runs of rest strictly inside the reach: two pauses of 0.3 s (≈ 29 steps of 0.01 s each).
    edges = np.flatnonzero(np.diff(still.astype(int)))
    runs = [(a + 1, b + 1) for a, b in zip(edges[::2], edges[1::2], strict=False) if still[a + 1]]
    long_runs = [b - a for a, b in runs if b - a >= 25]
    assert len(long_runs) == 2
    assert reach.duration > 0.6


def test_tremor_is_about_a_millimetre_and_smooth():
    clean = synthetic_reach(START, GOAL, seed=9, tremor_std=0.0, hold_time=20.0)
    noisy = synthetic_reach(START, GOAL, seed=9, hold_time=20.0)
    tremor = noisy.positions - clean.positions
    stationary = tremor[len(tremor) // 4 :]
    assert 0.0007 < stationary.std(axis=0).mean() < 0.0013
    lag_one = np.mean(stationary[1:] * stationary[:-1]) / stationary.var()
    assert lag_one > 0.9  # coloured, not white


# --- augmentation ----------------------------------------------------------------------------


def test_scale_about_goal():
    trajectory = small_trajectory()
    scaled = scale_about_goal(trajectory, GOAL, 1.5)
    np.testing.assert_allclose(
        scaled.positions - GOAL, 1.5 * (trajectory.positions - GOAL), atol=1e-15
    )
    np.testing.assert_array_equal(scaled.t, trajectory.t)
    with pytest.raises(ValueError):
        scale_about_goal(trajectory, GOAL, 0.0)


def test_rotate_about_goal_about_the_vertical():
    trajectory = OperatorTrajectory(t=[0.0, 1.0], positions=[GOAL + [0.1, 0.0, 0.02], GOAL])
    rotated = rotate_about_goal(trajectory, GOAL, math.pi / 2)
    np.testing.assert_allclose(rotated.positions[0], GOAL + [0.0, 0.1, 0.02], atol=1e-15)
    np.testing.assert_allclose(rotated.positions[1], GOAL, atol=1e-15)
    tilted = rotate_about_goal(trajectory, GOAL, math.pi / 2, axis=[2.0, 0.0, 0.0])
    np.testing.assert_allclose(tilted.positions[0], GOAL + [0.1, -0.02, 0.0], atol=1e-15)


def test_axis_angle_rotation_is_a_rotation():
    R = axis_angle_rotation([1.0, 2.0, -0.5], 0.7)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ [1.0, 2.0, -0.5], [1.0, 2.0, -0.5], atol=1e-15)
    assert np.trace(R) == pytest.approx(1 + 2 * math.cos(0.7))


def test_translate():
    trajectory = small_trajectory()
    moved = translate(trajectory, [0.01, -0.02, 0.03])
    np.testing.assert_allclose(
        moved.positions, trajectory.positions + [0.01, -0.02, 0.03], atol=1e-15
    )


# --- synthetic pick and place ------------------------------------------------------------------

BLOCKS = np.array(
    [[0.40, -0.20, 0.025], [0.55, -0.08, 0.025], [0.55, 0.08, 0.025], [0.40, 0.20, 0.025]]
)
PLACE = np.array([0.10, -0.45, 0.17])
HAND_HOME = np.array([0.45, 0.0, 0.30])
STOP = (0.01, 0.04)
DWELL = (0.3, 0.6)
GRASP = (0.7, 1.0)
RELEASE_DWELL = (0.2, 0.5)
RELEASE = (0.5, 0.8)


def _edges(grip: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Times at which the grip starts rising from 0 and starts falling from 1."""
    rising = np.flatnonzero((grip[1:] > 0.0) & (grip[:-1] == 0.0)) + 1
    falling = np.flatnonzero((grip[1:] < 1.0) & (grip[:-1] == 1.0)) + 1
    return t[rising], t[falling]


def _window(trajectory, begin, end):
    inside = (trajectory.t >= begin - 1e-9) & (trajectory.t <= end + 1e-9)
    return trajectory.positions[inside]


@given(
    seed=st.integers(0, 10_000),
    count=st.integers(1, 4),
    ramp=st.sampled_from([0.0, 0.25]),
    approach=st.sampled_from([0.0, 0.06, 0.12]),
    pauses=st.integers(0, 1),
    overshoot=st.sampled_from([None, (0.03, 0.06)]),
)
@settings(max_examples=40, deadline=None)
def test_pick_and_place_grips_after_dwelling_at_the_block_and_opens_at_the_place(
    seed, count, ramp, approach, pauses, overshoot
):
    blocks = BLOCKS[:count]
    trajectory = synthetic_pick_and_place(
        HAND_HOME,
        blocks,
        PLACE,
        seed=seed,
        tremor_std=0.0,
        grip_ramp=ramp,
        approach_height=approach,
        pauses=pauses,
        overshoot=overshoot,
    )
    t, grip = trajectory.t, trajectory.grip
    np.testing.assert_array_equal(trajectory.positions[0], HAND_HOME)
    assert np.all((grip >= 0.0) & (grip <= 1.0))
    assert grip[0] == 0.0 and grip[-1] == 0.0
    closes, opens = _edges(grip, t)
    assert len(closes) == count and len(opens) == count
    assert np.all(closes < opens) and np.all(opens[:-1] < closes[1:])
    # A ramp takes its time; a step jumps from 0 to 1 in one sample.
    closed_at = [t[np.flatnonzero((t >= c) & (grip == 1.0))[0]] for c in closes]
    np.testing.assert_allclose(np.array(closed_at) - closes, ramp, atol=1.0 / 90.0 + 1e-9)
    for block, close, closed, open_ in zip(blocks, closes, closed_at, opens, strict=True):
        # Resting within the stop distance of the block for the shortest dwell before closing ...
        before = _window(trajectory, close - DWELL[0], close)
        assert np.all(np.linalg.norm(before - block, axis=1) <= STOP[1] + 1e-9)
        # ... and still (no tremor here) until the fingers have had the shortest grasp time.
        still = _window(trajectory, close - DWELL[0], closed + GRASP[0])
        assert np.ptp(still, axis=0).max() <= 1e-12
        # Lifted by 10 cm at least (or to the place's height) while closed, never below the table.
        carried = _window(trajectory, close, open_)
        assert carried[:, 2].max() >= min(before[-1, 2] + 0.10, PLACE[2]) - 1e-9
        # Opens within the stop distance of the place goal, after resting there.
        at_place = _window(trajectory, open_ - RELEASE_DWELL[0], open_)
        assert np.all(np.linalg.norm(at_place - PLACE, axis=1) <= STOP[1] + 1e-9)
        assert np.ptp(at_place, axis=0).max() <= 1e-12
    # After opening the hand waits for the fingers, then retreats upwards.
    after = _window(trajectory, opens[-1], opens[-1] + ramp + RELEASE[0])
    assert np.ptp(after, axis=0).max() <= 1e-12
    assert trajectory.positions[-1, 2] >= after[-1, 2] + 0.08 - 1e-9


def test_pick_and_place_with_tremor_stays_near_its_targets():
    trajectory = synthetic_pick_and_place(HAND_HOME, BLOCKS, PLACE, seed=3, grip_ramp=0.2)
    closes, opens = _edges(trajectory.grip, trajectory.t)
    for block, close, open_ in zip(BLOCKS, closes, opens, strict=True):
        near = np.linalg.norm(_window(trajectory, close - DWELL[0], close) - block, axis=1)
        assert near.max() <= STOP[1] + 0.01  # the 1 mm tremor's excursions
        placed = np.linalg.norm(trajectory.position_at(open_) - PLACE)
        assert placed <= STOP[1] + 0.01
    # Some imprecision is left to the assistance: never on the block.
    misses = [
        np.linalg.norm(trajectory.position_at(c) - b) for b, c in zip(BLOCKS, closes, strict=True)
    ]
    assert min(misses) >= STOP[0] - 0.005


def test_pick_and_place_turns_the_yaw_to_each_block_before_closing():
    yaws = np.array([0.4, -0.6, 0.7, -0.35])
    trajectory = synthetic_pick_and_place(HAND_HOME, BLOCKS, PLACE, seed=8, yaws=yaws)
    assert trajectory.yaw[0] == 0.0
    closes, opens = _edges(trajectory.grip, trajectory.t)
    for target, close, open_ in zip(yaws, closes, opens, strict=True):
        assert trajectory.yaw_at(close) == pytest.approx(target, abs=1e-12)
        assert trajectory.yaw_at(open_) == pytest.approx(target, abs=1e-12)
    assert np.max(np.abs(np.diff(trajectory.yaw))) < 0.05  # a smooth turn, 90 Hz samples


def test_pick_and_place_is_seeded():
    a = synthetic_pick_and_place(HAND_HOME, BLOCKS[:2], PLACE, seed=11)
    b = synthetic_pick_and_place(HAND_HOME, BLOCKS[:2], PLACE, seed=11)
    c = synthetic_pick_and_place(HAND_HOME, BLOCKS[:2], PLACE, seed=12)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.grip, b.grip)
    assert not np.array_equal(a.positions[: len(c.t)], c.positions[: len(a.t)])


def test_pick_and_place_refuses_bad_arguments():
    with pytest.raises(ValueError, match="exactly one of seed"):
        synthetic_pick_and_place(HAND_HOME, BLOCKS, PLACE)
    with pytest.raises(ValueError, match="one place per block"):
        synthetic_pick_and_place(HAND_HOME, BLOCKS, np.vstack([PLACE, PLACE]), seed=0)
    with pytest.raises(ValueError, match="grip_ramp"):
        synthetic_pick_and_place(HAND_HOME, BLOCKS, PLACE, seed=0, grip_ramp=-1.0)
    with pytest.raises(ValueError, match="yaws"):
        synthetic_pick_and_place(HAND_HOME, BLOCKS, PLACE, seed=0, yaws=np.zeros(3))


def test_a_horizontal_bump_keeps_a_level_reach_level():
    start, goal = np.array([0.4, -0.2, 0.17]), np.array([0.1, -0.45, 0.17])
    level = synthetic_reach(
        start,
        goal,
        seed=2,
        curvature=(0.2, 0.25),
        stop_distance=(0.0, 0.0),
        tremor_std=0.0,
        horizontal_bump=True,
    )
    np.testing.assert_allclose(level.positions[:, 2], 0.17, atol=1e-12)
    chord = goal - start
    sideways = np.cross(level.positions - start, chord)[:, 2] / np.linalg.norm(chord)
    assert np.abs(sideways).max() >= 0.2 * np.linalg.norm(chord) - 1e-9  # the bump is there
    bumpy = synthetic_reach(
        start, goal, seed=2, curvature=(0.2, 0.25), stop_distance=(0.0, 0.0), tremor_std=0.0
    )
    np.testing.assert_array_equal(bumpy.t, level.t)  # the same draws


@pytest.mark.parametrize("seed", range(6))
def test_pick_and_place_carries_over_a_wall_at_the_carry_height_then_lowers(seed):
    inside = np.array([0.10, -0.45, 0.09])  # a place goal below the drop box's 0.12 m wall
    trajectory = synthetic_pick_and_place(
        HAND_HOME, BLOCKS[seed % 4], inside, seed=seed, tremor_std=0.0, carry_height=0.20
    )
    (close,), (open_,) = _edges(trajectory.grip, trajectory.t)
    carried = _window(trajectory, close, open_)
    # Away from the block and the place goal (more than 5 cm horizontally from both) the hand
    # is at the carry height: over the wall, never through it.
    away = np.all(
        [np.linalg.norm((carried - p)[:, :2], axis=1) > 0.05 for p in (BLOCKS[seed % 4], inside)],
        axis=0,
    )
    assert away.any() and carried[away, 2].min() >= 0.20 - 1e-4  # (the lift ends on a sample)
    assert np.linalg.norm(trajectory.position_at(open_) - inside) <= STOP[1] + 1e-9


# ---------------------------------------------------------------------------------------------
# Yaw mode: the operator CSV's optional yaw
# ---------------------------------------------------------------------------------------------


def test_csv_with_yaw_round_trips_and_without_yaw_means_no_yaw_input(tmp_path):
    t = np.arange(5) * 0.1
    positions = np.column_stack([0.4 + 0.01 * t, np.zeros(5), np.full(5, 0.2)])
    yaw = np.array([3.0, 3.1, -3.1, -3.0, 2.9])  # crosses ±π, then back
    path = tmp_path / "with_yaw.csv"
    write_operator_csv(path, OperatorTrajectory(t=t, positions=positions, yaw=yaw))
    assert path.read_text().splitlines()[0] == "t,x,y,z,yaw"
    back = read_operator_csv(path)
    np.testing.assert_array_equal(back.yaw, yaw)
    np.testing.assert_array_equal(back.positions, positions)
    plain = tmp_path / "plain.csv"
    write_operator_csv(plain, OperatorTrajectory(t=t, positions=positions))
    assert plain.read_text().splitlines()[0] == "t,x,y,z"
    no_yaw = read_operator_csv(plain)
    assert not no_yaw.has_yaw and math.isnan(no_yaw.yaw_at(0.15))
    assert np.isnan(no_yaw.yaw_at(np.array([0.0, 0.1]))).all()


def test_yaw_is_interpolated_the_short_way_round():
    trajectory = OperatorTrajectory(
        t=[0.0, 1.0, 2.0], positions=np.zeros((3, 3)), yaw=[3.0, -3.0, -3.0 + 2 * math.pi]
    )
    gap = 2 * math.pi - 6.0  # from 3.0 to −3.0 the short way is +0.283 rad through π
    assert trajectory.yaw_at(0.5) == pytest.approx(math.remainder(3.0 + 0.5 * gap, 2 * math.pi))
    assert trajectory.yaw_at(1.5) == pytest.approx(-3.0)  # the same angle: no turn at all
    assert trajectory.yaw_at(-1.0) == pytest.approx(3.0)  # held outside the samples
    values = trajectory.yaw_at(np.linspace(0, 2, 41))
    assert np.all((values > -math.pi) & (values <= math.pi))


@pytest.mark.parametrize(
    ("text", "field", "message"),
    [
        ("t,x,y,z,psi\n0,0,0,0,0\n1,0,0,0,0\n", "header", "t,x,y,z,yaw"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0\n", None, "line 3: expected 5 values"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,nan\n", "yaw", "line 3: not a finite number"),
        ("t,x,y,z,yaw\n0,0,0,0,0\n1,0,0,0,east\n", "yaw", "not a number"),
    ],
)
def test_bad_yaw_csvs_name_the_field(tmp_path, text, field, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError, match=message) as error:
        read_operator_csv(path)
    assert error.value.field == field
