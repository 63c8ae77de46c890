"""The controller base: inputs read on use during an update, and the MPC's shared solution."""

import copy

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from maples_drake.solver import al_ilqr
from maples_drake.solver.examples import example_problem
from maples_drake.systems.controllers.base import Controller, ControllerInputs
from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from maples_drake.systems.controllers.mpc import SharedSolution

N = 4


class Recorder(Controller):
    """Uses only the tool position, and keeps the inputs it was given."""

    def command(self, inputs, memory):
        self.seen = inputs
        return -inputs.x, None


def fix_inputs(dut, context, rng):
    values = {}
    for k in range(dut.num_input_ports()):
        port = dut.get_input_port(k)
        values[port.get_name()] = rng.standard_normal(port.size())
        port.FixValue(context, values[port.get_name()])
    return values


def test_read_inputs_gives_every_port_as_arrays():
    dut = DirectTeleop(horizon=N, gain=2.0)
    context = dut.CreateDefaultContext()
    values = fix_inputs(dut, context, np.random.default_rng(0))
    inputs = dut.read_inputs(context)
    assert type(inputs) is ControllerInputs
    np.testing.assert_array_equal(inputs.x, values["tool_position"])
    np.testing.assert_array_equal(inputs.x_ref, values["reference_positions"].reshape(N + 1, 3))
    np.testing.assert_array_equal(inputs.u_ref, values["reference_velocities"].reshape(N, 3))
    np.testing.assert_array_equal(inputs.weight, values["weight"])
    np.testing.assert_array_equal(inputs.goal, values["nearest_goal"].reshape(N + 1, 3))
    np.testing.assert_array_equal(
        inputs.goal_rotation, values["nearest_goal_rotation"].reshape(N + 1, 3, 3)
    )


def run_update(dut, context) -> np.ndarray:
    """Runs the periodic update at t = 0 (a Simulator step) and returns the command it set."""
    Simulator(dut, context).AdvanceTo(0.5 * dut.period)
    return dut.GetOutputPort("tool_velocity_command").Eval(context)


def test_update_reads_the_goal_weight_outputs_only_if_the_command_uses_them():
    dut = Recorder(horizon=N)
    context = dut.CreateDefaultContext()
    values = fix_inputs(dut, context, np.random.default_rng(1))
    np.testing.assert_array_equal(run_update(dut, context), -values["tool_position"])
    assert isinstance(dut.seen, ControllerInputs)
    np.testing.assert_array_equal(dut.seen.x, values["tool_position"])  # read during the update
    with pytest.raises(RuntimeError, match="goal"):
        dut.seen.goal  # noqa: B018 - not read during the update, so not readable after it


def test_the_update_gives_the_same_command_as_eager_inputs():
    dut = DirectTeleop(horizon=N, gain=2.0, u_max=0.3)
    context = dut.CreateDefaultContext()
    fix_inputs(dut, context, np.random.default_rng(2))
    expected, _ = dut.command(dut.read_inputs(context), None)
    np.testing.assert_array_equal(run_update(dut, context), dut.limit(expected))


def test_shared_solution_is_the_solution_read_only_and_never_deep_copied():
    solution = al_ilqr.solve_batch(
        al_ilqr.ProblemBatch.from_problems([example_problem("plane", 10, True)])
    )
    shared = SharedSolution.of(solution)
    assert isinstance(shared, al_ilqr.BatchSolution)
    for name, value in vars(solution).items():
        assert getattr(shared, name) is value
        if isinstance(value, np.ndarray):
            assert not value.flags.writeable
    assert copy.deepcopy(shared) is shared
    assert SharedSolution.of(shared) is shared
    value = AbstractValue.Make(shared)
    assert value.Clone().get_value() is shared  # what Drake does when it copies a state
    np.testing.assert_array_equal(shared.shifted(0.02).x, solution.shifted(0.02).x)
