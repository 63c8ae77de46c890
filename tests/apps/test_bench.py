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
