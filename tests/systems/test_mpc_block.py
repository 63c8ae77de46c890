"""The AL-iLQR MPC block driven through its ports (issue 12, items 2 and 4).

The ``dut`` is an :class:`~maples_drake.systems.controllers.mpc.AlIlqrMpc` on the plane example
(the table binds), its inputs fixed and its periodic update run by a Simulator. The command is
checked against Clarabel's solution of the same problem (an independent answer); a step whose
inputs hold a NaN or infinity holds (zero command) and is counted, and the next finite step
converges again.

In yaw mode, :class:`~maples_drake.systems.controllers.yaw_mpc.AlIlqrYawMpc` on the plane example
with a yaw half whose rate box binds: its commands ``(u, ω)`` against Clarabel's solution of the
joint 4-D program built here from the raw port values (the operator's yaw several turns away, the
measured yaw near ±π), its holding and counting on invalid input, and its warm-started second
step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.solver.al_ilqr import SolverStatus
from maples_drake.solver.drake_ocp import solve_with
from maples_drake.solver.drake_ocp_yaw import solve_pose_with
from maples_drake.solver.examples import GOAL_SYMMETRIES, GOAL_YAWS, example_problem
from maples_drake.solver.ocp_yaw import YawProblem, YawWeights
from maples_drake.systems.controllers.mpc import AlIlqrMpc
from maples_drake.systems.controllers.yaw_mpc import AlIlqrYawMpc

pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")

PERIOD = 0.02
INVALID_INPUT = 4  # solver_status[0] code of SolverStatus.INVALID_INPUT


def make_dut(problem, period: float = PERIOD, options=None):
    return AlIlqrMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        options=options,
        period=period,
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


def test_a_step_the_solver_cannot_solve_holds_and_is_counted_then_the_mpc_resumes(
    problem, caplog
) -> None:
    """Finite input the solver fails on: the tool 0.5 m below the table with a 0.5 m/s speed box
    (no command lifts it above the plane at knot 1, so AL-iLQR cannot converge, after its cold
    retry either). The command is zero, the failure counted but not as invalid input, each
    failed warm solve's cold retry logged at debug level; with the tool back above the table the
    MPC commands Clarabel's answer again."""
    import logging

    from maples_drake.systems.controllers.mpc import COLD_RETRY_MESSAGE

    caplog.set_level(logging.DEBUG, logger="maples_drake.controllers")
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
        retries = [r for r in caplog.records if r.msg == COLD_RETRY_MESSAGE]
        assert len(retries) == k  # the first step's warm start is the converged solution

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
    dut = make_dut(problem, period, options)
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


@pytest.mark.parametrize("period", [PERIOD, PERIOD / 10])
def test_the_blocks_update_and_outputs_are_solve_batchs_answer_bit_for_bit(period) -> None:
    """The block's update as a Simulator runs it (issue 20, item 3: every port read at once,
    the outputs computed when read) solves what ``solve_batch`` solves on the same numbers,
    warm-started from the shifted
    previous solution, step after step, the tool moving between steps; ``value_gradient`` and
    ``speed_multipliers`` (computed from the remembered solution when read) are its ``V_x`` and
    ``λ_0`` (zero before the first update), and ``solver_status`` its iterations."""
    from maples_drake.solver import al_ilqr
    from maples_drake.solver.warm_start import WarmStartShift

    problem = example_problem("ellipsoid")
    problem = replace(problem, constraints=replace(problem.constraints, u_max=0.2))  # box binds
    dut = make_dut(problem, period)
    context = dut.CreateDefaultContext()
    ports = {
        name: dut.GetOutputPort(name)
        for name in ("tool_velocity_command", "value_gradient", "speed_multipliers")
    }
    for port in ports.values():
        np.testing.assert_array_equal(port.Eval(context), 0.0)
    shift = WarmStartShift(horizon=problem.horizon, dt=problem.dt, period=period)
    simulator = Simulator(dut, context)
    previous, speed_bound = None, False
    for k in range(5):
        moved = replace(problem, x0=problem.x0 + np.array([0.004, -0.003, 0.002]) * k)
        fix(dut, context, moved)
        warm = None if previous is None else shift(previous)
        expected = al_ilqr.solve_batch(al_ilqr.ProblemBatch.from_problems([moved]), None, warm)
        simulator.AdvanceTo((k + 0.5) * period)
        np.testing.assert_array_equal(
            ports["tool_velocity_command"].Eval(context), expected.u[0, 0]
        )
        np.testing.assert_array_equal(
            ports["value_gradient"].Eval(context), expected.value_gradient[0].ravel()
        )
        np.testing.assert_array_equal(
            ports["speed_multipliers"].Eval(context), expected.speed_multipliers[0, 0]
        )
        speed_bound |= bool(np.any(expected.speed_multipliers[0, 0] > 0.0))
        code, outer, inner, violation, failures, *_ = dut.GetOutputPort("solver_status").Eval(
            context
        )
        assert (code, failures) == (0.0, 0.0)
        assert (outer, inner) == (expected.outer_iterations[0], expected.inner_iterations[0])
        assert violation == expected.max_violation[0]
        previous = expected
    assert speed_bound  # the multipliers compared were not all zero


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(list(SolverStatus)), min_size=1, max_size=40))
def test_solver_status_counts_every_kind_of_step(statuses) -> None:
    """``update_solver_status`` over a generated sequence of solve outcomes: the last code and
    iterations, and counts equal to a plain tally (failures: every status whose command is not
    sent; invalid inputs among them; deadline steps)."""
    from maples_drake.systems.controllers.mpc import STATUS_CODES, update_solver_status

    row = np.zeros(7)
    for i, result in enumerate(statuses):
        solution = SimpleNamespace(
            status=np.array([result]),
            outer_iterations=np.array([i]),
            inner_iterations=np.array([2 * i]),
            max_violation=np.array([0.5 * i]),
        )
        update_solver_status(row, 0.02 * i, solution)
    sent = (SolverStatus.CONVERGED, SolverStatus.DEADLINE)
    last = len(statuses) - 1
    assert row.tolist() == [
        list(SolverStatus).index(statuses[-1]),
        last,
        2 * last,
        0.5 * last,
        sum(s not in sent for s in statuses),
        statuses.count(SolverStatus.INVALID_INPUT),
        statuses.count(SolverStatus.DEADLINE),
    ]
    assert STATUS_CODES[statuses[-1]] == row[0]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=30))
def test_record_outcome_logs_each_start_and_end_of_holding(steps) -> None:
    """``record_outcome`` over generated (usable, deadline) steps, as the 4-D MPC reports them
    (a step out of its budget still holds when its yaw half failed): a "holding" line at each
    switch from sent to held, a "resuming" line at each switch back unless that step ran out of
    its budget (it does not converge), counted here by a plain walk over the steps."""
    import logging

    from maples_drake.systems.controllers.mpc import record_outcome

    lines: list[str] = []
    handler = logging.Handler(logging.WARNING)
    handler.emit = lambda record: lines.append(record.getMessage())
    logger = logging.getLogger("maples_drake.controllers")
    logger.addHandler(handler)
    row = np.zeros(7)
    held, holds, resumes = False, 0, 0
    try:
        for i, (usable, deadline) in enumerate(steps):
            if usable:
                result = SolverStatus.DEADLINE if deadline else SolverStatus.CONVERGED
            else:
                result = SolverStatus.NOT_FEASIBLE  # with deadline: the yaw half failed
            record_outcome(
                row, 0.02 * i, result, usable=usable, deadline=deadline, outer=1, inner=1,
                violation=0.0,
            )  # fmt: skip
            if not usable and not held:
                holds, held = holds + 1, True
            elif usable and held:
                resumes, held = resumes + (not deadline), False
    finally:
        logger.removeHandler(handler)
    assert sum("holding" in t for t in lines) == holds
    assert sum("resuming" in t for t in lines) == resumes
    assert row[6] == sum(d for _, d in steps) and row[4] == sum(not u for u, _ in steps)


# ---------------------------------------------------------------------------------------------
# Yaw mode: the 4-D MPC block (systems/controllers/yaw_mpc)
# ---------------------------------------------------------------------------------------------


YAW_WEIGHTS = YawWeights(q=1.0, p=2.0, r=0.01, omega_max=2.0)


def make_mpc(problem) -> AlIlqrYawMpc:
    return AlIlqrYawMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        yaw=YAW_WEIGHTS,
        period=PERIOD,
    )


def port_values(problem, psi: float, psi_ref: np.ndarray, omega_ref: np.ndarray) -> dict:
    """The problem's data on the ports (each knot's nearest goal by eq. 2, with its grasp yaw)."""
    terms = problem.stage_terms()
    return {
        "tool_position": problem.x0,
        "reference_positions": problem.x_ref,
        "reference_velocities": problem.u_ref,
        "weight": terms.weight,
        "nearest_goal": terms.goal,
        "nearest_goal_rotation": problem.goal_rotations[terms.goal_index],
        "tool_yaw": [psi],
        "reference_yaws": psi_ref,
        "reference_yaw_rates": omega_ref,
        "nearest_goal_yaw": GOAL_YAWS[terms.goal_index],
        "nearest_goal_symmetry": GOAL_SYMMETRIES[terms.goal_index],
    }


def fix_ports(dut, context, values: dict) -> None:
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float).ravel())


def joint_reference(problem, values: dict):
    """Clarabel's answer to the joint 4-D program of these port values, the yaw half written out
    here: the reference moved by the whole turns that put it within π of the tool's yaw, and per
    knot the grasp yaw nearest the tool's yaw by brute force over k."""
    psi = float(values["tool_yaw"][0])
    psi_ref = np.asarray(values["reference_yaws"], dtype=float)
    turns = round((psi - psi_ref[0]) / (2 * math.pi))
    goal = []
    for grasp, n in zip(values["nearest_goal_yaw"], values["nearest_goal_symmetry"], strict=True):
        candidates = grasp + 2 * math.pi * np.arange(-10 * n, 10 * n + 1) / n
        goal.append(candidates[np.argmin(np.abs(candidates - psi))])
    yaw = YawProblem(
        dt=problem.dt,
        psi0=psi,
        psi_ref=psi_ref + 2 * math.pi * turns,
        omega_ref=np.asarray(values["reference_yaw_rates"], dtype=float),
        weight=problem.stage_terms().weight,
        goal=np.array(goal),
        weights=YAW_WEIGHTS,
    )
    result = solve_pose_with(problem, yaw, "clarabel", tight=True)
    assert result.success
    return result


def yaw_step(dut, context, until: float) -> tuple[np.ndarray, float, np.ndarray]:
    Simulator(dut, context).AdvanceTo(until)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    omega = dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]
    return u, omega, dut.GetOutputPort("solver_status").Eval(context)


@pytest.mark.parametrize("psi", [3.0, -3.1, 0.2])
def test_the_4d_mpc_block_commands_clarabels_first_4d_control(psi: float) -> None:
    problem = example_problem("plane")
    N = problem.horizon
    t = problem.dt * np.arange(N + 1)
    psi_ref = psi + 0.4 + 6 * math.pi + 2.5 * t  # three turns away (unwrapped), turning fast
    values = port_values(problem, psi, psi_ref, np.full(N, 2.5))
    dut = make_mpc(problem)
    context = dut.CreateDefaultContext()
    fix_ports(dut, context, values)
    u, omega, status = yaw_step(dut, context, 0.01)
    expected = joint_reference(problem, values)
    np.testing.assert_allclose(u, expected.u[0, :3], rtol=0, atol=1e-5)
    assert math.isclose(omega, expected.u[0, 3], abs_tol=1e-6)
    assert np.count_nonzero(expected.rate_multipliers) > 0  # the rate box binds
    assert abs(omega) <= YAW_WEIGHTS.omega_max
    assert status[0] == 0 and status[4] == 0
    np.testing.assert_allclose(
        dut.GetOutputPort("yaw_value_gradient").Eval(context),
        expected.value_gradient[:, 3],
        rtol=1e-6,
        atol=1e-5,
    )
    np.testing.assert_allclose(
        dut.GetOutputPort("yaw_rate_multipliers").Eval(context),
        expected.rate_multipliers[0],
        atol=1e-6,
    )
    # The next yaw_step (warm-started from the shifted solution) answers its own problem.
    moved = replace(problem, x0=problem.x0 + PERIOD * u)
    later = port_values(moved, psi + PERIOD * omega, psi_ref + 0.05, np.full(N, 2.5))
    fix_ports(dut, context, later)
    u2, omega2, status = yaw_step(dut, context, 0.03)
    expected = joint_reference(moved, later)
    np.testing.assert_allclose(u2, expected.u[0, :3], rtol=0, atol=1e-5)
    assert math.isclose(omega2, expected.u[0, 3], abs_tol=1e-6) and status[0] == 0


@pytest.mark.parametrize(
    ("port", "bad"),
    [("tool_yaw", np.nan), ("reference_yaws", np.inf), ("nearest_goal_yaw", np.nan)],
)
def test_the_4d_mpc_holds_and_counts_a_step_with_invalid_yaw_input(port: str, bad: float) -> None:
    problem = example_problem("plane")
    N = problem.horizon
    values = port_values(problem, 0.1, np.full(N + 1, 0.5), np.zeros(N))
    dut = make_mpc(problem)
    context = dut.CreateDefaultContext()
    poisoned = dict(values)
    poisoned[port] = np.array(np.atleast_1d(values[port]), dtype=float)
    poisoned[port][0] = bad
    fix_ports(dut, context, poisoned)
    u, omega, status = yaw_step(dut, context, 0.01)
    assert np.all(u == 0.0) and omega == 0.0
    assert status[0] == 4 and status[4] == 1 and status[5] == 1  # invalid input, counted
    fix_ports(dut, context, values)
    u, omega, status = yaw_step(dut, context, 0.03)
    assert status[0] == 0 and status[4] == 1 and omega != 0.0  # converges again
