"""study-report: the tests find a planted condition effect in 12 generated participants, keep
the nominal 5 % false-positive rate over repeated draws without one, and the small statistics
agree with hand computations."""

import csv

import numpy as np
import pytest

from maples_drake.assembly.study import load_study
from maples_drake.evaluation.study_report import (
    TRIAL_MEASURES,
    StudyData,
    holm,
    participant_values,
    rank_biserial,
    within_subject_tests,
    write_report,
)
from maples_drake.evaluation.study_synthetic import synthetic_participant, write_synthetic_study
from tests.assembly.test_study import BASE


@pytest.fixture(scope="module")
def loaded(tmp_path_factory):
    path = tmp_path_factory.mktemp("study") / "STUDY.yaml"
    path.write_text(
        BASE.replace("participants: 6", "participants: 12").replace(
            "trials_per_condition: 2", "trials_per_condition: 4"
        )
    )
    return load_study(path)


def test_holm_and_rank_biserial_by_hand():
    # p = (0.01, 0.04, 0.03): sorted 0.01·3 = 0.03, 0.03·2 = 0.06, max(0.06, 0.04·1) = 0.06.
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    # d = (1, −2, 3, 0): zero dropped, ranks of |d| 1, 2, 3; T+ = 4, T− = 2 → (4 − 2)/6.
    assert rank_biserial(np.array([1.0, -2.0, 3.0, 0.0])) == pytest.approx(1 / 3)


def test_friedman_statistic_by_the_formula():
    values = np.array([[1.0, 2.0, 3.0], [2.0, 1.0, 3.0], [1.0, 3.0, 2.0], [1.0, 2.0, 3.0]])
    ranks = values.argsort(axis=1).argsort(axis=1) + 1.0  # no ties
    n, k = values.shape
    chi2 = 12.0 / (n * k * (k + 1)) * (ranks.sum(axis=0) ** 2).sum() - 3.0 * n * (k + 1)
    result = within_subject_tests(values, ["a", "b", "c"], intervals=False)
    assert result["friedman"]["chi2"] == pytest.approx(chi2)
    assert result["friedman"]["kendall_w"] == pytest.approx(chi2 / (n * (k - 1)))
    assert result["n"] == 4


def test_planted_effect_is_found(loaded, tmp_path):
    studies = tmp_path / "studies"
    write_synthetic_study(loaded, studies, participants=12, effects={"maples": 0.7}, seed=11)
    report, results = write_report(studies, tmp_path / "report")
    time = results["time_to_goal"]
    assert time["friedman"]["p"] < 0.05
    pairs = {(p["a"], p["b"]): p for p in time["pairs"]}
    assert pairs[("direct", "maples")]["p_holm"] < 0.05
    assert pairs[("direct", "maples")]["median_difference"] < 0  # maples faster
    low, high = pairs[("direct", "maples")]["ci"]
    assert low <= pairs[("direct", "maples")]["median_difference"] <= high < 0
    assert pairs[("direct", "blending")]["p_holm"] > 0.05  # no effect planted there
    text = report.read_text()
    assert "12 participants (12 finished the study)" in text
    for name in ("success", "time_to_goal", "path_length", "input_effort", "tlx", "likert_1"):
        assert (tmp_path / "report" / "figures" / f"{name}.png").stat().st_size > 1000
        assert f"figures/{name}.png" in text
    with open(tmp_path / "report" / "trials.csv") as file:
        rows = list(csv.DictReader(file))
    assert len(rows) == 12 * (1 + 3 * 4)  # practice included, marked
    assert sum(r["practice"] == "True" for r in rows) == 12
    with open(tmp_path / "report" / "answers.csv") as file:
        answers = list(csv.DictReader(file))
    assert len(answers) == 12 * 3 * (6 + 1)  # six TLX scales and one Likert item per condition


def test_exclusions_are_counted(loaded, tmp_path):
    studies = tmp_path / "studies"
    write_synthetic_study(loaded, studies, participants=6, seed=2)
    (studies / "exclusions.csv").write_text("participant,trial,reason\nP02,03_A_2,robot fault\n")
    report, _ = write_report(studies)
    text = report.read_text()
    assert "1 excluded" in text and "| P02 | 03_A_2 | robot fault |" in text


def _draw(loaded, rng, effects, participants=12) -> StudyData:
    study = loaded.study
    data = StudyData("draw", [c.label for c in study.conditions], [])
    for i in range(1, participants + 1):
        name = f"P{i:02d}"
        trials, answers = synthetic_participant(loaded, name, effects, rng)
        data.participants.append(name)
        for _, record in trials:
            data.trials.append(
                record | {"excluded": False, "time_to_goal_s": record["time_to_goal_s"] or np.nan}
            )
    return data


def test_no_effect_false_positive_rate_is_nominal(loaded):
    rng = np.random.default_rng(2024)
    draws, friedman_hits, pair_hits, pairs = 300, 0, 0, 0
    time = next(m for m in TRIAL_MEASURES if m.key == "time_to_goal")
    for _ in range(draws):
        data = _draw(loaded, rng, {})
        _, values = participant_values(data, time)
        result = within_subject_tests(values, data.conditions, intervals=False)
        friedman_hits += result["friedman"]["p"] < 0.05
        for pair in result["pairs"]:
            pairs += 1
            pair_hits += pair["p"] < 0.05
    # Binomial(300, 0.05): 15 ± 3.8; the asymptotic Friedman test with n = 12 runs a little
    # conservative, the exact signed-rank test too.
    assert 0.02 <= friedman_hits / draws <= 0.08, friedman_hits
    assert 0.02 <= pair_hits / pairs <= 0.08, pair_hits / pairs


def test_report_refuses_mixed_studies(loaded, tmp_path):
    from maples_drake.base.errors import InputError

    studies = tmp_path / "studies"
    write_synthetic_study(loaded, studies, participants=2, seed=1)
    manifest = studies / "P02" / "manifest.json"
    manifest.write_text(manifest.read_text().replace(loaded.sha256, "0" * 64))
    with pytest.raises(InputError, match="another study file"):
        write_report(studies)
