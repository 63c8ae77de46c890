"""The MAPLES optimal control problem as a Drake ``MathematicalProgram`` (reference formulation).

This is the independent answer that the AL-iLQR tests compare against and that ``bench`` times. It
shares only the problem data and the goal-weight selection (:meth:`Problem.stage_terms`, eq. 2) with
the solver; the cost, the dynamics and the constraints are written out again here, directly from
docs/solver.md, 'The problem'.

Notation (docs/solver.md, 'Symbols and conventions'): knots ``i = 0..N``, ``x_0`` fixed to ``problem.x0``.

- Decision variables: ``x_1..x_N`` (N, 3) and ``u_0..u_{N-1}`` (N, 3).
- Dynamics ``x_{i+1} − x_i − dt u_i = 0`` (``x_1 − dt u_0 = x_0``): N linear equalities of 3 rows.
- Cost (eq. 1, ``‖v‖²_M = vᵀMv``, no ½): at every knot ``w_i ‖x_i − x_{d,i}‖²_Q +
  (1 − w_i) ‖x_i − g*_i‖²_P̃ᵢ`` with ``P̃_i = R*_iᵀ P R*_i``, and at every stage
  ``‖u_i − u_{d,i}‖²_R``. The constant terms are kept, and so is the state cost of knot 0 (a
  constant, since ``x_0`` is fixed), so that the program's optimal cost *is* ``J``.
- Planes ``nᵀx_i ≥ d`` (linear) and ellipsoids ``‖diag(1/r)(x_i − o)‖² ≥ 1`` (non-convex quadratic;
  IPOPT only) at knots 1..N; the speed box ``−u_max ≤ u_i ≤ u_max`` as bounding boxes on ``u``.

Multipliers follow the solver's convention ``c ≤ 0``, ``λ ≥ 0`` (docs/solver.md, 'The problem'): Drake reports
shadow prices (``∂J*/∂bound``), which for the lower bounds ``nᵀx ≥ d`` and ``‖·‖² ≥ 1`` are exactly
``λ``; a speed-box dual is split by sign into ``[u − u_max, −u − u_max]``. The costate ``V_x,i`` is
the shadow price of the dynamics row that sets ``x_i`` (``i ≥ 1``), and
``V_x,0 = ∂ℓ_0/∂x(x_0) + V_x,1`` (``A = I``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import (
    Binding,
    BoundingBoxConstraint,
    ClarabelSolver,
    IpoptSolver,
    LinearConstraint,
    LinearEqualityConstraint,
    MathematicalProgram,
    MathematicalProgramResult,
    OsqpSolver,
    QuadraticConstraint,
    SolverInterface,
    SolverOptions,
)

from maples_drake.solver.ocp import Problem

#: The Drake solvers :func:`solve_with` knows, by name.
SOLVERS = ("clarabel", "osqp", "ipopt")


@dataclass(frozen=True)
class ReferenceSolution:
    """A solution of the Drake program, in the shapes of :class:`maples_drake.solver.al_ilqr.Solution`.

    Attributes:
        x: (N+1, 3) states, ``x[0] = problem.x0``.
        u: (N, 3) controls.
        cost: the optimal cost ``J`` reported by the solver (constants included).
        value_gradient: (N+1, 3) costate ``V_x,i`` from the dynamics duals.
        plane_multipliers: (N+1, K) ``λ ≥ 0`` of ``d − nᵀx ≤ 0``; row 0 is zero.
        ellipsoid_multipliers: (N+1, E) ``λ ≥ 0`` of ``1 − ‖diag(1/r)(x − o)‖² ≤ 0``; row 0 zero.
        speed_multipliers: (N, 6) ``λ ≥ 0`` of ``[u − u_max, −u − u_max]`` (zeros without a box).
        max_violation: largest constraint (and dynamics) violation of ``(x, u)``, ≥ 0.
        success: whether Drake reports the solve a success.
        solver: "clarabel", "osqp" or "ipopt".
        solution_result: Drake's ``SolutionResult`` name.
        solve_ms: wall time of ``solver.Solve(prog)`` in milliseconds.
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    value_gradient: np.ndarray
    plane_multipliers: np.ndarray
    ellipsoid_multipliers: np.ndarray
    speed_multipliers: np.ndarray
    max_violation: float
    success: bool
    solver: str
    solution_result: str
    solve_ms: float


@dataclass
class OcpProgram:
    """The program of one :class:`Problem` with handles to its variables and constraints.

    Attributes:
        problem: the problem this program encodes.
        prog: the Drake program.
        x: (N, 3) decision variables ``x_1..x_N``.
        u: (N, 3) decision variables ``u_0..u_{N-1}``.
        dynamics: N bindings; ``dynamics[i]`` is ``x_{i+1} − x_i − dt u_i = 0`` (3 rows).
        planes: N bindings (or empty without planes); ``planes[i]`` is the K rows at knot ``i+1``.
        ellipsoids: N lists of E bindings; ``ellipsoids[i][e]`` is obstacle ``e`` at knot ``i+1``.
        speed_box: N bindings (or empty without a box); ``speed_box[i]`` bounds ``u_i``.
        knot0_cost: the state cost of knot 0, ``ℓ_0`` at the fixed ``x_0`` (in the program too).
        knot0_cost_gradient: (3,) ``∂ℓ_0/∂x`` at ``x_0`` (for ``V_x,0``).
    """

    problem: Problem
    prog: MathematicalProgram
    x: np.ndarray
    u: np.ndarray
    dynamics: list[Binding[LinearEqualityConstraint]]
    planes: list[Binding[LinearConstraint]]
    ellipsoids: list[list[Binding[QuadraticConstraint]]]
    speed_box: list[Binding[BoundingBoxConstraint]]
    knot0_cost: float
    knot0_cost_gradient: np.ndarray

    @property
    def horizon(self) -> int:
        return len(self.u)

    @property
    def is_convex(self) -> bool:
        """True without ellipsoids: then the program is a convex QP (Clarabel, OSQP)."""
        return not any(self.ellipsoids)

    # -- initial guess ------------------------------------------------------------------------

    def initial_guess(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Decision-variable vector for ``Solve`` from states and controls.

        Args:
            x: (N+1, 3) states including ``x_0`` (ignored), or (N, 3) states ``x_1..x_N``.
            u: (N, 3) controls.

        Returns:
            (prog.num_vars(),) vector in the program's variable order.
        """
        x = np.asarray(x, dtype=float)
        if len(x) == self.horizon + 1:
            x = x[1:]
        guess = np.zeros(self.prog.num_vars())
        self.prog.SetDecisionVariableValueInVector(self.x, x, guess)
        self.prog.SetDecisionVariableValueInVector(self.u, np.asarray(u, dtype=float), guess)
        return guess

    # -- extraction ---------------------------------------------------------------------------

    def states(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N+1, 3) states, ``x_0`` first."""
        return np.vstack([self.problem.x0, result.GetSolution(self.x)])

    def controls(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N, 3) controls."""
        return np.asarray(result.GetSolution(self.u), dtype=float).reshape(self.horizon, 3)

    def cost(self, result: MathematicalProgramResult) -> float:
        """Optimal cost ``J`` (eq. 1 summed over the horizon, constants included)."""
        return float(result.get_optimal_cost())

    def plane_multipliers(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N+1, K) plane multipliers ``λ ≥ 0``; row 0 (the fixed ``x_0``) is zero."""
        K = self.problem.constraints.num_planes
        out = np.zeros((self.horizon + 1, K))
        for i, binding in enumerate(self.planes):
            out[i + 1] = result.GetDualSolution(binding)
        return out

    def ellipsoid_multipliers(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N+1, E) ellipsoid multipliers ``λ ≥ 0``; row 0 is zero."""
        E = self.problem.constraints.num_ellipsoids
        out = np.zeros((self.horizon + 1, E))
        for i, bindings in enumerate(self.ellipsoids):
            for e, binding in enumerate(bindings):
                out[i + 1, e] = result.GetDualSolution(binding)[0]
        return out

    def speed_multipliers(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N, 6) multipliers of ``[u − u_max, −u − u_max]`` (zeros without a speed box).

        Drake's bounding-box dual is the shadow price: ≤ 0 where the upper bound is active,
        ≥ 0 where the lower bound is.
        """
        out = np.zeros((self.horizon, 6))
        for i, binding in enumerate(self.speed_box):
            dual = np.asarray(result.GetDualSolution(binding), dtype=float)
            out[i, :3] = np.maximum(-dual, 0.0)
            out[i, 3:] = np.maximum(dual, 0.0)
        return out

    def value_gradient(self, result: MathematicalProgramResult) -> np.ndarray:
        """(N+1, 3) costate ``V_x,i = ∂J*/∂x_i`` from the shadow prices of the dynamics."""
        out = np.zeros((self.horizon + 1, 3))
        for i, binding in enumerate(self.dynamics):
            out[i + 1] = result.GetDualSolution(binding)
        out[0] = self.knot0_cost_gradient + out[1]
        return out

    def max_violation(self, x: np.ndarray, u: np.ndarray) -> float:
        """Largest violation of the dynamics and constraints by ``x`` (N+1, 3) and ``u`` (N, 3)."""
        p, c = self.problem, self.problem.constraints
        violations = [0.0, float(np.abs(x[1:] - x[:-1] - p.dt * u).max(initial=0.0))]
        knots = x[1:]
        if c.num_planes:
            violations.append(float((c.plane_offsets - knots @ c.plane_normals.T).max()))
        if c.num_ellipsoids:
            scaled = (knots[:, None, :] - c.ellipsoid_centers) / c.ellipsoid_radii
            violations.append(float((1.0 - (scaled**2).sum(-1)).max()))
        if c.has_speed_box:
            violations.append(float((np.abs(u) - c.u_max).max()))
        return max(violations)

    def extract(
        self, result: MathematicalProgramResult, *, solver: str = "", solve_ms: float = np.nan
    ) -> ReferenceSolution:
        """Everything of :class:`ReferenceSolution` from a solved ``result``."""
        x, u = self.states(result), self.controls(result)
        return ReferenceSolution(
            x=x,
            u=u,
            cost=self.cost(result),
            value_gradient=self.value_gradient(result),
            plane_multipliers=self.plane_multipliers(result),
            ellipsoid_multipliers=self.ellipsoid_multipliers(result),
            speed_multipliers=self.speed_multipliers(result),
            max_violation=self.max_violation(x, u),
            success=result.is_success(),
            solver=solver,
            solution_result=result.get_solution_result().name,
            solve_ms=solve_ms,
        )

    # -- solving ------------------------------------------------------------------------------

    def solve(
        self,
        solver: str = "clarabel",
        initial_guess: tuple[np.ndarray, np.ndarray] | None = None,
        tight: bool = True,
    ) -> ReferenceSolution:
        """Solves the program with one of :data:`SOLVERS`; see :func:`solve_with`."""
        if solver != "ipopt" and not self.is_convex:
            raise ValueError(
                f"solver {solver!r} cannot take the (non-convex) ellipsoid constraints; use 'ipopt'"
            )
        engine, options = make_solver(solver, tight=tight)
        if initial_guess is None:
            initial_guess = (self.problem.x_ref, self.problem.u_ref)
        guess = self.initial_guess(*initial_guess)
        start = time.perf_counter()
        result = engine.Solve(self.prog, guess, options)
        solve_ms = 1e3 * (time.perf_counter() - start)
        return self.extract(result, solver=solver, solve_ms=solve_ms)


def make_solver(name: str, tight: bool = True) -> tuple[SolverInterface, SolverOptions]:
    """A Drake solver and its options.

    Args:
        name: "clarabel", "osqp" or "ipopt".
        tight: tolerances near machine precision (for tests); otherwise the solver's defaults (as
            Drake ships them, what ``bench`` times).

    Returns:
        (solver, options) for ``solver.Solve(prog, initial_guess, options)``.
    """
    options = SolverOptions()
    if name == "clarabel":
        solver = ClarabelSolver()
        tight_options = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12}
    elif name == "osqp":
        solver = OsqpSolver()
        tight_options = {"eps_abs": 1e-12, "eps_rel": 1e-12, "max_iter": 200_000, "polishing": 1}
    elif name == "ipopt":
        solver = IpoptSolver()
        # Ipopt prints a banner on stdout unless told not to ("sb").
        options.SetOption(solver.id(), "print_level", 0)
        options.SetOption(solver.id(), "sb", "yes")
        tight_options = {"tol": 1e-12, "constr_viol_tol": 1e-12, "max_iter": 1000}
    else:
        raise ValueError(f"unknown solver {name!r}; expected one of {SOLVERS}")
    if tight:
        for key, value in tight_options.items():
            options.SetOption(solver.id(), key, value)
    return solver, options


def build_program(problem: Problem) -> OcpProgram:
    """The problem (docs/solver.md, 'The problem') as a ``MathematicalProgram`` (see the module docstring)."""
    N, dt = problem.horizon, float(problem.dt)
    x0 = np.asarray(problem.x0, dtype=float)
    x_ref = np.asarray(problem.x_ref, dtype=float)
    u_ref = np.asarray(problem.u_ref, dtype=float)
    Q = _symmetric(problem.Q)
    R = _symmetric(problem.R)
    terms = problem.stage_terms()
    constraints = problem.constraints

    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(N, 3, "x")  # x_1..x_N
    u = prog.NewContinuousVariables(N, 3, "u")  # u_0..u_{N-1}

    # State cost per knot: w‖x − x_d‖²_Q + (1 − w)‖x − g‖²_P̃ = xᵀHx − 2hᵀx + c.
    hessians, linears, constants = [], [], []
    for i in range(N + 1):
        w = float(terms.weight[i])
        P_goal = _symmetric(terms.goal_metric[i])
        g = np.asarray(terms.goal[i], dtype=float)
        hessians.append(w * Q + (1.0 - w) * P_goal)
        linears.append(w * Q @ x_ref[i] + (1.0 - w) * P_goal @ g)
        constants.append(w * x_ref[i] @ Q @ x_ref[i] + (1.0 - w) * g @ P_goal @ g)
    H0, h0, c0 = hessians[0], linears[0], constants[0]
    knot0_cost = float(x0 @ H0 @ x0 - 2.0 * h0 @ x0 + c0)
    knot0_cost_gradient = 2.0 * (H0 @ x0 - h0)
    for i in range(1, N + 1):
        prog.AddQuadraticCost(
            2.0 * hessians[i], -2.0 * linears[i], constants[i], x[i - 1], is_convex=True
        )
    # Control cost per stage: ‖u − u_d‖²_R; the constant knot-0 state cost rides on stage 0.
    for i in range(N):
        constant = u_ref[i] @ R @ u_ref[i] + (knot0_cost if i == 0 else 0.0)
        prog.AddQuadraticCost(2.0 * R, -2.0 * R @ u_ref[i], constant, u[i], is_convex=True)

    # Dynamics x_{i+1} − x_i − dt u_i = 0.
    eye = np.eye(3)
    dynamics = [
        prog.AddLinearEqualityConstraint(np.hstack([eye, -dt * eye]), x0, np.hstack([x[0], u[0]]))
    ]
    step = np.hstack([eye, -eye, -dt * eye])
    for i in range(1, N):
        dynamics.append(
            prog.AddLinearEqualityConstraint(step, np.zeros(3), np.hstack([x[i], x[i - 1], u[i]]))
        )

    planes = []
    if constraints.num_planes:
        normals = np.asarray(constraints.plane_normals, dtype=float)
        offsets = np.asarray(constraints.plane_offsets, dtype=float)
        upper = np.full(len(offsets), np.inf)
        planes = [prog.AddLinearConstraint(normals, offsets, upper, x[i]) for i in range(N)]

    ellipsoids: list[list[Binding[QuadraticConstraint]]] = [[] for _ in range(N)]
    for center, radii in zip(
        constraints.ellipsoid_centers, constraints.ellipsoid_radii, strict=True
    ):
        # ‖D(x − o)‖² = ½ xᵀ(2D²)x + (−2D²o)ᵀx + oᵀD²o ≥ 1, D = diag(1/r).
        D2 = np.diag(1.0 / np.asarray(radii, dtype=float) ** 2)
        o = np.asarray(center, dtype=float)
        lower = 1.0 - o @ D2 @ o
        for i in range(N):
            ellipsoids[i].append(
                prog.AddQuadraticConstraint(
                    2.0 * D2,
                    -2.0 * D2 @ o,
                    lower,
                    np.inf,
                    x[i],
                    QuadraticConstraint.HessianType.kPositiveSemidefinite,
                )
            )

    speed_box = []
    if constraints.has_speed_box:
        bound = np.full(3, float(constraints.u_max))
        speed_box = [prog.AddBoundingBoxConstraint(-bound, bound, u[i]) for i in range(N)]

    return OcpProgram(
        problem=problem,
        prog=prog,
        x=x,
        u=u,
        dynamics=dynamics,
        planes=planes,
        ellipsoids=ellipsoids,
        speed_box=speed_box,
        knot0_cost=knot0_cost,
        knot0_cost_gradient=knot0_cost_gradient,
    )


def solve_with(
    problem: Problem,
    solver: str = "clarabel",
    initial_guess: tuple[np.ndarray, np.ndarray] | None = None,
    tight: bool = True,
) -> ReferenceSolution:
    """Builds and solves the reference program.

    Args:
        problem: the problem.
        solver: "clarabel" or "osqp" (convex QPs: no ellipsoids) or "ipopt" (any).
        initial_guess: ``(x, u)`` with x (N+1, 3) or (N, 3) and u (N, 3); default the reference
            ``(x_ref, u_ref)``. Only IPOPT uses it (Drake's Clarabel and OSQP ignore guesses).
        tight: tolerances near machine precision (see :func:`make_solver`).
    """
    return build_program(problem).solve(solver, initial_guess=initial_guess, tight=tight)


def _symmetric(M: np.ndarray) -> np.ndarray:
    """``(M + Mᵀ)/2``: the part of ``M`` that ``vᵀMv`` sees."""
    M = np.asarray(M, dtype=float)
    return 0.5 * (M + M.T)
