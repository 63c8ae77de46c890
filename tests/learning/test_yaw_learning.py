"""Training data and training in yaw mode (issue 14 item 4), against independent answers.

- The lock-step driver's yaw filter against a plain filterpy filter per operator.
- Synthetic yaw: where the robot and the operator start, where the operator's yaw stops (off
  the nearest grasp yaw by the configured angles, or no yaw input), the grasp yaws turned with
  the scene; no yaw at all outside yaw mode.
- Samples of the 4-D MPC: ``argmin_{(u, ω)} H = (u*_0, ω*_0)`` at every sample checked (one
  Newton step with finite differences), numpy and torch Hamiltonians agree and autograd matches
  finite differences; yaw datasets round-trip, position-only ones keep their format.

(The tiny yaw training run is in test_train.py.)
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest
import torch

from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.yaw import grasp_yaw_error, nearest_grasp_yaw
from maples_drake.learning.demonstrations import DemoConfig, sample_demonstrations
from maples_drake.learning.point_mass_driver import MpcSetup, filter_yaws_batch, run_lockstep
from maples_drake.learning.samples import (
    DATASET_FORMAT,
    YAW_DATASET_FORMAT,
    HamiltonianSamples,
)
from maples_drake.model.reference import initial_yaw_covariance, make_yaw_filter

ROTATED = "diagrams/pick_rotated_blocks.yaml"


@functools.cache
def scenario():
    return load_scenario(ROTATED)


@functools.cache
def rollout():
    """8 demonstrations of the rotated-blocks scenario through the 4-D MPC, with samples."""
    demos = sample_demonstrations(scenario(), 8, np.random.default_rng(3))
    return demos, run_lockstep(MpcSetup.from_scenario(scenario()), demos)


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


def test_synthetic_operators_turn_to_about_the_grasp_yaw_or_give_no_yaw_input() -> None:
    config = DemoConfig()
    demos = sample_demonstrations(scenario(), 60, np.random.default_rng(1), config)
    absent = 0
    goals = arguments.goal_yaws(scenario())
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


def test_the_4d_mpc_turns_the_point_mass_to_the_grasp_yaw() -> None:
    demos, result = rollout()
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


def test_argmin_of_every_samples_4d_hamiltonian_is_the_mpcs_first_control() -> None:
    _, result = rollout()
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


def test_numpy_and_torch_4d_hamiltonians_agree_and_autograd_is_the_gradient() -> None:
    _, result = rollout()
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


def test_yaw_datasets_round_trip_and_position_ones_keep_their_format(tmp_path) -> None:
    _, result = rollout()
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
def test_the_absent_fraction_decides_whether_operators_give_yaw(absent: float) -> None:
    config = DemoConfig(yaw_absent_fraction=absent)
    demos = sample_demonstrations(scenario(), 6, np.random.default_rng(5), config)
    assert all(np.all(np.isnan(d.yaws)) == (absent == 1.0) for d in demos)
