"""The 4-D MPC block and the yaw policy block (issue 14), driven through their ports.

- :class:`~maples_drake.systems.controllers.yaw_mpc.AlIlqrYawMpc` on the plane example with a yaw half whose
  rate box binds: its commands ``(u, ω)`` against Clarabel's solution of the joint 4-D program
  built here from the raw port values (the operator's yaw several turns away, the measured yaw
  near ±π), its holding and counting on invalid input, and its warm-started second step.
- :class:`~maples_drake.systems.controllers.maples_policy.MaplesYawPolicy`: its command against the network
  written out unit by unit, with the wrapped differences computed here by brute force, over
  generated weights and inputs.
- The registry's ``mpc`` and ``policy`` build the yaw blocks in yaw mode, and keep the contract.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.policy.network import PolicyWeights, load_policy, save_policy
from maples_drake.solver.drake_ocp_yaw import solve_pose_with
from maples_drake.solver.examples import GOAL_SYMMETRIES, GOAL_YAWS, example_problem
from maples_drake.solver.ocp_yaw import YawProblem, YawWeights
from maples_drake.systems.controllers.maples_policy import MaplesPolicy, MaplesYawPolicy
from maples_drake.systems.controllers.yaw_mpc import AlIlqrYawMpc

pytestmark = pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")

PERIOD = 0.02
WEIGHTS = YawWeights(q=1.0, p=2.0, r=0.01, omega_max=2.0)
REPO_DIAGRAMS = "diagrams/pick_rotated_blocks.yaml"


def make_mpc(problem) -> AlIlqrYawMpc:
    return AlIlqrYawMpc(
        horizon=problem.horizon,
        dt=problem.dt,
        Q=problem.Q,
        R=problem.R,
        P=problem.P,
        constraints=problem.constraints,
        yaw=WEIGHTS,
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


def fix(dut, context, values: dict) -> None:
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
        weights=WEIGHTS,
    )
    result = solve_pose_with(problem, yaw, "clarabel", tight=True)
    assert result.success
    return result


def step(dut, context, until: float) -> tuple[np.ndarray, float, np.ndarray]:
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
    fix(dut, context, values)
    u, omega, status = step(dut, context, 0.01)
    expected = joint_reference(problem, values)
    np.testing.assert_allclose(u, expected.u[0, :3], rtol=0, atol=1e-5)
    assert math.isclose(omega, expected.u[0, 3], abs_tol=1e-6)
    assert np.count_nonzero(expected.rate_multipliers) > 0  # the rate box binds
    assert abs(omega) <= WEIGHTS.omega_max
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
    # The next step (warm-started from the shifted solution) answers its own problem.
    moved = replace(problem, x0=problem.x0 + PERIOD * u)
    later = port_values(moved, psi + PERIOD * omega, psi_ref + 0.05, np.full(N, 2.5))
    fix(dut, context, later)
    u2, omega2, status = step(dut, context, 0.03)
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
    fix(dut, context, poisoned)
    u, omega, status = step(dut, context, 0.01)
    assert np.all(u == 0.0) and omega == 0.0
    assert status[0] == 4 and status[4] == 1 and status[5] == 1  # invalid input, counted
    fix(dut, context, values)
    u, omega, status = step(dut, context, 0.03)
    assert status[0] == 0 and status[4] == 1 and omega != 0.0  # converges again


def test_the_registry_builds_the_yaw_blocks_in_yaw_mode() -> None:
    scenario = load_scenario(REPO_DIAGRAMS)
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
    scenario = load_scenario(REPO_DIAGRAMS)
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


# ---------------------------------------------------------------------------------------------
# The yaw policy block against the network written out
# ---------------------------------------------------------------------------------------------


def wrapped(angle: float, n: float) -> float:
    """The difference to the nearest of ``k·2π/n``, by brute force over k."""
    k = np.arange(-20 * n, 20 * n + 1)
    candidates = angle - 2 * math.pi * k / n
    return float(candidates[np.argmin(np.abs(candidates))])


def by_hand(weights: PolicyWeights, features: np.ndarray) -> np.ndarray:
    out = []
    for i in range(weights.output_size):
        total = weights.b2[i]
        for j in range(128):
            a = weights.b1[j] + sum(weights.W1[j, m] * features[m] for m in range(12))
            h = math.tanh(a) if weights.activation == "tanh" else max(a, 0.0)
            total += weights.W2[i, j] * h
        out.append(total)
    return np.array(out)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 2**31),
    psi=st.floats(-math.pi, math.pi),
    psi_ref=st.floats(-20.0, 20.0),
    grasp=st.floats(-math.pi, math.pi),
    n=st.integers(1, 6),
    activation=st.sampled_from(["tanh", "relu"]),
)
def test_the_yaw_policy_block_is_the_network_of_its_twelve_inputs(
    seed, psi, psi_ref, grasp, n, activation
) -> None:
    rng = np.random.default_rng(seed)
    weights = PolicyWeights(
        W1=rng.normal(scale=0.3, size=(128, 12)),
        b1=rng.normal(scale=0.1, size=128),
        W2=rng.normal(scale=0.1, size=(4, 128)),
        b2=rng.normal(scale=0.1, size=4),
        activation=activation,
    )
    N = 3
    dut = MaplesYawPolicy(weights=weights, horizon=N, period=PERIOD)
    context = dut.CreateDefaultContext()
    x = rng.uniform(0.3, 0.6, 3)
    x_ref = rng.uniform(0.3, 0.6, (N + 1, 3))
    u_ref = rng.normal(scale=0.2, size=(N, 3))
    goal = rng.uniform(0.3, 0.6, (N + 1, 3))
    omega_ref = rng.normal(size=N)
    values = {
        "tool_position": x,
        "reference_positions": x_ref,
        "reference_velocities": u_ref,
        "weight": np.full(N + 1, 0.5),
        "nearest_goal": goal,
        "nearest_goal_rotation": np.tile(np.eye(3), (N + 1, 1, 1)),
        "tool_yaw": [psi],
        "reference_yaws": np.full(N + 1, psi_ref),
        "reference_yaw_rates": omega_ref,
        "nearest_goal_yaw": np.full(N + 1, grasp),
        "nearest_goal_symmetry": np.full(N + 1, float(n)),
    }
    fix(dut, context, values)
    Simulator(dut, context).AdvanceTo(0.01)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    omega = dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]
    features = np.concatenate(
        [x - x_ref[0], u_ref[0], x - goal[0]],
    ).tolist() + [wrapped(psi - psi_ref, 1), omega_ref[0], wrapped(psi - grasp, n)]
    expected = by_hand(weights, np.array(features))
    np.testing.assert_allclose(np.append(u, omega), expected, rtol=1e-9, atol=1e-11)


def test_yaw_policy_files_round_trip_and_keep_their_format(tmp_path) -> None:
    rng = np.random.default_rng(0)
    weights = PolicyWeights(
        W1=rng.normal(size=(128, 12)),
        b1=rng.normal(size=128),
        W2=rng.normal(size=(4, 128)),
        b2=rng.normal(size=4),
    )
    path = save_policy(tmp_path / "yaw.npz", weights)
    assert str(np.load(path)["format"]) == "maples-policy-yaw-1"
    loaded = load_policy(path)
    assert loaded.yaw and np.array_equal(loaded.W1, weights.W1)
    # A file whose arrays and format disagree is refused, naming the array.
    arrays = dict(np.load(path))
    arrays["format"] = np.array("maples-policy-1")
    np.savez(tmp_path / "mixed.npz", **arrays)
    with pytest.raises(InputError, match=r"'W1': shape \(128, 12\), expected \(128, 9\)"):
        load_policy(tmp_path / "mixed.npz")
    with pytest.raises(ValueError, match="position-only"):
        MaplesYawPolicy(
            weights=load_policy(arguments.policy_file(load_scenario(REPO_DIAGRAMS).policy)),
            horizon=3,
        )
