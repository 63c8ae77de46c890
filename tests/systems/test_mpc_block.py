"""The AL-iLQR MPC block driven through its ports (issue 12, items 2 and 4).

The ``dut`` is an :class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc` on the plane example
(the table binds), its inputs fixed and its periodic update run by a Simulator. The command is
checked against Clarabel's solution of the same problem (an independent answer); a step whose
inputs hold a NaN or infinity holds (zero command) and is counted, and the next finite step
converges again.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from maples_drake.solver.drake_ocp import solve_with
from maples_drake.solver.examples import example_problem
from maples_drake.systems.controllers.mpc import AlIlqrMpc

pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")

PERIOD = 0.02
INVALID_INPUT = 4  # solver_status[0] code of SolverStatus.INVALID_INPUT


def make_dut(problem):
    return AlIlqrMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        period=PERIOD,
    )


def fix(dut, context, problem, **replace) -> None:
    """The problem's data on the input ports (each nearest goal by eq. 2), some replaced."""
    terms = problem.stage_terms()
    values = {
        "tool_position": problem.x0,
        "reference_positions": problem.x_ref,
        "reference_velocities": problem.u_ref,
        "weight": terms.weight,
        "nearest_goal": terms.goal,
        "nearest_goal_rotation": problem.goal_rotations[terms.goal_index],
    }
    values.update(replace)
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float).ravel())


@pytest.fixture(scope="module")
def problem():
    return example_problem("plane")


@pytest.fixture(scope="module")
def expected(problem):
    result = solve_with(problem, "clarabel", tight=True)
    assert result.success
    return result


def test_solver_status_port_has_the_invalid_input_count(problem) -> None:
    dut = make_dut(problem)
    assert dut.GetOutputPort("solver_status").size() == 7


@pytest.mark.parametrize(
    ("port", "index", "bad"),
    [
        ("tool_position", 1, np.nan),
        ("reference_positions", 17, np.inf),
        ("reference_velocities", 5, -np.inf),
        ("weight", 3, np.nan),
        ("nearest_goal", 8, np.nan),
        ("nearest_goal_rotation", 4, np.inf),
    ],
)
def test_a_non_finite_input_holds_and_is_counted_then_the_mpc_resumes(
    problem, expected, port: str, index: int, bad: float
) -> None:
    dut = make_dut(problem)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    command = dut.GetOutputPort("tool_velocity_command")
    status = dut.GetOutputPort("solver_status")

    fix(dut, context, problem)
    simulator.AdvanceTo(0.5 * PERIOD)  # the update at t = 0
    np.testing.assert_allclose(command.Eval(context), expected.u[0], rtol=0, atol=1e-6)
    assert status.Eval(context)[0] == 0.0

    value = np.asarray(dut.GetInputPort(port).Eval(context), dtype=float).copy()
    value[index] = bad
    fix(dut, context, problem, **{port: value})
    for k in (1, 2, 3):  # three updates with the bad input
        simulator.AdvanceTo((k + 0.5) * PERIOD)
        np.testing.assert_array_equal(command.Eval(context), np.zeros(3))  # hold
        code, outer, inner, _, failures, invalid, deadlines = status.Eval(context)
        assert deadlines == 0  # no time budget
        assert (code, outer, inner) == (INVALID_INPUT, 0, 0)  # nothing solved, no cold retry
        assert (failures, invalid) == (k, k)

    fix(dut, context, problem)  # finite again
    simulator.AdvanceTo(4.5 * PERIOD)
    np.testing.assert_allclose(command.Eval(context), expected.u[0], rtol=0, atol=1e-6)
    code, *_, failures, invalid, _ = status.Eval(context)
    assert (code, failures, invalid) == (0, 3, 3)
    np.testing.assert_allclose(
        dut.GetOutputPort("value_gradient").Eval(context),
        expected.value_gradient.ravel(),
        rtol=1e-7,
        atol=1e-6,
    )


def test_a_step_the_solver_cannot_solve_holds_and_is_counted_then_the_mpc_resumes(problem) -> None:
    """Finite input the solver fails on: the tool 0.5 m below the table with a 0.5 m/s speed box
    (no command lifts it above the plane at knot 1, so AL-iLQR cannot converge, after its cold
    retry either). The command is zero, the failure counted but not as invalid input; with the
    tool back above the table the MPC commands Clarabel's answer again."""
    boxed = dataclasses.replace(
        problem, constraints=dataclasses.replace(problem.constraints, u_max=0.5)
    )
    expected = solve_with(boxed, "clarabel", tight=True)
    assert expected.success
    dut = make_dut(boxed)
    context = dut.CreateDefaultContext()
    simulator = Simulator(dut, context)
    command = dut.GetOutputPort("tool_velocity_command")
    status = dut.GetOutputPort("solver_status")

    fix(dut, context, boxed)
    simulator.AdvanceTo(0.5 * PERIOD)
    np.testing.assert_allclose(command.Eval(context), expected.u[0], rtol=0, atol=1e-6)

    below = boxed.x0 - np.array([0.0, 0.0, 0.54])  # z = -0.5 m
    fix(dut, context, boxed, tool_position=below)
    for k in (1, 2):
        simulator.AdvanceTo((k + 0.5) * PERIOD)
        np.testing.assert_array_equal(command.Eval(context), np.zeros(3))  # hold
        code, outer, _, violation, failures, invalid, _ = status.Eval(context)
        assert code not in (0.0, INVALID_INPUT)  # solved, and not converged
        assert outer >= 1 and violation > 0.4  # it tried; knot 1 stays ≥ 0.49 m below
        assert (failures, invalid) == (k, 0)

    fix(dut, context, boxed)
    simulator.AdvanceTo(3.5 * PERIOD)
    np.testing.assert_allclose(command.Eval(context), expected.u[0], rtol=0, atol=1e-6)
    code, *_, failures, invalid, _ = status.Eval(context)
    assert (code, failures, invalid) == (0.0, 2, 0)


@pytest.mark.parametrize("period", [PERIOD, PERIOD / 10])
def test_the_block_solves_what_solve_batch_solves_bit_for_bit(period) -> None:
    """The block's prepared solver (issue 20, item 1), its inputs and warm start written in
    place, answers as ``solve_batch`` on :meth:`AlIlqrMpc.problem` with the shifted previous
    solution, step after step (the obstacle example: the warm starts carry multipliers)."""
    from maples_drake.solver import al_ilqr
    from maples_drake.solver.warm_start import WarmStartShift
    from maples_drake.systems.controllers.base import ControllerInputs

    problem = example_problem("ellipsoid")
    options = al_ilqr.SolverOptions()
    dut = AlIlqrMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        options=options,
        period=period,
    )
    terms = problem.stage_terms()
    shift = WarmStartShift(horizon=problem.horizon, dt=problem.dt, period=period)
    memory = None
    for k in range(4):
        inputs = ControllerInputs(
            x=problem.x0 + 0.002 * k,
            x_ref=problem.x_ref,
            u_ref=problem.u_ref,
            weight=terms.weight,
            goal=terms.goal,
            goal_rotation=problem.goal_rotations[terms.goal_index],
        )
        warm = None if memory is None else shift(memory)
        expected = al_ilqr.solve_batch(dut.problem(inputs), options, warm)
        solution = dut.solve(inputs, memory)
        for name in ("x", "u", "value_gradient", "value_hessian", "state_multipliers", "status"):
            np.testing.assert_array_equal(getattr(solution, name), getattr(expected, name))
        memory = solution
