"""The controller registry is the only list of controllers (issue 11 item 2, issue 13).

A controller added to :data:`maples_drake.assembly.controller_registry.CONTROLLERS` (here, for the test,
``hold``: drive the tool to a fixed point) is at once a scenario's ``controller:``, a
``--controller`` choice of every command, listed in their help, evaluated by ``evaluate``,
labelled in the report, timed by ``bench`` and soaked by ``soak``; a controller taken out of it
is none of these. Nothing else in the package lists controller names.

In yaw mode the registry builds the yaw blocks (teleop, blending, the 4-D MPC, the yaw policy),
and the contract (``check_block``) checks their yaw ports by name and size.
"""

from __future__ import annotations

import ast
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from maples_drake.apps import bench, cli
from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.scenario import load_scenario, validate_scenario
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.evaluation import experiments, markdown, numbers, soak
from maples_drake.solver.ocp_yaw import YawWeights
from maples_drake.systems.controllers.direct_teleop import DirectTeleop
from maples_drake.systems.controllers.maples_policy import MaplesPolicy, MaplesYawPolicy
from maples_drake.systems.controllers.yaw_mpc import AlIlqrYawMpc
from tests.assembly.test_controller_plugins import TARGET, HoldPoint
from tests.support import PICK, YAW_BLOCK_HORIZON

REPO = Path(__file__).resolve().parents[2]

HOLD = controller_registry.ControllerEntry(
    name="hold",
    label="hold a point",
    colour="tab:brown",
    build=lambda scenario: HoldPoint(target=TARGET, gain=3.0, period=scenario.control_period),
    description="drives the tool to a fixed point (a test controller)",
)


@pytest.fixture
def with_hold(monkeypatch):
    """The registry with ``hold`` added after the package's controllers."""
    monkeypatch.setitem(controller_registry.CONTROLLERS, "hold", HOLD)


@pytest.fixture
def only_hold(monkeypatch):
    """The registry with ``hold`` as its only controller."""
    monkeypatch.setattr(controller_registry, "CONTROLLERS", {"hold": HOLD})


COMMANDS_WITH_CONTROLLER = (
    ["simulate", str(PICK)],
    ["teleop", str(PICK)],
    ["evaluate"],
    ["soak", str(PICK)],
    ["bench"],
)


def test_every_command_takes_and_lists_exactly_the_registered_controllers(with_hold, capsys):
    parser = cli.make_parser()
    for argv in COMMANDS_WITH_CONTROLLER:
        args = parser.parse_args([*argv, "--controller", "hold"])
        assert args.controller in ("hold", ["hold"]), argv
        with pytest.raises(SystemExit):
            parser.parse_args([argv[0], "--help"])
        help_text = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
        for name in controller_registry.names():
            assert f"{name}:" in help_text, (argv, name)
        assert HOLD.description in help_text


def test_a_controller_taken_out_of_the_registry_is_rejected_everywhere(monkeypatch):
    remaining = {k: v for k, v in controller_registry.CONTROLLERS.items() if k != "blend"}
    monkeypatch.setattr(controller_registry, "CONTROLLERS", remaining)
    parser = cli.make_parser()
    for argv in COMMANDS_WITH_CONTROLLER:
        with pytest.raises(InputError, match="unknown controller 'blend'"):
            parser.parse_args([*argv, "--controller", "blend"])
    with pytest.raises(InputError, match="field 'controller'.*unknown controller 'blend'"):
        validate_scenario(Scenario(controller="blend"))
    names, _ = experiments.available_controllers(load_scenario(PICK))
    assert "blend" not in names


def test_a_registered_controller_is_a_scenario_controller(with_hold):
    validate_scenario(Scenario(controller="hold"))
    with pytest.raises(InputError, match="unknown controller 'holdd'"):
        validate_scenario(Scenario(controller="holdd"))


def test_the_evaluation_runs_and_labels_the_registered_controllers(with_hold):
    scenario = load_scenario(PICK)
    names, unavailable = experiments.available_controllers(scenario)
    assert list(names) == [n for n in controller_registry.names() if n not in unavailable]
    assert names[-1] == "hold"
    (spec,) = experiments.plan(("hold",), sizes=experiments.QUICK)["tracking"]
    result = experiments.run_episode(spec)
    assert np.linalg.norm(result.log.robot[-1] - TARGET) < 1e-3  # the registry's builder ran
    collected = numbers.collect([result], controllers=("hold",), unavailable={}, settings={})
    table = "\n".join(markdown.summary_table(collected))
    assert "| hold a point |" in table
    assert "hold a point" in markdown.summary(collected, Path("out"))


def test_bench_and_soak_time_the_registered_controllers(only_hold, monkeypatch):
    monkeypatch.setattr(bench, "REALTIME_RUNS", 1)
    part = bench.realtime_factor_section(1)
    assert list(part["realtime_factor"]) == ["hold"]
    assert part["realtime_factor"]["hold"] > 0.0
    result = soak.run_soak(Scenario(controller="hold"), hours=0.002)
    assert [r["controller"] for r in result["controllers"]] == ["hold"]


def test_no_other_module_lists_controller_names():
    """No tuple, list, set or dict of two or more of the package's controller names outside the
    registry (a lone name, like the MPC a data generator builds, is not a list)."""
    names = {"policy", "mpc", "teleop", "blend"}
    offenders = []
    for path in (REPO / "maples_drake").rglob("*.py"):
        if path.name == "controller_registry.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Tuple | ast.List | ast.Set):
                items = node.elts
            elif isinstance(node, ast.Dict):
                items = [k for k in node.keys if k is not None]
            else:
                continue
            found = {e.value for e in items if isinstance(e, ast.Constant) and e.value in names}
            if len(found) >= 2:
                offenders.append(f"{path.relative_to(REPO)}:{node.lineno} {sorted(found)}")
    assert not offenders, offenders


def test_the_yaw_experiment_runs_exactly_the_controllers_that_build_in_yaw_mode():
    # Each entry's yaw_mode flag is what its builder does in a yaw-mode scenario; the yaw
    # experiment plans episodes for those (and for plug-ins, whose builder decides) only.
    yaw_scenario = experiments.default_yaw_scenario()
    for name in controller_registry.names():
        if controller_registry.runs_in_yaw_mode(name):
            controller_registry.build_controller(yaw_scenario, name)
        else:
            with pytest.raises(InputError, match="yaw.enabled"):
                controller_registry.build_controller(yaw_scenario, name)
    assert not controller_registry.runs_in_yaw_mode("guarded")
    assert controller_registry.runs_in_yaw_mode("some.module:factory")
    specs = experiments.plan(("mpc", "guarded", "teleop"), sizes=experiments.QUICK)["yaw"]
    assert {spec.controller for spec in specs} == {"mpc", "teleop"}


# ---------------------------------------------------------------------------------------------
# Yaw mode: the contract's yaw ports
# ---------------------------------------------------------------------------------------------


YAW_K, YAW_K_PSI, YAW_K_G = 10.0, 6.0, 4.0

YAW_INPUTS = [
    "tool_yaw",
    "reference_yaws",
    "reference_yaw_rates",
    "nearest_goal_yaw",
    "nearest_goal_symmetry",
]


def test_yaw_blocks_declare_the_yaw_ports_and_position_only_blocks_do_not():
    yaw_block = DirectTeleop(horizon=YAW_BLOCK_HORIZON, gain=YAW_K, yaw_gain=YAW_K_PSI)
    names = [yaw_block.get_input_port(i).get_name() for i in range(yaw_block.num_input_ports())]
    assert names[-5:] == YAW_INPUTS
    assert yaw_block.HasOutputPort("tool_yaw_rate_command")
    plain = DirectTeleop(horizon=YAW_BLOCK_HORIZON, gain=YAW_K)
    assert plain.num_input_ports() == 6 and not plain.HasOutputPort("tool_yaw_rate_command")
    controller_registry.check_block(yaw_block, YAW_BLOCK_HORIZON, yaw=True)
    with pytest.raises(InputError, match="'tool_yaw' is provided only in yaw mode"):
        controller_registry.check_block(yaw_block, YAW_BLOCK_HORIZON)
    controller_registry.check_block(
        plain, YAW_BLOCK_HORIZON, yaw=True
    )  # a yaw scenario takes it as it is


def test_the_registry_builds_yaw_teleop_and_blending_in_yaw_mode():
    scenario = load_scenario(PICK)
    for name in ("teleop", "blend"):
        assert not controller_registry.build_controller(scenario, name).HasOutputPort(
            "tool_yaw_rate_command"
        )
    scenario.yaw.enabled = True
    for name in ("teleop", "blend"):
        block = controller_registry.build_controller(scenario, name)
        assert block.HasOutputPort("tool_yaw_rate_command") and block.omega_max == 2.0
    # The MPC is the 4-D one in yaw mode (systems/yaw_mpc; tests/systems/test_yaw_controllers.py).
    assert controller_registry.build_controller(scenario, "mpc").HasOutputPort(
        "tool_yaw_rate_command"
    )


def test_a_yaw_port_of_the_wrong_size_is_named():
    from pydrake.systems.framework import LeafSystem

    dut = LeafSystem()
    dut.DeclareVectorInputPort("reference_yaws", YAW_BLOCK_HORIZON)  # YAW_BLOCK_HORIZON+1 expected
    dut.DeclareVectorOutputPort("tool_velocity_command", 3, lambda context, out: None)
    with pytest.raises(InputError, match=r"'reference_yaws' has size 4; expected .* N\+1 = 5"):
        controller_registry.check_block(dut, YAW_BLOCK_HORIZON, yaw=True)
    other = LeafSystem()
    other.DeclareVectorOutputPort("tool_velocity_command", 3, lambda context, out: None)
    other.DeclareVectorOutputPort("tool_yaw_rate_command", 2, lambda context, out: None)
    with pytest.raises(InputError, match="'tool_yaw_rate_command' has size 2"):
        controller_registry.check_block(other, YAW_BLOCK_HORIZON, yaw=True)


ROTATED = "diagrams/pick_rotated_blocks.yaml"


def test_the_registry_builds_the_yaw_blocks_in_yaw_mode() -> None:
    scenario = load_scenario(ROTATED)
    mpc = controller_registry.build_controller(scenario, "mpc")
    assert isinstance(mpc, AlIlqrYawMpc)
    assert mpc.yaw_weights == YawWeights(
        q=scenario.yaw.q, p=scenario.yaw.p, r=scenario.yaw.r, omega_max=scenario.yaw.omega_max
    )
    policy = controller_registry.build_controller(scenario, "policy")
    assert isinstance(policy, MaplesYawPolicy) and policy.weights.yaw
    for block in (mpc, policy):
        for spec in controller_registry.YAW_INPUT_PORTS:
            assert block.HasInputPort(spec.name), spec.name
        assert block.HasOutputPort("tool_yaw_rate_command")
    position = replace(scenario, yaw=replace(scenario.yaw, enabled=False))
    assert not controller_registry.build_controller(position, "mpc").HasInputPort("tool_yaw")


def test_a_yaw_policy_in_a_position_only_scenario_is_an_error_naming_the_file(tmp_path) -> None:
    scenario = load_scenario(ROTATED)
    path = arguments.policy_file(scenario.policy, yaw=True)
    position = replace(
        scenario, yaw=replace(scenario.yaw, enabled=False), policy=replace(scenario.policy)
    )
    position.policy.path = str(path)
    with pytest.raises(InputError, match="needs yaw mode") as error:
        controller_registry.build_controller(position, "policy")
    assert str(path) in str(error.value)
    # A position-only policy file still runs in yaw mode (the tool then keeps its yaw).
    scenario.policy.path = str(arguments.policy_file(position.policy).parent / "maples_policy.npz")
    block = controller_registry.build_controller(scenario, "policy")
    assert isinstance(block, MaplesPolicy) and not block.HasOutputPort("tool_yaw_rate_command")
