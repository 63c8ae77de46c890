"""``maples-drake bench --markdown PATH``: the printed tables as a markdown file."""

from __future__ import annotations

import pytest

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
