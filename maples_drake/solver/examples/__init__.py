"""Example MPC problems (PROBLEM.json files, docs/solver.md, and the code that makes them).

Every example is one control step of a UR5 tool reaching over a table, in the robot base frame W
(metres, seconds; the table top is the plane ``z = 0``). The operator reference is a constant
velocity ``v`` from ``x_{d,0}`` (the Kalman propagation of docs/solver.md, 'The operator reference', with zero acceleration):
``x_{d,i} = x_{d,0} + i dt v`` and ``u_{d,i} = v``.

Shared weights, chosen so the problem is well scaled at 50 Hz:

- ``dt = 0.02`` s (the default control period), ``α = 60`` 1/m, ``β = 6`` (spec defaults).
- ``Q = 100 I`` (1/m²) and ``R = I`` (s²/m²): the tracking time constant ``sqrt(R/Q) = 0.1`` s is
  short against the 0.4 s (N = 20) or 1 s (N = 50) horizon, and a 1 cm position error costs as
  much as a 0.1 m/s velocity disagreement.
- ``P = diag(200, 200, 50)`` in the goal frame: stiff alignment across the goal's approach axis
  (time constant 0.07 s), softer along it (0.14 s), so the tool lines up over a block before it
  descends.
- Two blocks on the table: ``g_1 = (0.56, 0.08, 0.02)`` (identity rotation) and
  ``g_2 = (0.45, −0.20, 0.02)`` (goal frame turned 90° about z).

The examples (``example_problem(name)`` and ``<name>.json``, N = 20):

- ``plane``: the operator reaches down for block ``g_1`` (−0.3 m/s) and overshoots: the reference
  goes below the table top from knot 6 on, the goal weight falls to 0.36 as it passes the block,
  and the table plane ``z ≥ 0`` binds at knots 14..20 (N = 20; 14..50 for N = 50).
- ``unconstrained``: the same step without the table (the robot follows the operator below it).
- ``ellipsoid``: the operator moves along x at 0.3 m/s through a spherical obstacle of radius 3 cm
  whose centre sits 5 mm off the straight path (so the detour side is well defined).
- ``speed_box``: the operator moves at (0.40, −0.30, 0.05) m/s, faster than ``u_max = 0.25`` m/s
  per axis; the box binds on x and y.

Run ``python -m maples_drake.solver.examples`` to rewrite the JSON files from this code.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from maples_drake.solver.ocp import Constraints, Problem
from maples_drake.solver.ocp_yaw import YawProblem, YawWeights, yaw_problem

#: The example names, in the order the JSON files are listed.
EXAMPLES = ("unconstrained", "plane", "ellipsoid", "speed_box")

#: Folder holding ``<name>.json``.
EXAMPLES_DIR = Path(__file__).resolve().parent

DT = 0.02
Q = 100.0 * np.eye(3)
R = np.eye(3)
P = np.diag([200.0, 200.0, 50.0])
GOAL_POSITIONS = np.array([[0.56, 0.08, 0.02], [0.45, -0.20, 0.02]])
GOAL_ROTATIONS = np.array([np.eye(3), [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]])
TABLE = Constraints(plane_normals=np.array([[0.0, 0.0, 1.0]]), plane_offsets=np.array([0.0]))

# name: (x0, x_{d,0}, v, constraints)
_SCENARIOS = {
    "unconstrained": ((0.47, 0.01, 0.04), (0.48, 0.02, 0.03), (0.10, 0.05, -0.30), Constraints()),
    "plane": ((0.47, 0.01, 0.04), (0.48, 0.02, 0.03), (0.10, 0.05, -0.30), TABLE),
    "ellipsoid": (
        (0.30, -0.05, 0.15),
        (0.30, -0.05, 0.15),
        (0.30, 0.0, 0.0),
        Constraints(
            ellipsoid_centers=np.array([[0.38, -0.045, 0.15]]),
            ellipsoid_radii=np.array([[0.03, 0.03, 0.03]]),
        ),
    ),
    "speed_box": (
        (0.40, 0.10, 0.20),
        (0.40, 0.10, 0.20),
        (0.40, -0.30, 0.05),
        Constraints(u_max=0.25),
    ),
}


def example_problem(name: str, horizon: int = 20, constrained: bool = True) -> Problem:
    """One of :data:`EXAMPLES` with any horizon.

    Args:
        name: "unconstrained", "plane", "ellipsoid" or "speed_box".
        horizon: N ≥ 1; the reference is the same constant-velocity motion, just longer.
        constrained: keep the example's constraints; ``False`` drops them (same cost and
            reference), so ``example_problem("plane", N, False)`` equals
            ``example_problem("unconstrained", N)``.
    """
    if name not in _SCENARIOS:
        raise ValueError(f"unknown example {name!r}; expected one of {EXAMPLES}")
    if horizon < 1:
        raise ValueError(f"horizon must be ≥ 1, got {horizon}")
    x0, start, velocity, constraints = _SCENARIOS[name]
    steps = np.arange(horizon + 1)[:, None]  # (N+1, 1)
    # Rounded to 1e-12 m so that the JSON files show the decimals (0.042, not 0.041999999999999996).
    x_ref = np.round(np.asarray(start) + steps * DT * np.asarray(velocity), 12)  # (N+1, 3)
    u_ref = np.tile(np.asarray(velocity, dtype=float), (horizon, 1))  # (N, 3)
    problem = Problem(
        dt=DT,
        x0=np.asarray(x0, dtype=float),
        x_ref=x_ref,
        u_ref=u_ref,
        goal_positions=GOAL_POSITIONS.copy(),
        goal_rotations=GOAL_ROTATIONS.copy(),
        Q=Q.copy(),
        R=R.copy(),
        P=P.copy(),
        alpha=60.0,
        beta=6.0,
        constraints=constraints,
    )
    return problem if constrained else replace(problem, constraints=Constraints())


#: Yaw mode's example (issue 14): the blocks' grasp yaws (rad) and symmetries, the tool's yaw ψ_0
#: (rad), where the operator's yaw reference starts (rad) and how fast it turns (rad/s).
GOAL_YAWS = np.radians([40.0, -35.0])
GOAL_SYMMETRIES = np.array([4.0, 2.0])
YAW0, YAW_REF0, YAW_RATE = 0.1, 0.6, 1.0


def example_yaw_problem(problem: Problem, rate_box: bool = True) -> YawProblem:
    """The yaw half for an example ``problem``: the operator's yaw reference starts 0.5 rad
    ahead of the tool's and turns at 1 rad/s, so catching up takes more than the yaw-rate box
    ``ω_max = 2`` rad/s allows and the box binds on the first stages (14 of 20 for the ``plane``
    example; ``rate_box=False``: no box); the blocks' grasp yaws 40° (4-fold) and −35° (2-fold),
    weights ``q = 1``, ``p = 2``, ``r = 0.01`` (the scenario's defaults), the goal weight of
    ``problem``."""
    terms = problem.stage_terms()
    N, dt = problem.horizon, problem.dt
    t = dt * np.arange(N + 1)
    return yaw_problem(
        dt=dt,
        psi0=YAW0,
        psi_ref=YAW_REF0 + YAW_RATE * t,
        omega_ref=np.full(N, YAW_RATE),
        weight=terms.weight,
        grasp_yaw=GOAL_YAWS[terms.goal_index],
        symmetry=GOAL_SYMMETRIES[terms.goal_index],
        weights=YawWeights(q=1.0, p=2.0, r=0.01, omega_max=2.0 if rate_box else None),
    )


def example_path(name: str) -> Path:
    """Path of ``<name>.json`` (N = 20)."""
    if name not in _SCENARIOS:
        raise ValueError(f"unknown example {name!r}; expected one of {EXAMPLES}")
    return EXAMPLES_DIR / f"{name}.json"


def write_examples(directory: str | Path = EXAMPLES_DIR) -> list[Path]:
    """Writes ``<name>.json`` for every example (N = 20) into ``directory``."""
    from maples_drake.solver.problem_io import dumps_json, problem_to_dict

    paths = []
    for name in EXAMPLES:
        path = Path(directory) / f"{name}.json"
        path.write_text(dumps_json(problem_to_dict(example_problem(name))) + "\n")
        paths.append(path)
    return paths
