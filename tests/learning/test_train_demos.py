"""Training on the user's own recordings (issue 11, item 4): ``maples-drake train --demos``.

- three small recordings (written here from synthetic reaches at 90, 30 and 120 Hz through the
  operators module) given as a folder: the card lists the three files, sorted, with the sha256 and
  row count computed here from the bytes, and each was used in turn;
- a mixed run with ``--synthetic-fraction 0.5`` records the fraction and trains on half of each;
- bad input (malformed CSV, a recording far from every goal, a missing path, an empty folder, a
  fraction outside [0, 1]) is one line on stderr naming the file (and line/field), exit 2, and
  nothing written;
- a demonstration built from a recording follows the recording: sampled every control period, its
  positions are the CSV's at coinciding sample times and the linear interpolation of the CSV in
  between (closed form, over generated recordings); augmentation is a similarity about the goal;
- resuming keeps the recordings (same weights as an uninterrupted run) and rejects other files.
"""

from __future__ import annotations

import functools
import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from maples_drake.assembly import arguments
from maples_drake.base.errors import InputError
from maples_drake.learning import train
from maples_drake.learning.demonstrations import (
    DemoConfig,
    draw_demonstrations,
    load_recordings,
    recorded_demonstrations,
    recording_demonstration,
    recording_paths,
    sample_demonstrations,
    synthetic_count,
)
from maples_drake.learning.train import TrainConfig
from maples_drake.model.operators import OperatorTrajectory, synthetic_reach, write_operator_csv
from maples_drake.policy.network import read_card
from tests.support import TINY_TRAINING, assert_same_weights

REPO = Path(__file__).resolve().parents[2]
PICK = REPO / "diagrams" / "pick_four_blocks.yaml"
HOME = np.array([0.45, 0.0, 0.30])
#: (goal index, sample rate in Hz) of the three recordings.
RECORDINGS = ((0, 90.0), (2, 30.0), (3, 120.0))
CLI_RUN = ["--rounds", "2", "--demos-per-round", "4", "--steps-per-round", "2"]
CLI_RUN += ["--no-gate", "--quiet"]


@pytest.fixture
def small_heldout(monkeypatch):
    """The command's runs with 4 held-back reaches instead of the default 96: these tests check
    what a run records, not the held-back evaluation (and 96 would compile the solver's parallel
    kernels)."""
    monkeypatch.setattr(train, "TrainConfig", functools.partial(TrainConfig, heldout_demos=4))


PROPERTY = settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def recordings_dir(pick, tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("recordings")
    goals = arguments.goal_positions(pick)
    for k, (j, rate) in enumerate(RECORDINGS):
        reach = synthetic_reach(HOME, goals[j], seed=10 + k, sample_rate=rate, hold_time=0.3)
        write_operator_csv(folder / f"reach_{k}.csv", reach)
    (folder / "notes.txt").write_text("not a recording\n")  # ignored: not *.csv
    return folder


def csv_files(folder: Path) -> list[Path]:
    return [folder / f"reach_{k}.csv" for k in range(len(RECORDINGS))]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def data_rows(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines()[1:] if line.strip())


# ---------------------------------------------------------------------------------------------
# The command line
# ---------------------------------------------------------------------------------------------


def test_train_on_a_folder_of_recordings_lists_them_in_the_card(
    recordings_dir, tmp_path, capsys, small_heldout
):
    from maples_drake.apps.cli import main

    out, export = tmp_path / "run", tmp_path / "exported" / "p.npz"
    argv = ["train", str(PICK), "--demos", str(recordings_dir), "--out", str(out), *CLI_RUN]
    assert main([*argv, "--export", str(export)]) == 0
    assert "3 recordings" in capsys.readouterr().out
    card = read_card(out / "maples_policy.npz")
    assert read_card(export)["demonstrations"] == card["demonstrations"]
    used = card["demonstrations"]
    files = csv_files(recordings_dir)  # the folder's *.csv, sorted; notes.txt is not one
    assert [entry["name"] for entry in used["recordings"]] == [f.name for f in files]
    assert [entry["sha256"] for entry in used["recordings"]] == [sha256(f) for f in files]
    assert [entry["rows"] for entry in used["recordings"]] == [data_rows(f) for f in files]
    assert [entry["goal"] for entry in used["recordings"]] == [j for j, _ in RECORDINGS]
    for entry, (_, rate) in zip(used["recordings"], RECORDINGS, strict=True):
        duration = (entry["rows"] - 1) / rate  # the reach is sampled at k / rate from 0
        assert entry["steps"] == math.floor(duration / 0.02 + 1e-9) + 1
    # Recordings only (the default with --demos): 2 rounds x 4, used in turn.
    assert used["synthetic_fraction"] == 0.0 and card["config"]["synthetic_fraction"] == 0.0
    assert (used["synthetic"], used["recorded"]) == (0, 8)
    assert [entry["demonstrations"] for entry in used["recordings"]] == [3, 3, 2]


def test_a_mixed_run_records_its_synthetic_fraction(recordings_dir, tmp_path, small_heldout):
    from maples_drake.apps.cli import main

    out = tmp_path / "mixed"
    files = [str(f) for f in csv_files(recordings_dir)]
    argv = ["train", str(PICK), "--demos", *files, "--synthetic-fraction", "0.5"]
    assert main([*argv, "--out", str(out), *CLI_RUN]) == 0
    card = read_card(out / "maples_policy.npz")
    used = card["demonstrations"]
    assert used["synthetic_fraction"] == 0.5 and card["config"]["synthetic_fraction"] == 0.5
    assert (used["synthetic"], used["recorded"]) == (4, 4)
    assert card["data"]["demos"] == 8
    assert [entry["sha256"] for entry in used["recordings"]] == [sha256(Path(f)) for f in files]


GOOD = "t,x,y,z\n0,0.45,0,0.3\n0.5,0.42,-0.1,0.2\n1.0,0.40,-0.19,0.06\n"
BAD_FILES = {  # name: (contents, what the message must say besides the file name)
    "header.csv": ("t,x,y\n0,0.4,0\n1,0.4,0\n", ["header", "line 1"]),
    "backwards.csv": ("t,x,y,z\n0,0.4,0,0.3\n0.5,0.4,0,0.2\n0.5,0.4,0,0.1\n", ["line 4", "'t'"]),
    "nan.csv": ("t,x,y,z\n0,0.4,0,0.3\n0.5,0.4,nan,0.2\n", ["line 3", "'y'"]),
    "one_row.csv": ("t,x,y,z\n0,0.4,0,0.3\n", ["at least 2"]),
    "short.csv": ("t,x,y,z\n0,0.4,-0.2,0.06\n0.001,0.4,-0.2,0.06\n", ["control period"]),
    "far.csv": ("t,x,y,z\n0,0.45,0,0.3\n1,0.45,0,0.6\n", ["max_goal_distance", "goal"]),
    "empty.csv": ("", ["empty"]),
}


@pytest.mark.parametrize("name", sorted(BAD_FILES))
def test_a_bad_recording_is_an_exit_2_error_naming_it_with_nothing_written(
    name, recordings_dir, tmp_path, capsys
):
    from maples_drake.apps.cli import main

    contents, words = BAD_FILES[name]
    good = tmp_path / "good.csv"
    good.write_text(GOOD)
    bad = tmp_path / name
    bad.write_text(contents)
    out, export = tmp_path / "never", tmp_path / "exported" / "p.npz"
    argv = ["train", str(PICK), "--demos", str(good), str(recordings_dir), str(bad)]
    assert main([*argv, "--out", str(out), "--export", str(export), *CLI_RUN]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    (line,) = captured.err.splitlines()  # one line
    assert line.startswith(f"maples-drake: error: {bad}:")
    for word in words:
        assert word in line
    assert not out.exists() and not export.parent.exists()


@pytest.mark.parametrize(
    "arguments, words",
    [
        (["--demos", "{tmp}/missing.csv"], ["missing.csv", "no such file"]),
        (["--demos", "{tmp}/empty_folder"], ["empty_folder", "no *.csv"]),
        (["--demos", "{rec}", "--synthetic-fraction", "1.5"], ["--synthetic-fraction", "[0, 1]"]),
        (["--demos", "{rec}", "--synthetic-fraction", "-0.1"], ["--synthetic-fraction", "[0, 1]"]),
        (["--demos", "{rec}", "--synthetic-fraction", "nan"], ["--synthetic-fraction", "[0, 1]"]),
        (["--synthetic-fraction", "0.5"], ["needs --demos"]),
        (["--demos", "{rec}", "{rec}/reach_1.csv"], ["reach_1.csv", "named twice"]),
        (["--demos", "{rec}", "--max-goal-distance", "0"], ["--max-goal-distance"]),
        (["--demos"], ["--demos"]),
    ],
)
def test_bad_arguments_are_exit_2_errors_with_nothing_written(
    arguments, words, recordings_dir, tmp_path, capsys
):
    from maples_drake.apps.cli import main

    (tmp_path / "empty_folder").mkdir()
    argv = [a.format(tmp=tmp_path, rec=recordings_dir) for a in arguments]
    out = tmp_path / "never"
    assert main(["train", str(PICK), *argv, "--out", str(out), *CLI_RUN]) == 2
    (line,) = capsys.readouterr().err.splitlines()
    for word in words:
        assert word in line
    assert not out.exists()


# ---------------------------------------------------------------------------------------------
# Loading and resampling (against closed forms)
# ---------------------------------------------------------------------------------------------


def test_a_folder_expands_to_its_csv_files_sorted(tmp_path):
    for name in ("b.csv", "a.csv", "c.CSV", "d.txt"):
        (tmp_path / name).write_text(GOOD)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "e.csv").write_text(GOOD)  # not recursive
    single = tmp_path / "sub" / "e.csv"
    assert recording_paths([tmp_path, single]) == [tmp_path / "a.csv", tmp_path / "b.csv", single]
    with pytest.raises(InputError, match="no recordings"):
        recording_paths([])


@st.composite
def recordings(draw):
    """A recording at an irregular sample rate ending near goal ``j`` of the pick scene: some of
    its sample times fall on the control grid ``t0 + k·period`` (grid index ``n``), the others
    between grid points."""
    period = 0.02
    t0 = draw(st.floats(-5.0, 5.0, allow_nan=False))
    steps = draw(st.lists(st.integers(1, 7), min_size=2, max_size=25))  # grid steps between
    n = np.concatenate([[0], np.cumsum(steps)])  # (T_on,) grid indices of on-grid samples
    times = [t0 + period * k for k in n]
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    extra = [  # off-grid samples strictly between two on-grid ones
        t0 + period * (a + rng.uniform(0.05, 0.95) * (b - a))
        for a, b in zip(n[:-1], n[1:], strict=True)
        if rng.random() < 0.5
    ]
    t = np.array(sorted(times + extra))
    t = t[np.concatenate([[True], np.diff(t) > 1e-9])]
    positions = rng.uniform([0.2, -0.4, 0.0], [0.7, 0.4, 0.5], size=(len(t), 3))
    j = draw(st.integers(0, 3))
    positions[-1] = GOALS[j] + rng.uniform(-0.03, 0.03, size=3)  # ends within 5.2 cm of goal j
    return t, positions, j, n, t0


GOALS = np.array([[0.4, -0.2, 0.05], [0.55, -0.08, 0.05], [0.55, 0.08, 0.05], [0.4, 0.2, 0.05]])


@PROPERTY
@given(recordings())
def test_a_recorded_demonstration_follows_the_recording(pick, tmp_path, recording):
    t, positions, j, n, t0 = recording
    np.testing.assert_array_equal(
        arguments.goal_positions(pick), GOALS
    )  # the scene the data assumes
    path = tmp_path / "recording.csv"
    write_operator_csv(path, OperatorTrajectory(t=t, positions=positions))
    (loaded,) = load_recordings([path], pick)
    assert loaded.goal_index == j  # nearest to the final position (goals are 16 cm apart)
    assert loaded.goal_distance == pytest.approx(np.linalg.norm(positions[-1] - GOALS[j]))
    assert loaded.sha256 == sha256(path) and loaded.rows == len(t)

    demo = recording_demonstration(loaded, pick)
    period = pick.control_period
    assert len(demo.positions) == n[-1] + 1 == loaded.steps(period)
    np.testing.assert_array_equal(demo.goal, GOALS[j])
    np.testing.assert_array_equal(demo.start, demo.positions[0])
    # At every sample time on the control grid, the CSV's own position.
    on_grid = np.isin(t, [t0 + period * k for k in n])
    np.testing.assert_allclose(demo.positions[n], positions[on_grid], rtol=0, atol=1e-12)
    # Everywhere, the straight line between the two CSV samples around k·period.
    for k in range(len(demo.positions)):
        time = t0 + period * k
        i = min(np.searchsorted(t, time, side="right") - 1, len(t) - 2)
        fraction = (time - t[i]) / (t[i + 1] - t[i])
        expected = (1.0 - fraction) * positions[i] + fraction * positions[i + 1]
        np.testing.assert_allclose(demo.positions[k], expected, rtol=0, atol=1e-12)

    # With every augmentation switched off, training's demonstrations are exactly this one.
    identity = DemoConfig(
        scale=(1.0, 1.0), rotation_deg=0.0, tilt_deg=0.0, translation=(0, 0, 0), start_noise_std=0
    )
    (trained,) = recorded_demonstrations(pick, [loaded], 1, np.random.default_rng(0), identity)
    np.testing.assert_allclose(trained.positions, demo.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(trained.goals, GOALS, rtol=0, atol=1e-12)


@PROPERTY
@given(st.integers(0, 2**32 - 1))
def test_augmented_recordings_are_similar_about_their_goal(pick, recordings_dir, seed):
    loaded = load_recordings([recordings_dir], pick)
    rng = np.random.default_rng(seed)
    demos = recorded_demonstrations(pick, loaded, 3, rng, DemoConfig(), first=seed % 3)
    for k, demo in enumerate(demos):
        recording = loaded[(seed % 3 + k) % 3]  # in turn from the first-th use
        plain = recording_demonstration(recording, pick)
        # |p'_k - g'| = s |p_k - g| with one s for all samples and for the other goals.
        before = np.linalg.norm(plain.positions - plain.goal, axis=-1)
        after = np.linalg.norm(demo.positions - demo.goal, axis=-1)
        scale = after[before > 0.01] / before[before > 0.01]
        assert 0.6 <= scale.min() and scale.max() <= 1.4
        np.testing.assert_allclose(scale, scale[0], rtol=1e-9)
        spread = np.linalg.norm(demo.goals - demo.goal, axis=-1)
        np.testing.assert_allclose(spread, scale[0] * np.linalg.norm(GOALS - plain.goal, axis=-1))
        np.testing.assert_array_equal(demo.goals[recording.goal_index], demo.goal)


@PROPERTY
@given(st.integers(1, 200), st.floats(0.0, 1.0))
def test_the_synthetic_count_is_the_nearest_to_the_fraction(count, fraction):
    synthetic = synthetic_count(count, fraction)
    assert 0 <= synthetic <= count
    assert abs(synthetic - fraction * count) <= 0.5 + 1e-12


def test_without_recordings_the_draws_are_the_synthetic_ones_exactly(pick, recordings_dir):
    ours, recorded = draw_demonstrations(pick, 6, np.random.default_rng(5))
    theirs = sample_demonstrations(pick, 6, np.random.default_rng(5))
    assert recorded == 0
    for a, b in zip(ours, theirs, strict=True):
        np.testing.assert_array_equal(a.positions, b.positions)
        np.testing.assert_array_equal(a.start, b.start)
    loaded = load_recordings([recordings_dir], pick)
    mixed, recorded = draw_demonstrations(
        pick, 6, np.random.default_rng(5), recordings=loaded, synthetic_fraction=0.5
    )
    assert recorded == 3
    for a, b in zip(mixed[:3], theirs[:3], strict=True):  # the synthetic share comes first
        np.testing.assert_array_equal(a.positions, b.positions)


# ---------------------------------------------------------------------------------------------
# Resuming
# ---------------------------------------------------------------------------------------------


def test_resume_keeps_the_recordings_and_rejects_others(pick, recordings_dir, tmp_path):
    loaded = load_recordings([recordings_dir], pick)
    tiny = TrainConfig(**dict(TINY_TRAINING, rounds=3, checkpoint_every=100))
    whole = train.train(pick, tiny, tmp_path / "whole", progress=False, recordings=loaded)
    split = tmp_path / "split"
    stopped = train.train(pick, tiny, split, progress=False, minutes=1e-9, recordings=loaded)
    assert stopped.card["training"]["rounds_done"] == 1
    before = sorted((p.name, p.stat().st_mtime_ns) for p in split.iterdir())

    swapped = [loaded[0], loaded[2], loaded[1]]
    with pytest.raises(
        InputError, match=r"recording 2 is .*reach_2\.csv.*trained on .*reach_1\.csv"
    ):
        train.train(pick, tiny, split, resume=True, progress=False, recordings=swapped)
    with pytest.raises(InputError, match=r"1 recording.*trained on 3"):
        train.train(pick, tiny, split, resume=True, progress=False, recordings=loaded[:1])
    assert sorted((p.name, p.stat().st_mtime_ns) for p in split.iterdir()) == before

    # Without recordings given, the checkpoint's are read again from their files.
    resumed = train.train(pick, TrainConfig(), split, resume=True, progress=False)
    assert resumed.card["training"]["complete"]
    assert_same_weights(resumed.weights, whole.weights)
    assert resumed.card["demonstrations"] == whole.card["demonstrations"]
    assert resumed.card["data"]["recorded_demos"] == 12  # 3 rounds x 4


def test_resume_detects_a_recording_changed_since(pick, tmp_path):
    folder = tmp_path / "recs"
    folder.mkdir()
    reach = synthetic_reach(HOME, arguments.goal_positions(pick)[1], seed=3, hold_time=0.2)
    write_operator_csv(folder / "a.csv", reach)
    loaded = load_recordings([folder], pick)
    tiny = TrainConfig(**dict(TINY_TRAINING, rounds=2))
    run = tmp_path / "run"
    train.train(pick, tiny, run, progress=False, minutes=1e-9, recordings=loaded)
    write_operator_csv(folder / "a.csv", reach.with_positions(reach.positions + 0.001))
    with pytest.raises(InputError, match=r"a\.csv.*sha256"):
        train.train(pick, tiny, run, resume=True, progress=False)
