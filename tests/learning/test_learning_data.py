"""Hamiltonian samples and their generation by Algorithm 1 (docs/learning.md, 'The policy', issue 4).

Checked against independent answers:

- on stored samples (both drivers, speed box active in some) the minimiser of the Hamiltonian
  over u, found by a Newton step with torch autograd's gradient and Hessian, is the MPC's u*_0;
- the torch loss's gradient (in u and in the network's weights) matches central differences;
- the batched Kalman filter and reference equal filterpy's ``filter_positions`` and
  ``propagate_reference`` row by row; solving demonstrations together equals solving each alone;
- the behaviour policy applied is ``α u*_0 + (1 − α) clip(π(f))``;
- the diagram driver's samples are what the mixing block's diagnostics ports show;
- datasets round-trip and a bad file fails with an ``InputError`` naming the file and array.

In yaw mode (the rotated-blocks scenario; its rollout is tests/learning/conftest.py's):

- the lock-step driver's yaw filter against a plain filterpy filter per operator;
- synthetic yaw: where the robot and the operator start, where the operator's yaw stops (off
  the nearest grasp yaw by the configured angles, or no yaw input), the grasp yaws turned with
  the scene; no yaw at all outside yaw mode;
- samples of the 4-D MPC: ``argmin_{(u, ω)} H = (u*_0, ω*_0)`` at every sample checked (one
  Newton step with finite differences), numpy and torch Hamiltonians agree and autograd matches
  finite differences; yaw datasets round-trip, position-only ones keep their format.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.base.yaw import grasp_yaw_error, nearest_grasp_yaw
from maples_drake.learning.demonstrations import (
    DemoConfig,
    Demonstration,
    pad_positions,
    sample_demonstrations,
)
from maples_drake.learning.diagram_driver import make_behaviour_controller, run_diagram
from maples_drake.learning.point_mass_driver import (
    MpcSetup,
    filter_positions_batch,
    filter_yaws_batch,
    operator_references,
    run_lockstep,
)
from maples_drake.learning.samples import (
    DATASET_FORMAT,
    YAW_DATASET_FORMAT,
    HamiltonianSamples,
)
from maples_drake.learning.train import PolicyNet, hamiltonian_loss
from maples_drake.model.reference import (
    filter_positions,
    initial_yaw_covariance,
    make_yaw_filter,
    propagate_reference,
)
from maples_drake.policy.network import PolicyWeights

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"

#: Fast reaches scaled up, so that the speed box binds in some samples.
FAST = DemoConfig(mean_speed=(0.35, 0.45), scale=(1.2, 1.4), hold_time=(0.3, 0.5))


@pytest.fixture(scope="module")
def pick():
    return load_scenario(PICK)


@pytest.fixture(scope="module")
def setup(pick):
    return MpcSetup.from_scenario(pick)


@pytest.fixture(scope="module")
def demos(pick):
    return sample_demonstrations(pick, 6, np.random.default_rng(0), FAST)


@pytest.fixture(scope="module")
def rollout(setup, demos):
    return run_lockstep(setup, demos)


def small_policy(seed: int = 0) -> PolicyWeights:
    torch.manual_seed(seed)
    return PolicyNet("tanh", (0.1,) * 3 + (0.25,) * 3 + (0.1,) * 3, 0.25).export()


def newton_minimiser(samples: HamiltonianSamples) -> np.ndarray:
    """argmin_u H per sample (S, 3): one Newton step from u = 0 with autograd's gradient and
    Hessian (exact for a quadratic; nothing of the solver's algebra is used)."""
    t = samples.map(torch.from_numpy)
    u = torch.zeros(len(samples), 3, dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(t.hamiltonian(u, xp=torch).sum(), u, create_graph=True)
    columns = []
    for k in range(3):  # H is separable over samples: Hessian-vector products give its blocks
        (column,) = torch.autograd.grad(gradient[:, k].sum(), u, retain_graph=True)
        columns.append(column)
    hessian = torch.stack(columns, dim=-1)  # (S, 3, 3)
    step = torch.linalg.solve(hessian, gradient.detach()[..., None])[..., 0]
    return (-step).numpy()


# ---------------------------------------------------------------------------------------------
# The key identity and the loss's gradient
# ---------------------------------------------------------------------------------------------


def test_minimiser_of_the_hamiltonian_is_the_mpc_command(rollout):
    samples = rollout.samples
    assert len(samples) > 500 and rollout.unconverged == 0
    box = samples.speed_multipliers0.max(axis=1) > 1e-6
    assert box.sum() > 10  # the speed box binds in some samples ...
    assert (~box).sum() > 10  # ... and not in others
    np.testing.assert_allclose(newton_minimiser(samples), samples.u_star0, rtol=0, atol=1e-6)


def test_loss_gradient_matches_finite_differences(rollout):
    batch = rollout.samples.take(slice(0, 400)).map(torch.from_numpy)
    torch.manual_seed(3)
    net = PolicyNet("tanh", (0.1,) * 3 + (0.25,) * 3 + (0.1,) * 3, 0.25)
    loss = hamiltonian_loss(net, batch)
    loss.backward()
    h = 1e-4  # central differences: rounding ~ eps·|loss|/h (the loss is ~60), truncation O(h²)
    for parameter in (net.hidden.weight, net.hidden.bias, net.out.weight):
        for index in [(0,) * parameter.dim(), tuple(s - 1 for s in parameter.shape)]:
            with torch.no_grad():
                original = parameter[index].item()
                parameter[index] = original + h
                plus = hamiltonian_loss(net, batch).item()
                parameter[index] = original - h
                minus = hamiltonian_loss(net, batch).item()
                parameter[index] = original
            fd = (plus - minus) / (2 * h)
            assert parameter.grad[index].item() == pytest.approx(fd, rel=1e-5, abs=1e-9)
    # In u: sample s's share of ∂ mean H / ∂u is ∂H_s/∂u_s / S; differences of H_s itself.
    u = torch.full((len(batch), 3), 0.1, dtype=torch.float64, requires_grad=True)
    (gradient,) = torch.autograd.grad(batch.hamiltonian(u, xp=torch).mean(), u)
    for s, k in [(0, 0), (17, 2), (399, 1)]:
        e = torch.zeros_like(u)
        e[s, k] = h
        with torch.no_grad():
            fd = (batch.hamiltonian(u + e, xp=torch)[s] - batch.hamiltonian(u - e, xp=torch)[s]) / (
                2 * h
            )
        assert len(batch) * gradient[s, k].item() == pytest.approx(fd.item(), rel=1e-6)


def test_recentred_costate_is_the_stored_one_at_the_stored_state(rollout):
    s = rollout.samples
    np.testing.assert_allclose(s.recentred_value_gradient(s.x), s.value_gradient1, atol=1e-9)
    shift = np.array([0.01, -0.02, 0.005])
    expected = s.value_gradient1 + (s.value_hessian1 @ shift)
    np.testing.assert_allclose(s.recentred_value_gradient(s.x + shift), expected, atol=1e-9)


# ---------------------------------------------------------------------------------------------
# The fast driver
# ---------------------------------------------------------------------------------------------


def test_batched_filter_and_reference_equal_filterpy_and_propagate_reference(setup, demos):
    positions = pad_positions(demos)  # (M, T, 3)
    batched = filter_positions_batch(positions, setup.period)
    x_ref, u_ref = operator_references(setup, positions)
    for m in range(len(demos)):
        states = filter_positions(positions[m], setup.period)
        np.testing.assert_allclose(batched[m], states, rtol=0, atol=1e-12)
        for k in (0, 1, 37, positions.shape[1] - 1):
            p, v, a = states[k, :3], states[k, 3:6], states[k, 6:]
            xr, ur = propagate_reference(p, v, a, setup.horizon, setup.dt)
            np.testing.assert_allclose(x_ref[m, k], xr, rtol=0, atol=1e-12)
            np.testing.assert_allclose(u_ref[m, k], ur, rtol=0, atol=1e-12)


def test_solving_together_equals_solving_each_alone(setup, demos, rollout):
    # Bit for bit: nothing a demonstration computes depends on the other rows of its batch (the
    # filter and the policy use row_products, not BLAS; each problem is solved on its own).
    for m in (0, 3):
        alone = run_lockstep(setup, demos[m : m + 1])  # its own length: no padding
        T = alone.states.shape[1]
        np.testing.assert_array_equal(alone.states[0], rollout.states[m, :T])
        mine = rollout.samples.take(rollout.samples.demo == m)
        for name in alone.samples.array_names():
            if name not in ("demo", "step"):
                np.testing.assert_array_equal(
                    getattr(alone.samples, name), getattr(mine, name)[: T - 1], err_msg=name
                )


def test_the_mpc_drives_the_point_mass_to_the_goal(rollout, demos):
    goals = np.stack([d.goal for d in demos])
    assert np.linalg.norm(rollout.states[:, -1] - goals, axis=-1).max() < 0.005


def test_behaviour_policy_mixes_mpc_and_policy(setup, demos):
    weights = small_policy()
    alpha = 0.3
    mixed = run_lockstep(setup, demos[:3], policy=weights.forward, alpha=alpha)
    s = mixed.samples
    assert mixed.unconverged == 0
    expected = alpha * s.u_star0 + (1 - alpha) * np.clip(weights.forward(s.features()), -0.5, 0.5)
    steps = mixed.commands.reshape(-1, 3)  # (M·T, 3) in (demo, step) order
    order = np.lexsort((s.step, s.demo))
    np.testing.assert_allclose(steps, expected[order], rtol=0, atol=1e-12)
    # The states follow the point mass x ← x + period·u.
    np.testing.assert_allclose(
        np.diff(mixed.states, axis=1), setup.period * mixed.commands, rtol=0, atol=1e-12
    )


def test_a_diverging_policy_drops_its_samples_and_counts_them(setup, demos):
    # Demonstration 1's policy returns NaN from step 2 on: its state is NaN from step 3, its MPC
    # problems are invalid input (not solved, no cold retry), and its samples are dropped and
    # counted; the other demonstrations are unaffected (as when run without it).
    weights = small_policy()
    M, broken, start = 3, 1, 2
    step = {"k": 0}

    def policy(features):
        u = weights.forward(features)
        if step["k"] >= start:
            u[broken] = np.nan
        step["k"] += 1
        return u

    result = run_lockstep(setup, demos[:M], policy=policy, alpha=0.5)
    T = result.commands.shape[1]
    assert result.invalid_input == T - (start + 1)  # every step once its state is NaN
    assert result.unconverged == 0
    s = result.samples
    assert np.all(s.step[s.demo == broken] <= start)
    for name in s.array_names():
        assert np.all(np.isfinite(getattr(s, name))), name
    healthy = run_lockstep(setup, [demos[0], demos[2]], policy=weights.forward, alpha=0.5)
    mine = s.take(s.demo != broken)
    for name in s.array_names():  # bit for bit, on any CPU (row_products; see the test above)
        if name != "demo":
            np.testing.assert_array_equal(
                getattr(mine, name), getattr(healthy.samples, name), err_msg=name
            )


def test_pure_policy_rollout_solves_nothing(setup, demos):
    result = run_lockstep(setup, demos[:2], policy=small_policy().forward, alpha=0.0, record=False)
    assert result.solves == 0 and result.samples is None


def test_demonstrations_end_near_their_translated_goals(pick):
    config = DemoConfig()
    demos = sample_demonstrations(pick, 40, np.random.default_rng(5), config)
    goals = np.stack([d.goal for d in demos])
    ends = np.stack([d.positions[-1] for d in demos])
    reach = config.stop_distance[1] * config.scale[1] + 0.01  # stop offset, scaled, plus tremor
    assert np.linalg.norm(ends - goals, axis=-1).max() < reach
    offsets = np.stack([d.start - d.positions[0] for d in demos])
    assert 0.5 * config.start_noise_std < offsets.std() < 2 * config.start_noise_std
    # Translation moved the goals off the scenario's goal set (by at most the configured box).
    nearest = np.min(
        np.linalg.norm(goals[:, None] - arguments.goal_positions(pick), axis=-1), axis=1
    )
    assert nearest.max() > 0.01 and nearest.max() < np.linalg.norm(config.translation) + 1e-9
    for d in demos:
        np.testing.assert_allclose(d.goal_rotation @ d.goal_rotation.T, np.eye(3), atol=1e-12)


def test_goal_set_moves_with_the_demonstration(pick):
    config = DemoConfig()
    goals0 = arguments.goal_positions(pick)
    assert np.all(arguments.goal_rotations(pick) == np.eye(3))  # so each demo's rotations are Rotᵀ
    distances0 = np.linalg.norm(goals0[:, None] - goals0[None], axis=-1)
    off = ~np.eye(len(goals0), dtype=bool)
    for d in sample_demonstrations(pick, 30, np.random.default_rng(9), config):
        goals, rotations = d.goal_set()
        assert goals.shape == goals0.shape and rotations.shape == (len(goals0), 3, 3)
        j = int(np.flatnonzero(np.all(goals == d.goal, axis=1))[0])  # its own goal is one of them
        np.testing.assert_array_equal(rotations[j], d.goal_rotation)
        # A similarity about the own goal: one scale, one rotation (the goal frames' own).
        ratio = np.linalg.norm(goals[:, None] - goals[None], axis=-1)[off] / distances0[off]
        scale = ratio.mean()
        np.testing.assert_allclose(ratio, scale, rtol=1e-12)
        assert config.scale[0] <= scale <= config.scale[1]
        rotation = rotations[0].T
        np.testing.assert_allclose(rotations, np.broadcast_to(rotation.T, rotations.shape))
        expected = d.goal + scale * (goals0 - goals0[j]) @ rotation.T
        np.testing.assert_allclose(goals, expected, rtol=0, atol=1e-12)
    own = sample_demonstrations(pick, 3, np.random.default_rng(9), DemoConfig(goal_set="own"))
    assert all(d.goals is None and len(d.goal_set()[0]) == 1 for d in own)
    with pytest.raises(ValueError, match="goal_set"):
        sample_demonstrations(pick, 1, np.random.default_rng(9), DemoConfig(goal_set="near"))


def test_mpc_selects_the_goal_nearest_the_reference_when_passing_another(setup):
    """A hand-made operator passes goal A (3 cm off) on its way to goal B and rests there."""
    A, B = np.array([0.45, -0.10, 0.08]), np.array([0.45, 0.10, 0.08])
    path = np.linspace([0.45, -0.30, 0.11], B + [0.0, -0.01, 0.0], 90)  # 0.2 m/s along y
    positions = np.vstack([path, np.repeat(path[-1:], 60, axis=0)])
    demo = Demonstration(
        positions=positions,
        goal=B,
        goal_rotation=np.eye(3),
        start=positions[0],
        goals=np.stack([A, B]),
        goal_rotations=np.stack([np.eye(3)] * 2),
    )
    result = run_lockstep(setup, [demo])
    s = result.samples
    assert result.unconverged == 0 and len(s) == len(positions)
    distances = np.linalg.norm(s.x_ref0[:, None] - np.stack([A, B]), axis=-1)  # (S, 2)
    nearest = np.stack([A, B])[np.argmin(distances, axis=1)]
    np.testing.assert_array_equal(s.goal0, nearest)
    expected_weight = 1.0 / (1.0 + np.exp(setup.beta - setup.alpha * distances.min(axis=1)))
    np.testing.assert_allclose(s.weight0, expected_weight, rtol=1e-12)
    assert np.any(np.all(s.goal0 == A, axis=1)) and np.any(np.all(s.goal0 == B, axis=1))
    assert s.weight0[np.all(s.goal0 == A, axis=1)].min() < 0.5  # A's pull was on
    np.testing.assert_allclose(newton_minimiser(s), s.u_star0, rtol=0, atol=1e-6)
    assert np.linalg.norm(result.states[0, -1] - B) < 0.005  # and the MPC ends at B
    # Its own goal alone: the same as a goal set of one.
    alone = run_lockstep(setup, [dataclasses.replace(demo, goals=None, goal_rotations=None)])
    one = run_lockstep(
        setup, [dataclasses.replace(demo, goals=B[None], goal_rotations=np.eye(3)[None])]
    )
    np.testing.assert_array_equal(alone.states, one.states)
    assert np.all(alone.samples.goal0 == B)


# ---------------------------------------------------------------------------------------------
# The diagram driver
# ---------------------------------------------------------------------------------------------


def test_diagram_driver_samples_match_the_mixing_blocks_ports(pick):
    from pydrake.systems.analysis import Simulator

    from maples_drake.assembly.diagram import build_diagram

    scenario = dataclasses.replace(pick, seed=4)
    weights = small_policy(1)
    result = run_diagram(scenario, policy=weights, alpha=0.6)
    s = result.samples
    assert len(s) == result.commands.shape[1] and result.unconverged == 0
    np.testing.assert_allclose(newton_minimiser(s), s.u_star0, rtol=0, atol=1e-6)

    # The same episode again, reading the block's output ports just after each update.
    block = make_behaviour_controller(scenario, policy=weights, alpha=0.6)
    maples = build_diagram(scenario, controller=block)
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    context = block.GetMyContextFromRoot(simulator.get_context())
    period = scenario.control_period
    for k in (0, 1, 30, 60, len(s) - 1):
        simulator.AdvanceTo((k + 0.5) * period)
        gradient = block.GetOutputPort("value_gradient").Eval(context).reshape(-1, 3)
        np.testing.assert_array_equal(gradient[1], s.value_gradient1[k])
        np.testing.assert_array_equal(
            block.GetOutputPort("speed_multipliers").Eval(context), s.speed_multipliers0[k]
        )
        np.testing.assert_array_equal(
            block.GetOutputPort("mpc_command").Eval(context), s.u_star0[k]
        )
        assert block.GetOutputPort("solver_status").Eval(context)[0] == 0.0  # converged
        command = block.GetOutputPort("tool_velocity_command").Eval(context)
        policy_u = np.clip(weights.forward(s.features()[k]), -0.5, 0.5)
        np.testing.assert_allclose(command, 0.6 * s.u_star0[k] + 0.4 * policy_u, atol=1e-12)


def test_diagram_driver_with_the_mpc_reaches_the_goal(pick):
    from maples_drake.assembly.diagram import intended_goal_index

    result = run_diagram(pick)
    goal = arguments.goal_positions(pick)[intended_goal_index(pick)]
    assert np.linalg.norm(result.states[0, -1] - goal) < 0.01
    # The samples' states are the measured tool positions the MPC was solved at.
    np.testing.assert_array_equal(result.samples.x, result.states[0, :-1])


# ---------------------------------------------------------------------------------------------
# Dataset files
# ---------------------------------------------------------------------------------------------


def test_dataset_round_trips_atomically(tmp_path, rollout):
    path = rollout.samples.save(tmp_path / "d.npz")
    loaded = HamiltonianSamples.load(path)
    for name in HamiltonianSamples.array_names():
        np.testing.assert_array_equal(getattr(loaded, name), getattr(rollout.samples, name))
    assert (loaded.dt, loaded.u_max) == (rollout.samples.dt, rollout.samples.u_max)
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]
    no_box = dataclasses.replace(rollout.samples.take(slice(0, 5)), u_max=None)
    assert HamiltonianSamples.load(no_box.save(tmp_path / "n.npz")).u_max is None


def test_failed_write_leaves_the_previous_dataset(tmp_path, rollout, monkeypatch):
    path = rollout.samples.take(slice(0, 10)).save(tmp_path / "d.npz")
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    with pytest.raises(OSError):
        rollout.samples.save(path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["d.npz"]


@pytest.mark.parametrize(
    ("change", "array"),
    [
        (lambda a: a.update(x=a["x"][:-1]), "x"),
        (lambda a: a.update(goal_metric0=a["goal_metric0"][:, :2]), "goal_metric0"),
        (lambda a: a.pop("value_gradient1"), "value_gradient1"),
        (lambda a: a.update(u_star0=np.full_like(a["u_star0"], np.inf)), "u_star0"),
        (lambda a: a.update(dt=np.array(-0.02)), "dt"),
        (lambda a: a.update(format=np.array("other")), "format"),
    ],
)
def test_mismatched_dataset_names_the_file_and_array(tmp_path, rollout, change, array):
    path = rollout.samples.take(slice(0, 10)).save(tmp_path / "d.npz")
    with np.load(path) as archive:
        arrays = dict(archive)
    change(arrays)
    np.savez(path, **arrays)
    with pytest.raises(InputError) as error:
        HamiltonianSamples.load(path)
    assert str(path) in str(error.value) and f"'{array}'" in str(error.value)


def test_truncated_dataset_fails_clearly(tmp_path, rollout):
    path = rollout.samples.take(slice(0, 50)).save(tmp_path / "d.npz")
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(InputError, match=str(path)):
        HamiltonianSamples.load(path)


def test_generate_command_writes_a_dataset(tmp_path):
    from maples_drake.apps.cli import main

    out = tmp_path / "d.npz"
    assert main(["generate", str(PICK), "--out", str(out), "--demos", "3", "--quiet"]) == 0
    samples = HamiltonianSamples.load(out)
    assert set(samples.demo.tolist()) == {0, 1, 2}
    assert main(["generate", str(PICK), "--out", str(out), "--demos", "0"]) == 2


# ---------------------------------------------------------------------------------------------
# Yaw mode: the 4-D MPC's training data
# ---------------------------------------------------------------------------------------------


def test_the_yaw_filter_of_many_operators_is_filterpys_of_each() -> None:
    rng = np.random.default_rng(0)
    yaws = np.cumsum(rng.normal(scale=0.05, size=(3, 60)), axis=1) + rng.uniform(-3, 3, (3, 1))
    dt, q, sigma = 0.02, 3000.0, math.radians(1.0)
    dut = filter_yaws_batch(yaws, dt, jerk_psd=q, measurement_std=sigma)
    for m in range(3):
        kf = make_yaw_filter(dt, jerk_psd=q, measurement_std=sigma)
        kf.x = np.array([yaws[m, 0], 0.0, 0.0])
        kf.P = initial_yaw_covariance(sigma)
        expected = [kf.x.copy()]
        for z in yaws[m, 1:]:
            kf.predict()
            kf.update(np.array([z]))
            expected.append(kf.x.copy())
        np.testing.assert_allclose(dut[m], np.array(expected), rtol=0, atol=1e-10)


def test_synthetic_operators_turn_to_about_the_grasp_yaw_or_give_no_yaw_input(rotated) -> None:
    config = DemoConfig()
    demos = sample_demonstrations(rotated, 60, np.random.default_rng(1), config)
    absent = 0
    goals = arguments.goal_yaws(rotated)
    for demo in demos:
        assert abs(math.degrees(demo.start_yaw)) <= config.start_yaw_deg
        # The grasp yaws turned with the scene: every goal by the same angle.
        turned = demo.goal_yaws - goals
        assert np.allclose(turned, turned[0]) and math.isclose(
            demo.goal_yaw, goals[np.argmin(np.abs(demo.goals - demo.goal).sum(1))] + turned[0]
        )
        if np.all(np.isnan(demo.yaws)):
            absent += 1
            continue
        noise = 5 * math.radians(config.yaw_noise_deg)
        assert abs(demo.yaws[0] - demo.start_yaw) <= noise
        target = nearest_grasp_yaw(demo.start_yaw, demo.goal_yaw, demo.goal_symmetry)
        off = math.degrees(abs(demo.yaws[-1] - target))
        assert config.yaw_offset_deg[0] - 2.0 <= off <= config.yaw_offset_deg[1] + 2.0
    assert 5 <= absent <= 25  # a quarter of 60, roughly


def test_outside_yaw_mode_demonstrations_carry_no_yaw() -> None:
    position = load_scenario("diagrams/pick_four_blocks.yaml")
    for demo in sample_demonstrations(position, 5, np.random.default_rng(1)):
        assert demo.yaws is None and demo.goal_yaws is None


def test_the_4d_mpc_turns_the_point_mass_to_the_grasp_yaw(yaw_rollout) -> None:
    demos, result = yaw_rollout
    assert result.unconverged == 0 and result.invalid_input == 0
    for demo, psi in zip(demos, result.yaws[:, -1], strict=True):
        error = math.degrees(abs(grasp_yaw_error(psi, demo.goal_yaw, demo.goal_symmetry)))
        assert error < 1.0


def fd_minimiser(H, start: np.ndarray, h: float = 1e-3) -> np.ndarray:
    eye = h * np.eye(len(start))
    g = np.array([(H(start + e) - H(start - e)) / (2 * h) for e in eye])
    hessian = np.array(
        [[(H(start + a + b) - H(start + a - b) - H(start - a + b) + H(start - a - b)) / (4 * h * h)
          for b in eye] for a in eye]
    )  # fmt: skip
    return start - np.linalg.solve(hessian, g)


def test_argmin_of_every_samples_4d_hamiltonian_is_the_mpcs_first_control(yaw_rollout) -> None:
    _, result = yaw_rollout
    samples = result.samples
    assert samples.has_yaw and samples.features().shape == (len(samples), 12)
    picked = np.random.default_rng(0).choice(len(samples), 40, replace=False)
    for k in picked:
        one = samples.take(slice(k, k + 1))
        u_star = np.append(one.u_star0[0], one.omega_star0[0])

        def H(u, one=one):
            return float(one.hamiltonian(u[None])[0])

        start = u_star + np.array([0.2, -0.1, 0.1, 0.8])
        np.testing.assert_allclose(fd_minimiser(H, start), u_star, rtol=0, atol=1e-6)


def test_numpy_and_torch_4d_hamiltonians_agree_and_autograd_is_the_gradient(yaw_rollout) -> None:
    _, result = yaw_rollout
    samples = result.samples.take(slice(0, 64))
    rng = np.random.default_rng(2)
    u = np.concatenate([rng.normal(scale=0.2, size=(64, 3)), rng.normal(size=(64, 1))], -1)
    psi = samples.psi + rng.normal(scale=0.1, size=64)
    expected = samples.hamiltonian(u, psi=psi)
    tensors = samples.map(torch.from_numpy)
    u_t = torch.from_numpy(u).requires_grad_(True)
    value = tensors.hamiltonian(u_t, xp=torch, psi=torch.from_numpy(psi))
    np.testing.assert_allclose(value.detach().numpy(), expected, rtol=1e-12, atol=1e-12)
    value.sum().backward()
    h = 1e-6
    for axis in range(4):
        e = np.zeros(4)
        e[axis] = h
        fd = (samples.hamiltonian(u + e, psi=psi) - samples.hamiltonian(u - e, psi=psi)) / (2 * h)
        np.testing.assert_allclose(u_t.grad[:, axis].numpy(), fd, rtol=1e-6, atol=1e-6)


def test_yaw_datasets_round_trip_and_position_ones_keep_their_format(yaw_rollout, tmp_path) -> None:
    _, result = yaw_rollout
    path = result.samples.save(tmp_path / "yaw.npz")
    assert str(np.load(path)["format"]) == YAW_DATASET_FORMAT
    loaded = HamiltonianSamples.load(path)
    assert loaded.yaw_weights == result.samples.yaw_weights
    for name in result.samples.names():
        assert np.array_equal(getattr(loaded, name), getattr(result.samples, name)), name
    position = load_scenario("diagrams/pick_four_blocks.yaml")
    demos = sample_demonstrations(position, 2, np.random.default_rng(0))
    samples = run_lockstep(MpcSetup.from_scenario(position), demos).samples
    path = samples.save(tmp_path / "position.npz")
    assert str(np.load(path)["format"]) == DATASET_FORMAT
    assert set(np.load(path).files) == {*HamiltonianSamples.array_names(), "dt", "Q", "R"} | {
        "u_max",
        "format",
    }
    assert not HamiltonianSamples.load(path).has_yaw


@pytest.mark.parametrize("absent", [0.0, 1.0])
def test_the_absent_fraction_decides_whether_operators_give_yaw(rotated, absent: float) -> None:
    config = DemoConfig(yaw_absent_fraction=absent)
    demos = sample_demonstrations(rotated, 6, np.random.default_rng(5), config)
    assert all(np.all(np.isnan(d.yaws)) == (absent == 1.0) for d in demos)
