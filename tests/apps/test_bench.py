"""``maples-drake bench --markdown PATH``: the printed tables as a markdown file."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maples_drake.apps import bench
from maples_drake.apps.cli import main


@pytest.fixture
def cheap_sections(monkeypatch):
    """Two sections that time nothing, in place of the registered ones."""
    sections = {
        name: bench.BenchSection(
            name=name,
            run=lambda repeats, name=name: {name: {"value": 1.5 * repeats}},
            render=lambda part, name=name: f"{name} table\nvalue {part[name]['value']:.1f}",
        )
        for name in ("first", "second")
    }
    monkeypatch.setattr(bench, "SECTIONS", sections)
    return sections


def test_markdown_has_a_heading_and_the_printed_table_per_section(cheap_sections, tmp_path, capsys):
    path = tmp_path / "bench.md"
    assert main(["bench", "--repeats", "2", "--markdown", str(path)]) == 0
    printed = capsys.readouterr().out
    text = path.read_text()
    assert text.startswith("# maples-drake bench\n")
    assert f"`maples-drake bench --repeats 2 --markdown {path}`" in text
    for name in cheap_sections:
        assert f"\n## {name}\n\n```text\n{name} table\nvalue 3.0\n```\n" in text
        assert f"{name} table\nvalue 3.0" in printed  # the same table as printed


def test_markdown_only_writes_the_chosen_sections(cheap_sections, tmp_path):
    path = tmp_path / "bench.md"
    assert main(["bench", "--only", "second", "--repeats", "1", "--markdown", str(path)]) == 0
    text = path.read_text()
    assert "## second" in text and "## first" not in text
    assert "--only second" in text


@pytest.mark.parametrize("where", ["missing/bench.md", "."])
def test_bad_markdown_path_is_exit_2_before_anything_runs(where, tmp_path, capsys, monkeypatch):
    ran = []
    monkeypatch.setattr(
        bench,
        "SECTIONS",
        {"s": bench.BenchSection(name="s", run=lambda r: ran.append(r) or {}, render=str)},
    )
    assert main(["bench", "--markdown", str(tmp_path / where)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--markdown" in err
    assert not ran
    assert not (tmp_path / "missing").exists()


def test_the_pick_and_place_section_times_the_gripper_scenario_at_50_hz(monkeypatch):
    seen = {}

    def fake_factors(scenario, controllers, runs, first_step_scenario):
        seen.update(scenario=scenario, runs=runs, first=first_step_scenario)
        steps = {"mpc": {"p50": 0.2, "p99": 3.0}}
        return {"mpc": 6.5}, steps, [], 8.4, {"mpc": 9.0}

    monkeypatch.setattr(bench, "_realtime_factors", fake_factors)
    part = bench.SECTIONS["realtime_pick_and_place"].run(1, ["mpc"])
    scenario = seen["scenario"]
    assert scenario.gripper is not None and scenario.robot.free_blocks
    assert scenario.control_period == 0.02 and scenario.robot.plant_time_step == 0.02
    assert seen["runs"] == bench.REALTIME_PICK_RUNS
    assert getattr(bench, seen["first"])().name == scenario.name  # the fresh-process step too
    text = bench.SECTIONS["realtime_pick_and_place"].render(part)
    assert "pick_and_place.yaml" in text and "target 5x" in text and "6.5x" in text


@settings(max_examples=60, deadline=None)
@given(
    inner=st.lists(st.integers(1, 30), min_size=5, max_size=400),
    spike_at=st.integers(0, 399),
    spike=st.integers(31, 500),
)
def test_solver_attribution_pairs_each_update_with_the_log_row_after_it(inner, spike_at, spike):
    """One update takes far more inner iterations and CPU time than every other: whatever its
    position, the attribution's slowest steps are that update alone (fewer than 1000 updates, so
    only the largest time reaches the p99.9), with its own count, read from the row after it."""
    spike_at %= len(inner)
    inner[spike_at] = spike
    counts = np.array(inner, dtype=float)
    cpu = 0.01 * counts + 1e-6 * np.arange(len(counts))  # slower with more iterations
    status = np.zeros((len(counts) + 1, 7))  # row 0: before any update
    status[1:, 2] = counts
    found = bench.solver_attribution(status, cpu)
    assert found["solved_steps"] == len(counts)
    assert found["inner_iterations_median_of_slowest"] == spike
    assert found["inner_iterations_max"] == spike
    assert found["cpu_p99.9_at_median_iterations_or_fewer"] <= 0.01 * np.median(counts) + 1e-3


def test_the_mpc_logs_one_solver_row_per_timed_update_after_an_initial_row():
    """The layout :func:`bench.solver_attribution` reads: the step timer's update k is the
    solver log's row k + 1; row 0, from before the first update, has no iterations."""
    from pydrake.systems.analysis import Simulator

    from maples_drake.assembly.diagram import build_diagram

    scenario = bench.step_time_scenario()
    maples = build_diagram(scenario, controller="mpc")
    simulator = Simulator(maples.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(20 * scenario.control_period)
    status = maples.logs.data(simulator.get_context())["solver_status"]
    updates = len(maples.controller.step_timer.step_cpu_ms)
    assert updates >= 20 and len(status) == updates + 1
    assert status[0, 2] == 0 and np.all(status[1:, 2] > 0)


@settings(max_examples=80, deadline=None)
@given(
    p50=st.floats(0.01, 1.0),
    tail=st.floats(1.0, 8.0),
    peak=st.floats(1.0, 30.0),
    slow=st.integers(1, 200),
)
def test_the_tail_gap_is_stated_exactly_when_a_target_is_missed(p50, tail, peak, slow):
    run = {
        "cpu": {"p50": p50, "p99.9": tail * p50, "max": max(peak, tail) * p50},
        "solver": {
            "solved_steps": 100,
            "inner_iterations_median": 2.0,
            "inner_iterations_median_of_slowest": float(slow),
            "inner_iterations_max": slow,
            "cpu_p99.9_at_median_iterations_or_fewer": 2.0 * p50,
        },
    }
    gap = bench.tail_gap(run)
    cpu = run["cpu"]
    p999_missed = cpu["p99.9"] / p50 > bench.STEP_TIME_TAIL_TARGETS["p99.9"]
    max_missed = cpu["max"] / p50 > bench.STEP_TIME_TAIL_TARGETS["max"]
    assert (gap is None) == (not p999_missed and not max_missed)
    if gap is not None:
        assert ("p99.9 / p50" in gap) == p999_missed and ("max / p50" in gap) == max_missed
        assert f"median {slow} inner iterations against 2 " in gap and "2.0× p50" in gap


def test_the_cold_retry_counter_counts_and_hides_only_the_retry_lines(caplog):
    """While installed it counts the MPC's debug line of a cold retry and drops it; a warning
    still reaches the handlers, a debug line that is not a retry does not (the logger stays at
    its level); on exit the logger's level is as before and retries go uncounted."""
    import logging

    from maples_drake.systems.controllers.mpc import COLD_RETRY_MESSAGE

    logger = logging.getLogger("maples_drake.controllers")
    before = logger.level
    with caplog.at_level(logging.WARNING, logger="maples_drake.controllers"):
        with bench.ColdRetryCounter() as counter:
            for status in ("max_iterations", "not_feasible", "line_search_failed"):
                logger.debug(COLD_RETRY_MESSAGE, status)
            logger.debug("something else")
            logger.warning("t = 1.00 s: AL-iLQR not_feasible; holding")
        logger.debug(COLD_RETRY_MESSAGE, "max_iterations")
        assert counter.count == 3
        assert [r.getMessage() for r in caplog.records] == [
            "t = 1.00 s: AL-iLQR not_feasible; holding"
        ]
        assert logger.level == logging.WARNING  # caplog's, restored by the counter
    assert logger.level == before
