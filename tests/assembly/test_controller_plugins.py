"""A user's controller block, plugged in without touching the package (issue 11, item 2).

The controllers are defined here, in a test module, not in the package:

- ``make`` (:class:`HoldPoint`): drives the tool to a fixed point and ignores the operator; it
  declares only ``tool_position`` and has no step timer;
- :class:`Tracker`: ``u = k (x_{d,0} − x)``, declaring ``tool_position`` and
  ``reference_positions`` only, with a step timer that records a constant compute time.

They run through ``simulate --controller <this module>:make`` (the command line, in-process), a
scenario's ``controller:`` naming a ``.py`` file beside it, and ``build_diagram(scenario,
controller=block)``; where the robot ends is checked against the law's own fixed point (the
target, the operator's final position), not against the code's output. Contract breaches (a
missing output, a wrongly sized port, an unknown input name, and plug-ins that cannot be loaded)
each get one line naming the port and its expected size, exit code 2 and no output; the contract
check is also a property over generated blocks, with the expected sizes written out below from
``systems/controllers.py``'s docstring, and those sizes are checked against the built diagram.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from maples_drake.apps.cli import main
from maples_drake.assembly import controller_registry
from maples_drake.assembly.diagram import build_diagram, simulate
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.systems.controllers.base import StepTimer

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
MODULE = __name__  # how the command line imports this module (the repository root is on sys.path)

TARGET = np.array([0.50, 0.10, 0.20])
"""Where :class:`HoldPoint` drives the tool, m (in reach, above the table)."""
HOLD_GAIN = 3.0  # 1/s

#: The common inputs and their sizes for horizon N (systems/controllers.py's docstring).
EXPECTED_SIZES = {
    "tool_position": lambda N: 3,
    "reference_positions": lambda N: 3 * (N + 1),
    "reference_velocities": lambda N: 3 * N,
    "weight": lambda N: N + 1,
    "nearest_goal": lambda N: 3 * (N + 1),
    "nearest_goal_rotation": lambda N: 9 * (N + 1),
}


# ---------------------------------------------------------------------------------------------
# The test module's controllers
# ---------------------------------------------------------------------------------------------


class HoldPoint(LeafSystem):
    """``u = k (target − x)`` every period: declares only ``tool_position``."""

    def __init__(self, *, target: np.ndarray, gain: float, period: float):
        super().__init__()
        self._target, self._gain = np.asarray(target, float), float(gain)
        self._x = self.DeclareVectorInputPort("tool_position", 3)
        self._u = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("tool_velocity_command", self._u)

    def _update(self, context, state) -> None:
        u = self._gain * (self._target - self._x.Eval(context))
        state.get_mutable_vector(self._u).SetFromVector(u)


def make(scenario) -> HoldPoint:
    return HoldPoint(target=TARGET, gain=HOLD_GAIN, period=scenario.control_period)


make.label = "hold a point (test)"


class Tracker(LeafSystem):
    """``u = k (x_{d,0} − x)``: declares ``tool_position`` and ``reference_positions``; its step
    timer records ``timing`` ms for every update."""

    def __init__(self, *, horizon: int, gain: float, period: float, timing: float):
        super().__init__()
        self._gain, self._timing = float(gain), float(timing)
        self._x = self.DeclareVectorInputPort("tool_position", 3)
        self._x_ref = self.DeclareVectorInputPort("reference_positions", 3 * (horizon + 1))
        self._u = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareStateOutputPort("tool_velocity_command", self._u)
        self.step_timer = StepTimer()

    def _update(self, context, state) -> None:
        u = self._gain * (self._x_ref.Eval(context)[:3] - self._x.Eval(context))
        state.get_mutable_vector(self._u).SetFromVector(u)
        self.step_timer.record(context.get_time(), self._timing, self._timing)


class Block(LeafSystem):
    """A block with the given vector input ports and outputs (``name: size``), all zero."""

    def __init__(self, inputs: dict[str, int], outputs: dict[str, int], abstract_input=None):
        super().__init__()
        for name, size in inputs.items():
            self.DeclareVectorInputPort(name, size)
        if abstract_input:
            self.DeclareAbstractInputPort(abstract_input, AbstractValue.Make(0.0))
        for name, size in outputs.items():
            self.DeclareVectorOutputPort(
                name, size, lambda c, out: out.SetFromVector(0 * out.value())
            )


def make_missing_output(scenario) -> Block:
    return Block({"tool_position": 3}, {"velocity": 3})


def make_wrong_size(scenario) -> Block:
    return Block({"tool_position": 3, "reference_positions": 3}, {"tool_velocity_command": 3})


def make_unknown_input(scenario) -> Block:
    return Block({"operator_position": 3}, {"tool_velocity_command": 3})


def make_wrong_output_size(scenario) -> Block:
    return Block({}, {"tool_velocity_command": 6})


def make_abstract_input(scenario) -> Block:
    return Block({}, {"tool_velocity_command": 3}, abstract_input="weight")


def make_bad_timer(scenario) -> HoldPoint:
    block = make(scenario)
    block.step_timer = [0.1, 0.2]  # not a StepTimer
    return block


def make_not_a_block(scenario) -> int:
    return 42


def make_raises(scenario):
    raise RuntimeError("no gripper attached")


NOT_CALLABLE = 3.0


# ---------------------------------------------------------------------------------------------
# Plugged in: the command line, a scenario file, build_diagram
# ---------------------------------------------------------------------------------------------


def _last_row(path: Path) -> dict[str, float]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    return {key: float(value) for key, value in rows[-1].items()}


def test_simulate_runs_a_controller_from_a_test_module(tmp_path, capsys):
    out = tmp_path / "out"
    spec = f"{MODULE}:make"
    assert main(["simulate", str(PICK), "--controller", spec, "--out", str(out)]) == 0
    assert f"with {spec}" in capsys.readouterr().out
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == spec
    assert metrics["controller_ms"] == {"median": None, "p99": None}  # no step timer: no timing
    last = _last_row(out / "trajectory.csv")
    robot = np.array([last["robot_x"], last["robot_y"], last["robot_z"]])
    # u = k (target − x) from home, 0.15 m away, for the episode's ~4 s: e^{-12} of it is left.
    assert np.linalg.norm(robot - TARGET) < 1e-3
    operator = np.array([last["op_x"], last["op_y"], last["op_z"]])
    assert np.linalg.norm(operator - TARGET) > 0.05  # it did not follow the operator


def test_a_scenario_names_a_plugin_file_beside_it(tmp_path, capsys):
    (tmp_path / "my_controller.py").write_text(
        "import sys\n"
        f"sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r})\n"
        f"from {MODULE} import make as build\n"
    )
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(
        PICK.read_text().replace("controller: mpc", "controller: my_controller.py:build")
    )
    out = tmp_path / "out"
    assert main(["simulate", str(scenario), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == f"{tmp_path / 'my_controller.py'}:build"
    last = _last_row(out / "trajectory.csv")
    robot = np.array([last["robot_x"], last["robot_y"], last["robot_z"]])
    assert np.linalg.norm(robot - TARGET) < 1e-3


def test_build_diagram_takes_a_ready_block_and_connects_only_its_ports():
    scenario = load_scenario(PICK)
    block = Tracker(
        horizon=scenario.mpc.horizon, gain=10.0, period=scenario.control_period, timing=0.125
    )
    maples = build_diagram(scenario, controller=block)
    assert maples.diagram.GetSubsystemByName("controller") is block
    result = simulate(maples)
    # A P-tracker of the reference: at rest where the operator rests (its final 1.5 s hold).
    operator_end = maples.operator.positions[-1]
    assert np.linalg.norm(result.log.robot[-1] - operator_end) < 2e-3
    # The optional step timer, logged: NaN in the row before the first update, then its times.
    assert np.isnan(result.log.controller_ms[0])
    np.testing.assert_array_equal(result.log.controller_ms[1:], 0.125)


# ---------------------------------------------------------------------------------------------
# Contract breaches: one line naming the port and its expected size
# ---------------------------------------------------------------------------------------------

N_PICK = 20  # the pick scenario's horizon

BREACHES = [
    ("missing output", "make_missing_output", ["'tool_velocity_command'", "size 3", "m/s"]),
    (
        "wrong size",
        "make_wrong_size",
        ["'reference_positions'", "size 3;", f"= {3 * (N_PICK + 1)}"],
    ),
    (
        "unknown input",
        "make_unknown_input",
        ["'operator_position'", "tool_position (3)", f"weight (N+1 = {N_PICK + 1})"],
    ),
    (
        "wrong output size",
        "make_wrong_output_size",
        ["'tool_velocity_command'", "size 6", "size 3"],
    ),
    ("abstract input", "make_abstract_input", ["'weight'", f"= {N_PICK + 1}"]),
    ("bad step timer", "make_bad_timer", ["'step_timer'", "StepTimer"]),
    ("not a block", "make_not_a_block", ["LeafSystem", "int"]),
    ("callable raises", "make_raises", ["RuntimeError", "no gripper attached"]),
    ("not callable", "NOT_CALLABLE", ["'NOT_CALLABLE'", "not a callable"]),
    ("no such callable", "make_nothing", ["has no attribute 'make_nothing'"]),
]


@pytest.mark.parametrize("case,callable_name,names", BREACHES, ids=[b[0] for b in BREACHES])
def test_a_contract_breach_is_one_line_exit_2_and_nothing_written(
    case, callable_name, names, tmp_path, capsys
):
    out = tmp_path / "out"
    spec = f"{MODULE}:{callable_name}"
    code = main(["simulate", str(PICK), "--controller", spec, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.out == ""
    (line,) = captured.err.strip().splitlines()
    assert spec in line, line
    for name in names:
        assert name in line, (name, line)
    assert not out.exists()


@pytest.mark.parametrize("case,callable_name,names", BREACHES[:6], ids=[b[0] for b in BREACHES[:6]])
def test_build_diagram_rejects_a_ready_block_that_breaks_the_contract(case, callable_name, names):
    scenario = load_scenario(PICK)
    block = globals()[callable_name](scenario)
    with pytest.raises(InputError) as error:
        build_diagram(scenario, controller=block)
    for name in names:
        assert name in str(error.value), (name, str(error.value))


def test_plugins_that_cannot_be_loaded(tmp_path, capsys):
    broken = tmp_path / "broken.py"
    broken.write_text("def make(scenario):\n    return (\n")
    cases = [
        (
            "no_such_module_here:make",
            ["cannot import module 'no_such_module_here'", "ModuleNotFoundError"],
        ),
        (f"{broken}:make", ["cannot import module", "SyntaxError", "line 2"]),
        (f"{tmp_path / 'absent.py'}:make", ["no such file"]),
        ("teleop:", ["not of the form MODULE:CALLABLE"]),
        ("magic", ["unknown controller 'magic'", "MODULE:CALLABLE"]),
    ]
    for spec, names in cases:
        code = main(["simulate", str(PICK), "--controller", spec, "--out", str(tmp_path / "out")])
        captured = capsys.readouterr()
        assert code == 2, spec
        (line,) = captured.err.strip().splitlines()
        for name in names:
            assert name in line, (name, line)
    assert not (tmp_path / "out").exists()


# ---------------------------------------------------------------------------------------------
# The contract check as a property, and the contract's sizes against the built diagram
# ---------------------------------------------------------------------------------------------


@st.composite
def blocks(draw):
    """(N, inputs {name: size}, command size or None): some common inputs, sizes right or off."""
    N = draw(st.integers(1, 60))
    names = draw(st.lists(st.sampled_from(sorted(EXPECTED_SIZES)), unique=True, max_size=6))
    inputs = {}
    for name in names:
        off = draw(st.sampled_from([0, 0, 0, -1, 1, 3]))
        inputs[name] = max(1, EXPECTED_SIZES[name](N) + off)
    if draw(st.booleans()):
        inputs[draw(st.sampled_from(["goals", "operator_position", "x_ref"]))] = 3
    command = draw(st.sampled_from([3, 3, 3, 2, None]))
    return N, inputs, command


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(blocks())
def test_the_contract_check_names_the_first_port_that_breaks_it(case):
    N, inputs, command = case
    block = Block(inputs, {} if command is None else {"tool_velocity_command": command})
    wrong = [
        name
        for name, size in inputs.items()  # declaration order
        if name not in EXPECTED_SIZES or size != EXPECTED_SIZES[name](N)
    ]
    if not wrong and command == 3:
        controller_registry.check_block(block, N)
        return
    with pytest.raises(InputError) as error:
        controller_registry.check_block(block, N)
    message = str(error.value)
    assert len(message.splitlines()) == 1
    if wrong:
        first = wrong[0]
        assert f"input port '{first}'" in message, message
        if first in EXPECTED_SIZES:
            assert (
                f"= {EXPECTED_SIZES[first](N)} " in message
                or f"size {EXPECTED_SIZES[first](N)} " in message
            ), message
        else:  # an unknown name: the message lists every common input with its size
            for name, size in EXPECTED_SIZES.items():
                assert f"{name} (" in message and f"{size(N)})" in message, message
    else:
        assert "'tool_velocity_command'" in message and "size 3" in message, message


def test_the_contract_sizes_are_those_of_the_diagram():
    scenario = load_scenario(PICK)
    maples = build_diagram(scenario, controller="mpc")  # the MPC declares every common input
    block = maples.controller
    N = scenario.mpc.horizon
    assert {block.get_input_port(i).get_name() for i in range(block.num_input_ports())} == set(
        EXPECTED_SIZES
    )
    for name, size in EXPECTED_SIZES.items():
        assert block.GetInputPort(name).size() == size(N), name
    # ... and each is connected, to a source of that size.
    context = maples.diagram.CreateDefaultContext()
    block_context = maples.diagram.GetSubsystemContext(block, context)
    for name, size in EXPECTED_SIZES.items():
        assert block.GetInputPort(name).HasValue(block_context), name
        assert len(block.GetInputPort(name).Eval(block_context)) == size(N)
    assert [p.name for p in controller_registry.INPUT_PORTS] == list(EXPECTED_SIZES)
