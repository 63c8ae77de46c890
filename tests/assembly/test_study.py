"""The study file: its checks (one line naming the file and field), the balanced Latin square
and the seeded balanced shuffle (checked by counting, not by the construction), and the
participant folder's rules (atomic trials, refuse, resume, another study's manifest)."""

import itertools
import json
from collections import Counter
from pathlib import Path

import pytest

from maples_drake.assembly.participant import open_participant
from maples_drake.assembly.study import (
    condition_order,
    load_study,
    plan_trials,
    rows_needed,
    williams_square,
)
from maples_drake.base.errors import InputError
from tests.support import PICK

BASE = f"""
name: test
conditions:
  - {{controller: teleop, label: direct}}
  - {{controller: blend, label: blending}}
  - {{controller: policy, label: maples}}
tasks:
  - {{name: reach, scenario: {PICK}, targets: [1, 2]}}
trials_per_condition: 2
practice: {{trials: 1}}
counterbalancing: {{method: latin_square, participants: 6}}
questionnaires: {{likert: {{items: ["I felt in control of the robot."]}}}}
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "STUDY.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("k", [2, 3, 4, 5, 6])
def test_williams_square_balances_positions_and_carryover(k):
    rows = williams_square(k)
    assert len(rows) == rows_needed(k) == (k if k % 2 == 0 else 2 * k)
    for row in rows:
        assert sorted(row) == list(range(k))
    for position in range(k):  # every condition equally often in every position
        counts = Counter(row[position] for row in rows)
        assert set(counts.values()) == {len(rows) // k}
    pairs = Counter((row[i], row[i + 1]) for row in rows for i in range(k - 1))
    assert set(pairs) == {(a, b) for a, b in itertools.permutations(range(k), 2)}
    assert len(set(pairs.values())) == 1  # every ordered pair adjacent equally often


def test_balanced_shuffle_balances_each_block(tmp_path):
    path = write(
        tmp_path,
        BASE.replace("method: latin_square", "method: balanced_shuffle, seed: 4"),
    )
    study = load_study(path).study
    orders = [condition_order(study, f"P{i:02d}") for i in range(1, 13)]
    for block in (orders[:6], orders[6:]):
        for position in range(3):
            assert Counter(o[position] for o in block) == {0: 2, 1: 2, 2: 2}
    assert orders[:6] != orders[6:] or orders[:6] != [williams_square(3)[i] for i in range(6)]
    again = load_study(path).study  # seeded: the same orders
    assert orders == [condition_order(again, f"P{i:02d}") for i in range(1, 13)]


def test_plan_has_practice_then_blocks_in_order(tmp_path):
    study = load_study(write(tmp_path, BASE)).study
    plan = plan_trials(study, "P02")
    assert [t.folder for t in plan] == [
        "01_practice_1",
        "02_A_1",
        "03_A_2",
        "04_B_1",
        "05_B_2",
        "06_C_1",
        "07_C_2",
    ]
    assert [t.condition for t in plan[1:]] == [1, 1, 2, 2, 0, 0]  # row 2 of the square
    assert [t.target for t in plan[1:3]] == [1, 2]


@pytest.mark.parametrize(
    "old, new, field, words",
    [
        ("trials_per_condition: 2", "trials_per_condtion: 2", "trials_per_condtion", "unknown key"),
        ("controller: blend,", "controller: blender,", "conditions[1].controller", "blender"),
        (f"scenario: {PICK}", "scenario: missing.yaml", "tasks[0].scenario", "no such scenario"),
        ("participants: 6", "participants: 8", "counterbalancing.participants", "multiple of 6"),
        ("targets: [1, 2]", "targets: [1, 7]", "tasks[0].targets[1]", "not a goal"),
        ("label: maples", "label: direct", "conditions[2].label", "two conditions"),
        (
            "{controller: policy, label: maples}",
            "{controller: policy, label: maples, overrides: {weights: {alpha: -1.0}}}",
            "conditions[2].overrides.weights.alpha",
            "positive",
        ),
        (
            "{controller: policy, label: maples}",
            "{controller: policy, label: maples, overrides: {weights: {alfa: 1.0}}}",
            "conditions[2].overrides.weights.alfa",
            "unknown key",
        ),
        ("trials_per_condition: 2", "trials_per_condition: two", "trials_per_condition", "integer"),
    ],
)
def test_bad_study_names_file_and_field(tmp_path, old, new, field, words):
    assert old in BASE
    path = write(tmp_path, BASE.replace(old, new))
    with pytest.raises(InputError) as caught:
        load_study(path)
    message = str(caught.value)
    assert message.startswith(f"{path}: field '{field}':"), message
    assert words in message and "\n" not in message


def test_latin_square_of_three_says_how_many_participants(tmp_path):
    path = write(tmp_path, BASE.replace("participants: 6", "participants: 10"))
    with pytest.raises(InputError, match=r"odd number of conditions \(3\).*2 × 3 = 6.*6, 12, 18"):
        load_study(path)


def test_bad_study_exits_2_with_one_line(tmp_path, capsys):
    from maples_drake.apps.cli import main

    path = write(tmp_path, BASE.replace("controller: blend,", "controller: nope,"))
    assert main(["study", str(path), "--participant", "P01", "--studies", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "conditions[1].controller" in err[0]
    assert not (tmp_path / "P01").exists()  # nothing written


def _record(trial):
    return {"number": trial.number}


def test_participant_folder_refuses_resumes_and_checks_the_study(tmp_path):
    loaded = load_study(write(tmp_path, BASE))
    studies = tmp_path / "studies"
    with pytest.raises(InputError, match="no data to resume"):
        open_participant(studies, loaded, "P03", resume=True)
    p = open_participant(studies, loaded, "P03", resume=False)
    manifest = json.loads((studies / "P03" / "manifest.json").read_text())
    assert manifest["study_sha256"] == loaded.sha256 and manifest["participant"] == "P03"
    assert [c["letter"] for c in manifest["condition_order"]] == ["A", "B", "C"]
    assert [c["label"] for c in manifest["condition_order"]] == ["maples", "direct", "blending"]
    first, second = p.plan[0], p.plan[1]
    p.write_trial(first, _record(first), lambda d: (d / "metrics.json").write_text("{}"))

    def crash(folder):
        (folder / "metrics.json").write_text("{}")
        raise KeyboardInterrupt  # the server killed while the trial is written

    with pytest.raises(KeyboardInterrupt):
        p.write_trial(second, _record(second), crash)
    assert sorted(x.name for x in (studies / "P03" / "trials").iterdir()) == [first.folder]
    assert p.next_step().trial == second
    with pytest.raises(InputError, match="already has data.*--resume"):
        open_participant(studies, loaded, "P03", resume=False)
    again = open_participant(studies, loaded, "P03", resume=True)
    assert again.next_step().trial == second
    assert len(again.manifest["sessions"]) == 2
    # Another study file (one more trial): its hash differs, refused.
    other = tmp_path / "other"
    other.mkdir()
    changed = load_study(
        write(other, BASE.replace("trials_per_condition: 2", "trials_per_condition: 3"))
    )
    with pytest.raises(InputError, match="another study file") as caught:
        open_participant(studies, changed, "P03", resume=True)
    assert "field 'study_sha256'" in str(caught.value)


def test_questionnaire_step_follows_each_condition(tmp_path):
    loaded = load_study(write(tmp_path, BASE))
    p = open_participant(tmp_path / "s", loaded, "P01", resume=False)
    for trial in p.plan[:3]:  # practice and condition A's two trials
        p.write_trial(trial, _record(trial), lambda d: None)
    step = p.next_step()
    assert step.trial is None and step.questionnaire_block == 0
    p.write_answers(0, [("likert", "I felt in control of the robot.", 6.0)])
    assert p.next_step().trial == p.plan[3]
    rows = p.questionnaire_rows()
    assert rows[0]["condition"] == "direct" and rows[0]["letter"] == "A"
    assert rows[0]["participant"] == "P01" and rows[0]["response"] == "6"
