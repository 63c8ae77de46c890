"""A policy trained for another problem is never silent (issue 25 item 1), through the command
line: ``maples-drake simulate`` with the policy on a scenario whose trained-for numbers differ
from the card's ``trained_for`` prints a warning naming each field, trained value → scenario value,
and with ``policy.require_match: true`` it is an error naming the field, exit 2, nothing run.
A tuning-conditioned policy (its card's ``ranges``) warns only outside its ranges.
"""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.policy.network import PolicyWeights, save_policy

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"

#: One change per trained-for field: (section, key, value, what the message must say).
CHANGES = [
    ("weights", "Q", [50.0, 50.0, 50.0], "weights.Q: trained [100, 100, 100] -> scenario [50, 50, 50]"),
    ("weights", "R", [2.0, 2.0, 2.0], "weights.R: trained [1, 1, 1] -> scenario [2, 2, 2]"),
    ("weights", "P", [20.0, 20.0, 20.0], "weights.P: trained [200, 200, 200] -> scenario [20, 20, 20]"),
    ("weights", "alpha", 20.0, "weights.alpha: trained 60 -> scenario 20"),
    ("weights", "beta", 2.0, "weights.beta: trained 6 -> scenario 2"),
    ("mpc", "horizon", 30, "mpc.horizon: trained 20 -> scenario 30"),
    ("mpc", "dt", 0.03, "mpc.dt: trained 0.02 -> scenario 0.03"),
    ("constraints", "u_max", 0.3, "constraints.u_max: trained 0.5 -> scenario 0.3"),
    ("constraints", "table_clearance", 0.01, "constraints.table_clearance: trained 0 -> scenario 0.01"),
    ("constraints", "table", False, "constraints.table: trained True -> scenario False"),
    ("constraints", "planes", [{"normal": [1.0, 0.0, 0.0], "offset": -1.0}], "constraints.planes: trained 0 -> scenario 1"),
    ("constraints", "ellipsoids", [{"center": [0.0, -0.7, 0.6], "radii": [0.05, 0.05, 0.05]}], "constraints.ellipsoids: trained 0 -> scenario 1"),
]  # fmt: skip


def scenario_file(tmp_path: Path, changes, *, require_match: bool, policy: str = "") -> Path:
    data = yaml.safe_load(PICK.read_text())
    data = copy.deepcopy(data)
    for section, key, value, _ in changes:
        data.setdefault(section, {})[key] = value
    data["controller"] = "policy"
    data["duration"] = 0.2
    data["policy"] = {"require_match": require_match}
    if policy:
        data["policy"]["path"] = policy
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize("change", CHANGES, ids=[f"{c[0]}.{c[1]}" for c in CHANGES])
def test_require_match_makes_each_field_an_error_exit_2(tmp_path, capsys, change):
    path = scenario_file(tmp_path, [change], require_match=True)
    out = tmp_path / "run"
    assert main(["simulate", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("maples-drake: error: ")
    assert "policy.require_match" in err and "maples_policy.npz" in err
    assert change[3] in err, err
    assert not out.exists()  # nothing run, nothing written


def test_the_warning_names_every_field_and_the_episode_runs(tmp_path, capsys):
    path = scenario_file(tmp_path, CHANGES, require_match=False)
    assert main(["simulate", str(path), "--out", str(tmp_path / "run")]) == 0
    err = capsys.readouterr().err
    warning = [line for line in err.splitlines() if line.startswith("maples-drake: warning:")]
    assert len(warning) == 1, err
    for change in CHANGES:
        assert change[3] in warning[0], change


def test_the_shipped_tuning_gives_no_warning(tmp_path, capsys):
    path = scenario_file(tmp_path, [], require_match=True)
    assert main(["simulate", str(path), "--out", str(tmp_path / "run")]) == 0
    assert "warning" not in capsys.readouterr().err


def conditioned_policy(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    weights = PolicyWeights(
        W1=rng.standard_normal((128, 18)) * 0.01,
        b1=np.zeros(128),
        W2=np.zeros((3, 128)),
        b2=np.zeros(3),
    )
    ranges = {"takeover_distance": (0.05, 0.2), "alpha": (20.0, 100.0), "goal_pull": (0.5, 5.0)}
    card = {"trained_for": arguments.trained_for(load_scenario(PICK), ranges)}
    return save_policy(tmp_path / "conditioned.npz", weights, card)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (None, None),  # the shipped tuning: inside every range
        (("weights", "P", [450.0] * 3), None),  # P/Q = 4.5: inside
        (("weights", "alpha", 30.0), None),  # α 30, β/α 0.2: inside (at the edge)
        (("weights", "P", [20.0] * 3), "weights.P: goal pull P/Q trained 0.5..5 x -> scenario 0.2 x"),
        (("weights", "alpha", 150.0), "weights.alpha: sharpness alpha trained 20..100 1/m -> scenario 150 1/m"),
        (("weights", "beta", 15.0), "weights.beta: takeover distance beta/alpha trained 0.05..0.2 m -> scenario 0.25 m"),
        (("weights", "P", [200.0, 200.0, 100.0]), "weights.P: the conditioned policy takes one goal pull P/Q"),
        (("weights", "Q", [50.0] * 3), "weights.Q: trained [100, 100, 100] -> scenario [50, 50, 50]"),
    ],
)  # fmt: skip
def test_a_conditioned_policy_warns_only_outside_its_ranges(tmp_path, capsys, change, message):
    policy = conditioned_policy(tmp_path)
    changes = [] if change is None else [(*change, "")]
    path = scenario_file(tmp_path, changes, require_match=True, policy=str(policy))
    code = main(["simulate", str(path), "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    if message is None:
        assert code == 0 and "warning" not in err and "error" not in err, err
    else:
        assert code == 2 and message in err and "policy.require_match" in err, err
