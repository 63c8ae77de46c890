"""SafetyStage alone: closed-form cases, property tests against Drake's MathematicalProgram
(OSQP, Clarabel) solving the same QP written out here from the problem data, the cache per Context,
and small closed loops; in yaw mode, the yaw-rate rule against the closed-form projection onto
the feasible interval, and the system's ports, counts and smooth stop."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st
from pydrake.solvers import ClarabelSolver, MathematicalProgram, OsqpSolver, SolverOptions

from maples_drake.assembly import arguments
from maples_drake.systems import safety
from maples_drake.systems.safety import (
    ACCELERATION,
    ACCELERATION_DROPPED,
    COUNT_NAMES,
    INFEASIBLE,
    NONFINITE,
    OBSTACLE,
    OUT_OF_RANGE,
    PLANE,
    SPEED,
    YAW_COUNT_NAMES,
    SafetyStage,
    safe_command,
    safe_yaw_rate,
)

TABLE_N = np.array([[0.0, 0.0, 1.0]])
TABLE_D = np.array([0.0])
SETTINGS = dict(
    u_max=0.5,
    plane_normals=TABLE_N,
    plane_offsets=TABLE_D,
    approach_time=0.1,
    max_acceleration=5.0,
    period=0.02,
)


def test_count_names_keep_their_order_and_indices():
    assert COUNT_NAMES[:5] == (
        "nonfinite_command",
        "speed_limited",
        "plane_limited",
        "acceleration_limited",
        "out_of_range_command",
    )
    assert [COUNT_NAMES[i] for i in (OBSTACLE, ACCELERATION_DROPPED, INFEASIBLE)] == [
        "obstacle_limited",
        "acceleration_dropped",
        "infeasible_stop",
    ]


# ---------------------------------------------------------------------------------------------
# Closed-form cases
# ---------------------------------------------------------------------------------------------


def test_a_command_within_every_limit_passes_unchanged() -> None:
    u, acted = safe_command(
        np.array([0.05, -0.02, 0.01]),
        np.array([0.05, -0.02, 0.0]),
        np.array([0.4, 0, 0.2]),
        **SETTINGS,
    )
    np.testing.assert_array_equal(u, [0.05, -0.02, 0.01])
    assert not acted.any()


def test_speed_is_clipped_per_axis() -> None:
    u_prev = np.array([0.5, -0.5, 0.0])
    u, acted = safe_command(np.array([2.0, -3.0, 0.0]), u_prev, np.array([0.4, 0, 0.3]), **SETTINGS)
    np.testing.assert_allclose(u, [0.5, -0.5, 0.0])
    assert acted[SPEED] == 1.0 and not acted[ACCELERATION]


def test_approach_to_the_table_is_limited_to_clearance_over_tau() -> None:
    x = np.array([0.4, 0.0, 0.01])  # 1 cm above the table: at most 0.1 m/s downwards
    u, acted = safe_command(np.array([0.1, 0.0, -0.3]), np.array([0.1, 0.0, -0.15]), x, **SETTINGS)
    np.testing.assert_allclose(u, [0.1, 0.0, -0.01 / 0.1])
    assert acted[PLANE] == 1.0


def test_below_the_table_the_tool_may_only_move_out() -> None:
    x = np.array([0.4, 0.0, -0.002])
    u, _ = safe_command(np.array([0.0, 0.0, -0.2]), np.zeros(3), x, **SETTINGS)
    assert u[2] >= 0.0


def test_non_finite_command_decelerates_at_the_acceleration_limit() -> None:
    u_prev = np.array([0.3, 0.0, 0.0])
    u, acted = safe_command(
        np.array([np.nan, 0.0, 0.0]), u_prev, np.array([0.4, 0, 0.2]), **SETTINGS
    )
    np.testing.assert_allclose(u, [0.3 - 5.0 * 0.02, 0.0, 0.0])
    assert acted[NONFINITE] == 1.0 and acted[ACCELERATION] == 1.0


def test_oblique_plane_and_speed_box_hold_together() -> None:
    """Regression (issue 12): normal (0.6, 0, 0.8), u_max 0.5, the tool on the plane, commanded
    (0.5, 0, −0.5). Correcting the plane after the speed clip sent u_x = 0.56. The closest command
    meeting both: u_x = 0.5 active, then 0.6·0.5 + 0.8 u_z = 0 gives u_z = −0.375; its KKT
    multipliers (0.15625 on the plane, 0.09375 on u_x ≤ 0.5) are both positive."""
    settings = dict(SETTINGS, plane_normals=np.array([[0.6, 0.0, 0.8]]))
    x = np.array([0.3, 0.0, -0.225])  # 0.6·0.3 + 0.8·(−0.225) = 0: on the plane
    u, acted = safe_command(np.array([0.5, 0.0, -0.5]), np.array([0.5, 0.0, -0.4]), x, **settings)
    np.testing.assert_allclose(u, [0.5, 0.0, -0.375], rtol=0, atol=1e-14)
    assert acted[SPEED] == 1.0 and acted[PLANE] == 1.0 and not acted[ACCELERATION_DROPPED]


def test_a_sphere_limits_the_radial_approach_to_the_barrier_rate() -> None:
    """Sphere of radius 0.05 at the origin, tool at ρ = 0.06 on the x axis, commanded straight in
    at 0.3 m/s: h = ρ²/r² − 1 = 0.44, ∇h = 2ρ/r² = 48 along x, so u_x ≥ −0.44/(0.1·48)."""
    settings = dict(
        SETTINGS,
        plane_normals=np.zeros((0, 3)),
        plane_offsets=np.zeros(0),
        ellipsoid_centers=np.zeros((1, 3)),
        ellipsoid_radii=np.full((1, 3), 0.05),
        max_acceleration=None,
    )
    u, acted = safe_command(np.array([-0.3, 0.1, 0.0]), np.zeros(3), [0.06, 0.0, 0.0], **settings)
    np.testing.assert_allclose(u, [-0.44 / 4.8, 0.1, 0.0], rtol=1e-14)
    assert acted[OBSTACLE] == 1.0 and not acted[PLANE]
    # The margin grows the radius: r̃ = 0.055.
    u, _ = safe_command(
        np.array([-0.3, 0.1, 0.0]), np.zeros(3), [0.06, 0.0, 0.0], **settings, obstacle_margin=0.005
    )
    h, gradient = (0.06 / 0.055) ** 2 - 1.0, 2.0 * 0.06 / 0.055**2
    np.testing.assert_allclose(u, [-h / (0.1 * gradient), 0.1, 0.0], rtol=1e-14)


def test_out_of_range_command_is_counted_and_limited() -> None:
    u, acted = safe_command(
        np.array([2.5, 0.0, 0.0]), np.array([0.5, 0, 0]), [0.4, 0, 0.2], **SETTINGS
    )
    np.testing.assert_allclose(u, [0.5, 0.0, 0.0])
    assert acted[OUT_OF_RANGE] == 1.0 and acted[SPEED] == 1.0


def test_a_non_finite_position_stops_and_counts_an_infeasible_step() -> None:
    u, acted = safe_command(
        np.array([0.1, 0, 0]), np.array([0.1, 0, 0]), [np.nan, 0, 0.2], **SETTINGS
    )
    np.testing.assert_array_equal(u, np.zeros(3))
    assert acted[INFEASIBLE] == 1.0


def test_the_acceleration_limit_gives_way_to_a_barrier_and_is_counted() -> None:
    """Moving down at 0.5 m/s 1 mm above the table: the barrier needs u_z ≥ −0.01, the
    acceleration limit allows u_z ≤ −0.4; the barrier wins."""
    u, acted = safe_command(
        np.array([0, 0, -0.5]), np.array([0, 0, -0.5]), [0.4, 0, 0.001], **SETTINGS
    )
    np.testing.assert_allclose(u, [0.0, 0.0, -0.01], rtol=1e-14)
    assert acted[ACCELERATION_DROPPED] == 1.0 and acted[PLANE] == 1.0 and not acted[INFEASIBLE]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(approach_time=0.02), "approach_time"),
        (dict(u_max=0.0), "u_max"),
        (dict(plane_normals=np.zeros((1, 3))), "plane normals"),
        (dict(ellipsoid_centers=np.zeros((1, 3)), ellipsoid_radii=np.zeros((1, 3))), "radii"),
        (dict(obstacle_margin=-0.01), "obstacle_margin"),
        (dict(max_acceleration=-1.0), "max_acceleration"),
    ],
)
def test_bad_settings_are_refused_naming_the_setting(change, message) -> None:
    with pytest.raises(ValueError, match=message):
        SafetyStage(**{**SETTINGS, **change})


@pytest.mark.parametrize(
    ("yaml_text", "field"),
    [
        ("safety:\n  obstacle_margin: -0.01\n", "safety.obstacle_margin"),
        ("safety:\n  obstacle_margin: .nan\n", "safety.obstacle_margin"),
        ("control_period: 0.1\nsafety:\n  approach_time: 0.1\n", "safety.approach_time"),
    ],
)
def test_bad_safety_settings_in_a_scenario_name_the_field(yaml_text, field, tmp_path) -> None:
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.base.errors import InputError

    path = tmp_path / "bad.yaml"
    path.write_text(yaml_text)
    with pytest.raises(InputError, match=f"field '{field}'"):
        load_scenario(path)


def test_the_diagram_stage_gets_the_scenarios_obstacles_and_margin() -> None:
    from maples_drake.assembly.diagram import make_safety_stage
    from maples_drake.evaluation.experiments import default_obstacle_scenario

    scenario = default_obstacle_scenario()
    scenario.safety.obstacle_margin = 0.004
    limits = make_safety_stage(scenario).limits
    (sphere,) = scenario.constraints.ellipsoids
    np.testing.assert_array_equal(limits.ellipsoid_centers, [sphere.center])
    np.testing.assert_allclose(limits.inverse_radii_squared, [[1.0 / 0.054**2] * 3], rtol=1e-14)
    np.testing.assert_array_equal(limits.plane_normals, [[0.0, 0.0, 1.0]])  # the table
    assert limits.u_max == scenario.constraints.u_max


# ---------------------------------------------------------------------------------------------
# Property: the sent command is the QP's answer (Drake, Clarabel) and meets every constraint
# ---------------------------------------------------------------------------------------------

# The QP by two solvers of different kinds, since each has its blind spot on these small
# degenerate programs that hypothesis finds at once: Clarabel (interior point) leaves ~1e-5 on a
# constraint that is active with a zero multiplier; OSQP (ADMM, polished onto its active set)
# is exact there once polished (at a moderate tolerance: 1e-10 stalls at degenerate vertices,
# and so do one-sided box rows). The sent command must match one of them.
OSQP = OsqpSolver()
OSQP_OPTIONS = SolverOptions()
for _key, _value in {"eps_abs": 1e-8, "eps_rel": 1e-8, "max_iter": 20_000, "polishing": 1}.items():
    OSQP_OPTIONS.SetOption(OSQP.id(), _key, _value)
CLARABEL = ClarabelSolver()
CLARABEL_OPTIONS = SolverOptions()
for _key in ("tol_gap_abs", "tol_gap_rel", "tol_feas"):
    CLARABEL_OPTIONS.SetOption(CLARABEL.id(), _key, 1e-10)


def barrier_rows(data: dict, x: np.ndarray) -> list[tuple[str, np.ndarray, float]]:
    """``[(kind, ∇h(x), −max(h(x), 0)/τ)]`` of every plane and ellipsoid, from the definitions."""
    rows = []
    for n, d in zip(data["plane_normals"], data["plane_offsets"], strict=True):
        h = n @ x - d
        rows.append(("plane", np.array(n, dtype=float), -max(h, 0.0) / data["approach_time"]))
    for o, r in zip(data["ellipsoid_centers"], data["ellipsoid_radii"], strict=True):
        r = np.asarray(r) + data["obstacle_margin"]
        h = np.sum(((x - o) / r) ** 2) - 1.0
        rows.append(("obstacle", 2.0 * (x - o) / r**2, -max(h, 0.0) / data["approach_time"]))
    return rows


def box(data: dict, u_prev: np.ndarray, acceleration: bool, without=()) -> tuple:
    """(lower, upper) of the speed box and, if asked, the acceleration box (either left out)."""
    lower, upper = np.full(3, -np.inf), np.full(3, np.inf)
    if data["u_max"] is not None and "speed" not in without:
        lower, upper = np.maximum(lower, -data["u_max"]), np.minimum(upper, data["u_max"])
    if acceleration and data["max_acceleration"] is not None and "acceleration" not in without:
        step = data["max_acceleration"] * data["period"]
        lower, upper = np.maximum(lower, u_prev - step), np.minimum(upper, u_prev + step)
    return lower, upper


def drake_qp(target, u_prev, x, data, *, acceleration: bool, without=()) -> list[np.ndarray]:
    """``argmin ‖u − target‖²`` under the box and barriers (kinds in ``without`` left out): the
    solutions of the solvers that report success (Clarabel, OSQP)."""
    prog = MathematicalProgram()
    u = prog.NewContinuousVariables(3, "u")
    prog.AddQuadraticErrorCost(np.eye(3), target, u)
    lower, upper = box(data, u_prev, acceleration, without)
    if np.all(np.isfinite(lower)):  # both limits are symmetric: all finite or none
        prog.AddBoundingBoxConstraint(lower, upper, u)
    for kind, gradient, bound in barrier_rows(data, x):
        norm = np.linalg.norm(gradient)  # rows scaled to unit length, for OSQP's conditioning
        if kind not in without and norm > 0.0:  # (at an obstacle's centre: 0 ≥ 0 holds)
            prog.AddLinearConstraint(gradient[None, :] / norm, [bound / norm], [np.inf], u)
    solutions = []
    for solver, options in ((CLARABEL, CLARABEL_OPTIONS), (OSQP, OSQP_OPTIONS)):
        result = solver.Solve(prog, None, options)
        if result.is_success():
            solutions.append(result.GetSolution(u))
    return solutions


def assert_matches(
    u: np.ndarray, solutions: list[np.ndarray], atol: float, what: str = "", target=None
):
    """``u`` equals one of the solvers' solutions to ``atol`` (and one solver succeeded), or, with
    ``target`` given, costs no more than the best of them (``‖u − target‖²``, to 1e-10; ``u``'s
    feasibility is checked by the caller). The second case is a degenerate QP whose cost is flat
    along the solvers' error: two nearly parallel active rows (a plane and a sphere touching it)
    leave Clarabel and OSQP ~4e-6 off the minimiser at a cost 1.6e-11 above it; a feasible ``u``
    at most as costly as theirs is the minimiser, since the cost is strongly convex."""
    assert solutions, f"no solver solved the QP {what}"
    errors = [float(np.max(np.abs(u - s))) for s in solutions]
    if min(errors) <= atol or target is None:
        assert min(errors) <= atol, (what, u, solutions)
        return
    best = min(float(np.sum((s - target) ** 2)) for s in solutions)
    assert float(np.sum((u - target) ** 2)) <= best + 1e-10, (what, u, solutions)


def assert_kkt(u, target, u_prev, x, data, *, acceleration: bool) -> None:
    """A certificate of optimality from the problem data alone: ``u − target`` is a nonnegative
    combination of the (unit) normals of the constraints active at ``u`` (a nonnegative least-
    squares fit, scipy's Lawson–Hanson active set), which for this convex QP makes ``u`` its
    minimiser."""
    from scipy.optimize import nnls

    normals = []
    lower, upper = box(data, u_prev, acceleration)
    for k in range(3):
        if u[k] <= lower[k] + 1e-9:
            normals.append(np.eye(3)[k])
        if u[k] >= upper[k] - 1e-9:
            normals.append(-np.eye(3)[k])
    for _, gradient, bound in barrier_rows(data, x):
        norm = np.linalg.norm(gradient)
        if norm > 0.0 and gradient @ u <= bound + 1e-9 * norm:
            normals.append(gradient / norm)
    if not normals:
        np.testing.assert_allclose(u, target, rtol=0.0, atol=1e-12)
        return
    _, residual = nnls(np.array(normals).T, u - target)
    assert residual <= 1e-7 * max(1.0, np.linalg.norm(u - target)), residual


def slack(u_prev, x, data) -> float:
    """The largest ``t ≤ 1`` by which every constraint (unit rows) of the full problem, box and
    acceleration limit included, can hold strictly (an LP, Clarabel): ``< 0`` means infeasible."""
    prog = MathematicalProgram()
    u = prog.NewContinuousVariables(3, "u")
    t = prog.NewContinuousVariables(1, "t")[0]
    prog.AddLinearCost(-t)
    prog.AddBoundingBoxConstraint(-10.0, 1.0, t)
    variables = np.append(u, t)
    rows, bounds = [], []  # rowᵀ u − t ≥ bound
    lower, upper = box(data, u_prev, True)
    for k in range(3):
        if np.isfinite(lower[k]):
            rows.append(np.eye(3)[k]), bounds.append(lower[k])
        if np.isfinite(upper[k]):
            rows.append(-np.eye(3)[k]), bounds.append(-upper[k])
    for _, gradient, bound in barrier_rows(data, x):
        norm = np.linalg.norm(gradient)
        if norm > 0.0:
            rows.append(gradient / norm), bounds.append(bound / norm)
    for row, bound in zip(rows, bounds, strict=True):
        prog.AddLinearConstraint(np.append(row, -1.0)[None, :], [bound], [np.inf], variables)
    result = CLARABEL.Solve(prog, None, CLARABEL_OPTIONS)
    assert result.is_success()
    return float(result.GetSolution(t))


def numbers(low: float, high: float):
    """Floats in [low, high] rounded to 1e-6: hypothesis still finds the degenerate cases
    (zeros, axis-aligned normals, planes through the tool), but no subnormal components
    (1e-117), which no solver's scaling survives."""
    return st.floats(low, high, allow_subnormal=False).map(lambda v: round(v, 6))


def triples(low: float, high: float):
    return st.tuples(*[numbers(low, high)] * 3).map(np.array)


@st.composite
def problems(draw) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict]:
    """A command, a previous command, a tool position and the stage's data: 0–3 planes of random
    normals with clearances from −5 cm to 30 cm (often within 2 cm), 0–3 ellipsoids of random
    centres (around, and sometimes round, the tool) and radii, speed box and acceleration limit
    or none."""
    x = draw(triples(-1.0, 1.0))
    u_max = draw(st.one_of(st.none(), numbers(0.05, 1.0)))
    scale = 1.0 if u_max is None else u_max
    u_cmd = draw(triples(-3.0 * scale, 3.0 * scale))
    if draw(st.integers(0, 19)) == 7:  # one in 20 (hypothesis favours the ends of a range)
        u_cmd[draw(st.integers(0, 2))] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    u_prev = draw(triples(-1.1 * scale, 1.1 * scale))
    normal = triples(-1.0, 1.0).map(lambda n: n if np.linalg.norm(n) > 0.1 else n + [0, 0, 1])
    normals = [draw(normal) for _ in range(draw(st.sampled_from((1, 2, 3, 0))))]
    normals = [n / np.linalg.norm(n) for n in normals]
    clearance = st.one_of(st.just(0.0), numbers(-0.02, 0.02), numbers(-0.05, 0.3))
    clearances = [draw(clearance) for _ in normals]
    offsets = [float(n @ x - h) for n, h in zip(normals, clearances, strict=True)]
    centres, radii = [], []
    for _ in range(draw(st.sampled_from((1, 2, 0, 3)))):
        centres.append(x + draw(triples(-0.3, 0.3)))
        radii.append(draw(triples(0.02, 0.15)))
    data = dict(
        u_max=u_max,
        plane_normals=np.array(normals).reshape(-1, 3),
        plane_offsets=np.array(offsets),
        ellipsoid_centers=np.array(centres).reshape(-1, 3),
        ellipsoid_radii=np.array(radii).reshape(-1, 3),
        obstacle_margin=draw(st.sampled_from([0.0, 0.003, 0.01])),
        approach_time=draw(numbers(0.05, 0.5)),
        max_acceleration=draw(st.one_of(st.none(), numbers(0.5, 20.0))),
        period=0.02,
    )
    return u_cmd, u_prev, x, data


def assert_meets(u, u_prev, x, data, *, acceleration: bool) -> None:
    """Box (and acceleration limit) and every barrier condition, to 1e-9 m/s along unit rows."""
    lower, upper = box(data, u_prev, acceleration)
    assert np.all(u >= lower - 1e-9) and np.all(u <= upper + 1e-9), (u, lower, upper)
    for kind, gradient, bound in barrier_rows(data, x):
        assert gradient @ u >= bound - 1e-9 * max(1.0, np.linalg.norm(gradient)), kind


PROPERTY = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


DEGENERATE = (
    np.array([0.0, 0.0, -1.0]),
    np.zeros(3),
    np.zeros(3),
    {
        "u_max": None,
        "plane_normals": np.array([[0.0, 0.0, 1.0]]),
        "plane_offsets": np.array([0.0]),
        "ellipsoid_centers": np.array([[0.0, 1e-6, -0.125]]),
        "ellipsoid_radii": np.array([[0.125, 0.125, 0.125]]),
        "obstacle_margin": 0.0,
        "approach_time": 0.5,
        "max_acceleration": None,
        "period": 0.02,
    },
)
"""A case hypothesis found: at the table, on a sphere that touches it from below, pushed down;
the two active rows are 8e-6 rad apart and both solvers end ~4e-6 off the minimiser u = 0."""


@PROPERTY
@given(problems())
@example(DEGENERATE)
def test_sent_command_is_the_qp_solution_and_meets_every_constraint(problem) -> None:
    u_cmd, u_prev, x, data = problem
    u, acted = safe_command(u_cmd, u_prev, x, **data)
    for index in np.flatnonzero(acted):
        event(COUNT_NAMES[index])  # how often each rule acts (pytest --hypothesis-show-statistics)
    assert np.all(np.isfinite(u))
    assert not acted[INFEASIBLE]  # finite data: u = 0 meets box and barriers, so never needed
    target = u_cmd if np.all(np.isfinite(u_cmd)) else np.zeros(3)
    assert acted[NONFINITE] == (not np.all(np.isfinite(u_cmd)))
    margin = slack(u_prev, x, data)
    dropped = bool(acted[ACCELERATION_DROPPED])
    if margin > 1e-7:
        assert not dropped, margin  # feasible with room to spare: the limit is kept
    elif margin < -1e-7:
        assert dropped, margin  # no command meets all: the acceleration limit gives way
    assert_meets(u, u_prev, x, data, acceleration=not dropped)
    assert_kkt(u, target, u_prev, x, data, acceleration=not dropped)
    qp = drake_qp(target, u_prev, x, data, acceleration=not dropped)
    assert_matches(u, qp, 1e-6, target=target)
    # A rule that did not act can be left out without changing the answer.
    for index, kind in ((SPEED, "speed"), (ACCELERATION, "acceleration"), (PLANE, "plane"),
                        (OBSTACLE, "obstacle")):  # fmt: skip
        if not acted[index]:
            without = drake_qp(target, u_prev, x, data, acceleration=not dropped, without=(kind,))
            assert_matches(u, without, 1e-5, f"without the {kind} constraints", target)


# ---------------------------------------------------------------------------------------------
# The system: the rule once per step and Context (a cache entry)
# ---------------------------------------------------------------------------------------------


def obstacle_stage() -> SafetyStage:
    return SafetyStage(
        period=0.02,
        u_max=0.5,
        plane_normals=TABLE_N,
        plane_offsets=TABLE_D,
        ellipsoid_centers=np.array([[0.5, 0.0, 0.1]]),
        ellipsoid_radii=np.full((1, 3), 0.05),
        approach_time=0.1,
        max_acceleration=5.0,
    )


def step(dut: SafetyStage, context, command, position) -> tuple[np.ndarray, np.ndarray]:
    """Fixes the inputs, reads the sent command and applies one periodic update."""
    dut.GetInputPort("tool_velocity_command").FixValue(context, command)
    dut.GetInputPort("tool_position").FixValue(context, position)
    u = dut.GetOutputPort("safe_velocity_command").Eval(context).copy()
    update = dut.EvalUniquePeriodicDiscreteUpdate(context)
    context.SetDiscreteState(update)
    counts = dut.GetOutputPort("safety_counts").Eval(context).copy()
    return u, counts


def inputs(seed: int, steps: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        (rng.normal(scale=0.6, size=3), np.array([0.5, 0.0, 0.1]) + rng.uniform(-0.1, 0.1, 3))
        for _ in range(steps)
    ]


def test_two_contexts_interleaved_give_the_same_outputs_as_each_alone() -> None:
    dut = obstacle_stage()
    a, b = inputs(1, 60), inputs(2, 60)
    alone_a = [step(dut, ctx, *i) for ctx in [dut.CreateDefaultContext()] for i in a]
    alone_b = [step(dut, ctx, *i) for ctx in [dut.CreateDefaultContext()] for i in b]
    context_a, context_b = dut.CreateDefaultContext(), dut.CreateDefaultContext()
    for k in range(60):
        ua, ca = step(dut, context_a, *a[k])
        ub, cb = step(dut, context_b, *b[k])
        np.testing.assert_array_equal(ua, alone_a[k][0])
        np.testing.assert_array_equal(ca, alone_a[k][1])
        np.testing.assert_array_equal(ub, alone_b[k][0])
        np.testing.assert_array_equal(cb, alone_b[k][1])
    assert alone_a[-1][1][OBSTACLE] > 0 and alone_a[-1][1][ACCELERATION] > 0  # rules exercised


def test_same_inputs_in_two_contexts_with_different_states_give_their_own_answers() -> None:
    """A memo keyed on the inputs alone would hand context b context a's answer."""
    dut = obstacle_stage()
    a, b = dut.CreateDefaultContext(), dut.CreateDefaultContext()
    b.SetDiscreteState(0, [0.4, 0.0, 0.0])  # b sent 0.4 m/s along x last period
    command, position = np.array([-0.4, 0.0, 0.0]), np.array([0.3, 0.0, 0.3])
    for context in (a, b):
        dut.GetInputPort("tool_velocity_command").FixValue(context, command)
        dut.GetInputPort("tool_position").FixValue(context, position)
    ua = dut.GetOutputPort("safe_velocity_command").Eval(a).copy()
    ub = dut.GetOutputPort("safe_velocity_command").Eval(b).copy()
    np.testing.assert_allclose(ua, [-0.1, 0.0, 0.0])  # from rest: 5 m/s² · 0.02 s
    np.testing.assert_allclose(ub, [0.3, 0.0, 0.0])


def test_the_rule_runs_once_per_step_and_again_when_an_input_changes(monkeypatch) -> None:
    dut = obstacle_stage()
    context = dut.CreateDefaultContext()
    calls = []
    kernel = safety._safe_command_kernel
    monkeypatch.setattr(safety, "_safe_command_kernel", lambda *a: calls.append(1) or kernel(*a))
    dut.GetInputPort("tool_velocity_command").FixValue(context, [0.1, 0.0, 0.0])
    dut.GetInputPort("tool_position").FixValue(context, [0.3, 0.0, 0.3])
    for _ in range(3):
        dut.GetOutputPort("safe_velocity_command").Eval(context)
    dut.EvalUniquePeriodicDiscreteUpdate(context)
    assert len(calls) == 1
    dut.GetInputPort("tool_position").FixValue(context, [0.3, 0.0, 0.31])
    dut.GetOutputPort("safe_velocity_command").Eval(context)
    assert len(calls) == 2
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    dut.GetOutputPort("safe_velocity_command").Eval(context)
    assert len(calls) == 3  # the sent command (state) changed


# ---------------------------------------------------------------------------------------------
# Closed loops with a point mass
# ---------------------------------------------------------------------------------------------


def point_mass_loop(dut: SafetyStage, command, start, steps: int, period: float = 0.02):
    """A point mass (Integrator) driven by the stage; yields the position at each period."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource, Integrator

    builder = DiagramBuilder()
    builder.AddSystem(dut)
    source = builder.AddSystem(ConstantVectorSource(command))
    mass = builder.AddSystem(Integrator(3))
    builder.Connect(source.get_output_port(), dut.GetInputPort("tool_velocity_command"))
    builder.Connect(dut.GetOutputPort("safe_velocity_command"), mass.get_input_port())
    builder.Connect(mass.get_output_port(), dut.GetInputPort("tool_position"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    mass.set_integral_value(mass.GetMyMutableContextFromRoot(context), start)
    positions = []
    for k in range(1, steps + 1):
        simulator.AdvanceTo(period * k)
        positions.append(mass.get_output_port().Eval(mass.GetMyContextFromRoot(context)).copy())
    counts = dut.GetOutputPort("safety_counts").Eval(dut.GetMyContextFromRoot(context))
    return np.array(positions), counts


def test_the_stage_in_a_closed_loop_never_crosses_the_table() -> None:
    """A point mass driven straight down at 0.5 m/s through the stage stops above z = 0."""
    dut = SafetyStage(period=0.02, **{k: v for k, v in SETTINGS.items() if k != "period"})
    positions, counts = point_mass_loop(dut, [0.0, 0.0, -0.5], [0.4, 0.0, 0.1], 150)
    assert 0.0 < positions[:, 2].min() < 0.01
    assert counts[PLANE] > 0


def test_the_stage_in_a_closed_loop_slides_round_a_sphere_without_entering() -> None:
    """Driven at a 5 cm sphere slightly off its centre line, the point mass stops outside it or
    goes round it, never inside."""
    dut = obstacle_stage()
    centre = np.array([0.5, 0.0, 0.1])
    positions, counts = point_mass_loop(dut, [0.4, 0.01, 0.0], [0.3, 0.0, 0.1], 100)
    distance = np.linalg.norm(positions - centre, axis=1)
    assert distance.min() >= 0.05
    assert distance.min() < 0.055  # it did come close
    assert positions[-1, 0] > 0.55  # and got past
    assert counts[OBSTACLE] > 0


def test_the_rule_is_fast() -> None:
    """Tens of µs at most, even with every constraint active (a generous bound for a loaded CI
    machine; a quiet one measures a few µs)."""
    import time

    limits = safety.safety_limits(
        u_max=0.5,
        plane_normals=np.array([[0, 0, 1.0], [0.6, 0, 0.8]]),
        plane_offsets=np.array([0.0, 0.0]),
        approach_time=0.1,
        max_acceleration=5.0,
        period=0.02,
        ellipsoid_centers=np.array([[0.1, 0.0, 0.1]]),
        ellipsoid_radii=np.full((1, 3), 0.05),
    )
    x, u_cmd, u_prev = np.array([0.1, 0.0, 0.1505]), np.array([0.5, 0.3, -0.5]), np.zeros(3)
    out = np.empty(3 + len(COUNT_NAMES))
    safety._safe_command_kernel(u_cmd, u_prev, x, *limits, out)
    best = math.inf
    for _ in range(5):
        start = time.perf_counter()
        for _ in range(200):
            safety._safe_command_kernel(u_cmd, u_prev, x, *limits, out)
        best = min(best, (time.perf_counter() - start) / 200)
    assert best < 50e-6, best


# ---------------------------------------------------------------------------------------------
# Closed loop with the arm: is a margin needed?
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("speed", [0.25, 0.5])
def test_the_measured_arm_never_enters_the_obstacle_without_a_margin(speed) -> None:
    """Direct teleop (blind to the obstacle) in the full diagram of ``diagrams/obstacle.yaml``
    with ``obstacle_margin`` 0: straight reaches at mean hand speed ``speed`` (peak 1.9×, so the
    command saturates at u_max) aimed past the sphere's centre at 0 to 4.5 cm, where the tool
    slides round it. The measured tool (which lags its command through the servos) stays out."""
    from maples_drake.assembly.diagram import build_diagram, simulate
    from maples_drake.evaluation.experiments import default_obstacle_scenario, with_operator

    scenario = default_obstacle_scenario()
    assert scenario.safety.obstacle_margin == 0.0
    (sphere,) = scenario.constraints.ellipsoids
    centre, radius = np.array(sphere.center), sphere.radii[0]
    start = np.array(scenario.operator.synthetic.start)
    goal = arguments.goal_positions(scenario)[scenario.operator.synthetic.goal]
    along = (goal - start) / np.linalg.norm(goal - start)
    across = np.cross(along, [0.0, 0.0, 1.0])
    across /= np.linalg.norm(across)
    closest = np.inf
    for k, offset in enumerate((0.0, 0.015, 0.03, 0.045)):
        changed = with_operator(scenario, seed=200 + k)
        changed.operator.synthetic.mean_speed = speed
        changed.operator.synthetic.curvature = [0.0, 0.0]
        changed.operator.synthetic.start = list(start + offset * across)
        log = simulate(build_diagram(changed, controller="teleop")).log
        closest = min(closest, np.linalg.norm(log.robot - centre, axis=1).min() - radius)
    assert 0.0 <= closest < 0.02, closest  # out, and it did come close


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw-rate rule
# ---------------------------------------------------------------------------------------------

YAW_PERIOD = 0.02
OMEGA_MAX, ANGULAR_ACCELERATION = 2.0, 15.0
YAW_STEP = ANGULAR_ACCELERATION * YAW_PERIOD  # 0.3 rad/s per step


@given(
    st.floats(-20.0, 20.0) | st.sampled_from([math.nan, math.inf, -math.inf]),
    st.floats(-OMEGA_MAX, OMEGA_MAX),
    st.floats(0.01, 5.0),
    st.floats(0.01, 3.0),
)
def test_the_yaw_rule_is_the_closest_rate_within_the_box_and_the_acceleration_limit(
    command, previous, omega_max, step
):
    previous = max(-omega_max, min(omega_max, previous))  # a rate sent before is in the box
    omega, acted = safe_yaw_rate(command, previous, omega_max=omega_max, step_limit=step)
    assert abs(omega) <= omega_max + 1e-15
    assert abs(omega - previous) <= step + 1e-12
    target = command if math.isfinite(command) else 0.0  # non-finite: stop (smoothly)
    lower, upper = max(-omega_max, previous - step), min(omega_max, previous + step)
    # Closest point of the interval [lower, upper]: no point of it is nearer the target.
    assert abs(omega - target) <= min(abs(lower - target), abs(upper - target)) + 1e-12
    if lower <= target <= upper:
        assert omega == target
    assert acted[0] == (0.0 if math.isfinite(command) else 1.0)
    box_bound = abs(target) > omega_max and (omega == math.copysign(omega_max, target))
    assert acted[1] == (1.0 if box_bound and abs(abs(target) - omega_max) > 1e-6 else 0.0)


def yaw_stage(yaw: bool = True) -> SafetyStage:
    """A stage over the table; with ``yaw``, also the yaw-rate rule (2 rad/s, 15 rad/s²)."""
    return SafetyStage(
        period=YAW_PERIOD,
        u_max=0.5,
        plane_normals=np.array([[0.0, 0.0, 1.0]]),
        plane_offsets=np.array([0.0]),
        **(dict(omega_max=OMEGA_MAX, max_angular_acceleration=ANGULAR_ACCELERATION) if yaw else {}),
    )


@pytest.mark.parametrize("yaw", [False, True])
def test_ports_and_yaw_feedthrough(yaw: bool) -> None:
    dut = yaw_stage(yaw)
    inputs = ["tool_velocity_command", "tool_position"] + ["tool_yaw_rate_command"] * yaw
    outputs = ["safe_velocity_command", "sent_velocity_command", "safety_counts"]
    if yaw:
        outputs += ["safe_yaw_rate_command", "sent_yaw_rate_command", "yaw_safety_counts"]
    assert [dut.get_input_port(i).get_name() for i in range(dut.num_input_ports())] == inputs
    assert [dut.get_output_port(i).get_name() for i in range(dut.num_output_ports())] == outputs
    if yaw:
        assert dut.GetInputPort("tool_yaw_rate_command").size() == 1
        safe = dut.GetOutputPort("safe_yaw_rate_command")
        assert dut.HasDirectFeedthrough(dut.GetInputPort("tool_yaw_rate_command").get_index(),
                                        safe.get_index())  # fmt: skip
        assert dut.GetOutputPort("yaw_safety_counts").size() == len(YAW_COUNT_NAMES)


def run_yaw(dut, commands):
    """Updates the stage once per command (yaw rates); returns the rates sent and the counts."""
    context = dut.CreateDefaultContext()
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.GetInputPort("tool_position").FixValue(context, [0.4, 0.0, 0.2])
    sent = []
    for k, command in enumerate(commands):
        context.SetTime(k * YAW_PERIOD)
        dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [command])
        context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
        sent.append(dut.GetOutputPort("sent_yaw_rate_command").Eval(context)[0])
    return np.array(sent), dut.GetOutputPort("yaw_safety_counts").Eval(context)


def test_a_step_yaw_rate_ramps_up_at_the_acceleration_limit_and_is_clipped_to_the_box():
    sent, counts = run_yaw(yaw_stage(), [5.0] * 10)
    np.testing.assert_allclose(sent[:6], YAW_STEP * np.arange(1, 7), atol=1e-12)  # 0.3 .. 1.8
    np.testing.assert_allclose(sent[6:], OMEGA_MAX)
    assert counts.tolist() == [0.0, 4.0, 6.0]  # acceleration during the ramp, then the box


def test_a_non_finite_yaw_rate_stops_the_turn_smoothly_and_is_counted():
    sent, counts = run_yaw(yaw_stage(), [0.9] * 3 + [math.nan] * 6 + [0.9] * 3)
    np.testing.assert_allclose(sent[:3], [0.3, 0.6, 0.9], atol=1e-12)
    np.testing.assert_allclose(sent[3:9], [0.6, 0.3, 0.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert counts[0] == 6.0
    np.testing.assert_allclose(sent[9:], [0.3, 0.6, 0.9], atol=1e-12)
    assert np.all(np.abs(np.diff(sent)) <= YAW_STEP + 1e-12)


def test_the_yaw_rate_output_is_what_the_update_sends():
    dut = yaw_stage()
    context = dut.CreateDefaultContext()
    dut.GetInputPort("tool_velocity_command").FixValue(context, np.zeros(3))
    dut.GetInputPort("tool_position").FixValue(context, [0.4, 0.0, 0.2])
    dut.GetInputPort("tool_yaw_rate_command").FixValue(context, [-3.0])
    safe = dut.GetOutputPort("safe_yaw_rate_command").Eval(context)[0]
    assert safe == pytest.approx(-YAW_STEP)
    context.SetDiscreteState(dut.EvalUniquePeriodicDiscreteUpdate(context))
    assert dut.GetOutputPort("sent_yaw_rate_command").Eval(context)[0] == safe
