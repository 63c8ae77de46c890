"""Scenario YAML (docs/architecture.md, 'The diagram'): the shipped files load; bad ones fail naming the field.

Every bad scenario and bad operator CSV is checked twice: through :func:`load_scenario` /
:func:`read_operator_csv` (an :class:`InputError` naming the file and the field) and through
``maples-drake simulate``, its ``main`` run in-process (exit code 2, one line on stderr naming the
field, nothing written; tests/apps/test_bad_inputs.py checks the exit code of real processes).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import os
import subprocess
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest
import yaml

from maples_drake.apps.cli import main
from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.model.operators import read_operator_csv

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
PACKED = REPO / "diagrams" / "packed_goals.yaml"

#: The UR5's published maximum reach from the shoulder axis (Universal Robots: 850 mm).
UR5_PUBLISHED_REACH_M = 0.85


# ---------------------------------------------------------------------------------------------
# The shipped scenarios
# ---------------------------------------------------------------------------------------------


def test_pick_four_blocks_loads_and_is_the_default_scenario():
    scenario = load_scenario(PICK)
    assert scenario.name == "pick_four_blocks"
    assert scenario.controller == "mpc"
    goals = arguments.goal_positions(scenario)
    assert goals.shape == (4, 3)
    assert np.all(goals[:, 2] >= 0.0)  # on the table
    reach = np.linalg.norm(goals - [0.0, 0.0, 0.089159], axis=1)
    assert np.all(reach < UR5_PUBLISHED_REACH_M)
    # docs/architecture.md: omitted fields take the defaults of scenario.py: the file spells them out,
    # so it must equal the dataclass defaults (bench times this scenario as Scenario()).
    assert dataclasses.replace(scenario, name="scenario") == Scenario()


def test_packed_goals_loads_three_goals_five_centimetres_apart():
    scenario = load_scenario(PACKED)
    assert scenario.name == "packed_goals"
    goals = arguments.goal_positions(scenario)
    assert goals.shape == (3, 3)
    np.testing.assert_allclose(np.linalg.norm(np.diff(goals, axis=0), axis=1), 0.05, atol=1e-12)
    assert scenario.operator.synthetic.goal == 2


def test_a_minimal_scenario_takes_the_defaults(tmp_path):
    path = tmp_path / "minimal.yaml"
    path.write_text("name: minimal\n")
    assert load_scenario(path) == Scenario(name="minimal")


def test_robot_settings_load_typed(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("robot:\n  plant_time_step: 0.01\n  stiffness: [1, 2, 3, 4, 5, 6]\n")
    robot = load_scenario(path).robot
    assert robot.plant_time_step == 0.01
    assert robot.stiffness == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    assert robot.damping == Scenario().robot.damping


def test_relative_operator_csv_is_relative_to_the_scenario_file(tmp_path):
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "s.yaml"
    path.write_text("operator:\n  csv: ../reach.csv\n")
    assert load_scenario(path).operator.csv == str(tmp_path / "reach.csv")


# ---------------------------------------------------------------------------------------------
# Bad scenarios
# ---------------------------------------------------------------------------------------------


def _shipped() -> dict:
    return yaml.safe_load(PICK.read_text())


def _edit(change):
    def make() -> str:
        data = copy.deepcopy(_shipped())
        change(data)
        return yaml.safe_dump(data, sort_keys=False)

    return make


def _set(path: str, value):
    """A change setting the dotted ``path`` of the shipped scenario to ``value``."""

    def change(data: dict) -> None:
        *parents, last = path.split(".")
        node = data
        for key in parents:
            node = node.setdefault(key, {})
        node[last] = value

    return _edit(change)


#: name -> (YAML text maker, what the one-line error must contain)
BAD_SCENARIOS = {
    "unknown top-level key": (_set("colour", "red"), "field 'colour'"),
    "unknown nested key": (_set("weights.Qx", [1.0, 1.0, 1.0]), "field 'weights.Qx'"),
    "unknown deeply nested key": (
        _set("operator.synthetic.speed", 0.3),
        "field 'operator.synthetic.speed'",
    ),
    "missing goal position": (_set("goals", [{"rpy_deg": [0, 0, 0]}]), "field 'goals[0].position'"),
    "goal position of length 2": (
        _set("goals", [{"position": [0.5, 0.0]}]),
        "field 'goals[0].position'",
    ),
    "string for a number": (_set("weights.alpha", "sixty"), "field 'weights.alpha'"),
    "string in a list of numbers": (_set("weights.Q", [100, "x", 100]), "field 'weights.Q[1]'"),
    "float for the horizon": (_set("mpc.horizon", 20.5), "field 'mpc.horizon'"),
    "string for a robot setting": (
        _set("robot.plant_time_step", "fast"),
        "field 'robot.plant_time_step'",
    ),
    "unknown robot key": (_set("robot.gear_ratio", 2.0), "field 'robot.gear_ratio'"),
    "goal out of reach": (
        _set("goals", [{"position": [0.5, 0.0, 0.05]}, {"position": [1.2, 0.0, 0.1]}]),
        "field 'goals[1].position'",
    ),
    "goal below the table": (
        _set("goals", [{"position": [0.5, 0.0, -0.05]}]),
        "field 'goals[0].position'",
    ),
    "R with a zero entry": (_set("weights.R", [1.0, 0.0, 1.0]), "field 'weights.R'"),
    "R with a negative entry": (_set("weights.R", [-1.0, 1.0, 1.0]), "field 'weights.R'"),
    "horizon 0": (_set("mpc.horizon", 0), "field 'mpc.horizon'"),
    "penalty that does not grow": (_set("mpc.penalty_scaling", 1.0), "field 'mpc.penalty_scaling'"),
    "penalty scaling infinite": (
        _set("mpc.penalty_scaling", float("inf")),
        "field 'mpc.penalty_scaling'",
    ),
    "unknown controller": (_set("controller", "autopilot"), "field 'controller'"),
    "malformed YAML": (lambda: "name: [unclosed\nseed: 0\n", "malformed YAML"),
    "empty file": (lambda: "", "empty"),
}


@pytest.mark.parametrize("case", BAD_SCENARIOS)
def test_bad_scenario_raises_input_error_naming_file_and_field(case, tmp_path):
    make, expected = BAD_SCENARIOS[case]
    path = tmp_path / "bad.yaml"
    path.write_text(make())
    with pytest.raises(InputError) as error:
        load_scenario(path)
    message = str(error.value)
    assert "\n" not in message
    assert str(path) in message
    assert expected in message


# ---------------------------------------------------------------------------------------------
# Bad operator CSVs
# ---------------------------------------------------------------------------------------------

#: name -> (CSV text, what the one-line error must contain)
BAD_CSVS = {
    "non-increasing t": (
        "t,x,y,z\n0.0,0.45,0,0.3\n0.02,0.45,0,0.3\n0.02,0.46,0,0.3\n",
        "field 't'",
    ),
    "NaN": ("t,x,y,z\n0.0,0.45,0,0.3\n0.02,nan,0,0.3\n0.04,0.45,0,0.3\n", "field 'x'"),
    "wrong header": ("time,x,y,z\n0.0,0.45,0,0.3\n0.02,0.45,0,0.3\n", "field 'header'"),
    "empty": ("", "empty"),
}


@pytest.mark.parametrize("case", BAD_CSVS)
def test_bad_operator_csv_raises_input_error_naming_the_field(case, tmp_path):
    text, expected = BAD_CSVS[case]
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(InputError) as error:
        read_operator_csv(path)
    assert str(path) in str(error.value)
    assert expected in str(error.value)


# ---------------------------------------------------------------------------------------------
# The same through `maples-drake simulate`: exit 2, one line on stderr, nothing written
# ---------------------------------------------------------------------------------------------


#: One bad scenario of each kind through the CLI (the rest differ only inside load_scenario).
CLI_SCENARIO_CASES = (
    "unknown top-level key",
    "unknown nested key",
    "missing goal position",
    "string for a number",
    "float for the horizon",
    "goal out of reach",
    "R with a zero entry",
    "horizon 0",
    "malformed YAML",
    "empty file",
)


def _simulate_cli(directory: Path, *arguments: str) -> subprocess.CompletedProcess:
    """``maples-drake simulate ARGUMENTS --out DIRECTORY/out`` run in-process from ``directory``
    (the command line's ``main``; a process exits with what it returns, which
    tests/apps/test_bad_inputs.py checks in real subprocesses)."""
    command = ["simulate", *arguments, "--out", str(directory / "out")]
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.chdir(directory), redirect_stdout(stdout), redirect_stderr(stderr):
        code = main(command)
    return subprocess.CompletedProcess(command, code, stdout.getvalue(), stderr.getvalue())


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory) -> dict[str, tuple[Path, set[str], subprocess.CompletedProcess]]:
    """Every bad case through the command line, one after the other (in-process: a process start
    imports Drake, ~2.5 s each).

    Returns name -> (working directory, its listing before the run, the finished run).
    """
    jobs = {}
    for name in CLI_SCENARIO_CASES:
        make, _ = BAD_SCENARIOS[name]
        directory = tmp_path_factory.mktemp("cli_scenario")
        (directory / "bad.yaml").write_text(make())
        jobs[f"scenario: {name}"] = (directory, ("bad.yaml",))
    for name, (text, _) in BAD_CSVS.items():
        directory = tmp_path_factory.mktemp("cli_csv")
        (directory / "bad.csv").write_text(text)
        jobs[f"csv: {name}"] = (directory, (str(PICK), "--operator-csv", "bad.csv"))
    listings = {name: set(os.listdir(d)) for name, (d, _) in jobs.items()}
    return {name: (d, listings[name], _simulate_cli(d, *args)) for name, (d, args) in jobs.items()}


CLI_CASES = [(f"scenario: {name}", BAD_SCENARIOS[name][1]) for name in CLI_SCENARIO_CASES]
CLI_CASES += [(f"csv: {name}", expected) for name, (_, expected) in BAD_CSVS.items()]


@pytest.mark.parametrize(("case", "expected"), CLI_CASES, ids=[c for c, _ in CLI_CASES])
def test_cli_rejects_bad_input_with_exit_2_one_line_and_no_output(cli_runs, case, expected):
    directory, before, process = cli_runs[case]
    assert process.returncode == 2, process.stderr
    lines = process.stderr.strip().splitlines()
    assert len(lines) == 1, process.stderr
    assert lines[0].startswith("maples-drake: error: ")
    assert expected in lines[0]
    assert ("bad.csv" if case.startswith("csv") else "bad.yaml") in lines[0]
    assert process.stdout == ""
    assert not (directory / "out").exists()
    assert set(os.listdir(directory)) == before  # no default out/, no temporary file
