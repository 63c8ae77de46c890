"""The 4-D MAPLES problem (state ``(x, ψ)``, control ``(u, ω)``) as one Drake
``MathematicalProgram``: the independent answer for the yaw solver's tests and ``bench``.

It shares only the problem data with the solver — the position's goal selection
(:meth:`maples_drake.solver.ocp.Problem.stage_terms`, eq. 2) and the yaw's fixed branches
(:class:`maples_drake.solver.ocp_yaw.YawProblem`: ``ψ_d`` moved by whole turns, ``γ_i``) — and writes
the cost, dynamics and constraints out again, as *one* problem in 4-D variables, without using
that the yaw decouples from the position (notation of :mod:`maples_drake.solver.ocp_yaw`):

- Decision variables ``X_1..X_N`` (N, 4), ``X = (x, ψ)``, and ``U_0..U_{N−1}`` (N, 4),
  ``U = (u, ω)``; ``X_0 = (x_0, ψ_0)`` fixed.
- Dynamics ``X_{i+1} − X_i − δt U_i = 0``: N linear equalities of 4 rows.
- Cost per knot ``(X − X_{d,i})ᵀ W_i (X − X_{d,i}) + (X − G_i)ᵀ M_i (X − G_i)`` with the 4×4
  ``W_i = w_i diag(Q, q)``, ``M_i = (1 − w_i) diag(P̃_i, p)``, ``X_{d,i} = (x_{d,i}, ψ_{d,i})``,
  ``G_i = (g*_i, γ_i)``; per stage ``(U − U_{d,i})ᵀ diag(R, r) (U − U_{d,i})``. The constant
  terms and the fixed knot 0 are kept, so that the optimal cost *is* ``J``.
- Planes on the position part of ``X_1..X_N``; the speed box and the yaw-rate box together as one
  bounding box on ``U`` (ellipsoids are not written here: the yaw tests and the bench use the
  convex problems).

Multipliers and costate as in :mod:`maples_drake.solver.drake_ocp` (shadow prices; ``V_0 = ∂ℓ_0/∂X +
V_1``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import MathematicalProgram, MathematicalProgramResult

from maples_drake.solver.drake_ocp import make_solver
from maples_drake.solver.ocp import Problem
from maples_drake.solver.ocp_yaw import YawProblem


@dataclass(frozen=True)
class PoseReferenceSolution:
    """A solution of the 4-D program.

    Attributes:
        x: (N+1, 4) ``(x, ψ)``, row 0 the fixed start. u: (N, 4) ``(u, ω)``.
        cost: the optimal cost J (constants included).
        value_gradient: (N+1, 4) costate from the dynamics duals.
        speed_multipliers: (N, 6) ``λ ≥ 0`` of ``[u − u_max, −u − u_max]`` (zeros without a box).
        rate_multipliers: (N, 2) ``λ ≥ 0`` of ``[ω − ω_max, −ω − ω_max]`` (zeros without a box).
        plane_multipliers: (N+1, K), row 0 zero.
        success, solver, solution_result, solve_ms: as :class:`maples_drake.solver.drake_ocp.ReferenceSolution`.
    """

    x: np.ndarray
    u: np.ndarray
    cost: float
    value_gradient: np.ndarray
    speed_multipliers: np.ndarray
    rate_multipliers: np.ndarray
    plane_multipliers: np.ndarray
    success: bool
    solver: str
    solution_result: str
    solve_ms: float


@dataclass
class PoseProgram:
    """The 4-D program with handles to its variables and constraints."""

    prog: MathematicalProgram
    X: np.ndarray  # (N, 4) decision variables X_1..X_N
    U: np.ndarray  # (N, 4) decision variables U_0..U_{N-1}
    X0: np.ndarray  # (4,) the fixed start
    dynamics: list
    planes: list
    box: list
    knot0_cost_gradient: np.ndarray  # (4,)
    has_speed_box: bool
    has_rate_box: bool

    def solve(self, solver: str = "clarabel", tight: bool = True) -> PoseReferenceSolution:
        """Solves with Clarabel or OSQP (:func:`maples_drake.solver.drake_ocp.make_solver`)."""
        engine, options = make_solver(solver, tight=tight)
        start = time.perf_counter()
        result = engine.Solve(self.prog, None, options)
        solve_ms = 1e3 * (time.perf_counter() - start)
        return self.extract(result, solver=solver, solve_ms=solve_ms)

    def extract(
        self, result: MathematicalProgramResult, *, solver: str = "", solve_ms: float = np.nan
    ) -> PoseReferenceSolution:
        N = len(self.U)
        x = np.vstack([self.X0, result.GetSolution(self.X)])
        u = np.asarray(result.GetSolution(self.U), dtype=float).reshape(N, 4)
        costate = np.zeros((N + 1, 4))
        for i, binding in enumerate(self.dynamics):
            costate[i + 1] = result.GetDualSolution(binding)
        costate[0] = self.knot0_cost_gradient + costate[1]
        speed, rate = np.zeros((N, 6)), np.zeros((N, 2))
        for i, binding in enumerate(self.box):
            dual = np.asarray(result.GetDualSolution(binding), dtype=float)  # (4,) shadow prices
            upper, lower = np.maximum(-dual, 0.0), np.maximum(dual, 0.0)
            if self.has_speed_box:
                speed[i, :3], speed[i, 3:] = upper[:3], lower[:3]
            if self.has_rate_box:
                rate[i] = upper[3], lower[3]
        K = len(self.planes[0].evaluator().lower_bound()) if self.planes else 0
        planes = np.zeros((N + 1, K))
        for i, binding in enumerate(self.planes):
            planes[i + 1] = result.GetDualSolution(binding)
        return PoseReferenceSolution(
            x=x,
            u=u,
            cost=float(result.get_optimal_cost()),
            value_gradient=costate,
            speed_multipliers=speed,
            rate_multipliers=rate,
            plane_multipliers=planes,
            success=result.is_success(),
            solver=solver,
            solution_result=result.get_solution_result().name,
            solve_ms=solve_ms,
        )


def build_pose_program(problem: Problem, yaw: YawProblem) -> PoseProgram:
    """The 4-D problem as one program (module docstring). ``yaw.weight`` must be the position's
    goal weight; the ellipsoids of ``problem`` are not supported here."""
    if problem.constraints.num_ellipsoids:
        raise ValueError("build_pose_program: ellipsoids are not written in the 4-D program")
    N, dt = problem.horizon, float(problem.dt)
    terms = problem.stage_terms()
    yw = yaw.weights
    Q = _symmetric(problem.Q)
    R4 = _block(_symmetric(problem.R), yw.r)
    X_ref = np.column_stack([problem.x_ref, yaw.psi_ref])  # (N+1, 4)
    U_ref = np.column_stack([problem.u_ref, yaw.omega_ref])  # (N, 4)
    X0 = np.append(np.asarray(problem.x0, dtype=float), yaw.psi0)

    prog = MathematicalProgram()
    X = prog.NewContinuousVariables(N, 4, "X")
    U = prog.NewContinuousVariables(N, 4, "U")

    # Per knot: (X − X_d)ᵀ W (X − X_d) + (X − G)ᵀ M (X − G) = XᵀHX − 2hᵀX + c.
    knot0_cost, knot0_gradient = 0.0, np.zeros(4)
    for i in range(N + 1):
        w = float(terms.weight[i])
        W = w * _block(Q, yw.q)
        M = (1.0 - w) * _block(_symmetric(terms.goal_metric[i]), yw.p)
        G = np.append(terms.goal[i], yaw.goal[i])
        H = W + M
        h = W @ X_ref[i] + M @ G
        c = X_ref[i] @ W @ X_ref[i] + G @ M @ G
        if i == 0:
            knot0_cost = float(X0 @ H @ X0 - 2.0 * h @ X0 + c)
            knot0_gradient = 2.0 * (H @ X0 - h)
        else:
            prog.AddQuadraticCost(2.0 * H, -2.0 * h, c, X[i - 1], is_convex=True)
    for i in range(N):
        constant = U_ref[i] @ R4 @ U_ref[i] + (knot0_cost if i == 0 else 0.0)
        prog.AddQuadraticCost(2.0 * R4, -2.0 * R4 @ U_ref[i], constant, U[i], is_convex=True)

    eye = np.eye(4)
    dynamics = [
        prog.AddLinearEqualityConstraint(np.hstack([eye, -dt * eye]), X0, np.hstack([X[0], U[0]]))
    ]
    for i in range(1, N):
        dynamics.append(
            prog.AddLinearEqualityConstraint(
                np.hstack([eye, -eye, -dt * eye]), np.zeros(4), np.hstack([X[i], X[i - 1], U[i]])
            )
        )

    planes = []
    c = problem.constraints
    if c.num_planes:
        normals = np.asarray(c.plane_normals, dtype=float)
        offsets = np.asarray(c.plane_offsets, dtype=float)
        upper = np.full(len(offsets), np.inf)
        planes = [prog.AddLinearConstraint(normals, offsets, upper, X[i, :3]) for i in range(N)]

    box = []
    has_speed, has_rate = c.has_speed_box, yw.omega_max is not None
    if has_speed or has_rate:
        bound = np.array(
            [c.u_max if has_speed else np.inf] * 3 + [yw.omega_max if has_rate else np.inf],
            dtype=float,
        )
        box = [prog.AddBoundingBoxConstraint(-bound, bound, U[i]) for i in range(N)]
    return PoseProgram(
        prog=prog,
        X=X,
        U=U,
        X0=X0,
        dynamics=dynamics,
        planes=planes,
        box=box,
        knot0_cost_gradient=knot0_gradient,
        has_speed_box=has_speed,
        has_rate_box=has_rate,
    )


def solve_pose_with(
    problem: Problem, yaw: YawProblem, solver: str = "clarabel", tight: bool = True
) -> PoseReferenceSolution:
    """Builds and solves the 4-D program (Clarabel or OSQP)."""
    return build_pose_program(problem, yaw).solve(solver, tight=tight)


def _block(A: np.ndarray, a: float) -> np.ndarray:
    """``diag(A, a)``: the 3×3 position block and the scalar yaw entry."""
    out = np.zeros((4, 4))
    out[:3, :3] = A
    out[3, 3] = float(a)
    return out


def _symmetric(M: np.ndarray) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    return 0.5 * (M + M.T)
