"""Training data with moving goals (issue 24): ``generate`` on a conveyor, conditioned datasets,
the input monitor of the conditioned policy, and recordings with a goals CSV.

- Both data drivers move a scenario's goals as ``g(t) = position + t·velocity`` from the
  episode's start: every sample's ``g*_0`` is, by hand, one of the scenario's positions plus
  ``k · period · velocity`` (diagrams/conveyor.yaml: 5 cm/s along +y), and the samples carry
  that velocity (the moving frame);
- ``generate --format maples-policy-conditioned-2`` writes conditioned samples with tunings in the
  given ranges; ``input-monitor`` fits the conditioned policy's 18 inputs (their mean checked
  against the goal-frame inputs computed here from the file's arrays) and refuses a dataset of
  the other format, naming both;
- a recording with ``NAME.goals.csv`` (written here by hand, all goals at one velocity) has its
  goals moving at the velocity fitted to the file (the closed form: the data are exact), the
  augmentation is a similarity of the moving scene (the scaled hand still ends on its goal), and
  trains both formats; bad goals CSVs are one line naming the file and field, exit 2, nothing
  written;
- the least-squares fit recovers generated constant-velocity motions and names a goal off it by
  more than 1 mm (hypothesis).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.assembly import arguments
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.learning import train
from maples_drake.learning.demonstrations import (
    DemoConfig,
    goals_at,
    load_recordings,
    recorded_demonstrations,
    recording_demonstration,
    recording_paths,
)
from maples_drake.learning.generate import generate_dataset
from maples_drake.learning.samples import HamiltonianSamples
from maples_drake.learning.train import TrainConfig
from maples_drake.model.goals import GoalPaths, fit_constant_velocity, write_goals_csv
from maples_drake.model.operators import OperatorTrajectory, write_operator_csv
from maples_drake.policy.network import read_card, shipped_policy_path
from tests.support import REPO

PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
CONVEYOR = REPO / "diagrams" / "conveyor.yaml"
#: diagrams/conveyor.yaml's goals and their one velocity, read here from the file's text.
CONVEYOR_GOALS = np.array([[0.62, -0.30, 0.05], [0.62, -0.15, 0.05], [0.62, 0.00, 0.05]])
CONVEYOR_VELOCITY = np.array([0.0, 0.05, 0.0])
PERIOD = 0.02
#: No augmentation: the demonstration's scene is the scenario's.
AS_GIVEN = DemoConfig(scale=(1.0, 1.0), rotation_deg=0.0, tilt_deg=0.0, translation=(0.0, 0.0, 0.0))
HOME = np.array([0.45, 0.0, 0.30])
#: The hand-built recording: from t0 to t1, its goals moving at VELOCITY.
T0, T1, VELOCITY = 0.5, 2.5, np.array([0.03, -0.01, 0.0])
CLI_RUN = ["--rounds", "1", "--demos-per-round", "2", "--steps-per-round", "1"]
CLI_RUN += ["--no-gate", "--quiet"]


@pytest.fixture
def small_heldout(monkeypatch):
    """The command's runs with 2 held-back demonstrations instead of 96 (the tests check what a
    run records, not its held-back figures)."""
    monkeypatch.setattr(train, "TrainConfig", functools.partial(TrainConfig, heldout_demos=2))


def assert_on_moving_goals(samples: HamiltonianSamples, period: float) -> None:
    """Every sample's g*_0 is a conveyor goal moved by ``step · period · v`` (by hand)."""
    t = period * samples.step[:, None]  # (S, 1) s from the episode's start
    at_start = samples.goal0 - t * CONVEYOR_VELOCITY  # (S, 3) where each goal was at t = 0
    nearest = np.min(np.linalg.norm(at_start[:, None] - CONVEYOR_GOALS, axis=-1), axis=-1)
    assert np.max(nearest) < 1e-12
    last = np.argmax(samples.step)
    j = np.argmin(np.linalg.norm(at_start[last] - CONVEYOR_GOALS, axis=-1))
    expected = CONVEYOR_GOALS[j] + period * samples.step[last] * CONVEYOR_VELOCITY
    np.testing.assert_allclose(samples.goal0[last], expected, atol=1e-12)
    # The selected goal's velocity: the conveyor's wherever the selection holds over knots 0..2
    # (0 where it changes between them).
    held = np.any(samples.goal_velocity0 != 0.0, axis=-1)
    assert held.mean() > 0.9
    np.testing.assert_allclose(
        samples.goal_velocity0[held], np.broadcast_to(CONVEYOR_VELOCITY, (held.sum(), 3)), atol=1e-9
    )


def test_the_fast_driver_moves_a_conveyors_goals(tmp_path):
    scenario = load_scenario(CONVEYOR)
    samples, stats = generate_dataset(scenario, demos=3, seed=1, config=AS_GIVEN)
    assert stats["format"] == "maples-hamiltonian-samples-moving-1"
    assert_on_moving_goals(samples, PERIOD)
    # The file keeps the goal velocity, and features() are in the goal's frame: u_d0 − v̂.
    back = HamiltonianSamples.load(samples.save(tmp_path / "d.npz"))
    np.testing.assert_array_equal(back.goal_velocity0, samples.goal_velocity0)
    features = back.features()
    np.testing.assert_array_equal(features[:, 3:6], back.u_ref0 - back.goal_velocity0)


def test_the_diagram_driver_moves_them_the_same_way():
    samples, stats = generate_dataset(load_scenario(CONVEYOR), demos=1, driver="diagram")
    assert stats["format"] == "maples-hamiltonian-samples-moving-1"
    assert_on_moving_goals(samples, PERIOD)
    # Its conditioned samples: the scenario's own tuning, by hand from conveyor.yaml
    # (alpha 60 /m, beta 6, P/Q = 200/100).
    conditioned, stats = generate_dataset(
        load_scenario(CONVEYOR),
        demos=1,
        driver="diagram",
        policy_format="maples-policy-conditioned-2",
    )
    assert stats["format"] == "maples-hamiltonian-samples-conditioned-2"
    np.testing.assert_allclose(
        conditioned.tuning0, np.broadcast_to([0.1, 60.0, 2.0], (len(conditioned), 3)), rtol=1e-15
    )
    np.testing.assert_array_equal(conditioned.goal0, samples.goal0)  # the same episode


def test_generate_writes_conditioned_samples_in_the_given_ranges(tmp_path, capsys):
    from maples_drake.apps.cli import main

    out = tmp_path / "c.npz"
    argv = ["generate", str(PICK), "--out", str(out), "--demos", "4", "--quiet"]
    ranges = ["--takeover-distance", "0.1", "0.12", "--goal-pull", "2", "3"]
    assert main([*argv, "--format", "maples-policy-conditioned-2", *ranges]) == 0
    assert "maples-hamiltonian-samples-conditioned-2 samples" in capsys.readouterr().out
    samples = HamiltonianSamples.load(out)
    assert samples.conditioned and samples.features().shape[1] == 18
    assert np.all((0.1 <= samples.tuning0[:, 0]) & (samples.tuning0[:, 0] <= 0.12))
    assert np.all((2.0 <= samples.tuning0[:, 2]) & (samples.tuning0[:, 2] <= 3.0))
    assert np.all((20.0 <= samples.tuning0[:, 1]) & (samples.tuning0[:, 1] <= 100.0))
    for bad, words in (
        (["--goal-speed", "0", "0.1"], ["--goal-speed", "--format maples-policy-conditioned-2"]),
        (
            ["--format", "maples-policy-conditioned-2", "--sharpness", "0", "10"],
            ["--sharpness"],
        ),
        (
            [
                "--format",
                "maples-policy-conditioned-2",
                "--driver",
                "diagram",
                "--goal-pull",
                "1",
                "2",
            ],
            ["--driver", "fast driver", "scenario's own"],
        ),
        (
            [
                "--format",
                "maples-policy-conditioned-2",
                "--alpha",
                "0.5",
                "--policy",
                str(shipped_policy_path()),
            ],
            ["--policy", "'maples-policy-1' policy", "'maples-policy-conditioned-2'"],
        ),
    ):
        assert main([*argv, "--out", str(tmp_path / "never.npz"), *bad]) == 2
        (line,) = capsys.readouterr().err.splitlines()
        assert all(word in line for word in words), line
        assert not (tmp_path / "never.npz").exists()


def test_input_monitor_of_the_conditioned_policy_through_the_command(tmp_path):
    import shutil
    import subprocess
    import sys

    conditioned = shipped_policy_path(format="maples-policy-conditioned-2")
    policy = tmp_path / "p.npz"
    shutil.copy(conditioned, policy)
    shutil.copy(conditioned.with_suffix(".json"), policy.with_suffix(".json"))
    dataset = tmp_path / "c.npz"
    samples, _ = generate_dataset(
        load_scenario(PICK), demos=4, policy_format="maples-policy-conditioned-2"
    )
    samples.save(dataset)
    command = [sys.executable, "-m", "maples_drake.apps.cli", "input-monitor", str(policy)]
    done = subprocess.run([*command, "--dataset", str(dataset)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    written = read_card(policy)["input_monitor"]
    # The 18 inputs in the goal's frame, computed here from the file's arrays.
    with np.load(dataset) as a:
        v = a["goal_velocity0"]
        inputs = np.concatenate(
            [
                a["x"] - a["x_ref0"],
                a["u_ref0"] - v,
                a["x"] - a["goal0"],
                a["x"] - a["horizon_goal0"],
                v,
                a["tuning0"],
            ],
            -1,
        )
    scale = np.array(written["input_scale"])
    assert len(scale) == 18
    np.testing.assert_allclose(written["mean"], (inputs / scale).mean(axis=0), atol=1e-12)
    assert written["samples"] == len(inputs)
    # A paper-format dataset for the conditioned policy (and the reverse): both formats named.
    paper = tmp_path / "paper.npz"
    generate_dataset(load_scenario(CONVEYOR), demos=1)[0].save(paper)
    before = policy.with_suffix(".json").read_bytes()
    bad = subprocess.run([*command, "--dataset", str(paper)], capture_output=True, text=True)
    assert bad.returncode == 2
    (line,) = bad.stderr.splitlines()
    assert str(paper) in line and "'maples-policy-1'" in line
    assert "'maples-policy-conditioned-2'" in line
    assert policy.with_suffix(".json").read_bytes() == before


# ---------------------------------------------------------------------------------------------
# Recordings with a goals CSV
# ---------------------------------------------------------------------------------------------


def write_goals(path: Path, goals: np.ndarray, times: np.ndarray, velocity: np.ndarray) -> None:
    """The goals at ``goals + t · velocity`` at ``times``, as simulate writes goals.csv."""
    positions = goals[None] + times[:, None, None] * velocity  # (T, G, 3)
    write_goals_csv(path, times, positions, np.ones(positions.shape[:2], dtype=bool))


@pytest.fixture
def moving_recording(tmp_path) -> Path:
    """reach.csv: a straight line from HOME to goal 2 of the pick scene where that goal is at T1,
    its goals moving at VELOCITY (reach.goals.csv, sampled every 0.1 s over [0, 3] s)."""
    goals = arguments.goal_positions(load_scenario(PICK))
    t = np.linspace(T0, T1, 101)
    end = goals[2] + T1 * VELOCITY
    positions = HOME + ((t - T0) / (T1 - T0))[:, None] * (end - HOME)
    path = tmp_path / "recordings" / "reach.csv"
    path.parent.mkdir()
    write_operator_csv(path, OperatorTrajectory(t=t, positions=positions))
    write_goals(tmp_path / "recordings" / "reach.goals.csv", goals, np.arange(31) * 0.1, VELOCITY)
    return path


def test_a_recordings_goals_move_at_the_fitted_velocity(pick, moving_recording):
    goals = arguments.goal_positions(pick)
    assert recording_paths([moving_recording.parent]) == [moving_recording]  # not the goals CSV
    (recording,) = load_recordings([moving_recording.parent], pick)
    assert recording.goal_index == 2 and recording.goal_distance < 1e-12
    np.testing.assert_allclose(recording.goal_velocity, VELOCITY, atol=1e-12)
    demo = recording_demonstration(recording, pick)
    np.testing.assert_allclose(demo.goals, goals + T0 * VELOCITY, atol=1e-12)
    np.testing.assert_allclose(demo.goal_velocity, VELOCITY, atol=1e-12)
    np.testing.assert_allclose(goals_at(demo, T1 - T0), goals[2] + T1 * VELOCITY, atol=1e-12)
    # Scaled by 1.5 about its goal: the moving scene scales as a whole (goals at 1.5 v), so the
    # hand, which ended on its goal, still does.
    config = DemoConfig(scale=(1.5, 1.5), rotation_deg=0.0, tilt_deg=0.0, translation=(0, 0, 0))
    (scaled,) = recorded_demonstrations(pick, [recording], 1, np.random.default_rng(0), config)
    np.testing.assert_allclose(scaled.goal_velocity, 1.5 * VELOCITY, atol=1e-12)
    last = PERIOD * (len(scaled.positions) - 1)
    np.testing.assert_allclose(scaled.positions[-1], goals_at(scaled, last), atol=1e-9)


@pytest.mark.parametrize("policy_format", ["maples-policy-1", "maples-policy-conditioned-2"])
def test_a_moving_recording_trains_both_formats(
    policy_format, moving_recording, tmp_path, small_heldout
):
    from maples_drake.apps.cli import main

    out = tmp_path / "run"
    argv = ["train", str(PICK), "--demos", str(moving_recording), "--out", str(out), *CLI_RUN]
    assert main([*argv, "--format", policy_format]) == 0
    card = read_card(out / "maples_policy.npz")
    (entry,) = card["demonstrations"]["recordings"]
    assert entry["goals_csv"] == str(moving_recording.with_name("reach.goals.csv"))
    np.testing.assert_allclose(entry["goal_velocity_m_per_s"], VELOCITY, atol=1e-12)
    assert card["architecture"]["format"] == policy_format


GOOD_HEADER = "t,goal,x,y,z"
BAD_GOALS = {
    "missing_column": (
        lambda lines: ["t,goal,x,y"] + [r[: r.rindex(",")] for r in lines[1:]],
        ["header", "t,goal,x,y,z"],
    ),
    "not_finite": (
        lambda lines: [*lines[:5], lines[5].rsplit(",", 1)[0] + ",nan", *lines[6:]],
        ["field 'z'", "line 6", "finite"],
    ),
    "goal_not_in_the_scene": (
        lambda lines: [*lines, "3.1,4,0.5,0.0,0.1"],
        ["field 'goal'", "0..3"],
    ),
    "not_constant": (
        lambda lines: [*lines, "3.1,1," + ",".join(lines[-3].split(",")[2:])],
        ["field 'goal'", "goal 1", "constant velocity", "1 mm"],
    ),
}


@pytest.mark.parametrize("name", sorted(BAD_GOALS))
def test_a_bad_goals_csv_is_one_line_naming_it_exit_2(name, moving_recording, tmp_path, capsys):
    from maples_drake.apps.cli import main

    edit, words = BAD_GOALS[name]
    goals_csv = moving_recording.with_name("reach.goals.csv")
    goals_csv.write_text("\n".join(edit(goals_csv.read_text().splitlines())) + "\n")
    out = tmp_path / "never"
    argv = ["train", str(PICK), "--demos", str(moving_recording), "--out", str(out), *CLI_RUN]
    assert main(argv) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.splitlines()
    assert line.startswith(f"maples-drake: error: {goals_csv}:"), line
    for word in words:
        assert word in line, line
    assert not out.exists()


def test_a_goals_csv_given_as_a_recording_is_refused(moving_recording):
    with pytest.raises(InputError, match="beside its recording"):
        recording_paths([moving_recording.with_name("reach.goals.csv")])


coordinate = st.floats(-1.0, 1.0, allow_nan=False)
speed = st.floats(-0.2, 0.2, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(
    starts=st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=1, max_size=4),
    velocity=st.tuples(speed, speed, speed),
    counts=st.lists(st.integers(4, 8), min_size=4, max_size=4),
    offset=st.floats(0.0011, 0.01),
    data=st.data(),
)
def test_the_fit_recovers_a_constant_velocity_and_names_a_goal_off_it(
    starts, velocity, counts, offset, data
):
    starts, velocity = np.array(starts), np.array(velocity)
    times = [0.1 * np.arange(n) + 0.37 * j for j, n in enumerate(counts[: len(starts)])]
    paths = GoalPaths(
        times=tuple(times),
        positions=tuple(a + t[:, None] * velocity for a, t in zip(starts, times, strict=True)),
    )
    fitted = fit_constant_velocity(paths, source="g.csv")
    np.testing.assert_allclose(
        fitted.velocities, np.broadcast_to(velocity, starts.shape), atol=1e-9
    )
    np.testing.assert_allclose(fitted.positions, starts, atol=1e-9)
    # One first sample moved by 10·offset (> 11 mm) along x: with n ≥ 4 samples its own residual
    # is at least 0.3 of that (its leverage in the straight-line fit is at most 0.7).
    j = data.draw(st.integers(0, len(starts) - 1))
    positions = [p.copy() for p in paths.positions]
    positions[j][0, 0] += 10 * offset
    with pytest.raises(InputError, match=r"goal \d+ at t = .* mm from the motion"):
        fit_constant_velocity(GoalPaths(tuple(times), tuple(positions)), source="g.csv")


def test_checkpoint_records_the_goals_csv(moving_recording, tmp_path, small_heldout):
    """Resuming with a changed goals CSV is an error naming the checkpoint, the run unchanged."""
    from maples_drake.apps.cli import main

    out = tmp_path / "run"
    argv = ["train", str(PICK), "--demos", str(moving_recording), "--out", str(out), *CLI_RUN]
    assert main([*argv, "--rounds", "2", "--minutes", "1e-9"]) == 0
    checkpoint = (out / "checkpoint.pt").read_bytes()
    goals_csv = moving_recording.with_name("reach.goals.csv")
    write_goals(
        goals_csv, arguments.goal_positions(load_scenario(PICK)), np.arange(31) * 0.1, 2 * VELOCITY
    )
    assert main(["train", str(PICK), "--resume", "--out", str(out), "--quiet"]) == 2
    assert (out / "checkpoint.pt").read_bytes() == checkpoint


def test_the_papers_samples_of_moving_goals_are_in_the_goals_frame():
    """By hand, two samples: the inputs take u_d0 − v̂, the command adds v̂ to the network's output
    (the block's moving frame); without a goal velocity both are the paper's."""
    S = 2
    zeros = np.zeros((S, 3))
    u_ref0 = np.array([[0.1, 0.2, 0.3], [0.0, -0.1, 0.05]])
    v = np.array([[0.0, 0.05, 0.0], [0.02, 0.0, -0.01]])
    x = np.array([[0.5, 0.0, 0.2], [0.4, 0.1, 0.3]])
    common = dict(
        x=x,
        x_ref0=zeros,
        u_ref0=u_ref0,
        weight0=np.zeros(S),
        goal0=zeros,
        goal_metric0=np.zeros((S, 3, 3)),
        value_gradient1=zeros,
        speed_multipliers0=np.zeros((S, 6)),
        u_star0=zeros,
        value_hessian1=np.zeros((S, 3, 3)),
        x_star1=zeros,
        demo=np.zeros(S, dtype=np.int64),
        step=np.arange(S),
        dt=0.02,
        Q=np.eye(3),
        R=np.eye(3),
        u_max=None,
    )
    moving = HamiltonianSamples(**common, goal_velocity0=v)
    assert moving.format == "maples-hamiltonian-samples-moving-1"
    assert moving.policy_format == "maples-policy-1"
    expected = np.array(
        [
            [0.5, 0.0, 0.2, 0.1, 0.15, 0.3, 0.5, 0.0, 0.2],
            [0.4, 0.1, 0.3, -0.02, -0.1, 0.06, 0.4, 0.1, 0.3],
        ]
    )
    np.testing.assert_allclose(moving.features(), expected, atol=1e-15)
    np.testing.assert_allclose(moving.command(np.ones((S, 3))), 1.0 + v, atol=1e-15)
    rest = HamiltonianSamples(**common)
    assert rest.format == "maples-hamiltonian-samples-1"
    np.testing.assert_array_equal(rest.features()[:, 3:6], u_ref0)
    np.testing.assert_array_equal(rest.command(np.ones((S, 3))), np.ones((S, 3)))


def test_goals_at_different_velocities_are_refused_naming_the_field():
    from maples_drake.learning.demonstrations import scenario_goal_velocity

    scenario = load_scenario(CONVEYOR)
    np.testing.assert_array_equal(scenario_goal_velocity(scenario), CONVEYOR_VELOCITY)
    assert scenario_goal_velocity(load_scenario(PICK)) is None
    scenario.goals[2].velocity = [0.0, 0.04, 0.0]
    with pytest.raises(InputError, match=r"goals\[2\]\.velocity.*one constant velocity"):
        scenario_goal_velocity(scenario)


def test_simulates_goals_csv_beside_its_operator_is_a_moving_recording(tmp_path, capsys):
    """simulate's own goals.csv of the conveyor fits the yaml's positions and 5 cm/s exactly;
    beside the scenario's operator written as a recording, it gives that recording the middle
    block, moving at that velocity."""
    import shutil

    from maples_drake.apps.cli import main
    from maples_drake.assembly.diagram import make_operator_trajectory
    from maples_drake.model.goals import read_goals_csv

    out = tmp_path / "episode"
    assert main(["simulate", str(CONVEYOR), "--out", str(out)]) == 0
    capsys.readouterr()
    fitted = fit_constant_velocity(read_goals_csv(out / "goals.csv"), source="goals.csv")
    np.testing.assert_allclose(fitted.positions, CONVEYOR_GOALS, atol=1e-9)
    np.testing.assert_allclose(fitted.velocities[0], CONVEYOR_VELOCITY, atol=1e-9)
    scenario = load_scenario(CONVEYOR)
    write_operator_csv(tmp_path / "op.csv", make_operator_trajectory(scenario))
    shutil.copy(out / "goals.csv", tmp_path / "op.goals.csv")
    (recording,) = load_recordings([tmp_path / "op.csv"], scenario)
    assert recording.goal_index == 1  # the block the conveyor's operator reaches for
    np.testing.assert_allclose(recording.goal_velocity, CONVEYOR_VELOCITY, atol=1e-9)


def test_a_run_whose_inputs_never_vary_finishes_without_a_monitor(tmp_path):
    """The conveyor without the augmentation's turns: the goal velocity's x and z are always 0,
    so no monitor can be fitted; the run still writes its policy, and the card says why."""
    from tests.support import TINY_TRAINING

    config = TrainConfig(
        policy_format="maples-policy-conditioned-2", demo=AS_GIVEN, rounds=1, **TINY_TRAINING
    )
    result = train.train(load_scenario(CONVEYOR), config, tmp_path / "run", progress=False)
    assert "input_monitor" not in result.card
    assert "singular" in result.card["input_monitor_missing"]
    assert result.policy_path.is_file()
