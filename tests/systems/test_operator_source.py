"""OperatorSource: replays a trajectory as zero-order-held samples, with seeded noise."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import VectorLogSink

from maples_drake.model.operators import OperatorTrajectory, read_operator_csv, write_operator_csv
from maples_drake.systems.operator_source import OperatorSource

# Starts at t = 1 s: replay maps simulation time 0 to the first sample.
TRAJECTORY = OperatorTrajectory(
    t=[1.0, 1.5, 2.5],
    positions=[[0.4, 0.0, 0.3], [0.5, 0.1, 0.3], [0.5, 0.3, 0.1]],
)


def output_at(dut, context, time):
    context.SetTime(time)
    return dut.get_output_port().Eval(context)


def test_port():
    dut = OperatorSource(trajectory=TRAJECTORY)
    assert dut.num_input_ports() == 0
    assert dut.get_output_port().get_name() == "operator_position"
    assert dut.get_output_port().size() == 3


def test_replays_held_samples_of_the_interpolated_trajectory():
    dut = OperatorSource(trajectory=TRAJECTORY, period=0.1)
    context = dut.CreateDefaultContext()
    np.testing.assert_array_equal(output_at(dut, context, 0.0), [0.4, 0.0, 0.3])
    # 0.23 s holds the sample of 0.2 s, trajectory time 1.2 s: 0.4 of the way to the 2nd sample.
    np.testing.assert_allclose(output_at(dut, context, 0.23), [0.44, 0.04, 0.3], atol=1e-15)
    # 0.3 s (not exactly representable) is its own sample, time 1.3 s: 0.6 of the way.
    np.testing.assert_allclose(output_at(dut, context, 0.1 * 3), [0.46, 0.06, 0.3], atol=1e-15)
    # 1.0 s is trajectory time 2.0 s: half way from the 2nd to the 3rd sample.
    np.testing.assert_allclose(output_at(dut, context, 1.0), [0.5, 0.2, 0.2], atol=1e-15)
    # After the end the last sample is held.
    np.testing.assert_array_equal(output_at(dut, context, 7.0), [0.5, 0.3, 0.1])


def test_noise_is_seeded_white_and_of_the_requested_size():
    std, count = 0.002, 4000
    dut = OperatorSource(trajectory=TRAJECTORY, period=0.02, noise_std=std, noise_seed=3)
    clean = OperatorSource(trajectory=TRAJECTORY, period=0.02)
    context, clean_context = dut.CreateDefaultContext(), clean.CreateDefaultContext()
    times = np.arange(count) * 0.02 + 0.01
    noise = np.array(
        [output_at(dut, context, t) - output_at(clean, clean_context, t) for t in times]
    )
    # Sample std of n normal draws has relative std 1/√(2n) ≈ 0.6 % per axis here; allow 4 %.
    np.testing.assert_allclose(noise.std(axis=0), std, rtol=0.04)
    assert np.all(np.abs(noise.mean(axis=0)) < 5 * std / np.sqrt(count))
    lag_one = np.mean(noise[1:] * noise[:-1], axis=0) / noise.var(axis=0)
    assert np.all(np.abs(lag_one) < 5 / np.sqrt(count))  # white: uncorrelated samples

    again = OperatorSource(trajectory=TRAJECTORY, period=0.02, noise_std=std, noise_seed=3)
    other = OperatorSource(trajectory=TRAJECTORY, period=0.02, noise_std=std, noise_seed=4)
    again_context, other_context = again.CreateDefaultContext(), other.CreateDefaultContext()
    # Same seed: same noise whatever the order of evaluation; another seed: different noise.
    for t in times[::-97]:
        np.testing.assert_array_equal(
            output_at(again, again_context, t), output_at(dut, context, t)
        )
    assert not np.allclose(output_at(other, other_context, 1.0), output_at(dut, context, 1.0))


def test_output_is_exactly_the_sampled_trajectory_plus_the_sample_noise():
    """The remembered blocks of samples hold what position_at and noise give, sample by sample."""
    for std in (0.0, 0.001):
        dut = OperatorSource(trajectory=TRAJECTORY, period=0.02, noise_std=std, noise_seed=2)
        context = dut.CreateDefaultContext()
        for k in [*range(0, 130), 1023, 1024, 1025, 5000]:  # across block boundaries too
            expected = TRAJECTORY.position_at(TRAJECTORY.start_time + k * 0.02) + dut.noise(k)
            np.testing.assert_array_equal(output_at(dut, context, k * 0.02), expected)


def test_simulation_logs_one_sample_per_period_and_repeats():
    def simulate():
        builder = DiagramBuilder()
        source = builder.AddSystem(
            OperatorSource(trajectory=TRAJECTORY, period=0.1, noise_std=0.001, noise_seed=1)
        )
        logger = builder.AddSystem(VectorLogSink(3, publish_period=0.1))
        builder.Connect(source.get_output_port(), logger.get_input_port())
        diagram = builder.Build()
        simulator = Simulator(diagram)
        simulator.AdvanceTo(2.0)
        return logger.FindLog(simulator.get_context()).data().T  # (21, 3)

    first, second = simulate(), simulate()
    np.testing.assert_array_equal(first, second)
    assert first.shape == (21, 3)
    clean = TRAJECTORY.position_at(1.0 + 0.1 * np.arange(21))
    assert np.all(np.abs(first - clean) < 0.005)  # 5σ
    assert not np.array_equal(first, clean)


def test_replays_a_csv_file(tmp_path):
    path = tmp_path / "operator.csv"
    write_operator_csv(path, TRAJECTORY)
    dut = OperatorSource(trajectory=read_operator_csv(path), period=0.5)
    context = dut.CreateDefaultContext()
    np.testing.assert_allclose(output_at(dut, context, 0.5), [0.5, 0.1, 0.3], rtol=1e-15)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="period"):
        OperatorSource(trajectory=TRAJECTORY, period=0.0)
    with pytest.raises(ValueError, match="noise_std"):
        OperatorSource(trajectory=TRAJECTORY, noise_std=-1.0)
