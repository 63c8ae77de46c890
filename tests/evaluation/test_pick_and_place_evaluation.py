"""The pick-and-place experiment's plan, numbers and report table (the episodes themselves run
in the quick evaluation)."""

from __future__ import annotations

import numpy as np
import pytest

from maples_drake.apps.cli import main
from maples_drake.evaluation import experiments, markdown
from maples_drake.evaluation.numbers import pick_and_place_numbers
from maples_drake.evaluation.surrogates import SURROGATE_KINDS


def test_every_controller_gets_the_same_pick_and_place_operators():
    scenario = experiments.default_pick_and_place_scenario()
    specs = experiments.pick_and_place(scenario, ("mpc", "teleop"), 2, 0)
    assert len(specs) == 2 * 2 * len(SURROGATE_KINDS)
    by_index = {}
    for spec in specs:
        by_index.setdefault(spec.operator_index, []).append(spec)
    for pair in by_index.values():
        a, b = pair
        assert {a.controller, b.controller} == {"mpc", "teleop"}
        np.testing.assert_array_equal(a.operator.positions, b.operator.positions)
        assert a.target_goal == b.target_goal and a.group == b.group
        assert a.scenario.duration == pytest.approx(a.operator.duration)
        assert a.operator.has_grip
    assert {spec.target_goal for spec in specs} == {0, 1, 2, 3}


def test_pick_and_place_numbers_count_what_the_episodes_say():
    episodes = [
        dict(
            picked=True,
            placed=True,
            dropped=0,
            time_to_pick_s=3.0,
            time_to_place_s=7.0,
            others_moved_m=0.0,
            phase_grasps=1,
            phase_drops=0,
            phase_empty_closes=0,
        ),
        dict(
            picked=True,
            placed=False,
            dropped=1,
            time_to_pick_s=4.0,
            time_to_place_s=None,
            others_moved_m=0.02,
            phase_grasps=1,
            phase_drops=1,
            phase_empty_closes=0,
        ),
        dict(
            picked=False,
            placed=False,
            dropped=0,
            time_to_pick_s=None,
            time_to_place_s=None,
            others_moved_m=0.001,
            phase_grasps=0,
            phase_drops=0,
            phase_empty_closes=1,
        ),
        dict(
            picked=True,
            placed=True,
            dropped=0,
            time_to_pick_s=5.0,
            time_to_place_s=9.0,
            others_moved_m=0.0,
            phase_grasps=2,
            phase_drops=1,
            phase_empty_closes=0,
        ),
    ]
    numbers = pick_and_place_numbers(episodes)
    assert numbers["placed"]["mean"] == 0.5 and numbers["placed"]["n"] == 4
    assert numbers["picked"]["mean"] == 0.75
    assert numbers["placed"]["low"] < 0.5 < numbers["placed"]["high"]  # Wilson interval
    assert numbers["dropped"] == 1 and numbers["knocked"] == 1
    assert numbers["time_to_pick_s"]["mean"] == pytest.approx(4.0)
    assert numbers["time_to_place_s"]["mean"] == pytest.approx(8.0)
    assert numbers["time_to_place_s"]["n"] == 2
    assert (numbers["phase_grasps"], numbers["phase_drops"], numbers["phase_empty_closes"]) == (
        4,
        2,
        1,
    )
    entry = {"controllers": {"mpc": {**numbers, "num_episodes": 4}}}
    table = markdown.pick_table(entry, ["mpc", "teleop"])
    assert table[0] == "| pick and place | AL-iLQR MPC |"  # only the controllers that ran
    placed = next(row for row in table if row.startswith("| placed [%]"))
    assert placed.startswith("| placed [%] | 50 [")


def test_an_unknown_experiment_is_exit_2_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["evaluate", "--experiment", "juggling", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--experiment" in err and "pick_and_place" in err
    assert not out.exists()
