"""The evaluation (issue 5): surrogate operators, the metrics it adds to docs/evaluation.md's, the safety
check, the rotated scene, the runner on Ray, and ``maples-drake evaluate --quick`` end to end,
with the Meshcat replay of one chosen episode (``--replay``, issue 6); the yaw experiment's scenario
and its operators' yaw inputs against what it promises (off 10–30° past or short of the grasp yaw
at the stop, or no yaw input), and one yaw episode per controller (issue 14 item 6).

The per-episode metrics are checked on hand-made trajectories in ``test_metrics.py``; here
only what the evaluation adds (wrong goal, closed-loop cost, safety) is, the same way.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.image import imread

from maples_drake.assembly import arguments, controller_registry
from maples_drake.assembly.schema import Scenario
from maples_drake.base.errors import InputError
from maples_drake.base.yaw import grasp_yaw_error, nearest_grasp_yaw
from maples_drake.evaluation import experiments, markdown
from maples_drake.evaluation.surrogates import (
    SURROGATE_KINDS,
    SURROGATES,
    rest_point,
    surrogate_operator,
)
from maples_drake.model import metrics
from maples_drake.model.episode import EpisodeLog
from maples_drake.model.robot import p_WT_HOME, pick_goals
from tests.support import (
    SPEC_METRIC_KEYS,
    changed_fraction,
    external_references,
    needs_chromium,
    screenshot_panels,
)

GOALS = pick_goals()  # (4, 3) m
DT = 0.02


def make_log(
    robot: np.ndarray,
    *,
    reference: np.ndarray,
    command: np.ndarray | None = None,
    reference_velocity: np.ndarray | None = None,
    constraint_violation: np.ndarray | None = None,
    goals: np.ndarray = GOALS,
) -> EpisodeLog:
    T = len(robot)
    return EpisodeLog(
        t=DT * np.arange(T),
        operator=reference,
        reference=reference,
        robot=robot,
        command=np.zeros((T, 3)) if command is None else command,
        reference_velocity=np.zeros((T, 3)) if reference_velocity is None else reference_velocity,
        weight=np.ones(T),
        goals=goals,
        dt=DT,
        controller="mpc",
        constraint_violation=constraint_violation,
    )


# ---------------------------------------------------------------------------------------------
# Surrogate operators
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", SURROGATE_KINDS)
def test_surrogate_is_reproducible_and_seeded(kind):
    a = surrogate_operator(kind, p_WT_HOME, GOALS[1], seed=7)
    b = surrogate_operator(kind, p_WT_HOME, GOALS[1], seed=7)
    c = surrogate_operator(kind, p_WT_HOME, GOALS[1], seed=8)
    np.testing.assert_array_equal(a.t, b.t)
    np.testing.assert_array_equal(a.positions, b.positions)
    assert a.positions.shape != c.positions.shape or not np.allclose(a.positions, c.positions)
    np.testing.assert_array_equal(a.positions[0], p_WT_HOME)  # starts where it is told


@pytest.mark.parametrize("kind", SURROGATE_KINDS)
def test_surrogate_comes_to_rest_one_to_four_centimetres_off_the_goal(kind):
    low, high = SURROGATES[kind].rest_distance_m
    assert 0.01 <= low < high <= 0.04  # the documented range is within 1–4 cm
    distances = []
    for seed in range(24):
        goal = GOALS[seed % len(GOALS)]
        trajectory = surrogate_operator(kind, p_WT_HOME, goal, seed=seed)
        distances.append(np.linalg.norm(rest_point(trajectory) - goal))
        # At rest: the last second stays near its mean (tremor and noise only: 3 mm per axis
        # at most, an RMS distance of about 3√3 ≈ 5 mm).
        resting = trajectory.positions[trajectory.t >= trajectory.end_time - 1.0]
        spread = np.sqrt(np.mean(np.sum((resting - rest_point(trajectory)) ** 2, axis=1)))
        assert spread < 0.008
    assert low <= min(distances) and max(distances) <= high, (min(distances), max(distances))


def test_laggy_surrogate_repeats_about_eight_in_ten_samples():
    trajectory = surrogate_operator("laggy", p_WT_HOME, GOALS[0], seed=3)
    repeated = np.all(np.diff(trajectory.positions, axis=0) == 0.0, axis=1)
    assert repeated.mean() == pytest.approx(0.8, abs=0.05)
    smooth = surrogate_operator("smooth", p_WT_HOME, GOALS[0], seed=3)
    assert not np.any(np.all(np.diff(smooth.positions, axis=0) == 0.0, axis=1)[40:-200])


def test_noisy_and_tremor_surrogates_are_rougher_than_the_smooth_one():
    def roughness(kind: str) -> float:  # RMS second difference, m
        positions = surrogate_operator(kind, p_WT_HOME, GOALS[2], seed=5).positions
        return float(np.sqrt(np.mean(np.diff(positions, 2, axis=0) ** 2)))

    assert roughness("noisy") > 20 * roughness("smooth")
    assert roughness("tremor") > 3 * roughness("smooth")


def test_hesitant_surrogate_pauses_and_takes_longer():
    hesitant = surrogate_operator("hesitant", p_WT_HOME, GOALS[3], seed=2)
    smooth = surrogate_operator("smooth", p_WT_HOME, GOALS[3], seed=2)
    assert hesitant.duration > smooth.duration + 0.5  # two pauses of at least 0.3 s
    speed = np.linalg.norm(np.diff(hesitant.positions, axis=0), axis=1) / np.diff(hesitant.t)
    moving = np.flatnonzero(speed > 0.05)
    gaps = np.diff(moving) / 90.0  # s between moving samples
    assert np.sum(gaps > 0.25) >= 2  # two pauses inside the movement


def test_overshooting_surrogate_goes_past_the_goal_then_back():
    goal = GOALS[1]
    trajectory = surrogate_operator("overshooting", p_WT_HOME, goal, seed=4)
    approach = (goal - p_WT_HOME) * [1.0, 1.0, 0.0]
    approach /= np.linalg.norm(approach)
    beyond = (trajectory.positions - goal) @ approach  # (T,) m past the goal
    assert beyond.max() >= 0.03 - 0.003  # 3–6 cm past (minus tremor)
    assert abs(beyond[-1]) <= 0.04


def test_unknown_surrogate_is_refused():
    with pytest.raises(ValueError, match="unknown surrogate"):
        surrogate_operator("sleepy", p_WT_HOME, GOALS[0], seed=0)


# ---------------------------------------------------------------------------------------------
# What the evaluation adds to docs/evaluation.md, 'Metrics'
# ---------------------------------------------------------------------------------------------


def test_wrong_goal_is_a_goal_reached_but_not_intended():
    T = 50
    operator = np.tile(GOALS[1] + [0.0, 0.02, 0.0], (T, 1))  # rests 2 cm from goal 1
    at_goal_2 = make_log(np.tile(GOALS[2], (T, 1)), reference=operator)
    at_goal_1 = make_log(np.tile(GOALS[1] + [0.003, 0, 0], (T, 1)), reference=operator)
    nowhere = make_log(np.tile(GOALS[1] + [0.0, 0.05, 0.0], (T, 1)), reference=operator)
    assert experiments.wrong_goal(metrics.episode_metrics(at_goal_2)) is True
    assert experiments.wrong_goal(metrics.episode_metrics(at_goal_1)) is False
    assert experiments.wrong_goal(metrics.episode_metrics(nowhere)) is False  # failed, not wrong


def test_passing_another_goal_is_a_pull_towards_a_goal_not_intended():
    # A reference that goes by goal 1 at 5 cm (w < 0.9 there) on its way to goal 2, and one that
    # stays 20 cm from every goal but the one it ends at (w > 0.9 away from it).
    scenario = Scenario()
    T = 60
    s = np.linspace(0.0, 1.0, T)[:, None]
    start = GOALS[1] + [0.0, 0.0, 0.05]
    via = np.vstack([start + (GOALS[2] - GOALS[1]) * s])
    passing = make_log(via, reference=via)
    assert experiments.passes_another_goal(passing, scenario, intended_goal=2) is True
    assert experiments.passes_another_goal(passing, scenario, intended_goal=1) is True
    far = GOALS[2] + [0.0, 0.0, 0.25]
    straight = far + (GOALS[2] - far) * s
    direct = make_log(straight, reference=straight)
    assert experiments.passes_another_goal(direct, scenario, intended_goal=2) is False
    distances = np.linalg.norm(straight[:, None] - np.delete(GOALS, 2, axis=0)[None], axis=-1)
    assert distances.min() > 0.14  # w > 0.9 at every other goal: 1/(1 + e^(6 − 60·0.14)) > 0.9


def test_closed_loop_cost_far_from_the_goals_is_operator_tracking():
    """0.45 m above the nearest goal w = 1/(1 + e^(6 − 60·d)) is 1 to 1e-9: the cost per step
    is ‖x − x_d‖²_Q + ‖u − u_d‖²_R = 100 · (3 mm)² + 1 · (0.1 m/s)² and a trace of goal term."""
    T = 40
    scenario = Scenario()
    reference = np.tile(GOALS[0] + [0.0, 0.0, 0.45], (T, 1))
    robot = reference + [0.0, 0.003, 0.0]
    u_d = np.tile([0.05, 0.0, 0.0], (T, 1))
    log = make_log(
        robot, reference=reference, command=u_d + [0.0, 0.0, 0.1], reference_velocity=u_d
    )
    w = 1.0 / (1.0 + math.exp(6.0 - 60.0 * 0.45))  # goal 0 is the nearest, 0.45 m below
    goal_term = (1.0 - w) * 200.0 * (0.45**2 + 0.003**2)  # ≈ 3e-8: w is 1 to 1e-9
    expected = T * (w * 100.0 * 0.003**2 + goal_term + 0.1**2)
    assert experiments.closed_loop_cost(log, scenario) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(T * (100.0 * 0.003**2 + 0.1**2), rel=1e-5)


def test_closed_loop_cost_at_a_goal_blends_in_goal_tracking():
    """Reference on goal 2 (d = 0): w = 1/(1 + e^6); robot 1 cm off in x, commands equal u_d:
    per step w·Q·1e-4 + (1 − w)·P·1e-4 (Q = 100, P = 200, goal frame = W)."""
    T = 10
    scenario = Scenario()
    reference = np.tile(GOALS[2], (T, 1))
    log = make_log(reference + [0.01, 0.0, 0.0], reference=reference)
    w = 1.0 / (1.0 + math.exp(6.0))
    expected = T * (w * 100.0 * 1e-4 + (1.0 - w) * 200.0 * 1e-4)
    assert experiments.closed_loop_cost(log, scenario) == pytest.approx(expected, rel=1e-12)


def test_safety_check_counts_speed_and_constraint_violations():
    scenario = Scenario()  # u_max 0.5 m/s per axis, MPC violation tolerance 1e-6
    T = 30
    reference = np.tile(GOALS[0], (T, 1))
    slow = GOALS[0] + np.outer(DT * np.arange(T), [0.53, 0.0, 0.0])  # 0.53 m/s measured
    fast = GOALS[0] + np.outer(DT * np.arange(T), [0.0, -0.6, 0.0])  # 0.6 m/s measured
    command = np.zeros((T, 3))
    command[5] = [0.0, 0.0, -0.5 - 1e-7]  # within the MPC's constraint tolerance
    ok = experiments.safety_check(make_log(slow, reference=reference, command=command), scenario)
    assert ok["command_speed_ok"] and ok["tool_speed_ok"] and ok["constraint_ok"]
    assert ok["max_tool_speed_mps"] == pytest.approx(0.53, rel=1e-9)
    assert ok["max_command_speed_mps"] == pytest.approx(0.5 + 1e-7, rel=1e-12)

    command[6] = [0.6, 0.0, 0.0]
    violation = np.zeros(T)
    violation[9] = 0.002  # 2 mm into the table
    bad = experiments.safety_check(
        make_log(fast, reference=reference, command=command, constraint_violation=violation),
        scenario,
    )
    assert not bad["command_speed_ok"] and not bad["tool_speed_ok"] and not bad["constraint_ok"]
    assert bad["max_constraint_violation_m"] == pytest.approx(0.002)


def test_safety_check_counts_the_steps_inside_an_obstacle():
    """A sphere of radius 5 cm and an ellipsoid: depths and clearances by hand (exact for the
    sphere; the ellipsoid's along its shortest axis, where the bound is exact too)."""
    from maples_drake.assembly.schema import Ellipsoid

    scenario = Scenario()
    scenario.constraints.ellipsoids = [
        Ellipsoid(center=[0.5, 0.0, 0.2], radii=[0.05, 0.05, 0.05]),
        Ellipsoid(center=[0.3, 0.0, 0.2], radii=[0.04, 0.08, 0.08]),
    ]
    path = np.array([[0.5, 0.0, 0.3], [0.5, 0.0, 0.26], [0.5, 0.0, 0.248], [0.35, 0.0, 0.2]])
    reference = np.tile(GOALS[0], (len(path), 1))
    check = experiments.safety_check(make_log(path, reference=reference), scenario)
    assert check["obstacle_steps_inside"] == 1 and not check["obstacle_ok"]
    assert check["max_obstacle_depth_m"] == pytest.approx(0.002, rel=1e-9)
    outside = experiments.safety_check(make_log(path[[0, 1, 3]], reference=reference[:3]), scenario)
    assert outside["obstacle_ok"] and outside["max_obstacle_depth_m"] == 0.0
    assert outside["min_obstacle_clearance_m"] == pytest.approx(0.01, rel=1e-9)  # 5 cm − 4 cm
    none = experiments.safety_check(make_log(path, reference=reference), Scenario())
    assert none["obstacle_ok"] and none["min_obstacle_clearance_m"] is None


def test_obstacle_operators_pass_through_the_obstacle():
    planned = experiments.plan(("teleop",), sizes=experiments.QUICK)["obstacle"]
    assert len(planned) == experiments.QUICK.obstacle
    for spec in planned:
        (sphere,) = spec.scenario.constraints.ellipsoids
        assert 0.04 <= min(sphere.radii) and max(sphere.radii) <= 0.06  # issue 12: 4–6 cm
        distance = np.linalg.norm(spec.operator.positions - sphere.center, axis=1)
        assert distance.min() < sphere.radii[0]  # the hand goes through it
        goal = arguments.goal_positions(spec.scenario)[spec.target_goal]
        assert np.linalg.norm(goal - sphere.center) > sphere.radii[0] + 0.05  # goal well clear


# ---------------------------------------------------------------------------------------------
# The rotated scene
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [90.0, -45.0, -180.0])
def test_rotated_home_puts_the_tool_at_the_rotated_home_position(angle):
    """Drake's forward kinematics of the turned joint positions give Rz(angle)·home."""
    from maples_drake.assembly.diagram import build_diagram

    scenario = experiments.rotated_scenario(Scenario(), angle)
    maples = build_diagram(
        scenario, controller="teleop", robot_positions=np.array(experiments.rotated_home(angle))
    )
    context = maples.diagram.CreateDefaultContext()
    tool = maples.robot.tool_position.Eval(
        maples.diagram.GetSubsystemContext(maples.robot.tool_sensor, context)
    )
    c, s = math.cos(math.radians(angle)), math.sin(math.radians(angle))
    expected = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ p_WT_HOME
    np.testing.assert_allclose(tool, expected, atol=1e-9)
    turned = arguments.goal_positions(scenario)
    np.testing.assert_allclose(
        np.linalg.norm(turned[:, :2], axis=1), np.linalg.norm(GOALS[:, :2], axis=1)
    )
    np.testing.assert_allclose(turned[:, 2], GOALS[:, 2])


def test_every_controller_sees_the_same_operators():
    planned = experiments.plan(("mpc", "teleop"), sizes=experiments.QUICK)
    for name, specs in planned.items():
        by_index: dict[int, list] = {}
        for spec in specs:
            by_index.setdefault(spec.operator_index, []).append(spec)
        for group in by_index.values():
            assert sorted(s.controller for s in group) == ["mpc", "teleop"], name
            np.testing.assert_array_equal(group[0].operator.positions, group[1].operator.positions)


# ---------------------------------------------------------------------------------------------
# Runner
# ---------------------------------------------------------------------------------------------


def test_ray_address_without_ray_is_an_input_error(monkeypatch):
    from maples_drake.evaluation.runner import run_episodes

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    spec = experiments.plan(("teleop",), sizes=experiments.QUICK)["tracking"][0]
    with pytest.raises(InputError, match="needs Ray"):
        run_episodes([spec], ray_address="local", progress=False)


def test_runner_on_a_local_ray_instance_matches_running_here():
    pytest.importorskip("ray")
    from maples_drake.evaluation.runner import run_episodes

    specs = experiments.plan(("teleop", "blend"), sizes=experiments.QUICK)["tracking"]
    here = run_episodes(specs, workers=1, progress=False)
    on_ray = run_episodes(specs, ray_address="local", progress=False)
    assert [r.spec.controller for r in on_ray] == ["teleop", "blend"]
    for a, b in zip(here, on_ray, strict=True):
        np.testing.assert_array_equal(a.log.robot, b.log.robot)
        assert a.metrics["final_goal_error_m"] == b.metrics["final_goal_error_m"]


# ---------------------------------------------------------------------------------------------
# maples-drake evaluate --quick, end to end
# ---------------------------------------------------------------------------------------------


REPLAY = "tracking/mpc/0"
"""The episode ``quick_evaluation`` also writes a replay of."""


@pytest.fixture(scope="module")
def quick_evaluation(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("evaluation")
    command = [
        sys.executable,
        "-m",
        "maples_drake.apps.cli",
        "evaluate",
        "--quick",
        "--out",
        str(out),
    ]
    command += ["--replay", REPLAY]
    done = subprocess.run(command, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "report:" in done.stdout and "safety: 0 failed checks" in done.stdout
    assert f"replays: {out / 'replays'}/ (1: tracking_mpc_0.html)" in done.stdout
    return out


def test_quick_evaluation_runs_every_experiment_and_controller(quick_evaluation):
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    controllers, unavailable = experiments.available_controllers()
    assert numbers["evaluation"]["controllers"] == list(controllers)
    assert set(numbers["evaluation"]["unavailable"]) == set(unavailable)
    assert {"mpc", "teleop", "blend"} <= set(controllers)
    assert list(numbers["experiments"]) == list(experiments.EXPERIMENTS)
    for name, entry in numbers["experiments"].items():
        expected = controllers
        if name in ("yaw", "pick_and_place_yaw"):  # the controllers that build in yaw mode
            expected = tuple(c for c in controllers if controller_registry.runs_in_yaw_mode(c))
        assert list(entry["controllers"]) == list(expected), name
        if name != "computation":
            for c in expected:
                assert entry["controllers"][c]["num_episodes"] == entry["operators"] > 0
    episodes = json.loads((quick_evaluation / "episodes.json").read_text())
    assert len(episodes) == numbers["evaluation"]["episodes"] == numbers["safety"]["episodes"]
    for record in episodes:  # every metric key, per episode
        for key in SPEC_METRIC_KEYS:
            assert key in record, key
        if not record["experiment"].startswith("pick_and_place"):  # (those end at the box)
            assert record["intended_goal"] == record["target_goal"]
    assert numbers["safety"]["constraint_violations"] == 0
    assert numbers["safety"]["command_speed_violations"] == 0
    assert numbers["safety"]["tool_speed_violations"] == 0
    assert numbers["safety"]["obstacle_violations"] == 0
    obstacle = numbers["experiments"]["obstacle"]["obstacle"]
    for c in controllers:  # every controller kept out of the obstacle its operator went through
        assert obstacle[c]["episodes_inside"] == 0 and obstacle[c]["min_clearance_m"] >= 0.0
    assert obstacle["teleop"]["obstacle_limited_steps"] > 0  # blind to it: the stage kept it out


def test_quick_evaluation_figures_exist_and_are_not_blank(quick_evaluation):
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    names = [f for entry in numbers["experiments"].values() for f in entry.get("figures", [])]
    assert len(names) >= 12
    for name in names:
        image = imread(quick_evaluation / name)  # (H, W, 4) floats in [0, 1]
        assert image.shape[0] > 200 and image.shape[1] > 200, name
        assert np.var(image[..., :3]) > 1e-3, name  # not a blank canvas
        assert f"]({name})" in (quick_evaluation / "report.md").read_text()


def _cell_numbers(cell: str) -> tuple[float | None, float | None, float | None, int | None]:
    """``12.3 [10.1, 14.5] (n=3)`` -> (12.3, 10.1, 14.5, 3); ``–`` -> Nones."""
    match = re.fullmatch(
        r"(–|[-+\d.e]+)(?: \[([-+\d.e]+), ([-+\d.e]+)\])?(?: \(n=(\d+)\))?", cell.strip()
    )
    assert match, cell
    value, low, high, n = match.groups()
    number = None if value == "–" else float(value)
    return (
        number,
        None if low is None else float(low),
        None if high is None else float(high),
        None if n is None else int(n),
    )


def _tables(markdown: str) -> dict[str, list[list[list[str]]]]:
    """``{section title: [table rows (cells)]}``; the header row first, separators dropped."""
    sections: dict[str, list[list[list[str]]]] = {}
    title, table = None, None
    for line in markdown.splitlines():
        if line.startswith("## "):
            title = line[3:].strip()
            sections[title] = []
            table = None
        elif line.startswith("|") and title is not None:
            if table is None:
                table = []
                sections[title].append(table)
            if not re.fullmatch(r"\|(---\|)+", line):
                table.append([c.strip() for c in line.strip("|").split("|")])
        else:
            table = None
    return sections


# Display scale of each unit in the report's row and column labels (independent of evaluation/markdown.py).
_UNITS = {
    "[%]": 100.0,
    "[mm]": 1e3,
    "[s]": 1.0,
    "[ms]": 1.0,
    "[–]": 1.0,
    "[m²/s]": 1.0,
    "[m/s]": 1.0,
    "[count]": 1.0,
    "[episodes]": 1.0,
}


def _scale(label: str) -> float:
    return _UNITS[re.search(r"\[[^\]]+\]$", label).group(0)]


def _close(shown: float | None, stored: float | None, label: str) -> None:
    if stored is None:
        assert shown is None, label
        return
    assert shown == pytest.approx(stored * _scale(label), rel=5.01e-3, abs=1e-12), label


def test_report_numbers_are_the_ones_in_metrics_json(quick_evaluation):
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    tables = _tables((quick_evaluation / "report.md").read_text())
    names = {controller_registry.label(c): c for c in numbers["evaluation"]["controllers"]}
    checked = 0

    # The main table: one row per controller.
    (summary,) = tables["Summary"]
    columns = dict((label, key) for label, key, _ in markdown.SUMMARY_COLUMNS)
    for row in summary[1:]:
        controller = names[row[0]]
        for label, cell in zip(summary[0][1:], row[1:], strict=True):
            stored = numbers["summary"][controller][columns[label]]
            value, low, high, _ = _cell_numbers(cell)
            if isinstance(stored, dict):  # a rate or mean with its interval
                _close(value, stored["mean"], label)
                _close(low, stored["low"], label)
                _close(high, stored["high"], label)
            else:
                _close(value, stored, label)
            checked += 1

    # One table per experiment: metric rows x controller columns.
    keys = {label: key for label, key, _ in (*markdown.ROWS, *markdown.PICK_ROWS)}
    for name in experiments.EXPERIMENTS:
        entry = numbers["experiments"][name]
        table = tables[entry["title"]][0]
        controllers = [names[h] for h in table[0][1:]] if name != "computation" else None
        if name == "computation":
            for row in table[1:]:
                stored = entry["controllers"][names[row[0]]]
                assert int(row[1]) == stored["steps"]
                for label, cell, key in zip(
                    table[0][2:7],
                    row[2:7],
                    ("median_ms", "mean_ms", "p99_ms", "p99.9_ms", "max_ms"),
                    strict=True,
                ):
                    _close(_cell_numbers(cell)[0], stored[key], label)
                    checked += 1
            continue
        for row in table[1:]:
            if row[0] == "episodes":
                assert [int(v) for v in row[1:]] == [
                    entry["controllers"][c]["num_episodes"] for c in controllers
                ]
                continue
            for controller, cell in zip(controllers, row[1:], strict=True):
                stored = entry["controllers"][controller]
                for part in keys[row[0]].split("."):
                    stored = stored[part]
                value, low, high, n = _cell_numbers(cell)
                if isinstance(stored, dict):
                    _close(value, stored["mean"], row[0])
                    if stored["mean"] is not None:
                        _close(low, stored["low"], row[0])
                        _close(high, stored["high"], row[0])
                        assert (n or stored["n"]) == stored["n"]
                else:
                    _close(value, stored, row[0])
                checked += 1

    # The cost split by operator.
    (split,) = tables["Closed-loop cost by operator"]
    for row in split[1:]:
        stored = numbers["summary"][names[row[0]]]
        _close(_cell_numbers(row[1])[0], stored["closed_loop_cost_vs_mpc_not_passing"], "[–]")
        _close(
            _cell_numbers(row[2])[0], stored["closed_loop_cost_vs_mpc_passing_another_goal"], "[–]"
        )
        checked += 2

    # The safety table.
    safety = numbers["safety"]
    rows = {row[0]: row for row in tables["Safety check"][0][1:]}
    assert int(rows["state constraints (table plane) [mm]"][1]) == safety["constraint_violations"]
    assert int(rows["commanded speed per axis [m/s]"][1]) == safety["command_speed_violations"]
    assert int(rows["measured tool speed per axis [m/s]"][1]) == safety["tool_speed_violations"]
    assert int(rows["tool inside an obstacle [mm]"][1]) == safety["obstacle_violations"]
    _close(
        float(rows["measured tool speed per axis [m/s]"][2]), safety["max_tool_speed_mps"], "[m/s]"
    )

    # The guarded policy's section: fallback shares per part, then the obstacle comparison.
    fallback, comparison = tables["Guarded policy: fallback to the MPC"][:2]
    (guarded,) = numbers["guarded"].values()
    for row, part in zip(fallback[1:], ("in_distribution", "obstacle"), strict=True):
        stored = guarded[part]
        assert [int(v) for v in row[1:3]] == [stored["episodes"], stored["control_steps"]]
        _close(_cell_numbers(row[3])[0], stored["fallback_fraction"], "[%]")
        assert [int(v) for v in row[4:7]] == [
            stored["episodes_with_fallback"],
            stored["flagged_out_of_distribution_steps"],
            stored["flagged_constraint_steps"],
        ]
        checked += 4
    for row in comparison[1:]:
        compute = guarded["compute_ms"][names[row[0]]]
        _close(_cell_numbers(row[4])[0], compute["median_ms"], "[ms]")
        _close(_cell_numbers(row[5])[0], compute["p99.9_ms"], "[ms]")
        checked += 2
    assert checked > 100


def test_evaluate_rejects_zero_workers(capsys):
    from maples_drake.apps.cli import main

    assert main(["evaluate", "--workers", "0", "--out", "unused"]) == 2
    assert "--workers must be >= 1" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# maples-drake evaluate --replay
# ---------------------------------------------------------------------------------------------


def test_replay_of_the_chosen_episode_is_written_self_contained_and_listed(quick_evaluation):
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    (entry,) = numbers["evaluation"]["replays"]
    assert entry["episode"] == REPLAY and entry["file"] == "replays/tracking_mpc_0.html"
    assert [p.name for p in (quick_evaluation / "replays").iterdir()] == ["tracking_mpc_0.html"]
    page = (quick_evaluation / entry["file"]).read_text()
    assert external_references(page) == []  # every script inside: opens with no server
    assert "](replays/tracking_mpc_0.html)" in (quick_evaluation / "report.md").read_text()


def test_replay_is_the_sweeps_episode(quick_evaluation):
    """The replay is a re-run in the evaluating process; the sweep ran the episode in a worker.
    Their final tool positions agree, and the sweep's agrees with its own final goal error."""
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    (entry,) = numbers["evaluation"]["replays"]
    episodes = json.loads((quick_evaluation / "episodes.json").read_text())
    (swept,) = [
        r
        for r in episodes
        if f"{r['experiment']}/{r['controller']}/{r['operator_index']}" == REPLAY
    ]
    final = np.array(swept["final_robot_position_m"])
    np.testing.assert_allclose(entry["final_robot_position_m"], final, rtol=0.0, atol=1e-12)
    goal = GOALS[swept["intended_goal"]]
    assert np.linalg.norm(final - goal) == pytest.approx(swept["final_goal_error_m"], rel=1e-12)


@needs_chromium
def test_replay_renders_and_the_robot_moves(quick_evaluation, tmp_path):
    """One Chromium run, no network, no server (the evaluation has exited): an empty Meshcat
    scene and the replay at 0 s and 2.5 s (MAPLES overlay hidden: only the robot can move)."""
    from pydrake.geometry import Meshcat

    empty = tmp_path / "empty.html"
    empty.write_text(Meshcat().StaticHtml())
    html = quick_evaluation / "replays" / "tracking_mpc_0.html"
    blank, start, later = screenshot_panels(
        [(empty, 0.0, ()), (html, 0.0, ["/maples"]), (html, 2.5, ["/maples"])], tmp_path
    )
    assert start.std() > 0.05  # not one flat colour
    assert changed_fraction(start, blank) > 0.10  # robot, table, blocks, box cover the view
    assert changed_fraction(start, later) > 0.003


def test_replay_selectors_name_episodes_like_the_evaluation():
    from maples_drake.evaluation.replays import episode_name, replay_path, select

    planned = experiments.plan(("mpc", "teleop"), sizes=experiments.QUICK)

    def names(*selectors: str) -> list[str]:
        chosen = select(selectors, planned, controllers=("mpc", "teleop"), quick=True)
        return [episode_name(spec) for spec in chosen]

    assert names("noise/mpc/3") == ["noise/mpc/3"]
    assert names("noise:teleop:1") == ["noise/teleop/1"]
    assert names("noise/mpc") == ["noise/mpc/0"]
    assert names("noise") == ["noise/mpc/0", "noise/teleop/0"]
    assert names("noise/mpc/0", "noise") == ["noise/mpc/0", "noise/teleop/0"]  # each once
    assert names("*/teleop") == [f"{e}/teleop/0" for e in experiments.EXPERIMENTS[:-1]]
    assert names("rotated/mpc/*") == ["rotated/mpc/0", "rotated/mpc/1", "rotated/mpc/2"]
    # only the experiments with an operator 5
    assert names("*/mpc/5") == ["surrogates/mpc/5", "pick_and_place/mpc/5"]
    (spec,) = select(["novel/teleop/1"], planned, controllers=("mpc", "teleop"))
    assert (spec.experiment, spec.controller, spec.operator_index) == ("novel", "teleop", 1)
    assert replay_path(spec) == "replays/novel_teleop_1.html"
    with pytest.raises(InputError, match="controller 'policy' is not evaluated: no file"):
        select(
            ["tracking/policy"], planned, controllers=("mpc",), unavailable={"policy": "no file"}
        )


@pytest.mark.parametrize(
    ("selector", "message"),
    [
        ("nois/mpc/0", "unknown experiment 'nois' (choose from tracking, noise, novel,"),
        ("noise/lqr/0", "unknown controller 'lqr' (choose from "),
        ("noise/mpc/99", "operator index 99 out of range: noise has operators 0–3 with --quick"),
        ("noise/mpc/0/1", "expected EXPERIMENT/CONTROLLER/INDEX"),
    ],
)
def test_bad_replay_selector_is_refused_before_anything_runs(selector, message, tmp_path, capsys):
    from maples_drake.apps.cli import main

    out = tmp_path / "evaluation"
    argv = ["evaluate", "--quick", "--out", str(out), "--replay", REPLAY, "--replay", selector]
    assert main(argv) == 2
    captured = capsys.readouterr()
    (line,) = captured.err.strip().splitlines()  # one line: no progress bar, so no episode ran
    assert line.startswith(f"maples-drake: error: arguments: --replay {selector!r}: ")
    assert message in line
    assert captured.out == ""
    assert not out.exists()


def test_the_yaw_experiments_grasp_table_is_metrics_json(quick_evaluation):
    # Yaw mode (issue 14): the rotated-blocks section's grasp table, in degrees and seconds.
    numbers = json.loads((quick_evaluation / "metrics.json").read_text())
    entry = numbers["experiments"]["yaw"]
    tables = _tables((quick_evaluation / "report.md").read_text())[entry["title"]]
    grasp = next(t for t in tables if t[0][0] == "grasp")
    names = {controller_registry.label(c): c for c in numbers["evaluation"]["controllers"]}
    keys = {label: key for label, key, _ in markdown.GRASP_ROWS}
    scales = {"[%]": 100.0, "[°]": 1.0, "[s]": 1.0}
    controllers = [names[h] for h in grasp[0][1:]]
    assert controllers == list(entry["controllers"])  # those that build in yaw mode
    assert set(controllers) == {
        c for c in numbers["evaluation"]["controllers"] if controller_registry.runs_in_yaw_mode(c)
    }
    for row in grasp[1:]:
        scale = scales[re.search(r"\[[^\]]+\]$", row[0]).group(0)]
        for controller, cell in zip(controllers, row[1:], strict=True):
            stored = entry["controllers"][controller][keys[row[0]]]
            value = _cell_numbers(cell)[0]
            mean = stored["mean"] if isinstance(stored, dict) else stored
            if mean is None:
                assert value is None
            else:
                assert value == pytest.approx(mean * scale, rel=5.01e-3, abs=1e-12), row[0]
    assert entry["controllers"]["mpc"]["grasp_success"]["mean"] == 1.0  # the 4-D MPC grasps


# ---------------------------------------------------------------------------------------------
# The yaw experiment (issue 14 item 6)
# ---------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def planned():
    scenario = experiments.default_yaw_scenario()
    return scenario, experiments.yaw(scenario, ("mpc",), 12, seed=0)


def test_the_rotated_blocks_are_turned_four_fold_blocks() -> None:
    scenario = experiments.default_yaw_scenario()
    assert scenario.yaw.enabled and scenario.name == "pick_rotated_blocks"
    yaws = np.degrees(arguments.goal_yaws(scenario))
    assert np.all(arguments.goal_symmetries(scenario) == 4)
    assert np.all(np.abs(np.remainder(yaws, 90.0)) > 1.0)  # none at a multiple of 90°


def test_yaw_operators_stop_10_to_30_degrees_off_or_give_no_yaw_input(planned) -> None:
    scenario, specs = planned
    kinds = set()
    for spec in specs:
        kinds.add(spec.group)
        if spec.group == "no yaw input":
            assert not spec.operator.has_yaw
            continue
        j = spec.target_goal
        grasp = float(
            nearest_grasp_yaw(
                0.0, arguments.goal_yaws(scenario)[j], arguments.goal_symmetries(scenario)[j]
            )
        )
        final = float(spec.operator.yaw[-1])
        off = math.degrees(final - grasp)
        low, high = experiments.YAW_OFFSET_DEG
        assert low - 1e-9 <= abs(off) <= high + 1e-9
        past = math.copysign(1.0, off) == math.copysign(1.0, grasp)
        assert past == (spec.group == "over")
        assert spec.operator.yaw[0] == 0.0  # starts at the robot's home yaw
        off_grasp = abs(grasp_yaw_error(final, arguments.goal_yaws(scenario)[j], 4.0))
        assert math.degrees(off_grasp) == pytest.approx(abs(off))  # still nearest that grasp yaw
    assert kinds == set(experiments.YAW_INPUTS)


def test_a_yaw_episode_reports_grasp_success_and_yaw_errors(planned) -> None:
    _, specs = planned
    result = experiments.run_episode(specs[1])  # an "over" operator, the 4-D MPC
    m = result.metrics
    assert m["grasp_success"] and m["final_yaw_error_deg"] < 5.0
    assert m["time_to_grasp_s"] is not None and m["intended_goal"] == specs[1].target_goal
    assert all(result.safety[k] for k in ("constraint_ok", "command_speed_ok", "tool_speed_ok"))
