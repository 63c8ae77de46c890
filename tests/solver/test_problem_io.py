"""PROBLEM.json reading and writing, and ``maples-drake solve`` on good and bad input."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.solver.al_ilqr import SolverStatus
from maples_drake.solver.examples import EXAMPLES, example_path, example_problem
from maples_drake.solver.problem_io import (
    dumps_json,
    load_problem,
    problem_from_dict,
    problem_to_dict,
    solution_to_json,
)

OUTPUT_KEYS = {
    "x",
    "u",
    "value_gradient",
    "multipliers",
    "cost",
    "max_violation",
    "iterations",
    "solve_ms",
    "status",
}


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "maples_drake.apps.cli", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def assert_same_problem(a, b) -> None:
    for name in ("dt", "alpha", "beta"):
        assert getattr(a, name) == getattr(b, name)
    for name in ("x0", "x_ref", "u_ref", "goal_positions", "goal_rotations", "Q", "R", "P"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    ca, cb = a.constraints, b.constraints
    for name in ("plane_normals", "plane_offsets", "ellipsoid_centers", "ellipsoid_radii"):
        np.testing.assert_array_equal(getattr(ca, name), getattr(cb, name), err_msg=name)
    assert ca.u_max == cb.u_max


# ---------------------------------------------------------------------------------------------
# Good input
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_file_loads_as_its_problem(name: str) -> None:
    assert_same_problem(load_problem(example_path(name)), example_problem(name))


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_file_is_up_to_date(name: str) -> None:
    expected = dumps_json(problem_to_dict(example_problem(name))) + "\n"
    assert example_path(name).read_text() == expected, "run: python -m maples_drake.solver.examples"


@pytest.mark.parametrize("name", EXAMPLES)
@pytest.mark.parametrize("horizon", [1, 50])
def test_dict_round_trip(name: str, horizon: int) -> None:
    problem = example_problem(name, horizon)
    data = json.loads(json.dumps(problem_to_dict(problem)))
    assert_same_problem(problem_from_dict(data), problem)


def test_example_without_constraints_is_the_unconstrained_example() -> None:
    assert_same_problem(example_problem("plane", 20, False), example_problem("unconstrained", 20))


def test_optional_keys_take_their_defaults() -> None:
    data = problem_to_dict(example_problem("speed_box"))
    for goal in data["goals"]:
        goal.pop("rotation", None)
    data["constraints"] = {}
    problem = problem_from_dict(data)
    np.testing.assert_array_equal(problem.goal_rotations, np.broadcast_to(np.eye(3), (2, 3, 3)))
    assert problem.constraints.empty
    data["constraints"] = {"u_max": None}
    assert not problem_from_dict(data).constraints.has_speed_box


def test_plane_normal_is_normalised() -> None:
    data = problem_to_dict(example_problem("plane"))
    data["constraints"]["planes"] = [{"normal": [0.0, 3.0, 4.0], "offset": 0.5}]
    constraints = problem_from_dict(data).constraints
    np.testing.assert_allclose(constraints.plane_normals, [[0.0, 0.6, 0.8]], rtol=1e-15)
    np.testing.assert_allclose(constraints.plane_offsets, [0.1], rtol=1e-15)


def test_solution_to_json_has_exactly_the_spec_keys() -> None:
    N, K, E = 2, 1, 0
    # Duck-typed like al_ilqr.Solution (whose constructor is the solver's business).
    solution = SimpleNamespace(
        x=np.zeros((N + 1, 3)),
        u=np.ones((N, 3)),
        value_gradient=np.full((N + 1, 3), 2.0),
        plane_multipliers=np.zeros((N + 1, K)),
        ellipsoid_multipliers=np.zeros((N + 1, E)),
        speed_multipliers=np.zeros((N, 6)),
        cost=float("nan"),
        max_violation=0.5,
        status=SolverStatus.MAX_ITERATIONS,
        outer_iterations=3,
        inner_iterations=17,
        solve_ms=1.25,
    )
    out = solution_to_json(solution)
    assert set(out) == OUTPUT_KEYS
    assert set(out["multipliers"]) == {"planes", "ellipsoids", "speed"}
    assert out["iterations"] == {"outer": 3, "inner": 17}
    assert out["cost"] is None  # NaN has no JSON form
    assert out["status"] == "max_iterations"
    assert np.shape(out["x"]) == (3, 3) and np.shape(out["multipliers"]["speed"]) == (2, 6)
    assert out["multipliers"]["ellipsoids"] == [[], [], []]
    json.dumps(out, allow_nan=False)


def test_solve_command_prints_one_json_object() -> None:
    from maples_drake.solver.drake_ocp import solve_with

    completed = run_cli("solve", str(example_path("plane")))
    assert completed.returncode == 0, completed.stderr
    assert completed.stderr == ""
    out = json.loads(completed.stdout)
    assert set(out) == OUTPUT_KEYS
    N = 20
    assert np.shape(out["x"]) == (N + 1, 3) and np.shape(out["u"]) == (N, 3)
    assert np.shape(out["value_gradient"]) == (N + 1, 3)
    assert np.shape(out["multipliers"]["planes"]) == (N + 1, 1)
    assert out["multipliers"]["ellipsoids"] == [[]] * (N + 1)
    assert np.shape(out["multipliers"]["speed"]) == (N, 6)
    assert set(out["iterations"]) == {"outer", "inner"}
    # It is this problem's answer (loosely, 1 mm: the solver's accuracy is its own tests' job).
    reference = solve_with(example_problem("plane"))
    np.testing.assert_allclose(out["x"], reference.x, atol=1e-3)
    np.testing.assert_allclose(out["cost"], reference.cost, rtol=1e-4)


# ---------------------------------------------------------------------------------------------
# Bad input: InputError naming the field; on the command line exit 2, one stderr line, no stdout
# ---------------------------------------------------------------------------------------------


def base_data() -> dict:
    """A valid problem with every kind of constraint."""
    data = problem_to_dict(example_problem("plane"))
    data["constraints"]["ellipsoids"] = [{"center": [0.3, 0.3, 0.3], "radii": [0.01, 0.02, 0.03]}]
    data["constraints"]["u_max"] = 1.0
    return data


def set_item(path: tuple, value):
    def mutate(data):
        target = data
        for key in path[:-1]:
            target = target[key]
        target[path[-1]] = value

    return mutate


def delete(path: tuple):
    def mutate(data):
        target = data
        for key in path[:-1]:
            target = target[key]
        del target[path[-1]]

    return mutate


BAD_INPUTS = {
    "missing key": (delete(("Q",)), "Q"),
    "missing constraints": (delete(("constraints",)), "constraints"),
    "unknown key": (set_item(("gamma",), 1.0), "gamma"),
    "unknown goal key": (set_item(("goals", 0, "name"), "cup"), "goals[0].name"),
    "unknown constraint": (set_item(("constraints", "boxes"), []), "constraints.boxes"),
    "x_ref rows": (lambda d: d["x_ref"].pop(), "x_ref"),
    "x_ref columns": (lambda d: d["x_ref"][3].pop(), "x_ref[3]"),
    "u_ref rows": (lambda d: d["u_ref"].append([0.0, 0.0, 0.0]), "u_ref"),
    "x0 shape": (set_item(("x0",), [0.1, 0.2]), "x0"),
    "x_ref not a list": (set_item(("x_ref",), 3.0), "x_ref"),
    "NaN": (set_item(("x_ref", 3, 1), float("nan")), "x_ref[3][1]"),
    "infinity": (set_item(("u_ref", 0, 2), float("inf")), "u_ref[0][2]"),
    "string number": (set_item(("x_ref", 3, 1), "0.1"), "x_ref[3][1]"),
    "boolean number": (set_item(("dt",), True), "dt"),
    "negative horizon": (set_item(("horizon",), -1), "horizon"),
    "zero horizon": (set_item(("horizon",), 0), "horizon"),
    "fractional horizon": (set_item(("horizon",), 20.5), "horizon"),
    "float horizon": (set_item(("horizon",), 20.0), "horizon"),
    "zero dt": (set_item(("dt",), 0.0), "dt"),
    "negative dt": (set_item(("dt",), -0.02), "dt"),
    "R not positive definite": (set_item(("R",), np.diag([1.0, 0.0, 1.0]).tolist()), "R"),
    "R not symmetric": (set_item(("R", 0, 1), 0.5), "R"),
    "Q not PSD": (set_item(("Q",), np.diag([1.0, -1.0, 1.0]).tolist()), "Q"),
    "P not PSD": (set_item(("P",), [[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]), "P"),
    "Q wrong shape": (set_item(("Q",), [[1.0, 0.0], [0.0, 1.0]]), "Q"),
    "no goals": (set_item(("goals",), []), "goals"),
    "goal without position": (delete(("goals", 0, "position")), "goals[0].position"),
    "rotation not orthonormal": (
        set_item(("goals", 0, "rotation"), [[1.0, 0.1, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
        "goals[0].rotation",
    ),
    "rotation is a reflection": (
        set_item(("goals", 1, "rotation"), np.diag([1.0, 1.0, -1.0]).tolist()),
        "goals[1].rotation",
    ),
    "zero plane normal": (
        set_item(("constraints", "planes", 0, "normal"), [0.0, 0.0, 0.0]),
        "constraints.planes[0].normal",
    ),
    "plane without offset": (
        delete(("constraints", "planes", 0, "offset")),
        "constraints.planes[0].offset",
    ),
    "zero radius": (
        set_item(("constraints", "ellipsoids", 0, "radii", 1), 0.0),
        "constraints.ellipsoids[0].radii[1]",
    ),
    "negative u_max": (set_item(("constraints", "u_max"), -1.0), "constraints.u_max"),
    "zero alpha": (set_item(("alpha",), 0.0), "alpha"),
    "NaN beta": (set_item(("beta",), float("nan")), "beta"),
}


def write_bad(tmp_path: Path, mutate) -> Path:
    data = base_data()
    mutate(data)
    path = tmp_path / "problem.json"
    path.write_text(json.dumps(data))  # NaN and Infinity as Python's json writes them
    return path


def run_main(*args: str) -> subprocess.CompletedProcess[str]:
    """:func:`run_cli` in-process: the command line's ``main`` with stdout and stderr captured
    (no Drake-importing process per case; test_solve_command_prints_one_json_object and
    tests/apps/test_bad_inputs.py run real processes)."""
    from maples_drake.apps.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(list(args))
    return subprocess.CompletedProcess(list(args), code, stdout.getvalue(), stderr.getvalue())


def assert_cli_rejects(path: Path, *expected: str) -> None:
    completed = run_main("solve", str(path))
    assert completed.returncode == 2, completed.stderr
    assert completed.stdout == ""
    lines = completed.stderr.splitlines()
    assert len(lines) == 1, completed.stderr
    for text in expected:
        assert text in lines[0]


def test_base_data_is_valid() -> None:
    problem_from_dict(base_data())


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_names_the_field(case: str) -> None:
    mutate, field = BAD_INPUTS[case]
    data = base_data()
    mutate(data)
    data = json.loads(json.dumps(data))  # as a file would give it
    with pytest.raises(InputError) as raised:
        problem_from_dict(data, source="problem.json")
    assert raised.value.field == field
    assert f"field '{field}'" in str(raised.value)
    assert "\n" not in str(raised.value)


@pytest.mark.parametrize(
    "case",
    [
        "missing key",
        "unknown key",
        "x_ref rows",
        "NaN",
        "negative horizon",
        "R not positive definite",
        "rotation not orthonormal",
        "zero plane normal",
    ],
)
def test_solve_command_rejects_bad_input(tmp_path: Path, case: str) -> None:
    mutate, field = BAD_INPUTS[case]
    path = write_bad(tmp_path, mutate)
    assert_cli_rejects(path, str(path), f"field '{field}'")


@pytest.mark.parametrize(
    "text, expected",
    [
        ('{"dt": 0.02,', "malformed JSON at line 1"),
        ("", "malformed JSON"),
        ("[1, 2, 3]", "expected an object at the top level"),
        ('{"dt": 0.02, "dt": 0.03}', "field 'dt': duplicate key"),
    ],
)
def test_solve_command_rejects_bad_files(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "problem.json"
    path.write_text(text)
    assert_cli_rejects(path, expected)


def test_solve_command_rejects_a_missing_file(tmp_path: Path) -> None:
    assert_cli_rejects(tmp_path / "absent.json", "cannot read file")


def test_nan_is_read_as_a_field_error_not_a_parse_error(tmp_path: Path) -> None:
    path = write_bad(tmp_path, set_item(("x0", 2), math.inf))
    assert "Infinity" in path.read_text()
    with pytest.raises(InputError) as raised:
        load_problem(path)
    assert raised.value.field == "x0[2]"


def test_bad_inputs_do_not_mutate_a_valid_copy() -> None:
    data = base_data()
    pristine = copy.deepcopy(data)
    problem_from_dict(data)
    assert data == pristine
