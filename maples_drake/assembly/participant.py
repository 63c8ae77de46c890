"""A participant's folder of a user study: the manifest, one folder per finished trial, the answers.

::

    STUDIES_DIR/P07/
        manifest.json        the study file's name and SHA-256, the package version and git
                             revision, the participant's condition order (blind letters), the
                             start and end times, one entry per session (a resume is a session)
        study.yaml           a copy of the study file the data were taken with
        trials/03_B_2/       one folder per finished trial: trial.json (the outcome: success,
                             time, path lengths, ...), metrics.json, trajectory.csv, replay.html
        questionnaires.csv   one row per answer (participant, block, letter, condition,
                             instrument, item, response, answered_at)

The participant id is the only identity stored. Everything is written atomically: a trial's
files go to a hidden ``trials/.partial-…`` folder, renamed to the trial's name once complete (one
``rename``: the trial is there whole or not at all), the manifest and ``questionnaires.csv`` are
rewritten by :func:`~maples_drake.base.files.atomic_write_text`. A crash, a killed server or a
closed browser loses at most the trial in progress; :func:`open_participant` with ``resume``
continues at the first unfinished trial or questionnaire (:func:`next_step`) and drops what a
crash left half-written. Starting a participant that has data without ``resume`` is refused, and
so is resuming with another study file (its SHA-256 differs): nothing is ever overwritten.
"""

from __future__ import annotations

import csv
import io
import json
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from maples_drake import __version__
from maples_drake.assembly.study import (
    LoadedStudy,
    PlannedTrial,
    condition_order,
    letter,
    plan_trials,
)
from maples_drake.base.errors import InputError
from maples_drake.base.files import atomic_write_text

MANIFEST = "manifest.json"
STUDY_COPY = "study.yaml"
TRIALS = "trials"
TRIAL_JSON = "trial.json"
QUESTIONNAIRES_CSV = "questionnaires.csv"
QUESTIONNAIRE_COLUMNS = (
    "participant",
    "block",
    "letter",
    "condition",
    "instrument",
    "item",
    "response",
    "answered_at",
)
FORMAT = "maples-drake study participant 1"


def now() -> str:
    """The current UTC time, ISO 8601 to the second."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def git_revision() -> str | None:
    """The package's git revision (with ``-dirty`` for uncommitted changes), or None outside a
    git checkout."""
    root = Path(__file__).resolve().parents[2]
    try:
        revision = subprocess.run(
            ["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=40"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return revision or None


@dataclass
class Step:
    """The next thing a participant does: a trial, or a block's questionnaire (``trial`` None),
    or nothing (``done``)."""

    trial: PlannedTrial | None = None
    questionnaire_block: int | None = None
    done: bool = False


class Participant:
    """A participant's folder, opened by :func:`open_participant`."""

    def __init__(self, folder: Path, loaded: LoadedStudy, participant: str, manifest: dict):
        self.folder = folder
        self.loaded = loaded
        self.participant = participant
        self.manifest = manifest
        self.plan = plan_trials(loaded.study, participant)

    # -- the plan and what is done --------------------------------------------------------

    def finished_trials(self) -> set[str]:
        """Folder names of the finished trials."""
        trials = self.folder / TRIALS
        if not trials.is_dir():
            return set()
        return {p.name for p in trials.iterdir() if (p / TRIAL_JSON).is_file()}

    def answered_blocks(self) -> set[int]:
        """Blocks (0-based condition positions) whose questionnaire has been answered."""
        return {int(row["block"]) for row in self.questionnaire_rows()}

    def questionnaire_rows(self) -> list[dict[str, str]]:
        path = self.folder / QUESTIONNAIRES_CSV
        if not path.exists():
            return []
        with open(path, encoding="utf-8", newline="") as file:
            return list(csv.DictReader(file))

    def has_questionnaire(self) -> bool:
        q = self.loaded.study.questionnaires
        return q.tlx or bool(q.likert.items)

    def steps(self) -> list[Step]:
        """Every step of the session in order: the trials, and after each condition's last
        trial its questionnaire (when the study has one)."""
        steps = []
        for i, trial in enumerate(self.plan):
            steps.append(Step(trial=trial))
            last = i + 1 == len(self.plan) or self.plan[i + 1].block != trial.block
            if last and not trial.practice and self.has_questionnaire():
                steps.append(Step(questionnaire_block=trial.block))
        return steps

    def next_step(self) -> Step:
        """The first unfinished step (:class:`Step` with ``done`` when all are finished)."""
        finished, answered = self.finished_trials(), self.answered_blocks()
        for step in self.steps():
            if step.trial is not None and step.trial.folder not in finished:
                return step
            if step.questionnaire_block is not None and step.questionnaire_block not in answered:
                return step
        return Step(done=True)

    def condition_of_block(self, block: int) -> tuple[str, str]:
        """(label, controller) of the ``block``-th condition this participant meets."""
        c = self.loaded.study.conditions[
            condition_order(self.loaded.study, self.participant)[block]
        ]
        return c.label, c.controller

    # -- writing ----------------------------------------------------------------------------

    def write_trial(
        self, trial: PlannedTrial, record: dict, write_files: Callable[[Path], object]
    ) -> Path:
        """Writes a finished trial: ``write_files(folder)`` fills a hidden partial folder, then
        ``trial.json`` (``record``) is written and the folder renamed to the trial's name."""
        trials = self.folder / TRIALS
        trials.mkdir(exist_ok=True)
        final = trials / trial.folder
        if final.exists():
            raise InputError("already recorded; nothing overwritten", source=final)
        partial = Path(tempfile.mkdtemp(dir=trials, prefix=f".partial-{trial.folder}-"))
        try:
            write_files(partial)
            atomic_write_text(partial / TRIAL_JSON, json.dumps(record, indent=2) + "\n")
            os.chmod(partial, 0o755)
            os.rename(partial, final)
        except BaseException:
            shutil.rmtree(partial, ignore_errors=True)
            raise
        _fsync_directory(trials)
        return final

    def write_answers(self, block: int, answers: list[tuple[str, str, float]]) -> None:
        """Appends a block's questionnaire answers, ``(instrument, item, response)`` each, to
        ``questionnaires.csv`` (the whole file rewritten atomically)."""
        label, _ = self.condition_of_block(block)
        rows = self.questionnaire_rows()
        if any(int(row["block"]) == block for row in rows):
            raise InputError(f"block {block} answered already", source=self.folder)
        stamp = now()
        rows += [
            dict(
                participant=self.participant,
                block=str(block),
                letter=letter(block),
                condition=label,
                instrument=instrument,
                item=item,
                response=f"{response:g}",
                answered_at=stamp,
            )
            for instrument, item, response in answers
        ]
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=QUESTIONNAIRE_COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(self.folder / QUESTIONNAIRES_CSV, text.getvalue())

    def end_session(self) -> None:
        """Records the session's end (and the study's, when every step is finished)."""
        self.manifest["sessions"][-1]["ended_at"] = now()
        if self.next_step().done and self.manifest.get("ended_at") is None:
            self.manifest["ended_at"] = self.manifest["sessions"][-1]["ended_at"]
        self._write_manifest()

    def _write_manifest(self) -> None:
        atomic_write_text(self.folder / MANIFEST, json.dumps(self.manifest, indent=2) + "\n")


def _fsync_directory(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_manifest(folder: Path) -> dict:
    """A participant folder's manifest; :class:`InputError` naming the file if unreadable."""
    path = folder / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except OSError as error:
        raise InputError(f"cannot read ({error.strerror})", source=path) from None
    except json.JSONDecodeError as error:
        raise InputError(f"not JSON ({error.msg}, line {error.lineno})", source=path) from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise InputError(f"not a participant manifest (format {FORMAT!r})", source=path)
    return manifest


def open_participant(
    studies_dir: str | Path, loaded: LoadedStudy, participant: str, *, resume: bool
) -> Participant:
    """Opens (``resume``) or creates ``studies_dir/participant`` for a session.

    Raises:
        InputError: the participant has data and ``resume`` is not set; ``resume`` is set but
            there is nothing to resume; the folder's manifest is from another study file.
    """
    folder = Path(studies_dir) / participant
    order = condition_order(loaded.study, participant)  # checks the id too
    if (folder / MANIFEST).exists():
        manifest = read_manifest(folder)
        if not resume:
            raise InputError(
                f"participant {participant} already has data (started"
                f" {manifest.get('started_at')}); continue with --resume, nothing is overwritten",
                source=folder,
            )
        if manifest.get("study_sha256") != loaded.sha256:
            raise InputError(
                f"the manifest is from another study file ({manifest.get('study_file')}, SHA-256"
                f" {str(manifest.get('study_sha256'))[:12]}…) than {loaded.path.name}"
                f" ({loaded.sha256[:12]}…); refused",
                source=folder / MANIFEST,
                field="study_sha256",
            )
        trials = folder / TRIALS
        for leftover in trials.glob(".partial-*") if trials.is_dir() else ():
            shutil.rmtree(leftover, ignore_errors=True)  # the trial a crash interrupted
        manifest["sessions"].append({"started_at": now(), "ended_at": None})
        p = Participant(folder, loaded, participant, manifest)
        p._write_manifest()
        return p
    if resume:
        raise InputError(f"participant {participant} has no data to resume", source=folder)
    if folder.exists() and any(folder.iterdir()):
        raise InputError("exists and is not a participant folder; refused", source=folder)
    folder.mkdir(parents=True, exist_ok=True)
    study = loaded.study
    manifest = {
        "format": FORMAT,
        "participant": participant,
        "study_name": study.name,
        "study_file": loaded.path.name,
        "study_sha256": loaded.sha256,
        "package_version": __version__,
        "git_revision": git_revision(),
        "condition_order": [
            {
                "block": block,
                "letter": letter(block),
                "label": study.conditions[c].label,
                "controller": study.conditions[c].controller,
            }
            for block, c in enumerate(order)
        ],
        "counterbalancing": study.counterbalancing.method,
        "started_at": now(),
        "ended_at": None,
        "sessions": [{"started_at": now(), "ended_at": None}],
    }
    atomic_write_text(folder / STUDY_COPY, loaded.text)
    p = Participant(folder, loaded, participant, manifest)
    p._write_manifest()
    return p
