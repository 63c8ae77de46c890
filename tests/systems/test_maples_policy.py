"""The ``MaplesPolicy`` controller block and the shipped policy (docs/learning.md, 'The policy').

- ``dut = MaplesPolicy(...)`` with fixed inputs commands ``clip(π([x − x_d0, u_d0, x − g*0]))``,
  the network written out independently here, and holds it for a period;
- a scenario picks the shipped policy by name, or its own ``policy.path``; a missing or bad file
  is an ``InputError`` naming it;
- the shipped policy in the full diagram ends within 1 cm of the operator's goal in at least 15
  of the 16 seeds of the default scenario and at the intended goal with packed goals (the goal
  is the one the synthetic operator was built to reach, the distance computed from the log);
- in yaw mode, ``MaplesYawPolicy``'s command against the network written out unit by unit, with
  the wrapped differences computed here by brute force, over generated weights and inputs, and
  yaw policy files keep their format.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import (
    build_diagram,
    intended_goal_index,
    make_controller,
    simulate,
)
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.policy.network import (
    PolicyWeights,
    card_path,
    load_policy,
    save_policy,
    shipped_policy_path,
)
from maples_drake.systems.controllers.maples_policy import MaplesPolicy, MaplesYawPolicy

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
PACKED = REPO / "diagrams" / "packed_goals.yaml"
SUCCESS_RADIUS = 0.01
N = 20


def random_weights(seed: int = 0) -> PolicyWeights:
    rng = np.random.default_rng(seed)
    return PolicyWeights(
        W1=rng.standard_normal((128, 9)) * 5.0,
        b1=rng.standard_normal(128),
        W2=rng.standard_normal((3, 128)) * 0.1,
        b2=rng.standard_normal(3) * 0.1,
    )


def fix_inputs(dut: MaplesPolicy, context, rng: np.random.Generator) -> dict[str, np.ndarray]:
    values = {
        "tool_position": rng.normal(scale=0.3, size=3),
        "reference_positions": rng.normal(scale=0.3, size=(N + 1) * 3),
        "reference_velocities": rng.normal(scale=0.2, size=N * 3),
        "weight": rng.uniform(size=N + 1),
        "nearest_goal": rng.normal(scale=0.3, size=(N + 1) * 3),
        "nearest_goal_rotation": np.tile(np.eye(3).ravel(), N + 1),
    }
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, value)
    return values


def expected_command(weights: PolicyWeights, v: dict[str, np.ndarray], u_max: float | None):
    x = v["tool_position"]
    f = np.concatenate(
        [x - v["reference_positions"][:3], v["reference_velocities"][:3], x - v["nearest_goal"][:3]]
    )
    hidden = np.array([np.tanh(weights.W1[j] @ f + weights.b1[j]) for j in range(128)])
    u = np.array([weights.W2[i] @ hidden + weights.b2[i] for i in range(3)])
    return u if u_max is None else np.clip(u, -u_max, u_max)


@pytest.mark.parametrize("u_max", [None, 0.05])
def test_policy_block_commands_the_network_of_the_error_inputs(u_max):
    weights = random_weights()
    dut = MaplesPolicy(weights=weights, horizon=N, period=0.02, u_max=u_max)
    context = dut.CreateDefaultContext()
    values = fix_inputs(dut, context, np.random.default_rng(3))
    simulator = Simulator(dut, context)
    simulator.AdvanceTo(0.01)  # the update at t = 0 has run
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    np.testing.assert_allclose(u, expected_command(weights, values, u_max), rtol=0, atol=1e-12)
    if u_max is not None:
        assert np.abs(u).max() == pytest.approx(u_max)
    assert len(dut.step_timer) == 1
    assert 0.0 <= dut.step_timer.compute_ms[0] <= dut.step_timer.step_ms[0]
    # Held until the next update, then recomputed from the new inputs.
    dut.GetInputPort("tool_position").FixValue(context, np.zeros(3))
    simulator.AdvanceTo(0.019)
    np.testing.assert_array_equal(dut.GetOutputPort("tool_velocity_command").Eval(context), u)
    simulator.AdvanceTo(0.021)
    values["tool_position"] = np.zeros(3)
    np.testing.assert_allclose(
        dut.GetOutputPort("tool_velocity_command").Eval(context),
        expected_command(weights, values, u_max),
        atol=1e-12,
    )


@settings(max_examples=40, deadline=None)
@given(
    weights_seed=st.integers(0, 2**32 - 1),
    inputs_seed=st.integers(0, 2**32 - 1),
    activation=st.sampled_from(["tanh", "relu"]),
    u_max=st.one_of(st.none(), st.floats(0.01, 1.0)),
)
def test_policy_block_is_the_network_for_any_weights_and_inputs(
    weights_seed, inputs_seed, activation, u_max
):
    """The forward through the ports against the network written out unit by unit."""
    weights = dataclasses.replace(random_weights(weights_seed), activation=activation)
    dut = MaplesPolicy(weights=weights, horizon=N, period=0.02, u_max=u_max)
    context = dut.CreateDefaultContext()
    values = fix_inputs(dut, context, np.random.default_rng(inputs_seed))
    Simulator(dut, context).AdvanceTo(0.01)
    x = values["tool_position"]
    f = np.concatenate(
        [x - values["reference_positions"][:3], values["reference_velocities"][:3]]
        + [x - values["nearest_goal"][:3]]
    )
    act = np.tanh if activation == "tanh" else (lambda z: max(z, 0.0))
    hidden = [act(float(weights.W1[j] @ f + weights.b1[j])) for j in range(128)]
    u = np.array([float(weights.W2[i] @ hidden + weights.b2[i]) for i in range(3)])
    expected = u if u_max is None else np.clip(u, -u_max, u_max)
    np.testing.assert_allclose(
        dut.GetOutputPort("tool_velocity_command").Eval(context), expected, rtol=1e-12, atol=1e-12
    )


def test_scenario_picks_the_shipped_policy_or_its_own_file(tmp_path):
    pick = load_scenario(PICK)
    block = make_controller(pick, "policy")
    shipped = load_policy(shipped_policy_path())
    np.testing.assert_array_equal(block.weights.W1, shipped.W1)
    maples = build_diagram(pick, controller="policy")
    assert isinstance(maples.controller, MaplesPolicy)

    from maples_drake.policy.network import save_policy

    own = save_policy(tmp_path / "own.npz", random_weights(5))
    mine = make_controller(
        dataclasses.replace(pick, policy=dataclasses.replace(pick.policy, path=str(own))), "policy"
    )
    np.testing.assert_array_equal(mine.weights.W1, random_weights(5).W1)

    for bad in (tmp_path / "absent.npz", tmp_path / "bad.npz"):
        if bad.name == "bad.npz":
            bad.write_bytes(b"not an npz")
        scenario = dataclasses.replace(pick, policy=dataclasses.replace(pick.policy, path=str(bad)))
        with pytest.raises(InputError, match=str(bad)):
            make_controller(scenario, "policy")


def test_shipped_policy_card_describes_the_shipped_file():
    # What the card says of the file, recomputed from the file: its digest and its layer sizes.
    import hashlib

    card = json.loads(card_path(shipped_policy_path()).read_text())
    weights = load_policy(shipped_policy_path())
    assert card["architecture"]["layers"] == [
        weights.W1.shape[1],
        weights.W1.shape[0],
        weights.W2.shape[0],
    ]
    assert card["architecture"]["activation"] == weights.activation
    digest = hashlib.sha256(shipped_policy_path().read_bytes()).hexdigest()
    assert card["weights_sha256"] == digest
    assert card["training"]["complete"]


# ---------------------------------------------------------------------------------------------
# The quality gate of the shipped policy, in the full diagram
# ---------------------------------------------------------------------------------------------


def final_goal_error(scenario) -> tuple[float, np.ndarray]:
    log = simulate(build_diagram(scenario, controller="policy")).log
    goal = arguments.goal_positions(scenario)[intended_goal_index(scenario)]
    return float(np.linalg.norm(log.robot[-1] - goal)), log.robot[-1]


def test_shipped_policy_reaches_the_operators_goal_in_15_of_16_seeds():
    # The card's gate figures, recomputed in today's diagram: they must still hold.
    gate = json.loads(card_path(shipped_policy_path()).read_text())["evaluation"]["diagram_gate"]
    pick = load_scenario(PICK)
    errors = [final_goal_error(dataclasses.replace(pick, seed=seed))[0] for seed in range(16)]
    successes = sum(e <= SUCCESS_RADIUS for e in errors)
    assert successes >= 15 == gate["default"]["required"], [round(1e3 * e, 1) for e in errors]
    assert successes >= gate["default"]["successes"] - 1
    recorded = gate["default"]["final_goal_error_mm"]
    assert abs(1e3 * np.median(errors) - recorded["median"]) <= 0.5


def test_shipped_policy_picks_the_intended_goal_with_packed_goals():
    packed = load_scenario(PACKED)
    error, final = final_goal_error(packed)
    assert error <= SUCCESS_RADIUS
    others = np.delete(arguments.goal_positions(packed), intended_goal_index(packed), axis=0)
    assert np.linalg.norm(others - final, axis=-1).min() > SUCCESS_RADIUS


# ---------------------------------------------------------------------------------------------
# Yaw mode: the yaw policy block against the network written out
# ---------------------------------------------------------------------------------------------


YAW_PERIOD = 0.02

ROTATED = "diagrams/pick_rotated_blocks.yaml"


def fix_ports(dut, context, values: dict) -> None:
    for name, value in values.items():
        dut.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float).ravel())


def wrapped(angle: float, n: float) -> float:
    """The difference to the nearest of ``k·2π/n``, by brute force over k."""
    k = np.arange(-20 * n, 20 * n + 1)
    candidates = angle - 2 * math.pi * k / n
    return float(candidates[np.argmin(np.abs(candidates))])


def yaw_by_hand(weights: PolicyWeights, features: np.ndarray) -> np.ndarray:
    out = []
    for i in range(weights.output_size):
        total = weights.b2[i]
        for j in range(128):
            a = weights.b1[j] + sum(weights.W1[j, m] * features[m] for m in range(12))
            h = math.tanh(a) if weights.activation == "tanh" else max(a, 0.0)
            total += weights.W2[i, j] * h
        out.append(total)
    return np.array(out)


def yaw_policy_case(rng, N: int, activation: str = "tanh", goal=None):
    """A random yaw network and the position ports of its block over N knots: tool, reference,
    reference velocities and per-knot goals (``goal`` (N+1, 3), random if None)."""
    weights = PolicyWeights(
        W1=rng.normal(scale=0.3, size=(128, 12)),
        b1=rng.normal(scale=0.1, size=128),
        W2=rng.normal(scale=0.1, size=(4, 128)),
        b2=rng.normal(scale=0.1, size=4),
        activation=activation,
    )
    x = rng.uniform(0.3, 0.6, 3)
    x_ref = rng.uniform(0.3, 0.6, (N + 1, 3))
    u_ref = rng.normal(scale=0.2, size=(N, 3))
    goal = rng.uniform(0.3, 0.6, (N + 1, 3)) if goal is None else goal
    values = {
        "tool_position": x,
        "reference_positions": x_ref,
        "reference_velocities": u_ref,
        "weight": np.full(N + 1, 0.5),
        "nearest_goal": goal,
        "nearest_goal_rotation": np.tile(np.eye(3), (N + 1, 1, 1)),
    }
    return weights, values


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
    N = 3
    weights, values = yaw_policy_case(rng, N, activation)
    x, x_ref, u_ref, goal = (
        values[k]
        for k in ("tool_position", "reference_positions", "reference_velocities", "nearest_goal")
    )
    dut = MaplesYawPolicy(weights=weights, horizon=N, period=YAW_PERIOD)
    context = dut.CreateDefaultContext()
    omega_ref = rng.normal(size=N)
    values |= {
        "tool_yaw": [psi],
        "reference_yaws": np.full(N + 1, psi_ref),
        "reference_yaw_rates": omega_ref,
        "nearest_goal_yaw": np.full(N + 1, grasp),
        "nearest_goal_symmetry": np.full(N + 1, float(n)),
    }
    fix_ports(dut, context, values)
    Simulator(dut, context).AdvanceTo(0.01)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    omega = dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]
    features = np.concatenate(
        [x - x_ref[0], u_ref[0], x - goal[0]],
    ).tolist() + [wrapped(psi - psi_ref, 1), omega_ref[0], wrapped(psi - grasp, n)]
    expected = yaw_by_hand(weights, np.array(features))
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
            weights=load_policy(arguments.policy_file(load_scenario(ROTATED).policy)),
            horizon=3,
        )


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    velocity=st.tuples(*[st.floats(-0.3, 0.3)] * 3),
    psi=st.floats(-math.pi, math.pi),
)
def test_the_yaw_policy_follows_a_moving_goal_in_its_frame(seed, velocity, psi) -> None:
    # The position part runs in the goal's frame (u_d0 - v in, v added to u); the yaw part is
    # the same network output as for a goal at rest.
    rng = np.random.default_rng(seed)
    N, dt = 3, 0.02
    v = np.array(velocity)
    moving = np.array([0.45, 0.1, 0.05]) + dt * np.arange(N + 1)[:, None] * v  # one goal
    weights, values = yaw_policy_case(rng, N, goal=moving)
    x, x_ref, u_ref, goal = (
        values[k]
        for k in ("tool_position", "reference_positions", "reference_velocities", "nearest_goal")
    )
    dut = MaplesYawPolicy(weights=weights, horizon=N, period=YAW_PERIOD, dt=dt)
    context = dut.CreateDefaultContext()
    omega_ref = rng.normal(size=N)
    values |= {
        "tool_yaw": [psi],
        "reference_yaws": np.full(N + 1, 0.1),
        "reference_yaw_rates": omega_ref,
        "nearest_goal_yaw": np.full(N + 1, 0.3),
        "nearest_goal_symmetry": np.full(N + 1, 4.0),
    }
    fix_ports(dut, context, values)
    Simulator(dut, context).AdvanceTo(0.01)
    u = dut.GetOutputPort("tool_velocity_command").Eval(context)
    omega = dut.GetOutputPort("tool_yaw_rate_command").Eval(context)[0]
    features = np.concatenate([x - x_ref[0], u_ref[0] - v, x - goal[0]]).tolist()
    features += [wrapped(psi - 0.1, 1), omega_ref[0], wrapped(psi - 0.3, 4)]
    expected = yaw_by_hand(weights, np.array(features))
    expected[:3] += v
    np.testing.assert_allclose(np.append(u, omega), expected, rtol=1e-9, atol=1e-9)
