"""Fuzzing the two text readers users hand us most: PROBLEM.json and operator CSVs.

Property: whatever the bytes, the reader either returns a valid object or raises the one clean
error type (:class:`InputError`) — no other exception, no hang, and no NaN in anything it returns.
For ``solve``, an accepted problem must also solve to finite numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maples_drake.base.errors import InputError
from maples_drake.model.operators import read_operator_csv
from maples_drake.solver import al_ilqr
from maples_drake.solver.examples import example_problem
from maples_drake.solver.problem_io import problem_from_dict, problem_to_dict, solution_to_json

FUZZ = settings(
    max_examples=150,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# ---------------------------------------------------------------------------------------------
# PROBLEM.json
# ---------------------------------------------------------------------------------------------

numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(min_value=-(10**6), max_value=10**6),
)
leaves = st.one_of(numbers, st.booleans(), st.none(), st.text(max_size=5))
json_values = st.recursive(
    leaves,
    lambda children: st.one_of(
        st.lists(children, max_size=4), st.dictionaries(st.text(max_size=6), children, max_size=4)
    ),
    max_leaves=20,
)
BASE = problem_to_dict(example_problem("plane", horizon=5))
KEYS = sorted(BASE)


def _mutations() -> st.SearchStrategy[dict]:
    """A valid problem with one key replaced, removed, or one nested number perturbed."""

    def replace(key_value):
        key, value = key_value
        data = json.loads(json.dumps(BASE))
        data[key] = value
        return data

    def remove(key):
        data = json.loads(json.dumps(BASE))
        del data[key]
        return data

    def perturb(args):
        key, index, value = args
        data = json.loads(json.dumps(BASE))
        flat = data[key]
        while isinstance(flat, list) and flat:
            flat_index = index % len(flat)
            if not isinstance(flat[flat_index], list):
                flat[flat_index] = value
                break
            flat = flat[flat_index]
        else:
            data[key] = value
        return data

    return st.one_of(
        st.tuples(st.sampled_from(KEYS), json_values).map(replace),
        st.sampled_from(KEYS).map(remove),
        st.tuples(st.sampled_from(KEYS), st.integers(0, 100), numbers).map(perturb),
    )


def _check_problem_result(data: object) -> None:
    try:
        problem = problem_from_dict(data, source="fuzz.json")
    except InputError as error:
        message = str(error)
        assert message.startswith("fuzz.json") and "\n" not in message
        return
    solution = al_ilqr.solve(problem)
    out = solution_to_json(solution)
    text = json.dumps(out, allow_nan=False)  # raises on NaN/inf anywhere in the output
    assert text


@FUZZ
@given(_mutations())
def test_mutated_problems_are_rejected_cleanly_or_solved_to_finite_numbers(data) -> None:
    _check_problem_result(data)


@FUZZ
@given(json_values)
def test_arbitrary_json_values_are_rejected_cleanly(data) -> None:
    _check_problem_result(data)


@FUZZ
@given(st.binary(max_size=200))
def test_arbitrary_bytes_through_the_solve_reader(tmp_path_factory, blob: bytes) -> None:
    from maples_drake.solver.problem_io import load_problem

    path = tmp_path_factory.mktemp("fuzz") / "problem.json"
    path.write_bytes(blob)
    try:
        load_problem(path)
    except InputError as error:
        assert str(error).startswith(str(path))


# ---------------------------------------------------------------------------------------------
# Operator CSV
# ---------------------------------------------------------------------------------------------

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64).map(repr),
    st.integers(-(10**4), 10**4).map(str),
    st.text(alphabet="0123456789.-+eE naif", max_size=8),
)
rows = st.lists(st.lists(cells, min_size=0, max_size=5), max_size=12)
headers = st.sampled_from(["t,x,y,z", "t,x,y", "x,y,z,t", "", "t,x,y,z,w", "T,X,Y,Z"])


@FUZZ
@given(headers, rows)
def test_operator_csv_reader_rejects_cleanly_or_returns_finite_increasing_samples(
    tmp_path_factory, header: str, body: list[list[str]]
) -> None:
    path: Path = tmp_path_factory.mktemp("csv") / "operator.csv"
    path.write_text("\n".join([header, *(",".join(row) for row in body)]) + "\n")
    try:
        trajectory = read_operator_csv(path)
    except InputError as error:
        message = str(error)
        assert message.startswith(str(path)) and "\n" not in message
        return
    assert np.all(np.isfinite(trajectory.t)) and np.all(np.isfinite(trajectory.positions))
    assert np.all(np.diff(trajectory.t) > 0.0)
    assert trajectory.positions.shape == (len(trajectory.t), 3)


@FUZZ
@given(
    st.lists(
        st.tuples(
            st.floats(-1.0, 1.0),
            st.floats(-2.0, 2.0),
            st.floats(-2.0, 2.0),
            st.floats(-2.0, 2.0),
        ),
        min_size=2,
        max_size=30,
    )
)
def test_well_formed_csv_round_trips_or_names_the_bad_time(tmp_path_factory, samples) -> None:
    path: Path = tmp_path_factory.mktemp("csv") / "operator.csv"
    lines = ["t,x,y,z"] + [",".join(repr(v) for v in s) for s in samples]
    path.write_text("\n".join(lines) + "\n")
    t = np.array([s[0] for s in samples])
    try:
        trajectory = read_operator_csv(path)
    except InputError as error:
        assert not np.all(np.diff(t) > 0.0), error  # only non-increasing time may fail here
        assert "'t'" in str(error)
        return
    np.testing.assert_array_equal(trajectory.t, t)
    assert all(math.isfinite(v) for v in trajectory.positions.ravel())
