"""``maples-drake study-report``: every participant of a user study, the statistics and the figures.

:func:`gather` reads every participant folder under a studies folder
(:mod:`maples_drake.assembly.participant`; all must come from one study file) into tidy rows: one
per trial, one per questionnaire answer. :func:`write_report` writes ``trials.csv`` and
``answers.csv`` (the tidy tables, for R or pandas), one figure per measure and ``report.md``.

The measures, each reduced to one number per participant and condition before any test (a
within-subject design compares each participant with themself; practice trials never count):

- success rate: the fraction of the condition's trials ended by reaching the target;
- time to goal (s): the median over the participant's successful trials of the condition;
- tool path length (m): the mean over the condition's trials of the tool's path length;
- operator input effort (m): the mean path length of the operator's input (the cursor or the
  tracked hand), the same unit for every input device;
- raw NASA-TLX (0–100): the mean of the six scales; each Likert item (1..points) by itself.

The tests (:func:`within_subject_tests`, scipy's): Friedman's χ² across the conditions (three or
more) with Kendall's W = χ² / (n (k − 1)) as its effect size, and Wilcoxon signed-rank tests of
every pair of conditions, Holm-corrected over the pairs of a measure (:func:`holm`), each with
the matched-pairs rank-biserial correlation r = (T⁺ − T⁻) / (T⁺ + T⁻) and the median paired
difference with a 95 % percentile-bootstrap interval over participants (seeded). A participant
without a value in some condition (say no successful trial, so no time to goal) is left out of
that measure's tests only; the report states the participants each test used and every
excluded trial. Trials are excluded when their files cannot be read, or when the experimenter
lists them in ``STUDIES_DIR/exclusions.csv`` (``participant,trial,reason``; ``trial`` is the
trial folder's name).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from maples_drake.assembly.participant import (
    MANIFEST,
    QUESTIONNAIRES_CSV,
    STUDY_COPY,
    TRIAL_JSON,
    TRIALS,
    read_manifest,
)
from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text
from maples_drake.evaluation.figures import _save

TRIAL_COLUMNS = (
    "participant",
    "trial",
    "number",
    "practice",
    "block",
    "letter",
    "condition",
    "controller",
    "task",
    "target",
    "outcome",
    "success",
    "time_s",
    "time_to_goal_s",
    "tool_path_length_m",
    "input_effort_m",
    "excluded",
    "exclusion_reason",
)
ANSWER_COLUMNS = ("participant", "block", "letter", "condition", "instrument", "item", "response")
EXCLUSIONS_CSV = "exclusions.csv"
ALPHA = 0.05
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class Measure:
    """One measure of the report, reduced to one value per participant and condition."""

    key: str
    title: str
    unit: str
    column: str
    """The tidy trial column or, for questionnaires, ``instrument:item`` ("tlx:*" = raw TLX)."""
    reduce: str = "mean"
    """``mean`` or ``median`` over the participant's trials (``median_success``: over the
    successful ones only)."""


TRIAL_MEASURES = (
    Measure("success", "Success rate", "", "success"),
    Measure("time_to_goal", "Time to goal", "s", "time_to_goal_s", "median_success"),
    Measure("path_length", "Tool path length", "m", "tool_path_length_m"),
    Measure("input_effort", "Operator input effort", "m", "input_effort_m"),
)
TLX_MEASURE = Measure("tlx", "Raw NASA-TLX", "0–100", "tlx:*")


@dataclass
class StudyData:
    """Every participant of one study, as tidy rows."""

    study_name: str
    conditions: list[str]
    """Condition labels in the study file's order."""
    participants: list[str]
    trials: list[dict] = field(default_factory=list)
    answers: list[dict] = field(default_factory=list)
    likert_items: list[str] = field(default_factory=list)
    complete: list[str] = field(default_factory=list)
    """Participants whose manifest records the end of the study."""
    problems: list[str] = field(default_factory=list)
    """Folders or files that could not be read (their trials are excluded)."""

    def measures(self) -> list[Measure]:
        """The trial measures, then the TLX and each Likert item where answers exist."""
        instruments = {a["instrument"] for a in self.answers}
        out = list(TRIAL_MEASURES)
        if "tlx" in instruments:
            out.append(TLX_MEASURE)
        for i, item in enumerate(self.likert_items):
            out.append(Measure(f"likert_{i + 1}", f"Likert {i + 1}: {item}", "", f"likert:{item}"))
        return out


def _float(value) -> float:
    return math.nan if value is None else float(value)


def _read_exclusions(studies_dir: Path) -> dict[tuple[str, str], str]:
    path = studies_dir / EXCLUSIONS_CSV
    if not path.exists():
        return {}
    with open(path, encoding="utf-8", newline="") as file:
        reader = csv.DictReader(file)
        missing = {"participant", "trial", "reason"} - set(reader.fieldnames or ())
        if missing:
            raise InputError(f"missing columns {sorted(missing)}", source=path)
        return {(r["participant"], r["trial"]): r["reason"] or "excluded" for r in reader}


def gather(studies_dir: str | Path) -> StudyData:
    """Reads every participant folder (a folder with a ``manifest.json``) under ``studies_dir``.

    Raises:
        InputError: no participant folder, or folders from different study files.
    """
    import yaml

    studies_dir = Path(studies_dir)
    if not studies_dir.is_dir():
        raise InputError("not a folder", source=studies_dir)
    folders = sorted(p for p in studies_dir.iterdir() if (p / MANIFEST).is_file())
    if not folders:
        raise InputError("no participant folder (with a manifest.json) here", source=studies_dir)
    exclusions = _read_exclusions(studies_dir)
    first = read_manifest(folders[0])
    study = yaml.safe_load((folders[0] / STUDY_COPY).read_text()) or {}
    conditions = [c.get("label") or c.get("controller") for c in study.get("conditions", [])]
    likert = ((study.get("questionnaires") or {}).get("likert") or {}).get("items") or []
    data = StudyData(first.get("study_name", "study"), conditions, [], likert_items=list(likert))
    for folder in folders:
        manifest = read_manifest(folder)
        if manifest.get("study_sha256") != first.get("study_sha256"):
            raise InputError(
                f"from another study file than {folders[0].name} (SHA-256 differs); report one"
                " study at a time",
                source=folder / MANIFEST,
                field="study_sha256",
            )
        participant = manifest["participant"]
        data.participants.append(participant)
        if manifest.get("ended_at"):
            data.complete.append(participant)
        for trial_dir in sorted((folder / TRIALS).glob("[0-9]*")):
            try:
                record = json.loads((trial_dir / TRIAL_JSON).read_text())
            except (OSError, json.JSONDecodeError) as error:
                data.problems.append(f"{trial_dir}: {error}")
                continue
            reason = exclusions.get((participant, trial_dir.name), "")
            data.trials.append(
                dict(
                    participant=participant,
                    trial=trial_dir.name,
                    number=record["number"],
                    practice=bool(record["practice"]),
                    block=record["block"],
                    letter=record["letter"],
                    condition=record["condition"],
                    controller=record["controller"],
                    task=record["task"],
                    target=record["target"],
                    outcome=record["outcome"],
                    success=bool(record["success"]),
                    time_s=_float(record["time_s"]),
                    time_to_goal_s=_float(record.get("time_to_goal_s")),
                    tool_path_length_m=_float(record.get("tool_path_length_m")),
                    input_effort_m=_float(record.get("input_effort_m")),
                    excluded=bool(reason),
                    exclusion_reason=reason,
                )
            )
        path = folder / QUESTIONNAIRES_CSV
        if path.exists():
            with open(path, encoding="utf-8", newline="") as file:
                for row in csv.DictReader(file):
                    data.answers.append(
                        {key: row[key] for key in ANSWER_COLUMNS[:-1]}
                        | {"response": float(row["response"])}
                    )
    return data


# ---------------------------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------------------------


def participant_values(data: StudyData, measure: Measure) -> tuple[list[str], np.ndarray]:
    """(participants, values (n, k)): the measure per participant and condition (NaN where the
    participant has no value), conditions in :attr:`StudyData.conditions` order."""
    k = len(data.conditions)
    column = {c: j for j, c in enumerate(data.conditions)}
    values = np.full((len(data.participants), k), np.nan)
    row = {p: i for i, p in enumerate(data.participants)}
    cells: dict[tuple[int, int], list[float]] = {}
    if ":" in measure.column:
        instrument, item = measure.column.split(":", 1)
        for a in data.answers:
            if a["instrument"] == instrument and (item == "*" or a["item"] == item):
                cells.setdefault((row[a["participant"]], column[a["condition"]]), []).append(
                    a["response"]
                )
    else:
        for t in data.trials:
            if t["practice"] or t["excluded"]:
                continue
            if measure.reduce == "median_success" and not t["success"]:
                continue
            value = float(t[measure.column])
            cells.setdefault((row[t["participant"]], column[t["condition"]]), []).append(value)
    for (i, j), items in cells.items():
        items = [v for v in items if not math.isnan(v)]
        if items:
            values[i, j] = (
                np.median(items) if measure.reduce.startswith("median") else np.mean(items)
            )
    return data.participants, values


def holm(p_values: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values (family-wise error ≤ α when rejecting p_adj ≤ α)."""
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


def rank_biserial(differences: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation of paired differences (zeros dropped): the
    share of the rank sum favouring positive minus that favouring negative, in [−1, 1]."""
    d = differences[differences != 0.0]
    if len(d) == 0:
        return 0.0
    ranks = stats.rankdata(np.abs(d))
    plus, minus = ranks[d > 0].sum(), ranks[d < 0].sum()
    return float((plus - minus) / (plus + minus))


def _median_ci(d: np.ndarray, seed: int) -> tuple[float, float]:
    if len(d) < 2 or np.all(d == d[0]):
        return float(np.median(d)), float(np.median(d))
    result = stats.bootstrap(
        (d,),
        np.median,
        n_resamples=BOOTSTRAP_RESAMPLES,
        method="percentile",
        random_state=np.random.default_rng(seed),
    )
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def within_subject_tests(
    values: np.ndarray, labels: Sequence[str], *, intervals: bool = True, seed: int = 0
) -> dict:
    """Friedman across the conditions and Holm-corrected Wilcoxon pairs (module docstring).

    Args:
        values: (n, k) one value per participant (row) and condition (column); rows with a
            NaN are left out.
        labels: the k condition labels.
        intervals: compute the bootstrap intervals of the median differences (the slow part).
        seed: the bootstrap's seed.

    Returns:
        ``{"n": participants used, "friedman": {...} or None (k < 3), "pairs": [...]}``; a
        pair holds ``a``, ``b``, ``n``, ``median_difference`` (b − a), ``ci``, ``statistic``,
        ``p``, ``p_holm``, ``rank_biserial`` (positive: b higher).
    """
    values = np.asarray(values, dtype=float)
    used = values[~np.isnan(values).any(axis=1)]
    n, k = used.shape
    out: dict = {"n": int(n), "friedman": None, "pairs": []}
    if k >= 3 and n >= 2:
        if np.all(used == used[:, :1]):  # every participant the same in every condition
            chi2, p = 0.0, 1.0
        else:
            chi2, p = stats.friedmanchisquare(*used.T)
        out["friedman"] = {
            "chi2": float(chi2),
            "df": k - 1,
            "p": float(p),
            "kendall_w": float(chi2 / (n * (k - 1))),
        }
    pairs = []
    for a, b in itertools.combinations(range(k), 2):
        d = used[:, b] - used[:, a]
        if n == 0:
            pairs.append(dict(a=labels[a], b=labels[b], n=0, p=math.nan))
            continue
        if np.all(d == 0.0):
            statistic, p = 0.0, 1.0
        else:
            result = stats.wilcoxon(used[:, b], used[:, a])
            statistic, p = float(result.statistic), float(result.pvalue)
        pair = dict(
            a=labels[a],
            b=labels[b],
            n=int(n),
            median_difference=float(np.median(d)),
            statistic=statistic,
            p=p,
            rank_biserial=rank_biserial(d),
        )
        if intervals:
            pair["ci"] = _median_ci(d, seed)
        pairs.append(pair)
    adjusted = holm([pair["p"] if not math.isnan(pair["p"]) else 1.0 for pair in pairs])
    for pair, p in zip(pairs, adjusted, strict=True):
        pair["p_holm"] = p
    out["pairs"] = pairs
    return out


# ---------------------------------------------------------------------------------------------
# Figures and the report
# ---------------------------------------------------------------------------------------------


def plot_measure(
    values: np.ndarray, labels: Sequence[str], measure: Measure, path: Path, *, seed: int = 0
) -> Path:
    """A box plot per condition with every participant's value as a point (jittered) and each
    participant's values joined by a faint line (the within-subject comparison)."""
    figure = Figure(figsize=(1.6 + 1.3 * len(labels), 3.6))
    ax = figure.add_subplot()
    k = len(labels)
    columns = [values[~np.isnan(values[:, j]), j] for j in range(k)]
    ax.boxplot(columns, positions=range(k), widths=0.5, showfliers=False)
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-0.12, 0.12, size=values.shape)
    x = np.arange(k)[None, :] + jitter
    for i in range(len(values)):
        ax.plot(x[i], values[i], color="0.6", linewidth=0.6, alpha=0.6, zorder=1)
    ax.scatter(x.ravel(), values.ravel(), s=14, color="tab:blue", alpha=0.8, zorder=2)
    ax.set_xticks(range(k), labels)
    ax.set_ylabel(f"{measure.title} ({measure.unit})" if measure.unit else measure.title)
    ax.set_title(measure.title if len(measure.title) < 40 else measure.title[:37] + "…")
    ax.grid(axis="y", alpha=0.3)
    figure.tight_layout()
    return _save(figure, path)


def _csv_text(rows: list[dict], columns: Sequence[str]) -> str:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns, lineterminator="\n", extrasaction="ignore")
    writer.writeheader()
    for row in rows:
        writer.writerow(
            {
                c: ("" if isinstance(row[c], float) and math.isnan(row[c]) else row[c])
                for c in columns
            }
        )
    return text.getvalue()


def _p(p: float) -> str:
    return "n/a" if math.isnan(p) else ("< 0.001" if p < 0.001 else f"{p:.3f}")


def _pe(p: float) -> str:
    """``= 0.012`` or ``< 0.001``: a p-value after "p"."""
    text = _p(p)
    return text if text.startswith("<") else f"= {text}"


def _number(value: float, unit: str) -> str:
    if math.isnan(value):
        return "n/a"
    return f"{value:.3g}"


def write_report(studies_dir: str | Path, out: str | Path | None = None) -> tuple[Path, dict]:
    """Gathers ``studies_dir`` and writes ``report.md``, ``trials.csv``, ``answers.csv``,
    ``statistics.json`` and ``figures/*.png`` to ``out`` (default ``studies_dir/report``).
    Returns the report's path and the statistics."""
    data = gather(studies_dir)
    out = Path(out) if out else Path(studies_dir) / "report"
    (out / "figures").mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "trials.csv", _csv_text(data.trials, TRIAL_COLUMNS))
    atomic_write_text(out / "answers.csv", _csv_text(data.answers, ANSWER_COLUMNS))
    labels = data.conditions
    analysed = [t for t in data.trials if not t["practice"]]
    excluded = [t for t in analysed if t["excluded"]]
    results = {}
    lines = [
        f"# User study: {data.study_name}",
        "",
        f"{len(data.participants)} participants ({len(data.complete)} finished the study),"
        f" {len(analysed)} recorded trials outside practice, {len(excluded)} excluded"
        f" ({len(data.problems)} unreadable trial folders besides). Conditions: "
        + ", ".join(labels)
        + ". Each measure is one value per participant and condition; the tests are"
        " within-subject (Friedman across conditions, Wilcoxon signed-rank pairs with Holm's"
        f" correction, α = {ALPHA}); a participant without a value in a condition is left out of"
        " that measure's tests (n below).",
        "",
    ]
    if excluded or data.problems:
        lines += ["## Excluded trials", "", "| participant | trial | reason |", "|---|---|---|"]
        lines += [
            f"| {t['participant']} | {t['trial']} | {t['exclusion_reason']} |" for t in excluded
        ]
        lines += [f"| | | unreadable: {problem} |" for problem in data.problems]
        lines.append("")
    for measure in data.measures():
        _, values = participant_values(data, measure)
        result = within_subject_tests(values, labels)
        results[measure.key] = result
        figure = plot_measure(values, labels, measure, out / "figures" / f"{measure.key}.png")
        unit = f" ({measure.unit})" if measure.unit else ""
        lines += [f"## {measure.title}{unit}", "", f"![{measure.title}](figures/{figure.name})", ""]
        lines += ["| condition | n | median | IQR | mean |", "|---|---|---|---|---|"]
        for j, label in enumerate(labels):
            column = values[~np.isnan(values[:, j]), j]
            if len(column):
                q1, q3 = np.percentile(column, [25, 75])
                lines.append(
                    f"| {label} | {len(column)} | {_number(np.median(column), '')} |"
                    f" {_number(q1, '')}–{_number(q3, '')} | {_number(column.mean(), '')} |"
                )
            else:
                lines.append(f"| {label} | 0 | n/a | n/a | n/a |")
        lines.append("")
        f = result["friedman"]
        if f is not None:
            lines.append(
                f"Friedman χ²({f['df']}) = {f['chi2']:.2f}, p {_pe(f['p'])}, Kendall's W ="
                f" {f['kendall_w']:.2f} (n = {result['n']} participants with every condition)."
            )
            lines.append("")
        lines += [
            "| pair (b − a) | n | median difference [95 % CI] | W | p | p (Holm) | rank-biserial r |",
            "|---|---|---|---|---|---|---|",
        ]
        for pair in result["pairs"]:
            if pair["n"] == 0:
                lines.append(f"| {pair['b']} − {pair['a']} | 0 | n/a | | | | |")
                continue
            low, high = pair["ci"]
            mark = " *" if pair["p_holm"] < ALPHA else ""
            lines.append(
                f"| {pair['b']} − {pair['a']} | {pair['n']} |"
                f" {pair['median_difference']:.3g} [{low:.3g}, {high:.3g}] |"
                f" {pair['statistic']:.1f} | {_p(pair['p'])} | {_p(pair['p_holm'])}{mark} |"
                f" {pair['rank_biserial']:.2f} |"
            )
        lines.append("")
    lines += [
        "`*`: significant after Holm's correction. Tidy tables: `trials.csv` (one row per trial,"
        " practice included and marked), `answers.csv` (one row per questionnaire answer);"
        " every number above: `statistics.json`.",
        "",
    ]
    atomic_write_text(out / "statistics.json", json.dumps(results, indent=2) + "\n")
    report = atomic_write_text(out / "report.md", "\n".join(lines))
    return report, results
