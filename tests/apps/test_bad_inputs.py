"""Every place a user hands us something, fed something bad (issue 7, part 1).

Each case runs the command line in-process (``maples_drake.apps.cli.main``) and must give exit code 2,
exactly one line on stderr that names the file (or "arguments") and the field, nothing on stdout,
and no output file written. Two cases also run as real subprocesses to check the process exit code.
"""

from __future__ import annotations

import subprocess
import sys
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from maples_drake.apps.cli import main

REPO = Path(__file__).resolve().parents[2]
SCENARIO = REPO / "diagrams" / "pick_four_blocks.yaml"
PROBLEM = REPO / "maples_drake" / "solver" / "examples" / "plane.json"


@dataclass(frozen=True)
class Case:
    """One bad input: a file to write, the command to run on it, and what stderr must name."""

    name: str
    filename: str
    content: Callable[[Path], bytes | str]
    argv: Callable[[Path, Path], list[str]]  # (bad file, output dir) -> arguments
    names: tuple[str, ...]  # substrings stderr must contain (besides the file)


def csv_case(name: str, text: str, field: str) -> Case:
    return Case(
        name,
        "operator.csv",
        lambda _: text,
        lambda f, out: ["simulate", str(SCENARIO), "--operator-csv", str(f), "--out", str(out)],
        (field,),
    )


def yaml_case(name: str, text: str, field: str) -> Case:
    return Case(
        name,
        "scenario.yaml",
        lambda _: text,
        lambda f, out: ["simulate", str(f), "--out", str(out)],
        (field,),
    )


def json_case(name: str, text: str, field: str) -> Case:
    return Case(name, "problem.json", lambda _: text, lambda f, out: ["solve", str(f)], (field,))


def policy_case(name: str, make: Callable[[Path], bytes], field: str) -> Case:
    def argv(f: Path, out: Path) -> list[str]:
        scenario = f.with_name("policy_scenario.yaml")
        scenario.write_text(f"controller: policy\npolicy:\n  path: {f}\n")
        return ["simulate", str(scenario), "--out", str(out)]

    return Case(name, "policy.npz", make, argv, (field,))


GOOD_CSV_ROWS = "0.0,0.45,0.0,0.3\n0.5,0.45,0.05,0.25\n1.0,0.45,0.1,0.2\n"
PROBLEM_TEXT = PROBLEM.read_text()


def replace_json(key: str, value: str) -> str:
    import json

    data = json.loads(PROBLEM_TEXT)
    data[key] = json.loads(value)
    return json.dumps(data)


def drop_json(key: str) -> str:
    import json

    data = json.loads(PROBLEM_TEXT)
    del data[key]
    return json.dumps(data)


def npz_bytes(arrays: dict[str, np.ndarray], path: Path) -> bytes:
    np.savez(path, **arrays)
    return path.read_bytes()


def good_policy_arrays() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "format": np.array("maples-policy-v1"),
        "activation": np.array("tanh"),
        "W1": rng.normal(size=(128, 9)),
        "b1": np.zeros(128),
        "W2": rng.normal(size=(3, 128)),
        "b2": np.zeros(3),
    }


def wrong_shape_policy(path: Path) -> bytes:
    arrays = good_policy_arrays()
    arrays["W1"] = np.zeros((64, 9))
    return npz_bytes(arrays, path)


def truncated_policy(path: Path) -> bytes:
    return npz_bytes(good_policy_arrays(), path)[:300]


def pickled_policy(path: Path) -> bytes:
    arrays = good_policy_arrays()
    arrays["W1"] = np.array([{"evil": "code"}], dtype=object)
    np.savez(path, **arrays)
    return path.read_bytes()


def not_a_zip(_: Path) -> bytes:
    return b"definitely not a numpy archive"


def missing_array_policy(path: Path) -> bytes:
    arrays = good_policy_arrays()
    del arrays["b2"]
    return npz_bytes(arrays, path)


def nan_policy(path: Path) -> bytes:
    arrays = good_policy_arrays()
    arrays["b1"][3] = np.nan
    return npz_bytes(arrays, path)


CASES = [
    # operator CSVs
    csv_case("csv empty", "", "operator.csv"),
    csv_case("csv wrong header", "time,x,y,z\n" + GOOD_CSV_ROWS, "header"),
    csv_case("csv NaN", "t,x,y,z\n0.0,0.45,0.0,0.3\n0.5,nan,0.05,0.25\n1.0,0.4,0.1,0.2\n", "x"),
    csv_case("csv inf", "t,x,y,z\n0.0,0.45,0.0,0.3\n0.5,0.4,inf,0.25\n1.0,0.4,0.1,0.2\n", "y"),
    csv_case(
        "csv non-increasing t", "t,x,y,z\n0.0,0.45,0.0,0.3\n0.0,0.4,0.0,0.3\n1.0,0.4,0.1,0.2\n", "t"
    ),
    csv_case(
        "csv millimetres", "t,x,y,z\n0.0,450.0,0.0,300.0\n1.0,450.0,100.0,200.0\n", "millimetres"
    ),
    csv_case("csv one row", "t,x,y,z\n0.0,0.45,0.0,0.3\n", "t"),
    csv_case("csv text value", "t,x,y,z\n0.0,0.45,abc,0.3\n1.0,0.4,0.1,0.2\n", "y"),
    csv_case("csv short row", "t,x,y,z\n0.0,0.45,0.0\n1.0,0.4,0.1,0.2\n", "line 2"),
    csv_case(
        "csv grip above 1",
        "t,x,y,z,grip\n0.0,0.45,0.0,0.3,0\n1.0,0.4,0.1,0.2,1.5\n",
        "'grip': line 3",
    ),
    csv_case(
        "csv grip negative after yaw",
        "t,x,y,z,yaw,grip\n0.0,0.45,0.0,0.3,0.1,-0.2\n1.0,0.4,0.1,0.2,0.1,1\n",
        "'grip': line 2",
    ),
    csv_case("csv grip NaN", "t,x,y,z,grip\n0.0,0.45,0.0,0.3,nan\n1.0,0.4,0.1,0.2,1\n", "'grip'"),
    # scenario YAML
    yaml_case("yaml unknown key", "controler: mpc\n", "controler"),
    yaml_case("yaml unknown nested key", "mpc:\n  horizn: 20\n", "mpc.horizn"),
    yaml_case("yaml wrong type", "mpc:\n  dt: fast\n", "mpc.dt"),
    yaml_case("yaml float horizon", "mpc:\n  horizon: 2.5\n", "mpc.horizon"),
    yaml_case(
        "yaml missing goal position", "goals:\n  - rpy_deg: [0, 0, 0]\n", "goals[0].position"
    ),
    yaml_case(
        "yaml goal out of reach", "goals:\n  - position: [1.5, 0.0, 0.1]\n", "goals[0].position"
    ),
    yaml_case(
        "yaml goal below table", "goals:\n  - position: [0.5, 0.0, -0.05]\n", "goals[0].position"
    ),
    yaml_case("yaml R not positive definite", "weights:\n  R: [1.0, 0.0, 1.0]\n", "weights.R"),
    yaml_case("yaml horizon 0", "mpc:\n  horizon: 0\n", "mpc.horizon"),
    yaml_case("yaml unknown controller", "controller: magic\n", "controller"),
    yaml_case("yaml malformed", "mpc: [horizon: 20\n", "malformed"),
    yaml_case("yaml empty", "", "empty"),
    yaml_case("yaml negative speed limit", "constraints:\n  u_max: -0.5\n", "constraints.u_max"),
    # PROBLEM.json
    json_case("json malformed", PROBLEM_TEXT[:40], "malformed"),
    json_case("json missing key", drop_json("R"), "R"),
    json_case("json wrong shape", replace_json("x0", "[0.1, 0.2]"), "x0"),
    json_case("json NaN", PROBLEM_TEXT.replace('"dt": 0.02', '"dt": NaN', 1), "dt"),
    json_case("json R not PD", replace_json("R", "[[1,0,0],[0,-1,0],[0,0,1]]"), "R"),
    json_case("json horizon 0", replace_json("horizon", "0"), "horizon"),
    json_case("json negative horizon", replace_json("horizon", "-3"), "horizon"),
    json_case("json unknown key", replace_json("gaols", "[]"), "gaols"),
    json_case("json zero plane normal", PROBLEM_TEXT, "normal"),
    # policy files
    policy_case("policy wrong shape", wrong_shape_policy, "W1"),
    policy_case("policy truncated", truncated_policy, "policy.npz"),
    policy_case("policy with pickled objects", pickled_policy, "policy.npz"),
    policy_case("policy not a zip", not_a_zip, "policy.npz"),
    policy_case("policy missing array", missing_array_policy, "b2"),
    policy_case("policy NaN weight", nan_policy, "b1"),
]


def _zero_normal(text: str) -> str:
    import json

    data = json.loads(text)
    data["constraints"]["planes"][0]["normal"] = [0.0, 0.0, 0.0]
    return json.dumps(data)


# The zero-normal case edits a nested field; fill it in here to keep the table readable.
CASES[[c.name for c in CASES].index("json zero plane normal")] = json_case(
    "json zero plane normal", _zero_normal(PROBLEM_TEXT), "normal"
)

ARGUMENT_CASES = [
    ("unknown subcommand", ["fly"]),
    ("unknown controller choice", ["simulate", str(SCENARIO), "--controller", "magic"]),
    ("missing problem argument", ["solve"]),
    ("non-integer repeats", ["bench", "--repeats", "many"]),
    ("unknown bench section", ["bench", "--only", "mpc,nonsense"]),
    ("missing scenario file", ["simulate", "/nonexistent/scenario.yaml"]),
    ("missing problem file", ["solve", "/nonexistent/problem.json"]),
]


def test_the_table_has_at_least_30_distinct_bad_inputs() -> None:
    assert len({c.name for c in CASES}) + len(ARGUMENT_CASES) >= 30


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_bad_file_is_one_clear_line_exit_2_and_nothing_written(case: Case, tmp_path, capsys):
    bad = tmp_path / case.filename
    content = case.content(bad)
    if isinstance(content, str):
        bad.write_text(content)
    else:
        bad.write_bytes(content)
    out = tmp_path / "out"
    before = sorted(p.name for p in tmp_path.iterdir())
    code, stdout, stderr = _run(case.argv(bad, out), capsys)
    assert code == 2, stderr
    assert stdout == ""
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert str(bad) in lines[0] or bad.name in lines[0], lines[0]
    for name in case.names:
        assert name in lines[0], (name, lines[0])
    assert not out.exists()
    after = sorted(p.name for p in tmp_path.iterdir() if p.name != "policy_scenario.yaml")
    assert after == before  # no temporary or partial file beside the input either


@pytest.mark.parametrize("name,argv", ARGUMENT_CASES, ids=[n for n, _ in ARGUMENT_CASES])
def test_bad_arguments_are_one_clear_line_exit_2(name: str, argv: list[str], capsys) -> None:
    code, stdout, stderr = _run(argv, capsys)
    assert code == 2
    assert stdout == ""
    assert len(stderr.strip().splitlines()) == 1, stderr


def test_policy_loader_never_unpickles(tmp_path) -> None:
    """An object array in a policy file is refused before anything is unpickled."""
    from maples_drake.base.errors import InputError
    from maples_drake.policy.network import load_policy

    path = tmp_path / "policy.npz"
    pickled_policy(path)
    assert zipfile.is_zipfile(path)
    with pytest.raises(InputError):
        load_policy(path)


@pytest.mark.parametrize(
    "argv",
    [["solve", "{bad}"], ["simulate", "{bad}"]],
    ids=["solve", "simulate"],
)
def test_process_exit_code_is_2(argv: list[str], tmp_path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("{ not valid")
    command = [sys.executable, "-m", "maples_drake.apps.cli", *(a.format(bad=bad) for a in argv)]
    result = subprocess.run(command, capture_output=True, text=True, cwd=tmp_path, timeout=120)
    assert result.returncode == 2
    assert result.stdout == ""
    assert len(result.stderr.strip().splitlines()) == 1
