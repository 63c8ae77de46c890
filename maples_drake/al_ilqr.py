"""AL-iLQR for the MAPLES problem (spec section 4). API frozen; implementation in progress."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np


class SolverStatus(enum.StrEnum):
    CONVERGED = "converged"
    ITERATION_LIMIT = "iteration_limit"
    NOT_FEASIBLE = "not_feasible"


@dataclass(frozen=True)
class SolverOptions:
    violation_tolerance: float = 1e-8
    stationarity_tolerance: float = 1e-8
    max_outer_iterations: int = 30
    max_inner_iterations: int = 50
    penalty_initial: float = 1.0
    penalty_scaling: float = 10.0
    penalty_max: float = 1e8


@dataclass(frozen=True)
class Solution:
    x: np.ndarray  # (N+1, 3)
    u: np.ndarray  # (N, 3)
    value_gradient: np.ndarray  # (N+1, 3)  V_x,i
    value_hessian: np.ndarray  # (N+1, 3, 3)  V_xx,i
    plane_multipliers: np.ndarray  # (N+1, K)  zero at knot 0
    ellipsoid_multipliers: np.ndarray  # (N+1, E)  zero at knot 0
    speed_multipliers: np.ndarray  # (N, 6)  for [u - u_max, -u - u_max]
    cost: float
    max_violation: float
    status: SolverStatus
    outer_iterations: int
    inner_iterations: int
    solve_ms: float


def solve(problem, options=SolverOptions(), warm_start=None) -> Solution:  # noqa: B008
    raise NotImplementedError
