"""The MPC step's QP handed to other QP solvers through their own APIs, for ``bench``'s ``mpc``.

With planes and the speed box only, the point-mass OCP is a convex QP. Eliminating the states by
the dynamics (``x_i = x_0 + δt Σ_{k<i} u_k``) leaves the condensed QP in ``z = (u_0, …, u_{N-1})``

    min ½ zᵀ H z + fᵀ z   s.t.   lower ≤ A z ≤ upper (the planes),  −u_max ≤ z ≤ u_max (the box)

with ``H = Sᵀ blkdiag(H_i) S + blkdiag(2R)``, ``H_i = 2 (w_i Q + (1 − w_i) P̃_i)``: what
:func:`condensed_qp` builds from the problem data (its answer is checked against Clarabel's on
Drake's program in every bench run). Each peer gets its best short of knowing the answer: the
matrices are built outside the timed region and the timed call is the solve alone after a setup
(OSQP keeps its factorisation, PIQP and ProxQP their workspaces; DAQP's one-call API factors ``H``
inside the call). Every solve starts cold, as the timed AL-iLQR call does: a warm start from the
solver's own answer to the same problem would take no iteration at all and time nothing an MPC
step does. The peers are optional (the ``bench`` extra); one that is not installed is reported
as missing and the rest still run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from maples_drake.solver.ocp import Problem

#: The peers' tolerances: tight, so that every answer can be compared with Clarabel's to 1e-7.
PEER_TOLERANCE = 1e-9
PEERS = ("daqp", "piqp", "proxqp", "osqp")


@dataclass(frozen=True)
class CondensedQP:
    """``min ½ zᵀHz + fᵀz`` s.t. ``lower ≤ A z ≤ upper`` and ``|z| ≤ u_max`` (z = u flattened).

    Attributes:
        H: (3N, 3N). f: (3N,). A: (m, 3N) plane rows. lower, upper: (m,) (upper is +inf).
        u_max: the speed box or None.
    """

    H: np.ndarray
    f: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    u_max: float | None

    @property
    def size(self) -> int:
        return self.H.shape[0]


def condensed_qp(problem: Problem) -> CondensedQP:
    """The condensed QP of a problem with planes and the speed box (module docstring)."""
    c = problem.constraints
    if c.num_ellipsoids:
        raise ValueError("condensed_qp: an ellipsoid is not a convex constraint")
    N, dt = problem.horizon, problem.dt
    terms = problem.stage_terms()
    w = terms.weight[:, None, None]  # (N+1, 1, 1)
    hessians = 2.0 * (w * problem.Q + (1.0 - w) * terms.goal_metric)  # (N+1, 3, 3)
    gradients = -2.0 * (
        terms.weight[:, None] * (problem.x_ref @ problem.Q.T)
        + (1.0 - terms.weight[:, None]) * np.einsum("nij,nj->ni", terms.goal_metric, terms.goal)
    )  # (N+1, 3): ∇ℓ_i(x) = H_i x + gradients_i
    S = dt * np.kron(np.tril(np.ones((N, N))), np.eye(3))  # x_{1..N} = S z + x0
    Hx = np.zeros((3 * N, 3 * N))
    for i in range(N):
        Hx[3 * i : 3 * i + 3, 3 * i : 3 * i + 3] = hessians[i + 1]
    x0 = np.tile(problem.x0, N)
    H = S.T @ Hx @ S + np.kron(np.eye(N), 2.0 * problem.R)
    H = 0.5 * (H + H.T)
    f = S.T @ (Hx @ x0 + gradients[1:].ravel()) - (2.0 * problem.u_ref @ problem.R.T).ravel()
    rows, lower = [], []
    for n, d in zip(c.plane_normals, c.plane_offsets, strict=True):  # nᵀ x_i ≥ d
        for i in range(N):
            rows.append(n @ S[3 * i : 3 * i + 3])
            lower.append(d - n @ problem.x0)
    A = np.array(rows).reshape(-1, 3 * N)
    lower_array = np.array(lower, dtype=float)
    return CondensedQP(H, f, A, lower_array, np.full_like(lower_array, np.inf), c.u_max)


def _with_box(qp: CondensedQP) -> tuple[np.ndarray, np.ndarray]:
    n = qp.size
    bound = np.inf if qp.u_max is None else qp.u_max
    return np.full(n, -bound), np.full(n, bound)


def _daqp(qp: CondensedQP) -> Callable[[], np.ndarray]:
    import daqp

    low, high = _with_box(qp)
    # DAQP: the first entries of the bounds beyond A's rows are simple bounds on z.
    big = 1e30  # DAQP's "no bound"
    upper = np.concatenate([np.minimum(high, big), np.minimum(qp.upper, big)])
    lower = np.concatenate([np.maximum(low, -big), np.maximum(qp.lower, -big)])
    H, f, A = np.ascontiguousarray(qp.H), qp.f.copy(), np.ascontiguousarray(qp.A)
    sense = np.zeros(len(upper), dtype=np.int32)

    def solve() -> np.ndarray:
        x, _, exitflag, _ = daqp.solve(H, f, A, upper, lower, sense)
        if exitflag < 1:
            raise RuntimeError(f"daqp exit flag {exitflag}")
        return np.asarray(x)

    return solve


def _piqp(qp: CondensedQP) -> Callable[[], np.ndarray]:
    import piqp

    solver = piqp.DenseSolver()
    solver.settings.eps_abs = solver.settings.eps_rel = 0.1 * PEER_TOLERANCE  # 1e-9: 4e-7 off
    low, high = _with_box(qp)
    G = np.asfortranarray(-qp.A) if len(qp.A) else None  # −A z ≤ −lower
    h = -qp.lower if len(qp.A) else None
    solver.setup(np.asfortranarray(qp.H), qp.f, None, None, G, None, h, low, high)

    def solve() -> np.ndarray:
        status = solver.solve()
        if status != piqp.PIQP_SOLVED:
            raise RuntimeError(f"piqp {status}")
        return np.array(solver.result.x)

    return solve


def _proxqp(qp: CondensedQP) -> Callable[[], np.ndarray]:
    from proxsuite import proxqp

    n = qp.size
    C, lower, upper = qp.A, qp.lower, qp.upper
    if qp.u_max is not None:  # box rows only with a box (infinite bounds stall ProxQP)
        low, high = _with_box(qp)
        C = np.vstack([C, np.eye(n)])
        lower, upper = np.concatenate([lower, low]), np.concatenate([upper, high])
    solver = proxqp.dense.QP(n, 0, len(C))
    solver.settings.eps_abs = PEER_TOLERANCE
    solver.settings.eps_rel = 0.0
    solver.settings.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
    solver.init(qp.H, qp.f, None, None, C if len(C) else None, lower, upper)

    def solve() -> np.ndarray:
        solver.solve()
        if solver.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
            raise RuntimeError(f"proxqp {solver.results.info.status}")
        return np.array(solver.results.x)

    return solve


def _osqp(qp: CondensedQP) -> Callable[[], np.ndarray]:
    import osqp
    import scipy.sparse as sparse

    n = qp.size
    low, high = _with_box(qp)
    A = sparse.csc_matrix(np.vstack([qp.A, np.eye(n)]))
    solver = osqp.OSQP()
    solver.setup(
        sparse.triu(sparse.csc_matrix(qp.H), format="csc"),
        qp.f,
        A,
        np.concatenate([qp.lower, low]),
        np.concatenate([qp.upper, high]),
        eps_abs=PEER_TOLERANCE,
        eps_rel=PEER_TOLERANCE,
        polishing=False,
        warm_starting=False,
        max_iter=100000,
        verbose=False,
    )

    def solve() -> np.ndarray:
        result = solver.solve(raise_error=False)
        if result.info.status_val not in (1, 2):  # solved, solved inaccurate
            raise RuntimeError(f"osqp {result.info.status}")
        return np.array(result.x)

    return solve


_MAKERS = {"daqp": _daqp, "piqp": _piqp, "proxqp": _proxqp, "osqp": _osqp}
_MODULES = {"daqp": "daqp", "piqp": "piqp", "proxqp": "proxsuite", "osqp": "osqp"}


def peer_solvers(qp: CondensedQP) -> tuple[dict[str, Callable[[], np.ndarray]], list[str]]:
    """``{name: solve}`` for each installed peer, each set up for ``qp`` (``solve()`` returns
    z (3N,)); and a note per peer that is not installed."""
    import importlib.util

    solvers, missing = {}, []
    for name in PEERS:
        if importlib.util.find_spec(_MODULES[name]) is None:
            missing.append(f"{name}: not installed (pip install 'maples-drake[bench]')")
            continue
        solvers[name] = _MAKERS[name](qp)
    return solvers, missing
