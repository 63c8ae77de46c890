"""``maples-drake simulate --html FILE`` writes a replay that a browser opens with no server.

The replay of an MPC episode is opened from disk in headless Chromium, with every host name
unresolvable (so nothing can come from the network) and after the simulating process has exited
(so no Meshcat server is running). A script injected into a copy of the page pauses Meshcat's
animation and seeks it to a chosen time before the screenshot:

- the scene is not blank: the screenshot's pixels vary, and differ widely from a screenshot of an
  empty Meshcat scene (background and grid only);
- the robot moves: with the MAPLES overlay hidden, screenshots at 0 s and at 2.5 s differ;
- the overlay (goals, cursor, trail) is in the replay: hiding it changes the picture.
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import (
    PICK,
    changed_fraction,
    external_references,
    needs_chromium,
    screenshot_panels,
)

pytestmark = needs_chromium


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay")
    html = out / "pick.html"
    env = dict(os.environ, PYTHONPATH=str(PICK.parents[1]))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "maples_drake.apps.cli",
            "simulate",
            str(PICK),
            "--controller",
            "mpc",
        ]
        + ["--out", str(out / "run"), "--html", str(html)],
        check=True,
        capture_output=True,
        env=env,
        timeout=300,
    )
    return html


@pytest.fixture(scope="module")
def empty_scene(tmp_path_factory) -> Path:
    from pydrake.geometry import Meshcat

    html = tmp_path_factory.mktemp("empty") / "empty.html"
    html.write_text(Meshcat().StaticHtml())
    return html


def test_replay_is_self_contained(replay):
    assert external_references(replay.read_text()) == []


def test_replay_renders_the_scene_and_the_robot_moves(replay, empty_scene, tmp_path):
    # The four pictures side by side, rendered by one Chromium run (800 × 600 each).
    empty, start, still, later = screenshot_panels(
        [
            (empty_scene, 0.0, ()),
            (replay, 0.0, ()),
            (replay, 0.0, ["/maples"]),
            (replay, 2.5, ["/maples"]),
        ],
        tmp_path,
        width=800,
        height=600,
    )
    assert start.std() > 0.05  # not one flat colour
    assert changed_fraction(start, empty) > 0.10  # robot, table, blocks, box cover the view
    # The robot moves: the overlay hidden, so only the animated robot can change the picture.
    assert changed_fraction(still, later) > 0.003
    # The overlay is part of the replay.
    assert changed_fraction(start, still) > 0.0005
