"""Moving goals: every position policy in the goal's moving frame, and the conditioned policy
format (``maples-policy-conditioned-2``): goal velocity and tuning.

- the block, given a goal moving at a known velocity on its ``nearest_goal`` port (knots
  ``g + i δt v``), commands ``v + π([x − x_d0, u_d0 − v, x − g*_0, v, β/α, α, P/Q])``, the
  network and the inputs written out by hand here; the paper's policy ``v + π([x − x_d0,
  u_d0 − v, x − g*_0])``, and at rest exactly the paper's ``π(f)``; a switch of the selected goal
  between knots 0, 1 and 2 is no velocity (0), a goal faster than 0.5 m/s is clipped;
- the numpy and torch goal velocity (training) and the blocks' plain-float one agree bit for bit
  on generated knots;
- the guarded policy's monitor sees the same 18 inputs;
- a file of one format where another is expected is an ``InputError`` naming the file and field
  (``policy.format``, ``format``), the block refuses a conditioned network without its tuning;
- the ONNX export of a conditioned policy equals the numpy forward (onnxruntime);
- the point-mass driver moves the goals: the MPC (the teacher) ends within 1 mm of a goal moving
  at 10 cm/s, measured against the goal's position at the final time;
- the paper's shipped policy still loads as ``maples-policy-1`` and is unchanged bit for bit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import make_controller
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.learning.demonstrations import (
    Conditioning,
    Demonstration,
    condition_demonstrations,
    goals_at,
)
from maples_drake.learning.point_mass_driver import MpcSetup, run_lockstep
from maples_drake.policy.monitor import fit_monitor
from maples_drake.policy.network import (
    CONDITIONED_INPUT_SIZE,
    CONDITIONED_POLICY_FORMAT,
    POLICY_FORMAT,
    NumpyPolicy,
    PolicyWeights,
    goal_velocity_feature,
    horizon_goal_feature,
    knot_goal_velocity,
    knot_horizon_goal,
    load_policy,
    save_policy,
    shipped_policy_path,
)
from maples_drake.systems.controllers.maples_policy import MaplesPolicy
from tests.support import hand_policy_command as hand_command
from tests.support import random_policy_weights

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
N = 20
DT = 0.02


def conditioned_weights(seed: int = 0) -> PolicyWeights:
    return random_policy_weights(seed, inputs=CONDITIONED_INPUT_SIZE)


def paper_weights(seed: int = 0) -> PolicyWeights:
    return random_policy_weights(seed)


def run_block(dut, goal_knots: np.ndarray, x, x_ref0, u_ref0) -> np.ndarray:
    context = dut.CreateDefaultContext()
    reference = np.tile(x_ref0, N + 1)
    ports = {
        "tool_position": x,
        "reference_positions": reference,
        "reference_velocities": np.tile(u_ref0, N),
        "weight": np.full(N + 1, 0.2),
        "nearest_goal": goal_knots.ravel(),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
    }
    for name, value in ports.items():
        dut.GetInputPort(name).FixValue(context, value)
    Simulator(dut, context).AdvanceTo(0.01)  # the update at t = 0 has run
    return dut.GetOutputPort("tool_velocity_command").Eval(context).copy()


def test_the_block_commands_the_network_of_a_goal_moving_at_a_known_velocity():
    weights = conditioned_weights()
    alpha, beta, P, Q = 40.0, 3.2, 150.0, 100.0  # takeover 8 cm, pull 1.5
    dut = MaplesPolicy(
        weights=weights, horizon=N, period=0.02, tuning=[beta / alpha, alpha, P / Q], dt=DT
    )
    goal, velocity = np.array([0.55, -0.1, 0.05]), np.array([0.0, 0.05, 0.02])  # 5 cm/s in y
    knots = goal + DT * np.arange(N + 1)[:, None] * velocity  # the goal weight's prediction
    x, x_ref0, u_ref0 = np.array([0.5, 0.0, 0.2]), np.array([0.52, -0.05, 0.12]), [0.1, -0.2, 0.0]
    # By hand: the errors, the operator's velocity seen from the goal (u_d0 − v), the goal at
    # the last knot where it is now (the same goal: x − g again), the goal's velocity (5 cm/s
    # in y, 2 cm/s up), β/α, α, P/Q; the command is v + the network.
    f = [
        0.5 - 0.52, 0.0 + 0.05, 0.2 - 0.12,
        0.1 - 0.0, -0.2 - 0.05, 0.0 - 0.02,
        0.5 - 0.55, 0.0 + 0.1, 0.2 - 0.05,
        0.5 - 0.55, 0.0 + 0.1, 0.2 - 0.05,
        0.0, 0.05, 0.02,
        0.08, 40.0, 1.5,
    ]  # fmt: skip
    u = run_block(dut, knots, x, x_ref0, u_ref0)
    np.testing.assert_allclose(u, velocity + hand_command(weights, f), rtol=0, atol=1e-12)
    # A static goal: the network at v = 0, nothing added.
    static = run_block(dut, np.tile(goal, (N + 1, 1)), x, x_ref0, u_ref0)
    f_static = f[:3] + [0.1, -0.2, 0.0] + f[6:12] + [0, 0, 0] + f[15:]
    np.testing.assert_allclose(static, hand_command(weights, f_static), atol=1e-12)
    assert not np.allclose(static, u)
    # The reference is nearest another goal at the end of the horizon (from knot 15 on): that
    # goal, where it is now (its knot-20 position less 20 δt v), is the input x − ĝ_N.
    other = np.array([0.4, 0.2, 0.05])
    switched = knots.copy()
    switched[15:] = other + DT * np.arange(15, N + 1)[:, None] * velocity
    f_switched = f[:9] + [0.5 - 0.4, 0.0 - 0.2, 0.2 - 0.05] + f[12:]
    u = run_block(dut, switched, x, x_ref0, u_ref0)
    np.testing.assert_allclose(u, velocity + hand_command(weights, f_switched), atol=1e-12)


def test_the_paper_policy_follows_a_moving_goal_in_its_frame_and_is_the_paper_at_rest():
    weights = paper_weights(3)
    dut = MaplesPolicy(weights=weights, horizon=N, period=0.02, dt=DT)
    goal, velocity = np.array([0.55, -0.1, 0.05]), np.array([-0.03, 0.08, 0.0])
    knots = goal + DT * np.arange(N + 1)[:, None] * velocity
    x, x_ref0, u_ref0 = np.array([0.5, 0.0, 0.2]), np.array([0.52, -0.05, 0.12]), [0.1, -0.2, 0.0]
    f = [
        0.5 - 0.52, 0.0 + 0.05, 0.2 - 0.12,
        0.1 + 0.03, -0.2 - 0.08, 0.0,
        0.5 - 0.55, 0.0 + 0.1, 0.2 - 0.05,
    ]  # fmt: skip
    hand = velocity + hand_command(weights, f)
    np.testing.assert_allclose(run_block(dut, knots, x, x_ref0, u_ref0), hand, atol=1e-12)
    # At rest the block is the paper's policy bit for bit (its forward of the nine errors), with
    # or without the knot spacing; without it, moving goals are taken to be at rest.
    static = np.tile(goal, (N + 1, 1))
    paper = NumpyPolicy(weights)(np.concatenate([x - x_ref0, u_ref0, x - goal])).copy()
    np.testing.assert_array_equal(run_block(dut, static, x, x_ref0, u_ref0), paper)
    rest = MaplesPolicy(weights=weights, horizon=N, period=0.02)
    np.testing.assert_array_equal(run_block(rest, knots, x, x_ref0, u_ref0), paper)


@pytest.mark.parametrize("switch_at", [1, 2])
def test_a_switch_of_the_selected_goal_is_no_velocity(switch_at):
    weights = conditioned_weights(1)
    dut = MaplesPolicy(weights=weights, horizon=N, period=0.02, tuning=[0.1, 60.0, 2.0], dt=DT)
    knots = np.tile([0.5, 0.0, 0.05], (N + 1, 1))
    knots[switch_at:] = [0.5, 0.15, 0.05]  # another goal from this knot on: a jump, not a motion
    x = np.array([0.45, 0.02, 0.2])
    u = run_block(dut, knots, x, x, np.zeros(3))
    f = [0, 0, 0, 0, 0, 0, -0.05, 0.02, 0.15, -0.05, -0.13, 0.15, 0.0, 0.0, 0.0, 0.1, 60.0, 2.0]
    np.testing.assert_allclose(u, hand_command(weights, f), atol=1e-12)


def test_a_goal_faster_than_half_a_metre_per_second_is_clipped():
    weights = paper_weights(2)
    dut = MaplesPolicy(weights=weights, horizon=N, period=0.02, dt=DT)
    goal, velocity = np.array([0.5, 0.0, 0.05]), np.array([0.0, 0.8, -0.1])
    knots = goal + DT * np.arange(N + 1)[:, None] * velocity
    x = np.array([0.45, 0.02, 0.2])
    v = np.array([0.0, 0.5, -0.1])
    f = list(np.zeros(3)) + list(-v) + list(x - goal)
    hand = v + hand_command(weights, f)
    np.testing.assert_allclose(run_block(dut, knots, x, x, np.zeros(3)), hand, atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(
    knots=st.lists(
        st.tuples(*[st.floats(-1.0, 1.0, allow_subnormal=False)] * 3), min_size=2, max_size=4
    ),
    motion=st.tuples(*[st.floats(-0.7, 0.7)] * 3),
    moving=st.booleans(),
    dt=st.sampled_from([0.002, 0.01, 0.02, 0.05]),
)
def test_every_goal_velocity_computation_gives_the_same_bits(knots, motion, moving, dt):
    import torch

    goals = np.array(knots)
    if moving:  # one goal at constant velocity, as the goal weight predicts it
        goals = goals[0] + dt * np.arange(len(goals))[:, None] * np.array(motion)
    by_numpy = goal_velocity_feature(goals, dt)
    by_torch = goal_velocity_feature(torch.from_numpy(goals), dt, xp=torch).numpy()
    plain = knot_goal_velocity(goals.ravel(), dt)
    by_block = np.zeros(3) if plain is None else np.array(plain)
    np.testing.assert_array_equal(by_numpy, by_torch)
    np.testing.assert_array_equal(by_numpy, by_block)
    # The horizon's goal in the goal's frame, likewise.
    horizon = horizon_goal_feature(goals, dt, by_numpy)
    by_torch = horizon_goal_feature(torch.from_numpy(goals), dt, torch.from_numpy(by_numpy))
    np.testing.assert_array_equal(horizon, by_torch.numpy())
    np.testing.assert_array_equal(horizon, knot_horizon_goal(goals.ravel(), dt, plain))
    # In a batch too, each row as alone.
    batch = np.stack([goals, goals[::-1]])
    np.testing.assert_array_equal(goal_velocity_feature(batch, dt)[0], by_numpy)
    if moving and len(goals) >= 3:  # a constant velocity is found, clipped to ±0.5 m/s
        expected = np.clip(np.array(motion), -0.5, 0.5)
        np.testing.assert_allclose(by_numpy, expected, atol=1e-9)


def test_the_guarded_monitor_tests_the_eighteen_inputs():
    from maples_drake.solver.ocp import Constraints
    from maples_drake.systems.controllers.guarded_policy import GuardedPolicy
    from maples_drake.systems.controllers.mpc import AlIlqrMpc

    rng = np.random.default_rng(2)
    scale = np.array([0.1] * 3 + [0.25] * 3 + [0.1] * 9 + [0.1, 50.0, 2.0])
    monitor = fit_monitor(rng.normal(size=(500, 18)) * scale, scale)
    mpc = AlIlqrMpc(
        horizon=N,
        dt=DT,
        Q=np.eye(3) * 100,
        R=np.eye(3),
        P=np.eye(3) * 200,
        constraints=Constraints(),
    )
    kwargs = dict(
        monitor=monitor,
        mpc=mpc,
        constraint_distance=0.1,
        clear_time=0.25,
        plane_normals=np.zeros((0, 3)),
        plane_offsets=np.zeros(0),
        ellipsoid_centers=np.zeros((0, 3)),
        ellipsoid_radii=np.zeros((0, 3)),
        horizon=N,
    )
    tuning = [0.08, 40.0, 1.5]
    dut = GuardedPolicy(weights=conditioned_weights(), tuning=tuning, dt=DT, **kwargs)
    x, x_ref0, u_ref0 = np.array([0.5, 0.0, 0.2]), np.array([0.52, -0.05, 0.12]), np.zeros(3)
    g0, v, gN = np.array([0.55, -0.1, 0.05]), np.array([0.0, 0.05, 0.0]), np.array([0.4, 0.2, 0])
    f = np.concatenate([x - x_ref0, u_ref0 - v, x - g0, x - gN, v, tuning])
    distance = dut.distance(x, x_ref0, u_ref0, g0, v, gN)
    assert distance == pytest.approx(monitor.distance(f), rel=1e-12)
    with pytest.raises(ValueError, match="monitor tests 9 inputs, the policy has 18"):
        GuardedPolicy(
            weights=conditioned_weights(),
            tuning=tuning,
            dt=DT,
            **dict(kwargs, monitor=fit_monitor(rng.normal(size=(50, 9)), np.ones(9))),
        )


def test_a_file_of_one_format_where_another_is_expected_is_an_error(tmp_path):
    conditioned = save_policy(tmp_path / "conditioned.npz", conditioned_weights())
    paper = shipped_policy_path()
    assert load_policy(conditioned).format == CONDITIONED_POLICY_FORMAT
    with pytest.raises(InputError, match="conditioned-2.*18 inputs.*'maples-policy-1'") as error:
        load_policy(conditioned, expected_format=POLICY_FORMAT)
    assert "conditioned.npz" in str(error.value) and "format" in str(error.value)
    with pytest.raises(InputError, match="'maples-policy-1' policy \\(9 inputs\\) where"):
        load_policy(paper, expected_format=CONDITIONED_POLICY_FORMAT)

    scenario = load_scenario(PICK)
    wants_paper = dataclasses.replace(scenario.policy, path=str(conditioned), format=POLICY_FORMAT)
    with pytest.raises(InputError, match="policy.format") as error:
        arguments.policy_weights(wants_paper)
    assert "conditioned.npz" in str(error.value) and "18 inputs" in str(error.value)
    # The format alone selects the shipped policy of that format.
    paper_selected = dataclasses.replace(scenario.policy, format=POLICY_FORMAT)
    assert arguments.policy_file(paper_selected) == paper
    selected = dataclasses.replace(scenario.policy, format=CONDITIONED_POLICY_FORMAT)
    assert arguments.policy_file(selected).name == "maples_policy_conditioned.npz"

    with pytest.raises(ValueError, match="needs its tuning"):
        MaplesPolicy(weights=conditioned_weights(), horizon=N)
    with pytest.raises(ValueError, match="takes no tuning"):
        MaplesPolicy(weights=load_policy(paper), horizon=N, tuning=[0.1, 60, 2], dt=DT)

    # A corrupted format name: the arrays of one format, the name of another.
    arrays = dict(np.load(conditioned))
    arrays["format"] = np.array(POLICY_FORMAT)
    np.savez(tmp_path / "lying.npz", **arrays)
    with pytest.raises(InputError, match=r"lying.npz: field 'W1': shape \(128, 18\), expected"):
        load_policy(tmp_path / "lying.npz")


def test_a_scenario_builds_the_conditioned_block_with_its_own_tuning(tmp_path):
    path = save_policy(tmp_path / "conditioned.npz", conditioned_weights(), card={})
    scenario = load_scenario(PICK)
    scenario = dataclasses.replace(
        scenario,
        controller="policy",
        policy=dataclasses.replace(scenario.policy, path=str(path)),
        weights=dataclasses.replace(scenario.weights, alpha=50.0, beta=4.0, P=[300.0] * 3),
    )
    with pytest.warns(UserWarning, match="does not record the problem"):
        block = make_controller(scenario)
    np.testing.assert_allclose(block.network.tuning, [0.08, 50.0, 3.0], rtol=1e-15)
    assert block.weights.conditioned


def test_the_onnx_export_of_a_conditioned_policy_equals_the_numpy_forward(tmp_path):
    pytest.importorskip("onnxruntime")
    import onnx
    import onnxruntime

    from maples_drake.learning.onnx_export import export_policy

    weights = conditioned_weights(4)
    path = save_policy(tmp_path / "conditioned.npz", weights)
    result = export_policy(path, tmp_path / "conditioned.onnx")
    model = onnx.load(result.path)
    meta = {entry.key: entry.value for entry in model.metadata_props}
    assert meta["maples_drake.source_format"] == CONDITIONED_POLICY_FORMAT
    assert meta["maples_drake.input_shape"] == "batch,18"
    assert meta["maples_drake.input_columns"].split(",")[9:] == [
        "horizon_goal_err_x", "horizon_goal_err_y", "horizon_goal_err_z",
        "goal_vel_x", "goal_vel_y", "goal_vel_z", "takeover_distance", "sharpness", "goal_pull",
    ]  # fmt: skip
    session = onnxruntime.InferenceSession(str(result.path), providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(5)
    features = np.concatenate(
        [rng.uniform(-0.3, 0.3, (200, 15)), rng.uniform([0.05, 20, 0.5], [0.2, 100, 5], (200, 3))],
        axis=1,
    )
    got = session.run(["command"], {"features": features})[0]
    expected = np.array([hand_command(weights, list(row)) for row in features[:5]])
    np.testing.assert_allclose(got[:5], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got, weights.forward(features), rtol=0, atol=1e-12)


def test_the_driver_moves_the_goals_and_the_mpc_follows_them_within_a_millimetre():
    scenario = load_scenario(PICK)
    setup = MpcSetup.from_scenario(scenario)
    goal = np.array([0.5, 0.0, 0.05])
    t = DT * np.arange(150)
    reach = goal + np.array([-0.1, -0.1, 0.1]) * np.clip(1.0 - t / 1.0, 0.0, 1.0)[:, None]
    demo = Demonstration(positions=reach, goal=goal, goal_rotation=np.eye(3), start=reach[0].copy())
    conditioning = Conditioning(static_fraction=0.0, goal_speed=(0.1, 0.1), planar_fraction=1.0)
    (moving,) = condition_demonstrations([demo], np.random.default_rng(0), conditioning, period=DT)
    assert np.linalg.norm(moving.goal_velocity) == pytest.approx(0.1)
    assert moving.goal_velocity[2] == 0.0
    # At the shipped tuning: the operator follows the goal, the MPC too.
    moving = dataclasses.replace(moving, tuning=np.array([0.1, 60.0, 2.0]))
    rollout = run_lockstep(setup, [moving], alpha=1.0, with_hessian=False)
    final_time = DT * (rollout.states.shape[1] - 1)
    error = np.linalg.norm(rollout.states[0, -1] - goals_at(moving, final_time))
    assert error < 1e-3, error
    # The samples carry the goal velocity the MPC predicted, and the tuning.
    samples = rollout.samples
    np.testing.assert_allclose(samples.goal_velocity0[-1], moving.goal_velocity, atol=1e-12)
    np.testing.assert_array_equal(samples.tuning0[-1], [0.1, 60.0, 2.0])
    assert samples.features().shape == (len(samples), 18)
    # One goal over the horizon: the goal at the last knot, where it is now, is g*_0.
    np.testing.assert_allclose(samples.horizon_goal0, samples.goal0, atol=1e-12)
    # A static goal would be 0.1 m/s × 3 s away from where it ends: the goals did move.
    assert np.linalg.norm(rollout.states[0, -1] - goal) > 0.25


def test_the_paper_policy_is_unchanged_bit_for_bit():
    path = shipped_policy_path()
    card = json.loads(path.with_suffix(".json").read_text())
    assert hashlib.sha256(path.read_bytes()).hexdigest() == card["weights_sha256"]
    weights = load_policy(path, expected_format=POLICY_FORMAT)
    assert weights.format == POLICY_FORMAT and weights.input_size == 9
    assert card["trained_for"]["weights"]["P"] == [200.0, 200.0, 200.0]
