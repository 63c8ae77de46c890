"""Surrogate operators of a pick and place: the six kinds, each grasping after a dwell near the
block and releasing near the place goal (the reach surrogates are tested in test_evaluation)."""

import numpy as np
import pytest

from maples_drake.evaluation.surrogates import (
    LAG_REPEAT_PROBABILITY,
    SURROGATE_KINDS,
    surrogate_pick_and_place,
)

BLOCKS = np.array([[0.40, -0.20, 0.025], [0.55, 0.08, 0.025]])
PLACE = np.array([0.10, -0.45, 0.17])
START = np.array([0.45, 0.0, 0.30])
YAWS = np.array([0.4, -0.7])


def grip_edges(trajectory):
    """Indices where the grip command crosses ½ upwards and downwards."""
    closed = trajectory.grip >= 0.5
    return np.flatnonzero(closed[1:] & ~closed[:-1]) + 1, np.flatnonzero(
        ~closed[1:] & closed[:-1]
    ) + 1


@pytest.mark.parametrize("kind", SURROGATE_KINDS)
def test_surrogate_pick_and_place_grips_at_each_block_and_releases_at_the_place(kind):
    for seed in range(6):
        trajectory = surrogate_pick_and_place(kind, START, BLOCKS, PLACE, seed=seed, yaws=YAWS)
        again = surrogate_pick_and_place(kind, START, BLOCKS, PLACE, seed=seed, yaws=YAWS)
        np.testing.assert_array_equal(trajectory.positions, again.positions)
        np.testing.assert_array_equal(trajectory.positions[0], START)
        assert np.all((trajectory.grip >= 0.0) & (trajectory.grip <= 1.0))
        closes, opens = grip_edges(trajectory)
        assert len(closes) == len(opens) == len(BLOCKS)
        for block, yaw, close, open_ in zip(BLOCKS, YAWS, closes, opens, strict=True):
            # The hand over the 0.3 s before the close: the stop point (≤ 3.8 cm off) plus
            # tremor or noise (≤ 3 mm per axis: 1.5 cm of margin covers their excursions).
            before = trajectory.positions[close - 27 : close]
            assert np.linalg.norm(before.mean(axis=0) - block) <= 0.038 + 0.015
            assert np.linalg.norm(trajectory.positions[open_ - 1] - PLACE) <= 0.038 + 0.015
            assert trajectory.yaw[close] == pytest.approx(yaw, abs=1e-12)
            lifted = trajectory.positions[close:open_, 2].max()
            assert lifted >= PLACE[2] - 0.015  # carried at least as high as the place goal


def test_kinds_are_independent_draws_of_the_same_seed():
    smooth = surrogate_pick_and_place("smooth", START, BLOCKS, PLACE, seed=1)
    tremor = surrogate_pick_and_place("tremor", START, BLOCKS, PLACE, seed=1)
    assert smooth.duration != tremor.duration


def test_laggy_repeats_whole_samples():
    laggy = surrogate_pick_and_place("laggy", START, BLOCKS, PLACE, seed=3, yaws=YAWS)
    same_pose = np.all(np.diff(laggy.positions, axis=0) == 0.0, axis=1)
    assert same_pose.mean() == pytest.approx(LAG_REPEAT_PROBABILITY, abs=0.05)
    # A repeated sample repeats the grip and the yaw too: they change only where the pose does
    # (or the pose happens to rest).
    changed = (np.diff(laggy.grip) != 0.0) | (np.diff(laggy.yaw) != 0.0)
    assert not np.any(changed & same_pose)


def test_overshooting_goes_past_the_place_goal_and_not_past_the_block():
    trajectory = surrogate_pick_and_place("overshooting", START, BLOCKS[:1], PLACE, seed=4)
    closes, opens = grip_edges(trajectory)
    carry = trajectory.positions[closes[0] : opens[0]]
    towards = (PLACE - BLOCKS[0]) * [1.0, 1.0, 0.0]
    towards /= np.linalg.norm(towards)
    assert ((carry - PLACE) @ towards).max() >= 0.03 - 0.003  # 3–6 cm past (minus tremor)
    # Down to the block it comes from above: below the 12 cm approach point it stays within
    # the stop distance (and tremor) of the block horizontally.
    low = trajectory.positions[: closes[0]]
    low = low[low[:, 2] < BLOCKS[0, 2] + 0.06]
    horizontal = np.linalg.norm((low - BLOCKS[0])[:, :2], axis=1)
    assert horizontal.max() <= 0.06


def test_hesitant_takes_longer_than_smooth():
    hesitant = surrogate_pick_and_place("hesitant", START, BLOCKS, PLACE, seed=2)
    smooth = surrogate_pick_and_place("smooth", START, BLOCKS, PLACE, seed=2)
    assert hesitant.duration > smooth.duration + 2 * 3 * 0.3  # two pauses in three legs, twice


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match="unknown surrogate"):
        surrogate_pick_and_place("sleepy", START, BLOCKS, PLACE, seed=0)
