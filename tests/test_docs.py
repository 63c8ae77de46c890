"""The documentation holds together: every relative link in the README and ``docs/`` points at a
file that exists, every page under ``docs/`` is in the README's map, and the README stays short."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
PAGES = sorted((REPO / "docs").glob("*.md"))
#: The README is the front page: a person reads it in five minutes.
README_MAX_LINES = 250

# [text](target) and ![alt](target), the target up to a space, a closing parenthesis or a title.
LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FENCE = re.compile(r"^(```|~~~).*?^\1", re.MULTILINE | re.DOTALL)


def relative_links(path: Path) -> list[str]:
    """The link targets of a markdown file that are files of this repository (no URL, no
    in-page anchor), without their ``#anchor``; code blocks are not read."""
    text = FENCE.sub("", path.read_text(encoding="utf-8"))
    targets = []
    for target in LINK.findall(text):
        if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.IGNORECASE) or target.startswith("#"):
            continue
        targets.append(target.split("#", 1)[0])
    return targets


def test_there_are_pages_and_the_link_pattern_finds_links():
    assert PAGES
    assert relative_links(README)


@pytest.mark.parametrize("path", [README, *PAGES], ids=lambda p: str(p.relative_to(REPO)))
def test_every_relative_link_points_at_an_existing_file(path):
    missing = [t for t in relative_links(path) if not (path.parent / t).exists()]
    assert not missing, f"{path.relative_to(REPO)}: no such file for {missing}"


def test_every_docs_page_is_linked_from_the_readme():
    linked = {(README.parent / t).resolve() for t in relative_links(README)}
    unlinked = [str(p.relative_to(REPO)) for p in PAGES if p.resolve() not in linked]
    assert not unlinked, f"pages missing from the README's map: {unlinked}"


def test_the_readme_is_short():
    lines = README.read_text(encoding="utf-8").count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES})"


def test_the_readme_gives_the_test_command_ci_runs():
    command = "bash .ci/setup && .venv/bin/python -m pytest -q -n 2"
    assert command in README.read_text(encoding="utf-8")
    assert command in (REPO / ".ci" / "run").read_text(encoding="utf-8")


# A docstring or comment points at a page and a section: docs/solver.md, 'The problem'.
SECTION_REFERENCE = re.compile(r"docs/([a-z_]+\.md)(?:, '([^']+)')?")


def headings(page: Path) -> list[str]:
    """The page's headings, without their ``#`` and backquotes."""
    text = FENCE.sub("", page.read_text(encoding="utf-8"))
    return [
        line.lstrip("#").strip().replace("`", "")
        for line in text.splitlines()
        if line.startswith("#")
    ]


def test_every_section_the_code_points_at_exists():
    wrong = []
    for path in [*(REPO / "maples_drake").rglob("*.py"), *(REPO / "tests").rglob("*.py")]:
        if path == Path(__file__).resolve():
            continue
        for page, section in SECTION_REFERENCE.findall(path.read_text(encoding="utf-8")):
            target = REPO / "docs" / page
            if not target.exists():
                wrong.append(f"{path.relative_to(REPO)}: no page docs/{page}")
            elif section and not any(h.startswith(section) for h in headings(target)):
                wrong.append(f"{path.relative_to(REPO)}: no section '{section}' in docs/{page}")
    assert not wrong, wrong
