"""AL-iLQR's guarantees as properties over many generated problems (issue 12, items 2-4).

- Whatever the problem and warm start, a solution reported ``converged`` is a KKT point of the
  problem (docs/solver.md, 'The problem'), by a residual computed here from the problem data alone (the cost
  and constraints written out again, the costate taken as the dynamics' multipliers).
- A NaN or infinity anywhere in the input gives ``invalid_input`` (the other problems of a batch
  are solved as if alone); a warm start holding one is ignored.
- No history in the answer: a warm start from the previous MPC step, with whatever penalty it
  carried, returns the same ``x*``, ``u*``, ``V_x``, ``V_xx`` (to 1e-8) as a cold solve.

The tolerances, stated once. The solver's own check at exit is ``‖∇_z(J + λᵀc)‖_∞ ≤ 1e-8`` on the
reduced gradient (u eliminated by the dynamics), ``max(c, 0) ≤ 1e-6``, ``|min(λ, −c)| ≤ 1e-6``
(:class:`~maples_drake.solver.al_ilqr.SolverOptions`). The test recomputes stationarity in the original
variables (x_1..x_N, u_0..u_{N-1}) with its own arithmetic, which differs from the solver's by
rounding (~1e-10 on gradients of O(1e3)); it allows 2e-8. Dual feasibility is exact (λ ≥ 0), the
dynamics hold to 1e-12.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from maples_drake.solver import al_ilqr
from maples_drake.solver.al_ilqr import ProblemBatch, SolverStatus, WarmStart, solve, solve_batch
from maples_drake.solver.examples import example_problem
from maples_drake.solver.ocp import Constraints, Problem

PROPERTY = settings(
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
MANY = settings(PROPERTY, max_examples=500)  # the main properties (each example ~2-5 ms)
STATIONARITY, VIOLATION, DYNAMICS = 2e-8, 1e-6, 1e-12
HOME = np.array([0.45, 0.0, 0.2])

# ---------------------------------------------------------------------------------------------
# Problems
# ---------------------------------------------------------------------------------------------


def vectors(n: int, low: float, high: float) -> st.SearchStrategy[np.ndarray]:
    return arrays(np.float64, n, elements=st.floats(low, high, allow_nan=False))


def rotation(q: np.ndarray) -> np.ndarray:
    """The rotation of a (not normalised, non-zero) quaternion."""
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def weight_matrix(rng: np.random.Generator, low: float, high: float) -> np.ndarray:
    """A symmetric matrix with eigenvalues in [low, high] about random axes."""
    axes = rotation(rng.normal(size=4))
    return axes @ np.diag(rng.uniform(low, high, 3)) @ axes.T


def reference(rng: np.random.Generator, horizon: int, dt: float):
    """x0 (3,) and a constant-acceleration operator reference x_d (N+1, 3), u_d (N, 3)."""
    x0 = HOME + rng.uniform(-0.05, 0.05, 3)
    start = x0 + rng.uniform(-0.03, 0.03, 3)
    velocity = rng.uniform(-0.5, 0.5, 3)
    acceleration = rng.uniform(-1.0, 1.0, 3)
    t = dt * np.arange(horizon + 1)[:, None]
    return x0, start + velocity * t + 0.5 * acceleration * t**2, velocity + acceleration * t[:-1]


def with_new_reference(problem: Problem, seed: int) -> Problem:
    """The same problem (weights, constraints) from another start along another reference."""
    x0, x_ref, u_ref = reference(np.random.default_rng(seed), problem.horizon, problem.dt)
    return replace(problem, x0=x0, x_ref=x_ref, u_ref=u_ref)


seeds = st.integers(0, 2**32 - 1)


@st.composite
def problems(draw, horizon: int | None = None, ellipsoid_offset: float = 0.0) -> Problem:
    """A random MAPLES problem: reference, 1-3 goals, weights Q, R, P about random axes, 0-2
    planes through the reference (x0 on the free side), 0-2 ellipsoids on it (x0 outside),
    maybe a speed box. Hypothesis draws the structure and a seed for the numbers.

    ellipsoid_offset: each obstacle's centre lies at least this many radii off the reference
    knot it sits by (so that the side to pass it on is clear)."""
    N = horizon or draw(st.integers(1, 25))
    dt = draw(st.floats(0.01, 0.05))
    num_goals, num_planes, num_ellipsoids = (draw(st.integers(low, 2)) for low in (1, 0, 0))
    u_max = draw(st.one_of(st.none(), st.floats(0.15, 1.0)))
    rng = np.random.default_rng(draw(seeds))
    x0, x_ref, u_ref = reference(rng, N, dt)
    goals = x_ref[rng.integers(0, N + 1, num_goals)] + rng.uniform(-0.05, 0.05, (num_goals, 3))
    rotations = np.stack([rotation(rng.normal(size=4)) for _ in range(num_goals)])
    normals = np.array([unit(rng) for _ in range(num_planes)]).reshape(-1, 3)
    offsets = np.einsum("kj,kj->k", normals, x_ref[rng.integers(1, N + 1, num_planes)])
    offsets = np.minimum(offsets + rng.uniform(-0.03, 0.03, num_planes), normals @ x0 - 1e-3)
    radii = rng.uniform(0.02, 0.06, (num_ellipsoids, 3))
    centers = x_ref[rng.integers(1, N + 1, num_ellipsoids)]
    for e in range(num_ellipsoids):
        distance = rng.uniform(ellipsoid_offset, max(ellipsoid_offset, 0.8))
        centers[e] = centers[e] + distance * radii[e] * unit(rng)
        scaled = np.linalg.norm((x0 - centers[e]) / radii[e])
        if scaled < 1.2:  # x0 outside: move the obstacle away from it
            centers[e] = x0 - (x0 - centers[e]) * 1.2 / scaled
    return Problem(
        dt=dt,
        x0=x0,
        x_ref=x_ref,
        u_ref=u_ref,
        goal_positions=goals,
        goal_rotations=rotations,
        Q=weight_matrix(rng, 1.0, 300.0),
        R=weight_matrix(rng, 0.1, 5.0),
        P=weight_matrix(rng, 0.0, 300.0),
        constraints=Constraints(
            plane_normals=normals,
            plane_offsets=offsets,
            ellipsoid_centers=centers,
            ellipsoid_radii=radii,
            u_max=u_max,
        ),
    )


def kind(problem: Problem) -> str:
    c = problem.constraints
    return "".join(
        name
        for name, present in (
            ("planes ", c.num_planes),
            ("ellipsoids ", c.num_ellipsoids),
            ("box", c.has_speed_box),
        )
        if present
    ).strip()


# ---------------------------------------------------------------------------------------------
# The KKT residual, from the problem data (docs/solver.md, 'The problem')
# ---------------------------------------------------------------------------------------------


def kkt_residual(problem: Problem, solution: al_ilqr.Solution) -> dict[str, float]:
    """Residuals of the KKT conditions of ``min J(x, u)`` s.t. ``x_{i+1} = x_i + dt u_i`` and
    ``c ≤ 0``, with the solution's multipliers λ and its costate ``V_{x,i+1}`` as the
    multiplier of the dynamics row that sets ``x_{i+1}``:

    - stationarity in u_i: ``2R(u_i − u_{d,i}) + ∂c_u/∂uᵀ λ_{u,i} + dt V_{x,i+1} = 0``;
    - stationarity in x_i (i = 1..N): ``∇ℓ_i + Σ λ_i ∇c_i − V_{x,i} + V_{x,i+1} = 0``
      (no ``V_{x,N+1}``);
    - primal ``max(c, 0)``, dual ``max(−λ, 0)``, complementarity ``max |min(λ, −c)|``, and the
      dynamics ``max |x_{i+1} − x_i − dt u_i|``.
    """
    c = problem.constraints
    x, u, V = solution.x, solution.u, solution.value_gradient
    N, dt = problem.horizon, problem.dt
    grad_x = np.zeros((N + 1, 3))
    for i in range(N + 1):
        distances = np.linalg.norm(problem.goal_positions - problem.x_ref[i], axis=1)
        j = int(np.argmin(distances))
        w = 1.0 / (1.0 + math.exp(problem.beta - problem.alpha * distances[j]))
        metric = problem.goal_rotations[j].T @ problem.P @ problem.goal_rotations[j]
        grad_x[i] = 2 * w * problem.Q @ (x[i] - problem.x_ref[i]) + 2 * (1 - w) * metric @ (
            x[i] - problem.goal_positions[j]
        )
    grad_u = 2 * (u - problem.u_ref) @ problem.R.T
    values, multipliers = [], []
    for k, (n, d) in enumerate(zip(c.plane_normals, c.plane_offsets, strict=True)):
        lam = solution.plane_multipliers[1:, k]
        grad_x[1:] -= lam[:, None] * n
        values.append(d - x[1:] @ n)
        multipliers.append(lam)
    for e, (o, r) in enumerate(zip(c.ellipsoid_centers, c.ellipsoid_radii, strict=True)):
        lam = solution.ellipsoid_multipliers[1:, e]
        grad_x[1:] -= lam[:, None] * 2 * (x[1:] - o) / r**2
        values.append(1 - (((x[1:] - o) / r) ** 2).sum(axis=1))
        multipliers.append(lam)
    if c.has_speed_box:
        lam = solution.speed_multipliers
        grad_u += lam[:, :3] - lam[:, 3:]
        values.extend([*(u - c.u_max).T, *(-u - c.u_max).T])
        multipliers.extend([*lam[:, :3].T, *lam[:, 3:].T])
    stationary_u = grad_u + dt * V[1:]
    stationary_x = grad_x[1:] - V[1:]
    stationary_x[:-1] += V[2:]
    value = np.concatenate(values) if values else np.zeros(0)
    lam = np.concatenate(multipliers) if multipliers else np.zeros(0)
    return {
        "stationarity": float(max(np.abs(stationary_u).max(), np.abs(stationary_x).max())),
        "primal": float(max(value.max(initial=0.0), 0.0)),
        "dual": float(max(-lam.min(initial=0.0), 0.0)),
        "complementarity": float(np.abs(np.minimum(lam, -value)).max(initial=0.0)),
        "dynamics": float(np.abs(x[1:] - x[:-1] - dt * u).max()),
    }


def assert_kkt_if_converged(problem: Problem, solution: al_ilqr.Solution) -> None:
    event(f"{kind(problem) or 'unconstrained'}: {solution.status}")
    if solution.status != SolverStatus.CONVERGED:
        return
    residual = kkt_residual(problem, solution)
    assert residual["stationarity"] <= STATIONARITY, residual
    assert residual["primal"] <= VIOLATION, residual
    assert residual["dual"] == 0.0, residual
    assert residual["complementarity"] <= VIOLATION, residual
    assert residual["dynamics"] <= DYNAMICS, residual
    assert solution.max_violation <= VIOLATION
    for name in ("x", "u", "value_gradient", "value_hessian"):
        assert np.all(np.isfinite(getattr(solution, name))), name


def as_warm_start(solution: al_ilqr.Solution, dt: float, penalty: float) -> WarmStart:
    """The MPC's warm start from a solution (one step shifted), with a given penalty."""
    lam = np.concatenate([solution.plane_multipliers, solution.ellipsoid_multipliers], axis=1)
    x_next = solution.x[-1] + dt * solution.u[-1]
    return WarmStart(
        x=np.vstack([solution.x[2:], x_next]),
        state_multipliers=np.vstack([lam[2:], lam[-1:]]),
        speed_multipliers=np.vstack(
            [solution.speed_multipliers[1:], solution.speed_multipliers[-1:]]
        ),
        penalty=np.array(penalty),
    )


@st.composite
def infeasible(draw, problem: Problem) -> tuple[Problem, float]:
    """The problem with constraints no point meets, and the least violation any point has.

    Either two parallel planes facing each other with a gap (every knot violates one of them by
    half the gap at least), or a plane ahead of x0 farther (by ``gap``) than the speed box lets
    knot 1 reach (``nᵀx_1 ≤ nᵀx0 + dt u_max ‖n‖₁``): violating the box by t gains ``dt t ‖n‖₁``,
    so the least of the largest violation is ``gap / (1 + dt ‖n‖₁)``."""
    c = problem.constraints
    rng = np.random.default_rng(draw(seeds))
    n = unit(rng)
    gap = draw(st.floats(0.01, 0.1))
    if draw(st.booleans()):
        d = n @ problem.x0 + rng.uniform(-0.05, 0.05)
        normals, offsets = np.vstack([c.plane_normals, n, -n]), np.r_[c.plane_offsets, d, -d + gap]
        walls = replace(c, plane_normals=normals, plane_offsets=offsets)
        return replace(problem, constraints=walls), gap / 2
    u_max = c.u_max if c.has_speed_box else draw(st.floats(0.15, 1.0))
    reach = problem.dt * u_max * np.abs(n).sum()
    ahead = replace(
        c,
        plane_normals=np.vstack([c.plane_normals, n]),
        plane_offsets=np.r_[c.plane_offsets, n @ problem.x0 + reach + gap],
        u_max=u_max,
    )
    return replace(problem, constraints=ahead), gap / (1 + problem.dt * np.abs(n).sum())


# ---------------------------------------------------------------------------------------------
# 1. "Converged" means a KKT point
# ---------------------------------------------------------------------------------------------


#: The penalty's growth per outer iteration φ: the method's 10 and the gentler 2
#: (``mpc.penalty_scaling``); every property holds for both.
SCALINGS = st.sampled_from([10.0, 2.0]).map(lambda phi: al_ilqr.SolverOptions(penalty_scaling=phi))


@MANY
@given(st.data())
def test_every_converged_solution_is_a_kkt_point(data) -> None:
    problem = data.draw(problems())
    options = data.draw(SCALINGS)
    cold = solve(problem, options)
    assert_kkt_if_converged(problem, cold)
    # A warm start from a previous random problem (same structure, another reference and start),
    # shifted as the MPC shifts it, with a large penalty: any guess, however poor.
    previous = with_new_reference(problem, data.draw(seeds))
    before = solve(previous, options)
    assert_kkt_if_converged(previous, before)
    if np.all(np.isfinite(before.x)):
        penalty = data.draw(st.sampled_from([al_ilqr.SolverOptions.penalty_initial, 1e6]))
        warm = solve(problem, options, as_warm_start(before, problem.dt, penalty))
        assert_kkt_if_converged(problem, warm)


@PROPERTY
@given(st.data())
def test_problems_with_no_feasible_point_are_never_reported_converged(data) -> None:
    problem, least_violation = data.draw(infeasible(data.draw(problems())))
    solution = solve(problem, data.draw(SCALINGS))
    event(str(solution.status))
    assert solution.status != SolverStatus.CONVERGED
    assert solution.status in (
        SolverStatus.NOT_FEASIBLE,
        SolverStatus.MAX_ITERATIONS,
        SolverStatus.LINE_SEARCH_FAILED,
    )
    assert solution.max_violation >= least_violation - 1e-9


#: Options that stop the iterations short: one to three Newton steps per outer iteration, one to
#: three outer iterations, or Newton steps ended early by a loose step tolerance.
SHORT = st.builds(
    al_ilqr.SolverOptions,
    max_inner_iterations=st.integers(1, 3),
    max_outer_iterations=st.integers(1, 3),
    step_tolerance=st.sampled_from([1e-12, 1e-6, 1e-4]),
)


@MANY
@given(st.data())
def test_an_iterate_stopped_short_is_not_reported_converged(data) -> None:
    # Stopped after a few Newton steps (or a few multiplier updates), the iterate is usually near
    # a KKT point but not at it: the stationarity test of the solver's KKT check is what keeps it
    # from being reported converged. Loosened a thousandfold, that test lets such iterates through
    # (residuals of 1e-7 to 1e-5 here), and this property fails.
    problem = data.draw(problems(ellipsoid_offset=data.draw(st.sampled_from([0.0, 0.5]))))
    # Curved constraints: with planes and the box only the active-set QP takes over an
    # unconverged end and lands on the exact KKT point.
    assume(problem.constraints.num_ellipsoids > 0)
    options = data.draw(SHORT)
    solution = solve(problem, options)
    if solution.status == SolverStatus.CONVERGED:
        event("converged")
    assert_kkt_if_converged(problem, solution)


@pytest.mark.parametrize(
    ("horizon", "inner", "outer", "step_tolerance"),
    [(20, 3, 2, 1e-6), (20, 5, 1, 1e-4), (50, 5, 2, 1e-4)],
)
def test_the_example_obstacle_stopped_short_is_feasible_but_not_converged(
    horizon, inner, outer, step_tolerance
) -> None:
    # The shipped obstacle example after a few Newton steps: feasible and complementary (residuals
    # computed here ≤ 1e-6) but not stationary (1e-7 to 8e-6): only the KKT check's stationarity
    # test can refuse it, and a thousandfold looser one would not.
    problem = example_problem("ellipsoid", horizon)
    options = al_ilqr.SolverOptions(
        max_inner_iterations=inner, max_outer_iterations=outer, step_tolerance=step_tolerance
    )
    solution = solve(problem, options)
    residual = kkt_residual(problem, solution)
    assert residual["primal"] <= VIOLATION and residual["complementarity"] <= VIOLATION
    assert 5 * STATIONARITY < residual["stationarity"] < 1e-5, residual
    assert solution.status == SolverStatus.MAX_ITERATIONS


@PROPERTY
@given(st.data())
def test_extreme_finite_input_is_never_converged_to_non_finite_numbers(data) -> None:
    # Finite but enormous numbers overflow inside the solver: the answer is then not
    # "converged" (numerical_failure or another status), and a converged answer is a KKT point.
    problem = data.draw(problems(horizon=data.draw(st.integers(1, 8))))
    scale = 10.0 ** data.draw(st.integers(100, 300))
    field = data.draw(st.sampled_from(["x0", "x_ref", "Q", "R", "P"]))
    problem = replace(problem, **{field: getattr(problem, field) * scale})
    solution = solve(problem)
    event(str(solution.status))
    if solution.status == SolverStatus.CONVERGED:
        for name in ("x", "u", "value_gradient", "value_hessian"):
            assert np.all(np.isfinite(getattr(solution, name))), name
        assert solution.max_violation <= VIOLATION


# ---------------------------------------------------------------------------------------------
# 2. Non-finite input is never "converged"
# ---------------------------------------------------------------------------------------------

BAD_NUMBERS = st.sampled_from([math.nan, math.inf, -math.inf])
#: Problem fields, and for the constraint set its arrays (``u_max`` NaN or -inf: +inf is no box).
PROBLEM_FIELDS = ("x0", "x_ref", "u_ref", "goal_positions", "goal_rotations", "Q", "R", "P")
CONSTRAINT_FIELDS = ("plane_normals", "plane_offsets", "ellipsoid_centers", "ellipsoid_radii")


@st.composite
def poisoned(draw) -> tuple[Problem, str]:
    """A random problem with one number (of any field) replaced by NaN or ±inf."""
    problem = draw(problems(horizon=draw(st.integers(1, 10))))
    bad = draw(BAD_NUMBERS)
    choices = [*PROBLEM_FIELDS, "alpha", "beta", "dt", "u_max"]
    choices += [f for f in CONSTRAINT_FIELDS if getattr(problem.constraints, f).size]
    name = draw(st.sampled_from(choices))
    if name in ("alpha", "beta", "dt"):
        return replace(problem, **{name: bad}), name
    if name == "u_max":
        return replace(
            problem,
            constraints=replace(
                problem.constraints, u_max=draw(st.sampled_from([math.nan, -math.inf]))
            ),
        ), name
    owner = problem.constraints if name in CONSTRAINT_FIELDS else problem
    array = np.array(getattr(owner, name), dtype=float)
    array.flat[draw(st.integers(0, array.size - 1))] = bad
    if owner is problem:
        return replace(problem, **{name: array}), name
    return replace(problem, constraints=replace(problem.constraints, **{name: array})), name


def assert_invalid(solution: al_ilqr.Solution) -> None:
    assert solution.status == SolverStatus.INVALID_INPUT
    for name in ("x", "u", "value_gradient", "value_hessian"):
        assert np.all(np.isnan(getattr(solution, name))), name
    for name in ("plane_multipliers", "ellipsoid_multipliers", "speed_multipliers"):
        assert np.all(getattr(solution, name) == 0.0), name
    assert math.isnan(solution.cost) and math.isnan(solution.max_violation)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@PROPERTY
@given(poisoned())
def test_a_nan_or_infinity_anywhere_gives_invalid_input(case) -> None:
    problem, name = case
    event(name)
    assert_invalid(solve(problem))


@PROPERTY
@given(st.data())
def test_in_a_batch_only_the_poisoned_problem_is_invalid(data) -> None:
    # Per-problem fields (start, reference, goals): the other problems are solved bit for bit as
    # if alone, in the serial and in the parallel kernel.
    problem = data.draw(problems(horizon=data.draw(st.integers(1, 10))))
    size = data.draw(st.sampled_from([3, al_ilqr._PARALLEL_BATCH]))
    others = [with_new_reference(problem, data.draw(seeds)) for _ in range(2)]
    batch_problems = [others[b % 2] for b in range(size)]
    bad = data.draw(st.integers(0, size - 1))
    name = data.draw(st.sampled_from(["x0", "x_ref", "u_ref", "goal_positions"]))
    array = np.array(getattr(problem, name), dtype=float)
    array.flat[data.draw(st.integers(0, array.size - 1))] = data.draw(BAD_NUMBERS)
    batch_problems[bad] = replace(problem, **{name: array})
    result = solve_batch(ProblemBatch.from_problems(batch_problems))
    alone = [solve(p) for p in others]
    for b in range(size):
        if b == bad:
            assert_invalid(result[b])
            continue
        expected = alone[b % 2]
        assert result[b].status == expected.status
        for field in ("x", "u", "value_gradient", "value_hessian", "speed_multipliers"):
            np.testing.assert_array_equal(getattr(result[b], field), getattr(expected, field))


@PROPERTY
@given(st.data())
def test_a_warm_start_holding_nan_is_ignored(data) -> None:
    problem = data.draw(problems(horizon=data.draw(st.integers(1, 10))))
    cold = solve(problem)
    N, S = problem.horizon, problem.constraints.num_planes + problem.constraints.num_ellipsoids
    guess = WarmStart(
        x=np.tile(problem.x0, (N, 1)),
        state_multipliers=np.zeros((N, S)),
        speed_multipliers=np.zeros((N, 6)),
    )
    which = data.draw(st.sampled_from(["x", "state_multipliers", "speed_multipliers"]))
    array = np.array(getattr(guess, which))
    assume(array.size > 0)
    bad = [math.nan, math.inf] + ([] if which == "x" else [-1.0])  # a multiplier must be ≥ 0
    array.flat[data.draw(st.integers(0, array.size - 1))] = data.draw(st.sampled_from(bad))
    assume(which != "speed_multipliers" or problem.constraints.has_speed_box)  # else unused
    warm = solve(problem, warm_start=dataclasses.replace(guess, **{which: array}))
    assert warm.status == cold.status
    np.testing.assert_array_equal(warm.x, cold.x)
    np.testing.assert_array_equal(warm.value_hessian, cold.value_hessian)


# ---------------------------------------------------------------------------------------------
# 3. No history in the answer
# ---------------------------------------------------------------------------------------------


def assert_same_answer(warm: al_ilqr.Solution, cold: al_ilqr.Solution) -> None:
    """x*, u*, V_x, V_xx to 1e-8 absolute (m, m/s, cost per m, cost per m²); observed: at most
    ~1e-15 m in x, ~1e-13 in u, ~1e-11 in V_x, ~1e-9 in V_xx (entries up to 1e5)."""
    for name in ("x", "u", "value_gradient", "value_hessian"):
        np.testing.assert_allclose(
            getattr(warm, name), getattr(cold, name), rtol=0, atol=1e-8, err_msg=name
        )


def active_set(solution: al_ilqr.Solution) -> tuple[np.ndarray, ...]:
    return tuple(
        getattr(solution, name) > 0.0
        for name in ("plane_multipliers", "ellipsoid_multipliers", "speed_multipliers")
    )


@MANY
@given(st.data())
def test_a_warm_started_mpc_step_returns_what_a_cold_solve_returns(data) -> None:
    # An MPC step: the previous step solved the window [0, N] of a longer reference; this one
    # solves [1, N+1] from (near) its x*_1, warm-started from its solution shifted one step, with
    # a large penalty carried along, as the MPC did past an obstacle (μ reached 1e6). With planes
    # and the box the problem is a strictly convex QP: one answer, which both solves must return.
    # With ellipsoids it is not convex and may have several local minima; a warm start may find
    # another than the cold solve's (the events count how often). Distinct local minima lie
    # centimetres apart; at the same one (the same active set, states within 0.1 mm) the answers
    # must agree to 1e-8.
    N = data.draw(st.integers(2, 25))
    long = data.draw(problems(horizon=N + 1, ellipsoid_offset=0.5))
    previous = replace(long, x_ref=long.x_ref[:-1], u_ref=long.u_ref[:-1])
    before = solve_batch(ProblemBatch.from_problems([previous]))
    assume(before.status[0] == SolverStatus.CONVERGED)
    x0 = before.x[0, 1] + data.draw(vectors(3, -0.005, 0.005))
    problem = replace(long, x0=x0, x_ref=long.x_ref[1:], u_ref=long.u_ref[1:])
    cold = solve(problem)
    assert_kkt_if_converged(problem, cold)
    grown = dataclasses.replace(before, penalty=np.array([1e6]))
    shifted = grown.shifted(problem.dt)  # what the MPC block passes on: μ restarts
    assert shifted.penalty is None
    explicit = dataclasses.replace(shifted, penalty=np.array([1e6]))  # μ = 1e6 carried anyway
    batch = ProblemBatch.from_problems([problem])
    convex = problem.constraints.num_ellipsoids == 0
    for warm_start in (shifted, explicit):
        warm = solve_batch(batch, warm_start=warm_start)[0]
        assert_kkt_if_converged(problem, warm)
        if not (cold.converged and warm.converged):
            continue
        same = np.abs(warm.x - cold.x).max() < 1e-4 and all(
            np.array_equal(a, b) for a, b in zip(active_set(warm), active_set(cold), strict=True)
        )
        if not convex:
            event("ellipsoids: " + ("same local minimum" if same else "another local minimum"))
        if convex or same:
            assert_same_answer(warm, cold)


@pytest.mark.parametrize("dt", [0.0, -0.02, 1e-300, 2.2e-311, math.nan, math.inf])
def test_a_step_without_a_finite_inverse_square_is_invalid_input(dt: float) -> None:
    # The Newton system divides by dt²: dt must be positive with 1/dt² finite (1e-300 underflows
    # dt² to zero; the fuzz test found 2.2e-311, which used to raise ZeroDivisionError).
    from maples_drake.solver.examples import example_problem

    assert_invalid(solve(replace(example_problem("plane"), dt=dt)))


def test_the_kernels_status_codes_are_the_statuses_in_order() -> None:
    from maples_drake.solver import al_ilqr_kernels as kernels

    codes = {
        kernels.CONVERGED: SolverStatus.CONVERGED,
        kernels.MAX_ITERATIONS: SolverStatus.MAX_ITERATIONS,
        kernels.NOT_FEASIBLE: SolverStatus.NOT_FEASIBLE,
        kernels.LINE_SEARCH_FAILED: SolverStatus.LINE_SEARCH_FAILED,
        kernels.INVALID_INPUT: SolverStatus.INVALID_INPUT,
        kernels.NUMERICAL_FAILURE: SolverStatus.NUMERICAL_FAILURE,
        kernels.DEADLINE: SolverStatus.DEADLINE,
    }
    assert [codes[k] for k in sorted(codes)] == list(SolverStatus)
