"""PROBLEM.json (docs/solver.md, 'PROBLEM.json and maples-drake solve'): strict reading, writing, and ``maples-drake solve``.

Input keys (all required unless marked optional)::

    dt                 step δt in s, > 0
    horizon            N, an integer ≥ 1
    x0                 [3] initial tool position, m
    x_ref              [N+1][3] operator reference x_d per knot, m
    u_ref              [N][3] operator velocity reference u_d per stage, m/s
    goals              non-empty list of {position[3], rotation[3][3] (optional, ᵍR_b, default I)}
    Q, R, P            [3][3] weights: Q, P symmetric PSD, R symmetric positive definite
    alpha              goal-weight slope α in 1/m, > 0
    beta               goal-weight offset β, finite
    constraints        {planes[{normal[3], offset}] (optional, default []),
                        ellipsoids[{center[3], radii[3]}] (optional, default []),
                        u_max (optional, m/s, > 0; absent or null: no speed box)}

Decisions the file format leaves open:

- Every number must be a finite JSON number (``NaN``/``Infinity``, booleans and numeric strings are
  rejected); ``horizon`` must be a JSON integer (``20.0`` is rejected).
- Unknown and duplicate keys are errors, at every level.
- A plane normal need not be a unit vector: the plane ``nᵀx ≥ d`` is normalised on reading to
  ``(n/‖n‖)ᵀx ≥ d/‖n‖`` (the same half-space), so plane multipliers are per metre of signed
  distance. A zero normal (‖n‖ < 1e-12) is an error.
- Symmetry is checked to ``1e-9·max(1, max|M|)``; PSD means the smallest eigenvalue is at least
  ``−1e-12·max(1, ‖M‖)``; positive definite means it exceeds ``1e-12·max(1, ‖M‖)``.
- A rotation must satisfy ``max|RᵀR − I| ≤ 1e-6`` and ``det R > 0``.

Every error is an :class:`InputError` naming the file and the field in index notation, e.g.
``x_ref[3][1]``, ``goals[0].rotation``, ``constraints.planes[1].normal``.

Output of ``maples-drake solve`` (one JSON object)::

    x[N+1][3], u[N][3], value_gradient[N+1][3],
    multipliers {planes[N+1][K], ellipsoids[N+1][E], speed[N][6]},
    cost, max_violation, iterations {outer, inner}, solve_ms, status

Non-finite numbers in the output are written as ``null`` (JSON has no NaN).
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.solver.ocp import Constraints, Problem

_TOP_KEYS = (
    "dt",
    "horizon",
    "x0",
    "x_ref",
    "u_ref",
    "goals",
    "Q",
    "R",
    "P",
    "alpha",
    "beta",
    "constraints",
)
_SYMMETRY_TOLERANCE = 1e-9
_EIGENVALUE_TOLERANCE = 1e-12
_ROTATION_TOLERANCE = 1e-6
_ZERO_NORMAL = 1e-12


# ---------------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------------


def load_problem(path: str | Path) -> Problem:
    """Reads and validates PROBLEM.json.

    Raises:
        InputError: on any malformed, missing, unknown or invalid field (naming it).
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(f"cannot read file: {error}", source=source) from None
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicates(source))
    except json.JSONDecodeError as error:
        raise InputError(
            f"malformed JSON at line {error.lineno} column {error.colno}: {error.msg}",
            source=source,
        ) from None
    return problem_from_dict(data, source=source)


def problem_from_dict(data: Any, source: str = "<problem>") -> Problem:
    """Validates parsed PROBLEM.json data (see the module docstring) and builds the Problem."""
    reader = _Reader(source)
    top = reader.object(data, "", required=_TOP_KEYS)

    horizon = reader.integer(top["horizon"], "horizon")
    if horizon < 1:
        raise reader.error("horizon", f"must be a positive integer, got {horizon}")
    dt = reader.number(top["dt"], "dt")
    if dt <= 0.0:
        raise reader.error("dt", f"must be > 0, got {dt}")
    x0 = reader.array(top["x0"], "x0", (3,))
    x_ref = reader.array(top["x_ref"], "x_ref", (horizon + 1, 3), "horizon + 1")
    u_ref = reader.array(top["u_ref"], "u_ref", (horizon, 3), "horizon")

    goals = reader.list(top["goals"], "goals")
    if not goals:
        raise reader.error("goals", "needs at least one goal")
    positions, rotations = [], []
    for j, goal in enumerate(goals):
        name = f"goals[{j}]"
        goal = reader.object(goal, name, required=("position",), optional=("rotation",))
        positions.append(reader.array(goal["position"], f"{name}.position", (3,)))
        rotation = goal.get("rotation")
        if rotation is None:
            rotations.append(np.eye(3))
        else:
            rotations.append(reader.rotation(rotation, f"{name}.rotation"))

    Q = reader.weight(top["Q"], "Q", definite=False)
    R = reader.weight(top["R"], "R", definite=True)
    P = reader.weight(top["P"], "P", definite=False)
    alpha = reader.number(top["alpha"], "alpha")
    if alpha <= 0.0:
        raise reader.error("alpha", f"must be > 0 (1/m), got {alpha}")
    beta = reader.number(top["beta"], "beta")

    return Problem(
        dt=dt,
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        goal_positions=np.array(positions),
        goal_rotations=np.array(rotations),
        Q=Q,
        R=R,
        P=P,
        alpha=alpha,
        beta=beta,
        constraints=reader.constraints(top["constraints"], "constraints"),
    )


class _Reader:
    """Field-by-field validation; every error names ``source`` and the field."""

    def __init__(self, source: str):
        self.source = source

    def error(self, field: str, message: str) -> InputError:
        return InputError(message, source=self.source, field=field or None)

    def object(
        self,
        value: Any,
        field: str,
        required: tuple[str, ...],
        optional: tuple[str, ...] = (),
    ) -> dict[str, Any]:
        if not isinstance(value, dict):
            where = "" if field else " at the top level"
            raise self.error(field, f"expected an object{where}, got {_kind(value)}")
        prefix = f"{field}." if field else ""
        for key in value:
            if key not in required and key not in optional:
                known = ", ".join((*required, *optional))
                raise self.error(f"{prefix}{key}", f"unknown key (expected: {known})")
        for key in required:
            if key not in value:
                raise self.error(f"{prefix}{key}", "missing required key")
        return value

    def list(self, value: Any, field: str) -> list[Any]:
        if not isinstance(value, list):
            raise self.error(field, f"expected a list, got {_kind(value)}")
        return value

    def number(self, value: Any, field: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(field, f"expected a number, got {_kind(value)}")
        number = float(value)
        if not math.isfinite(number):
            raise self.error(field, f"expected a finite number, got {value}")
        return number

    def integer(self, value: Any, field: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(field, f"expected an integer, got {_kind(value)} {value!r}")
        return value

    def array(
        self, value: Any, field: str, shape: tuple[int, ...], length_name: str | None = None
    ) -> np.ndarray:
        """A nested list of numbers of exactly ``shape``; ``length_name`` explains shape[0]."""
        items = self.list(value, field)
        expected = shape[0]
        if len(items) != expected:
            why = f" ({length_name})" if length_name else ""
            noun = "rows" if len(shape) > 1 else "numbers"
            raise self.error(field, f"expected {expected} {noun}{why}, got {len(items)}")
        if len(shape) == 1:
            return np.array([self.number(v, f"{field}[{k}]") for k, v in enumerate(items)])
        return np.array([self.array(v, f"{field}[{k}]", shape[1:]) for k, v in enumerate(items)])

    def weight(self, value: Any, field: str, definite: bool) -> np.ndarray:
        M = self.array(value, field, (3, 3))
        scale = max(1.0, float(np.abs(M).max()))
        if np.abs(M - M.T).max() > _SYMMETRY_TOLERANCE * scale:
            raise self.error(field, "not symmetric")
        M = 0.5 * (M + M.T)
        smallest = float(np.linalg.eigvalsh(M)[0])
        threshold = _EIGENVALUE_TOLERANCE * max(1.0, float(np.linalg.norm(M, 2)))
        if definite and smallest <= threshold:
            raise self.error(field, f"not positive definite (smallest eigenvalue {smallest:.3g})")
        if not definite and smallest < -threshold:
            raise self.error(
                field, f"not positive semidefinite (smallest eigenvalue {smallest:.3g})"
            )
        return M

    def rotation(self, value: Any, field: str) -> np.ndarray:
        M = self.array(value, field, (3, 3))
        error = float(np.abs(M.T @ M - np.eye(3)).max())
        if error > _ROTATION_TOLERANCE:
            raise self.error(field, f"not orthonormal (max |RᵀR − I| = {error:.3g})")
        if np.linalg.det(M) <= 0.0:
            raise self.error(field, "not a rotation (det R < 0)")
        return M

    def constraints(self, value: Any, field: str) -> Constraints:
        spec = self.object(value, field, required=(), optional=("planes", "ellipsoids", "u_max"))
        normals, offsets = [], []
        for k, plane in enumerate(self.list(spec.get("planes", []), f"{field}.planes")):
            name = f"{field}.planes[{k}]"
            plane = self.object(plane, name, required=("normal", "offset"))
            normal = self.array(plane["normal"], f"{name}.normal", (3,))
            offset = self.number(plane["offset"], f"{name}.offset")
            length = float(np.linalg.norm(normal))
            if length < _ZERO_NORMAL:
                raise self.error(f"{name}.normal", "is zero")
            normals.append(normal / length)
            offsets.append(offset / length)
        centers, radii = [], []
        for k, ellipsoid in enumerate(self.list(spec.get("ellipsoids", []), f"{field}.ellipsoids")):
            name = f"{field}.ellipsoids[{k}]"
            ellipsoid = self.object(ellipsoid, name, required=("center", "radii"))
            centers.append(self.array(ellipsoid["center"], f"{name}.center", (3,)))
            r = self.array(ellipsoid["radii"], f"{name}.radii", (3,))
            for axis in range(3):
                if r[axis] <= 0.0:
                    raise self.error(f"{name}.radii[{axis}]", f"must be > 0, got {r[axis]}")
            radii.append(r)
        u_max = spec.get("u_max")
        if u_max is not None:
            u_max = self.number(u_max, f"{field}.u_max")
            if u_max <= 0.0:
                raise self.error(f"{field}.u_max", f"must be > 0 (m/s), got {u_max}")
        return Constraints(
            plane_normals=np.array(normals).reshape(-1, 3),
            plane_offsets=np.array(offsets, dtype=float),
            ellipsoid_centers=np.array(centers).reshape(-1, 3),
            ellipsoid_radii=np.array(radii).reshape(-1, 3),
            u_max=u_max,
        )


def _reject_duplicates(source: str):
    def hook(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in pairs:
            if key in out:
                raise InputError("duplicate key", source=source, field=key)
            out[key] = value
        return out

    return hook


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


# ---------------------------------------------------------------------------------------------
# Writing
# ---------------------------------------------------------------------------------------------


def problem_to_dict(problem: Problem) -> dict[str, Any]:
    """The PROBLEM.json data of ``problem`` (``problem_from_dict`` inverts it exactly).

    Identity goal rotations are left out (the default); ``u_max`` only with a speed box.
    """
    goals = []
    for position, rotation in zip(problem.goal_positions, problem.goal_rotations, strict=True):
        goal: dict[str, Any] = {"position": _floats(position)}
        if not np.array_equal(rotation, np.eye(3)):
            goal["rotation"] = _floats(rotation)
        goals.append(goal)
    c = problem.constraints
    constraints: dict[str, Any] = {
        "planes": [
            {"normal": _floats(n), "offset": float(d)}
            for n, d in zip(c.plane_normals, c.plane_offsets, strict=True)
        ],
        "ellipsoids": [
            {"center": _floats(o), "radii": _floats(r)}
            for o, r in zip(c.ellipsoid_centers, c.ellipsoid_radii, strict=True)
        ],
    }
    if c.has_speed_box:
        constraints["u_max"] = float(c.u_max)
    return {
        "dt": float(problem.dt),
        "horizon": int(problem.horizon),
        "x0": _floats(problem.x0),
        "x_ref": _floats(problem.x_ref),
        "u_ref": _floats(problem.u_ref),
        "goals": goals,
        "Q": _floats(problem.Q),
        "R": _floats(problem.R),
        "P": _floats(problem.P),
        "alpha": float(problem.alpha),
        "beta": float(problem.beta),
        "constraints": constraints,
    }


def dumps_json(data: Any) -> str:
    """``json.dumps`` with two-space indent but each innermost list of numbers on one line."""
    text = json.dumps(data, indent=2, allow_nan=False)
    return re.sub(
        r"\[\s+([^\[\]{}\"]*?)\s+\]",
        lambda m: "[" + ", ".join(part.strip() for part in m.group(1).split(",")) + "]",
        text,
    )


def solution_to_json(solution: Any) -> dict[str, Any]:
    """The ``solve`` output object (docs/solver.md, 'PROBLEM.json and maples-drake solve') of a :class:`maples_drake.solver.al_ilqr.Solution`.

    Returns:
        ``{x, u, value_gradient, multipliers: {planes, ellipsoids, speed}, cost, max_violation,
        iterations: {outer, inner}, solve_ms, status}``; non-finite numbers become ``None``.
    """
    status = getattr(solution, "status", None)
    return {
        "x": _json_numbers(solution.x),
        "u": _json_numbers(solution.u),
        "value_gradient": _json_numbers(solution.value_gradient),
        "multipliers": {
            "planes": _json_numbers(solution.plane_multipliers),
            "ellipsoids": _json_numbers(solution.ellipsoid_multipliers),
            "speed": _json_numbers(solution.speed_multipliers),
        },
        "cost": _json_numbers(solution.cost),
        "max_violation": _json_numbers(solution.max_violation),
        "iterations": {
            "outer": int(solution.outer_iterations),
            "inner": int(solution.inner_iterations),
        },
        "solve_ms": _json_numbers(solution.solve_ms),
        "status": None if status is None else str(status),
    }


def run_solve(path: str | Path) -> int:
    """``maples-drake solve PROBLEM.json``: solves with AL-iLQR, prints one JSON object, returns 0.

    Bad input raises :class:`InputError` before anything is printed on stdout.
    """
    from maples_drake.solver import al_ilqr

    problem = load_problem(path)
    solution = al_ilqr.solve(problem)
    print(json.dumps(solution_to_json(solution), allow_nan=False))
    return 0


def _floats(array: Any) -> Any:
    """Nested lists of Python floats (exact: ``json`` writes the shortest round-trip repr)."""
    return np.asarray(array, dtype=float).tolist()


def _json_numbers(value: Any) -> Any:
    """Nested lists of floats with non-finite entries as ``None``."""
    array = np.asarray(value, dtype=float)
    if array.ndim == 0:
        number = float(array)
        return number if math.isfinite(number) else None
    return [_json_numbers(item) for item in array]
