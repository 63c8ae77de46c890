"""EpisodeLog, its recorder, and trajectory.csv (docs/evaluation.md, 'Files simulate writes'),
with its yaw columns in yaw mode."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from maples_drake.base.errors import InputError
from maples_drake.model import episode
from maples_drake.model.episode import (
    TRAJECTORY_HEADER,
    YAW_COLUMNS,
    EpisodeLog,
    EpisodeRecorder,
    read_trajectory_csv,
    write_trajectory_csv,
)
from tests.support import YAW_LOG_GOALS, yaw_log

HEADER = "t,op_x,op_y,op_z,ref_x,ref_y,ref_z,robot_x,robot_y,robot_z,u_x,u_y,u_z,w"
GOALS = np.array([[0.5, 0.0, 0.2], [0.3, 0.2, 0.2]])
DT = 0.02


def random_log(num_steps: int = 50, seed: int = 0) -> EpisodeLog:
    rng = np.random.default_rng(seed)
    return EpisodeLog(
        t=DT * np.arange(num_steps),
        operator=rng.normal(size=(num_steps, 3)),
        reference=rng.normal(size=(num_steps, 3)),
        robot=rng.normal(size=(num_steps, 3)),
        command=rng.normal(size=(num_steps, 3)),
        reference_velocity=rng.normal(size=(num_steps, 3)),
        weight=rng.random(num_steps),
        controller_ms=rng.random(num_steps),
        constraint_violation=np.zeros(num_steps),
        goals=GOALS,
        dt=DT,
        controller="policy",
    )


def listing(directory) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


def test_csv_round_trip_is_exact(tmp_path):
    log = random_log()
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    back = read_trajectory_csv(path, goals=GOALS, controller="policy")
    for name in ("t", "operator", "reference", "robot", "command", "weight"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name), err_msg=name)
    np.testing.assert_array_equal(back.goals, GOALS)
    assert back.dt == pytest.approx(DT)
    assert back.controller == "policy"
    # Not carried by the CSV:
    assert back.reference_velocity is None
    assert back.controller_ms is None
    assert back.constraint_violation is None


def test_csv_has_the_exact_header_and_one_row_per_step(tmp_path):
    log = random_log(num_steps=7)
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    lines = path.read_text().splitlines()
    assert lines[0] == HEADER
    assert len(lines) == 1 + 7
    row = [float(cell) for cell in lines[3].split(",")]  # step 2
    assert row[0] == log.t[2]
    assert row[1:4] == list(log.operator[2])
    assert row[4:7] == list(log.reference[2])
    assert row[7:10] == list(log.robot[2])
    assert row[10:13] == list(log.command[2])
    assert row[13] == log.weight[2]


def test_write_failing_midway_leaves_no_partial_file(tmp_path, monkeypatch):
    def write_half_then_fail(file, table):
        file.write("0,1,2,3\n")  # a partial row
        file.flush()
        raise RuntimeError("disk full")

    monkeypatch.setattr(episode, "_write_rows", write_half_then_fail)
    with pytest.raises(RuntimeError, match="disk full"):
        write_trajectory_csv(random_log(), tmp_path / "trajectory.csv")
    assert listing(tmp_path) == []


def test_write_failing_midway_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "trajectory.csv"
    write_trajectory_csv(random_log(seed=1), path)
    before = path.read_bytes()

    def fail(*args, **kwargs):
        raise OSError("no space left on device")

    monkeypatch.setattr(os, "fsync", fail)
    with pytest.raises(OSError, match="no space"):
        write_trajectory_csv(random_log(seed=2), path)
    assert path.read_bytes() == before
    assert listing(tmp_path) == ["trajectory.csv"]


def test_failing_replace_leaves_no_temporary(tmp_path, monkeypatch):
    def fail(*args, **kwargs):
        raise OSError("cross-device link")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        write_trajectory_csv(random_log(), tmp_path / "trajectory.csv")
    assert listing(tmp_path) == []


def test_read_rejects_a_wrong_header(tmp_path):
    path = tmp_path / "trajectory.csv"
    path.write_text("t,x,y,z\n0,1,2,3\n")
    with pytest.raises(InputError, match="trajectory.csv: field 'header'"):
        read_trajectory_csv(path, goals=GOALS)


def test_read_names_the_bad_line(tmp_path):
    path = tmp_path / "trajectory.csv"
    good = ",".join(["0"] * 14)
    path.write_text(f"{HEADER}\n{good}\n0.1,{'1,' * 12}oops\n")
    with pytest.raises(InputError, match="field 'line 3'"):
        read_trajectory_csv(path, goals=GOALS)
    path.write_text(f"{HEADER}\n{good}\n0.1,1,2\n")
    with pytest.raises(InputError, match="field 'line 3'.*14 values"):
        read_trajectory_csv(path, goals=GOALS)


def test_read_rejects_times_going_back(tmp_path):
    path = tmp_path / "trajectory.csv"
    rows = [",".join([str(t)] + ["0"] * 13) for t in (0.0, 0.1, 0.1)]
    path.write_text(HEADER + "\n" + "\n".join(rows) + "\n")
    with pytest.raises(InputError, match="field 't'"):
        read_trajectory_csv(path, goals=GOALS)


def test_read_missing_file_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="missing.csv"):
        read_trajectory_csv(tmp_path / "missing.csv", goals=GOALS)


def test_log_checks_shapes_and_names_the_field():
    log = random_log(num_steps=5)
    with pytest.raises(InputError, match="field 'robot'.*\\(5, 3\\)"):
        EpisodeLog(
            t=log.t,
            operator=log.operator,
            reference=log.reference,
            robot=log.robot[:4],
            command=log.command,
            weight=log.weight,
            goals=GOALS,
            dt=DT,
        )
    with pytest.raises(InputError, match="field 'controller_ms'"):
        EpisodeLog(
            t=log.t,
            operator=log.operator,
            reference=log.reference,
            robot=log.robot,
            command=log.command,
            weight=log.weight,
            goals=GOALS,
            dt=DT,
            controller_ms=np.ones(3),
        )


def test_log_rejects_nan_and_unordered_times():
    """NaN is an error everywhere but in the operator's measurement, where it marks a lost
    measurement (infinity is an error there too)."""
    log = random_log(num_steps=5)
    robot = log.robot.copy()
    robot[2, 1] = np.nan
    fields = dict(
        t=log.t,
        operator=log.operator,
        reference=log.reference,
        command=log.command,
        weight=log.weight,
        goals=GOALS,
        dt=DT,
    )
    with pytest.raises(InputError, match="field 'robot'.*NaN"):
        EpisodeLog(robot=robot, **fields)
    operator = log.operator.copy()
    operator[2, 1] = np.nan
    lost = EpisodeLog(**dict(fields, robot=log.robot, operator=operator))
    assert np.isnan(lost.operator[2, 1])
    operator[2, 1] = np.inf
    with pytest.raises(InputError, match="field 'operator'.*infinity"):
        EpisodeLog(**dict(fields, robot=log.robot, operator=operator))
    fields["robot"] = log.robot
    del fields["operator"]
    fields["t"] = log.t[::-1]
    with pytest.raises(InputError, match="field 't'"):
        EpisodeLog(operator=log.operator, **fields)


def test_recorder_builds_the_same_log():
    log = random_log(num_steps=6)
    recorder = EpisodeRecorder(goals=GOALS, dt=DT, controller="policy")
    for k in range(6):
        recorder.append(
            t=log.t[k],
            operator=log.operator[k],
            reference=log.reference[k],
            robot=log.robot[k],
            command=log.command[k],
            weight=log.weight[k],
            reference_velocity=log.reference_velocity[k],
            controller_ms=log.controller_ms[k],
            constraint_violation=log.constraint_violation[k],
        )
    assert len(recorder) == 6
    built = recorder.finish()
    for name in (
        "t",
        "operator",
        "reference",
        "robot",
        "command",
        "weight",
        "reference_velocity",
        "controller_ms",
        "constraint_violation",
    ):
        np.testing.assert_array_equal(getattr(built, name), getattr(log, name), err_msg=name)
    assert built.controller == "policy" and built.dt == DT


def test_recorder_drops_an_optional_field_not_given_at_every_step():
    recorder = EpisodeRecorder(goals=GOALS, dt=DT)
    for k in range(3):
        recorder.append(
            t=k * DT,
            operator=[0, 0, 0],
            reference=[0, 0, 0],
            robot=[0, 0, 0],
            command=[0, 0, 0],
            weight=1.0,
            controller_ms=1.0 if k else None,
        )
    built = recorder.finish()
    assert built.controller_ms is None and built.reference_velocity is None


# ---------------------------------------------------------------------------------------------
# Yaw mode: trajectory.csv's yaw columns
# ---------------------------------------------------------------------------------------------


def test_trajectory_csv_gains_the_yaw_columns_and_reads_back(tmp_path):
    log = yaw_log(np.linspace(0.0, math.radians(-58.0), 50))
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == [*TRAJECTORY_HEADER, "op_yaw", "ref_yaw", "robot_yaw", "omega"]
    assert YAW_COLUMNS == ("op_yaw", "ref_yaw", "robot_yaw", "omega")
    back = read_trajectory_csv(path, goals=YAW_LOG_GOALS, goal_yaws=log.goal_yaws,
                               goal_symmetry=log.goal_symmetry)  # fmt: skip
    assert np.isnan(back.operator_yaw).all()  # no yaw input, written as nan
    for name in ("robot_yaw", "reference_yaw", "yaw_rate_command", "robot"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    plain = EpisodeLog(
        t=log.t, operator=log.operator, reference=log.reference, robot=log.robot,
        command=log.command, weight=log.weight, goals=YAW_LOG_GOALS, dt=log.dt,
    )  # fmt: skip
    plain_path = write_trajectory_csv(plain, tmp_path / "plain.csv")
    assert plain_path.read_text().splitlines()[0] == ",".join(TRAJECTORY_HEADER)
    assert read_trajectory_csv(plain_path, goals=YAW_LOG_GOALS).robot_yaw is None


def test_a_nan_outside_op_yaw_is_still_rejected(tmp_path):
    log = yaw_log(np.zeros(5))
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    lines = path.read_text().splitlines()
    cells = lines[2].split(",")
    cells[16] = "nan"  # robot_yaw
    lines[2] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="NaN or infinity"):
        read_trajectory_csv(path, goals=YAW_LOG_GOALS)
