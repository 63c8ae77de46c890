"""The bench's condensed QP in u (maples_drake.apps.bench_peers) is the MPC problem: on generated
problems with planes and a speed box, the controls of Drake's program of the full OCP
(:mod:`maples_drake.solver.drake_ocp`, states and dynamics kept; Clarabel at tight tolerance) are
the condensed QP's minimiser found by every installed peer (DAQP, exact, to 1e-7 m/s; the iterative
ones to 1e-5). Skipped without any peer."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from maples_drake.apps.bench_peers import condensed_qp, peer_solvers
from maples_drake.solver.drake_ocp import build_program, make_solver
from tests.solver.test_al_ilqr_properties import problems

#: DAQP is an exact active-set method; the others stop on residuals of 1e-9 to 1e-10, which on
#: the worse-scaled generated problems leaves u a few 1e-6 off.
TOLERANCE = {"daqp": 1e-7, "piqp": 1e-5, "proxqp": 1e-5, "osqp": 1e-5}


def clarabel_controls(problem) -> np.ndarray:
    program = build_program(problem)
    solver, options = make_solver("clarabel", tight=True)
    result = solver.Solve(program.prog, None, options)
    assume(result.is_success())  # tight Clarabel stalls (InsufficientProgress) on a few
    return program.controls(result)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_the_condensed_qp_has_the_ocps_answer(data) -> None:
    problem = data.draw(problems(horizon=data.draw(st.integers(1, 25))))
    assume(problem.constraints.num_ellipsoids == 0)
    expected = clarabel_controls(problem)
    qp = condensed_qp(problem)
    peers, _ = peer_solvers(qp)
    if not peers:
        pytest.skip("no peer QP solver installed (pip install 'maples-drake[bench]')")
    for name, solve in peers.items():
        np.testing.assert_allclose(
            solve().reshape(-1, 3), expected, rtol=0, atol=TOLERANCE[name], err_msg=name
        )


def test_an_ellipsoid_is_refused() -> None:
    from maples_drake.solver.examples import example_problem

    with pytest.raises(ValueError, match="not a convex"):
        condensed_qp(example_problem("ellipsoid"))
