"""A user study file (``STUDY.yaml``): its typed schema, its checks, and each participant's plan.

A within-subject study compares controllers (the *conditions*) on tasks (scenario files): every
participant does a few practice trials, then each condition's trials, in an order the
counterbalancing picks from the participant's index, with a questionnaire after each condition.
:func:`load_study` reads the file like a scenario (:mod:`maples_drake.assembly.scenario`): an
unknown key or a wrong type names the field, a missing scenario or an unknown controller names
the field, and a design the counterbalancing cannot balance says how many participants it needs
(:class:`~maples_drake.base.errors.InputError`, file and field in one line).

Counterbalancing (:func:`condition_order`). ``latin_square``: a balanced (Williams) Latin square
over the k conditions: every condition is in every position equally often and follows every
other condition equally often, over k rows when k is even and 2k rows when k is odd; participant
number i (1-based, from the id ``P07`` → 7) gets row ``(i − 1) mod rows``. ``balanced_shuffle``:
the same rows, with the conditions relabelled and the rows reordered at random for each block
of ``rows`` participants (seeded by ``counterbalancing.seed`` and the block), so that a study of
whole blocks is as balanced as the square but the order is not predictable from the index.

The page shows a condition only by its blind letter: the first condition a participant meets is
A, the second B, and so on, so the letter says nothing about which controller it is.
"""

from __future__ import annotations

import dataclasses
import hashlib
import random
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from maples_drake.assembly import controller_registry
from maples_drake.assembly.scenario import _check_schema, load_scenario, validate_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError

COUNTERBALANCING = ("latin_square", "balanced_shuffle")
#: The six scales of the raw NASA Task Load Index, each answered on 0–100 (higher = more load,
#: except performance, where 0 = perfect and 100 = failure, as in the original form).
TLX_SCALES = (
    ("mental_demand", "Mental demand: how mentally demanding was the task?"),
    ("physical_demand", "Physical demand: how physically demanding was the task?"),
    ("temporal_demand", "Temporal demand: how hurried or rushed was the pace of the task?"),
    ("performance", "Performance: how successful were you? (0 = perfect, 100 = failure)"),
    ("effort", "Effort: how hard did you have to work to accomplish your level of performance?"),
    (
        "frustration",
        "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?",
    ),
)
#: A participant id: letters, digits, ``-`` and ``_``, ending in the participant's number.
PARTICIPANT_ID = re.compile(r"^[A-Za-z0-9_-]*?(\d+)$")


# ---------------------------------------------------------------------------------------------
# Schema
# ---------------------------------------------------------------------------------------------


@dataclass
class Condition:
    """One condition: the controller the participant works with."""

    controller: str = ""
    """A controller name (policy, mpc, teleop, blend, guarded) or a plug-in ``MODULE:CALLABLE``
    (a ``.py`` file relative to the study file)."""
    label: str = ""
    """The experimenter's name of the condition (the report's); never shown to the participant,
    who sees a blind letter."""
    overrides: dict[str, object] = field(default_factory=dict)
    """Scenario fields that differ in this condition, as a nested mapping in the scenario's own
    schema (e.g. ``{blend: {max_confidence: 0.5}}``); checked like a scenario file."""


@dataclass
class Task:
    """A task: a scenario and the goals its trials ask for."""

    name: str = ""
    """A short name (letters, digits, ``_``), used in the trial folders' names."""
    scenario: str = ""
    """The scenario file (relative to the study file): robot, goals, weights, ``live_input``."""
    targets: list[int] = field(default_factory=list)
    """The goal (block) index each trial asks for, in turn; empty = every goal in order."""


@dataclass
class Practice:
    """Practice trials before the first condition (recorded, never analysed)."""

    trials: int = 2
    """How many practice trials (0 = none)."""
    controller: str = "teleop"
    """The practice controller (a name or ``MODULE:CALLABLE``): direct teleop by default, so
    practice teaches the input device, not one of the compared assistances."""


@dataclass
class Counterbalancing:
    """How each participant's order of conditions is chosen (module docstring)."""

    method: str = "latin_square"
    """``latin_square`` (a balanced Williams square, the row from the participant's index) or
    ``balanced_shuffle`` (the same, relabelled and reordered per block with ``seed``)."""
    participants: int = 0
    """The planned number of participants; checked to be a whole number of the design's rows
    (0 = not checked)."""
    seed: int = 0
    """Seed of ``balanced_shuffle`` (and of the target order when ``shuffle_targets``)."""
    shuffle_targets: bool = False
    """Shuffle the order of each condition's trials (seeded per participant and condition)."""


@dataclass
class Likert:
    """Likert items of the study's own text, asked after each condition."""

    items: list[str] = field(default_factory=list)
    """The statements, e.g. "I felt in control of the robot"."""
    points: int = 7
    """Points of the scale (answers 1..points)."""
    anchors: list[str] = field(default_factory=lambda: ["strongly disagree", "strongly agree"])
    """[low, high] labels of the scale's ends."""


@dataclass
class Questionnaires:
    """What the participant answers after each condition."""

    tlx: bool = True
    """The raw NASA-TLX: six scales, 0–100 in steps of 5 (:data:`TLX_SCALES`)."""
    likert: Likert = field(default_factory=Likert)


@dataclass
class Instructions:
    """The text shown before each part (plain text; ``{condition}`` is the blind letter)."""

    welcome: str = (
        "Welcome, and thank you for taking part. You will move a robot arm to the highlighted"
        " block with the keys W/S, A/D and E/Q (or a gamepad). The robot may help you."
    )
    """Before everything."""
    practice: str = "First a few practice trials, to learn the controls."
    """Before the practice trials."""
    condition: str = (
        "Condition {condition}: the robot behaves differently now. Move it to the highlighted"
        " block as quickly and accurately as you can."
    )
    """Before each condition's trials."""
    trial: str = "Move the robot to the highlighted block. Press {give_up} to give up a trial."
    """Shown during each trial (``{give_up}``: the give-up key)."""
    questionnaire: str = "Please answer a few questions about condition {condition}."
    """Before each questionnaire."""
    rest: str = "Take a short break. Continue when you are ready."
    """Between conditions."""
    end: str = "That's all. Thank you!"
    """At the end."""


@dataclass
class Trials:
    """How a trial runs."""

    time_limit_s: float = 60.0
    """A trial ends unsuccessfully after this much simulated time (s)."""
    give_up_key: str = "KeyG"
    """The key (a ``KeyboardEvent.code``) that gives a trial up."""
    realtime_rate: float = 1.0
    """Simulator pace, × wall-clock time."""
    break_s: float = 0.0
    """Shortest break between conditions (s); the page counts it down."""
    hold_s: float = 0.0
    """A trial succeeds once the tool has stayed within the scenario's ``success_radius`` of
    the target for this long (s; 0 = on entry)."""


@dataclass
class Study:
    """A within-subject user study comparing controllers."""

    name: str = "study"
    """A label for the report."""
    conditions: list[Condition] = field(default_factory=list)
    """The compared conditions (at least two)."""
    tasks: list[Task] = field(default_factory=list)
    """The tasks (at least one); a condition's trials go through every task's targets in turn."""
    trials_per_condition: int = 4
    """Trials of each condition (not counting practice)."""
    practice: Practice = field(default_factory=Practice)
    counterbalancing: Counterbalancing = field(default_factory=Counterbalancing)
    questionnaires: Questionnaires = field(default_factory=Questionnaires)
    instructions: Instructions = field(default_factory=Instructions)
    trial: Trials = field(default_factory=Trials)


# ---------------------------------------------------------------------------------------------
# Loading and checks
# ---------------------------------------------------------------------------------------------


@dataclass
class LoadedStudy:
    """A checked study file: the schema, its path and text (hashed for the manifest), and each
    task's scenario per condition (overrides applied), loaded and checked."""

    study: Study
    path: Path
    text: str
    scenarios: dict[tuple[int, int], Scenario]
    """(task index, condition index) → the scenario that condition's trials of the task run;
    condition index -1: the practice trials."""

    @property
    def sha256(self) -> str:
        """The study file's SHA-256 (hex): a participant folder's manifest keeps it."""
        return hashlib.sha256(self.text.encode()).hexdigest()


def _build(schema: type, data: dict) -> object:
    """The dataclass ``schema`` filled from checked YAML data (nested sections built too)."""
    hints = typing.get_type_hints(schema)
    values = {}
    for key, value in data.items():
        hint = hints[key]
        if dataclasses.is_dataclass(hint):
            value = _build(hint, value)
        elif typing.get_origin(hint) is list and dataclasses.is_dataclass(typing.get_args(hint)[0]):
            value = [_build(typing.get_args(hint)[0], item) for item in value]
        elif hint is float and isinstance(value, int):
            value = float(value)
        values[key] = value
    return schema(**values)


def rows_needed(num_conditions: int) -> int:
    """Rows of the balanced Latin square over ``num_conditions``: k when k is even, 2k when odd
    (an odd square cannot balance which condition follows which in k rows)."""
    return num_conditions if num_conditions % 2 == 0 else 2 * num_conditions


def williams_square(num_conditions: int) -> list[list[int]]:
    """The balanced (Williams) Latin square: :func:`rows_needed` rows of condition indices.

    Row r is ``(first + r) mod k`` with first = 0, 1, k−1, 2, k−2, ...; for odd k the mirrored
    rows follow. Every condition is in every position equally often, and every ordered pair of
    different conditions is adjacent equally often.
    """
    k = num_conditions
    first, low, high = [0], 1, k - 1
    while len(first) < k:
        first.append(low)
        low += 1
        if len(first) < k:
            first.append(high)
            high -= 1
    rows = [[(c + r) % k for c in first] for r in range(k)]
    if k % 2:
        rows += [row[::-1] for row in rows]
    return rows


def participant_number(participant: str) -> int:
    """The participant's number, the trailing digits of the id (``P07`` → 7); ≥ 1."""
    match = PARTICIPANT_ID.match(participant)
    if match is None or int(match.group(1)) < 1:
        raise InputError(
            f"{participant!r}: a participant id is letters, digits, '-' or '_' ending in the"
            " participant's number ≥ 1 (e.g. P07)",
            source="arguments",
            field="--participant",
        )
    return int(match.group(1))


def condition_order(study: Study, participant: str) -> list[int]:
    """The order (condition indices) in which ``participant`` meets the conditions."""
    number = participant_number(participant)
    k = len(study.conditions)
    rows = williams_square(k)
    index = (number - 1) % len(rows)
    if study.counterbalancing.method == "latin_square":
        return rows[index]
    block = (number - 1) // len(rows)
    rng = random.Random(f"{study.counterbalancing.seed}/{block}")
    relabel = list(range(k))
    rng.shuffle(relabel)
    order = list(range(len(rows)))
    rng.shuffle(order)
    return [relabel[c] for c in rows[order[index]]]


def load_study(path: str | Path) -> LoadedStudy:
    """Reads and checks a study file; raises :class:`InputError` naming the file and field."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise InputError(f"cannot read study file: {error.strerror}", source=path) from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise InputError(f"malformed YAML: {error}".splitlines()[0], source=path) from None
    if not isinstance(data, dict):
        raise InputError("a study file must be a mapping of fields", source=path)
    _check_schema(data, Study, "", path)
    study = typing.cast(Study, _build(Study, data))
    scenarios = check_study(study, path)
    return LoadedStudy(study, path, text, scenarios)


def _merge(base: dict, overrides: dict) -> dict:
    """``base`` with ``overrides`` merged in, nested mappings key by key."""
    merged = dict(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(merged.get(key), dict):
            merged[key] = _merge(merged[key], value)
        else:
            merged[key] = value
    return merged


def _with_overrides(
    scenario: Scenario, controller: str, overrides: dict, source: Path, prefix: str
) -> Scenario:
    """A copy of ``scenario`` running ``controller`` with ``overrides`` applied and checked."""
    from pydrake.common.yaml import yaml_load_typed

    _check_schema(overrides, Scenario, f"{prefix}.overrides.", source)
    data = _merge(dataclasses.asdict(scenario), overrides)
    policy = overrides.get("policy", {})
    if isinstance(policy, dict) and policy.get("path") and not Path(policy["path"]).is_absolute():
        data["policy"]["path"] = str((source.parent / policy["path"]).resolve())
    data["controller"] = controller
    try:
        merged = yaml_load_typed(schema=Scenario, data=yaml.safe_dump(data))
    except (RuntimeError, ValueError, TypeError) as error:
        raise InputError(
            str(error).splitlines()[0], source=source, field=f"{prefix}.overrides"
        ) from None
    try:
        validate_scenario(merged, source=source)
    except InputError as error:
        inner = f"{prefix}.overrides.{error.field}" if error.field else f"{prefix}.overrides"
        message = str(error).split(": ", 2)[-1] if error.field else str(error)
        raise InputError(message, source=source, field=inner) from None
    return merged


def _checked_controller(spec: str, source: Path, name: str) -> str:
    if not spec:
        raise InputError(
            "a controller name or MODULE:CALLABLE is needed", source=source, field=name
        )
    try:
        if controller_registry.is_plugin(spec):
            spec = controller_registry.relative_to(spec, source.parent)
        return controller_registry.check_spec(spec)
    except InputError as error:
        raise InputError(str(error), source=source, field=name) from None


def check_study(study: Study, source: Path) -> dict[tuple[int, int], Scenario]:
    """Checks what the schema cannot (counts, names, the counterbalancing, every scenario and
    controller); returns the scenarios of :attr:`LoadedStudy.scenarios`."""

    def fail(name: str, message: str) -> typing.NoReturn:
        raise InputError(message, source=source, field=name)

    k = len(study.conditions)
    if k < 2:
        fail("conditions", f"a within-subject study compares at least 2 conditions, got {k}")
    for i, condition in enumerate(study.conditions):
        condition.controller = _checked_controller(
            condition.controller, source, f"conditions[{i}].controller"
        )
        condition.label = condition.label or condition.controller
    labels = [c.label for c in study.conditions]
    for i, label in enumerate(labels):
        if labels.index(label) != i:
            fail(
                f"conditions[{i}].label",
                f"{label!r} names two conditions: the counterbalancing would treat them as two,"
                " the report as one; give each a distinct label",
            )
    study.practice.controller = _checked_controller(
        study.practice.controller, source, "practice.controller"
    )
    if study.practice.trials < 0:
        fail("practice.trials", f"must be ≥ 0, got {study.practice.trials}")
    if study.trials_per_condition < 1:
        fail("trials_per_condition", f"must be ≥ 1, got {study.trials_per_condition}")
    c = study.counterbalancing
    if c.method not in COUNTERBALANCING:
        fail("counterbalancing.method", f"use one of {', '.join(COUNTERBALANCING)}")
    rows = rows_needed(k)
    if c.participants < 0:
        fail("counterbalancing.participants", f"must be ≥ 0, got {c.participants}")
    if c.participants and c.participants % rows:
        why = (
            f"with an odd number of conditions ({k}) a balanced Latin square needs 2 × {k} ="
            f" {rows} orders (each order and its mirror) to balance which condition follows which"
            if k % 2
            else f"a balanced Latin square over {k} conditions has {k} orders"
        )
        fail(
            "counterbalancing.participants",
            f"{c.participants} participants cannot balance the conditions: {why}; use a multiple"
            f" of {rows} ({', '.join(str(rows * m) for m in (1, 2, 3))}, ...)",
        )
    if not study.tasks:
        fail("tasks", "at least one task (a scenario) is needed")
    scenarios: dict[tuple[int, int], Scenario] = {}
    names = [t.name for t in study.tasks]
    for j, task in enumerate(study.tasks):
        if not re.fullmatch(r"[A-Za-z0-9_]+", task.name):
            fail(f"tasks[{j}].name", f"use letters, digits and '_' only, got {task.name!r}")
        if names.count(task.name) > 1:
            fail(f"tasks[{j}].name", f"{task.name!r} names two tasks")
        if not task.scenario:
            fail(f"tasks[{j}].scenario", "a scenario file is needed")
        scenario_path = Path(task.scenario)
        if not scenario_path.is_absolute():
            scenario_path = (source.parent / scenario_path).resolve()
        if not scenario_path.is_file():
            fail(f"tasks[{j}].scenario", f"no such scenario file: {scenario_path}")
        task.scenario = str(scenario_path)
        try:
            base = load_scenario(scenario_path)
        except InputError as error:
            fail(f"tasks[{j}].scenario", str(error))
        from maples_drake.assembly.arguments import goal_positions

        num_goals = len(goal_positions(base))
        if not task.targets:
            task.targets = list(range(num_goals))
        for i, target in enumerate(task.targets):
            if not 0 <= target < num_goals:
                fail(
                    f"tasks[{j}].targets[{i}]",
                    f"goal {target} is not a goal of {scenario_path.name} (0..{num_goals - 1})",
                )
        scenarios[(j, -1)] = _with_overrides(
            base, study.practice.controller, {}, source, "practice"
        )
        for i, condition in enumerate(study.conditions):
            scenarios[(j, i)] = _with_overrides(
                base, condition.controller, condition.overrides, source, f"conditions[{i}]"
            )
    q = study.questionnaires
    if q.likert.points < 2:
        fail("questionnaires.likert.points", f"must be ≥ 2, got {q.likert.points}")
    if len(q.likert.anchors) != 2:
        fail("questionnaires.likert.anchors", "expected [low, high]")
    for i, item in enumerate(q.likert.items):
        if not item.strip():
            fail(f"questionnaires.likert.items[{i}]", "an empty statement")
    t = study.trial
    if not t.time_limit_s > 0.0:
        fail("trial.time_limit_s", f"must be positive, got {t.time_limit_s}")
    if not t.realtime_rate > 0.0:
        fail("trial.realtime_rate", f"must be positive, got {t.realtime_rate}")
    for name in ("break_s", "hold_s"):
        if not getattr(t, name) >= 0.0:
            fail(f"trial.{name}", f"must be ≥ 0, got {getattr(t, name)}")
    if not re.fullmatch(r"(Key[A-Z]|Digit[0-9]|Escape|Space|Backspace|Enter)", t.give_up_key):
        fail("trial.give_up_key", f"a KeyboardEvent.code such as KeyG, got {t.give_up_key!r}")
    if t.give_up_key in {"KeyW", "KeyS", "KeyA", "KeyD", "KeyE", "KeyQ", "KeyZ", "KeyC"}:
        fail("trial.give_up_key", f"{t.give_up_key} moves the robot; pick another key")
    return scenarios


# ---------------------------------------------------------------------------------------------
# A participant's plan
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PlannedTrial:
    """One trial of a participant's plan."""

    number: int
    """1-based, over the whole session (practice first)."""
    practice: bool
    block: int
    """0-based position of the condition in the participant's order (-1: practice)."""
    condition: int
    """Index into ``study.conditions`` (-1: practice)."""
    letter: str
    """The blind letter shown on the page (A, B, ...; "practice")."""
    task: int
    target: int
    """The goal index the trial asks for."""
    repetition: int
    """1-based trial number within its condition (or within practice)."""

    @property
    def folder(self) -> str:
        """The trial folder's name, e.g. ``03_B_2`` (practice: ``01_practice_1``)."""
        part = "practice" if self.practice else self.letter
        return f"{self.number:02d}_{part}_{self.repetition}"


def letter(block: int) -> str:
    """The blind letter of the ``block``-th condition a participant meets (0 → A)."""
    return chr(ord("A") + block)


def plan_trials(study: Study, participant: str) -> list[PlannedTrial]:
    """Every trial of ``participant``'s session, in order: the practice, then each condition of
    :func:`condition_order`, each going through the tasks' targets in turn."""
    pairs = [(j, target) for j, task in enumerate(study.tasks) for target in task.targets]
    trials, number = [], 1
    for r in range(study.practice.trials):
        j, target = pairs[r % len(pairs)]
        trials.append(PlannedTrial(number, True, -1, -1, "practice", j, target, r + 1))
        number += 1
    for block, condition in enumerate(condition_order(study, participant)):
        chosen = [pairs[r % len(pairs)] for r in range(study.trials_per_condition)]
        if study.counterbalancing.shuffle_targets:
            rng = random.Random(f"{study.counterbalancing.seed}/{participant}/{condition}")
            rng.shuffle(chosen)
        for r, (j, target) in enumerate(chosen):
            trials.append(
                PlannedTrial(number, False, block, condition, letter(block), j, target, r + 1)
            )
            number += 1
    return trials
