"""Generated user-study data: participant folders as the study runner writes them, from a model.

For trying ``study-report`` before any participant came, for its tests (a planted condition
effect must be found; with no effect, false positives at the nominal rate) and for the figures
of ``docs/study.md``. The model, per participant i, condition c and trial r:

- time to goal ``T = 6 s · f_c · exp(a_i + e_r)``, ``a_i ~ N(0, 0.3²)`` the participant's own
  pace, ``e_r ~ N(0, 0.25²)``; a trial whose T passes the time limit ends unsuccessfully there;
  otherwise it succeeds with probability 0.9 (a give-up) — ``f_c`` is the condition's planted
  *effect* (1 = none);
- tool path length ``0.3 m · (1 + 0.1 (f_c − 1)) · exp(N(0, 0.1²))``, input effort
  ``0.35 m · f_c · exp(N(0, 0.2²))``;
- raw TLX scales ``clip(45 + 15 b_i + 40 (f_c − 1) + N(0, 10²), 0, 100)`` rounded to 5, with
  ``b_i ~ N(0, 1)``; Likert answers ``round(mid − 2 (f_c − 1) · points / 7 + N(0, 1))`` on the scale.

Every folder is written through :mod:`maples_drake.assembly.participant` (the runner's own
writer), with ``trial.json`` and ``metrics.json`` but no trajectory or replay.
``python -m maples_drake.evaluation.study_synthetic STUDY.yaml OUT --participants 12 --effect
LABEL=0.7`` writes a data set.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from maples_drake.assembly.participant import open_participant
from maples_drake.assembly.study import TLX_SCALES, LoadedStudy, load_study
from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text


def synthetic_participant(
    loaded: LoadedStudy, participant: str, effects: Mapping[str, float], rng: np.random.Generator
) -> tuple[list[tuple], list[tuple[int, list[tuple[str, str, float]]]]]:
    """One participant's trials ``(planned trial, record)`` and answers ``(block, answers)``."""
    from maples_drake.assembly.study import condition_order, plan_trials

    study = loaded.study
    pace, load = rng.normal(0.0, 0.3), rng.normal(0.0, 1.0)
    order = condition_order(study, participant)
    trials = []
    for planned in plan_trials(study, participant):
        condition = study.conditions[planned.condition] if not planned.practice else None
        f = effects.get(condition.label, 1.0) if condition else 1.3
        time = 6.0 * f * np.exp(pace + rng.normal(0.0, 0.25))
        limit = study.trial.time_limit_s
        gave_up = rng.random() > 0.9
        if time >= limit:
            outcome, success, duration = "time_limit", False, limit
        elif gave_up:
            outcome, success, duration = "gave_up", False, time * rng.uniform(0.3, 0.9)
        else:
            outcome, success, duration = "success", True, time
        trials.append(
            (
                planned,
                dict(
                    participant=participant,
                    number=planned.number,
                    practice=planned.practice,
                    block=planned.block,
                    letter=planned.letter,
                    condition=condition.label if condition else "practice",
                    controller=condition.controller if condition else study.practice.controller,
                    task=study.tasks[planned.task].name,
                    target=planned.target,
                    outcome=outcome,
                    success=success,
                    time_s=float(duration),
                    time_to_goal_s=float(duration) if success else None,
                    tool_path_length_m=float(
                        0.3 * (1 + 0.1 * (f - 1)) * np.exp(rng.normal(0, 0.1))
                    ),
                    input_effort_m=float(0.35 * f * np.exp(rng.normal(0, 0.2))),
                    generated=True,
                ),
            )
        )
    answers = []
    q = study.questionnaires
    for block, c in enumerate(order):
        f = effects.get(study.conditions[c].label, 1.0)
        items: list[tuple[str, str, float]] = []
        if q.tlx:
            for scale, _ in TLX_SCALES:
                value = 45 + 15 * load + 40 * (f - 1) + rng.normal(0, 10)
                items.append(("tlx", scale, float(np.clip(5 * round(value / 5), 0, 100))))
        points = q.likert.points
        for item in q.likert.items:
            value = (points + 1) / 2 - 2 * (f - 1) * points / 7 + rng.normal(0, 1)
            items.append(("likert", item, float(np.clip(round(value), 1, points))))
        answers.append((block, items))
    return trials, answers


def write_synthetic_study(
    loaded: LoadedStudy,
    out: str | Path,
    *,
    participants: int,
    effects: Mapping[str, float] | None = None,
    seed: int = 0,
) -> list[Path]:
    """Writes ``participants`` generated participant folders (P01, P02, ...) under ``out``."""
    effects = dict(effects or {})
    labels = [c.label for c in loaded.study.conditions]
    for label in effects:
        if label not in labels:
            raise InputError(f"no condition {label!r} (conditions: {labels})", field="--effect")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    folders = []
    for i in range(1, participants + 1):
        name = f"P{i:02d}"
        p = open_participant(out, loaded, name, resume=False)
        trials, answers = synthetic_participant(loaded, name, effects, rng)
        for planned, record in trials:
            metrics = {"success": record["success"], "time_to_goal_s": record["time_to_goal_s"]}
            p.write_trial(
                planned,
                record,
                lambda folder, m=metrics: atomic_write_text(
                    folder / "metrics.json", json.dumps(m, indent=2) + "\n"
                ),
            )
        for block, items in answers:
            p.write_answers(block, items)
        p.end_session()
        folders.append(p.folder)
    return folders


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("study", help="STUDY.yaml")
    parser.add_argument("out", help="studies folder to write")
    parser.add_argument("--participants", type=int, default=12)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--effect",
        action="append",
        default=[],
        metavar="LABEL=FACTOR",
        help="a condition's planted factor on time and effort (repeatable; default 1 = none)",
    )
    args = parser.parse_args(argv)
    try:
        effects = {}
        for text in args.effect:
            label, _, factor = text.partition("=")
            effects[label] = float(factor)
        write_synthetic_study(
            load_study(args.study),
            args.out,
            participants=args.participants,
            effects=effects,
            seed=args.seed,
        )
    except (InputError, ValueError) as error:
        print(f"study_synthetic: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
