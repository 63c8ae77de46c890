"""Which package modules ``build_diagram`` visits, in order, for the shipped pick scenario.

    .venv/bin/python examples/scenario_walk.py [REPO]

Prints two walks: every call into the package, and only the calls handed the scenario (or one of
its sections) as an argument — the road a scenario's numbers travel into the blocks. For each,
the modules visited and how often the walk returns to a module it had left. ``REPO`` (default:
this checkout) may be an older checkout, whose flat layout it also reads, to compare.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path


def walk(call, follow=None) -> list[str]:
    """The package modules entered while ``call()`` runs (consecutive repeats folded); with
    ``follow``, only frames whose arguments include it or one of its dataclass sections."""
    ids: set[int] = set()
    if follow is not None:
        ids = {id(follow)} | {
            id(getattr(follow, f.name))
            for f in dataclasses.fields(follow)
            if dataclasses.is_dataclass(getattr(follow, f.name))
        }
    seen: list[str] = []

    def profile(frame, event, arg) -> None:
        if event != "call":
            return
        module = frame.f_globals.get("__name__", "")
        if not module.startswith("maples_drake"):
            return
        if ids and not any(id(v) in ids for v in frame.f_locals.values()):
            return
        if not seen or seen[-1] != module:
            seen.append(module)

    sys.setprofile(profile)
    try:
        call()
    finally:
        sys.setprofile(None)
    return seen


def main(repo: Path) -> None:
    sys.path.insert(0, str(repo))
    try:
        from maples_drake.assembly.diagram import build_diagram
        from maples_drake.assembly.scenario import load_scenario
    except ImportError:  # the flat layout before the layer packages
        from maples_drake.diagram import build_diagram
        from maples_drake.scenario import load_scenario
    scenario = load_scenario(repo / "diagrams" / "pick_four_blocks.yaml")
    for label, follow in (("every call", None), ("calls handed the scenario", scenario)):
        modules = walk(lambda: build_diagram(scenario), follow)
        distinct = list(dict.fromkeys(modules))
        returns = len(modules) - len(distinct)
        print(f"build_diagram, {label}: {len(distinct)} modules, {returns} returns")
        print("   " + " > ".join(m.removeprefix("maples_drake.") for m in distinct))


if __name__ == "__main__":
    main(Path(sys.argv[1]).resolve() if len(sys.argv) > 1 else Path(__file__).resolve().parents[1])
