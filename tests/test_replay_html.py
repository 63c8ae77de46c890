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
import re
import shutil
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from support import PICK

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless Chromium is not installed (Debian: apt-get install chromium; .ci/setup "
    "installs it when run as root)",
)
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",  # WebGL in software
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND",  # no network at all
    "--window-size=800,600",
    "--virtual-time-budget=5000",
]
SEEK_SCRIPT = """
<script>
(function () {
  function seek() {
    if (typeof viewer === "undefined" || viewer.animator.actions.length === 0) {
      setTimeout(seek, 50);
      return;
    }
    viewer.animator.pause();
    viewer.animator.seek(%(time)s);
    for (const path of %(hide)s) {
      viewer.handle_command({type: "set_property", path: path, property: "visible", value: false});
    }
    viewer.set_dirty();
    document.title = "seeked";
  }
  window.addEventListener("load", function () { setTimeout(seek, 100); });
})();
</script>
"""


def screenshot(html: Path, workdir: Path, *, time_s: float = 0.0, hide=()) -> np.ndarray:
    """(H, W, 3) RGB in [0, 1] of ``html`` seeked to ``time_s`` with the paths ``hide`` hidden."""
    page = html.read_text()
    script = SEEK_SCRIPT % {"time": float(time_s), "hide": list(hide)}
    end = page.rfind("</body>")
    name = f"{html.stem}_{time_s:g}_{len(hide)}"
    copy = workdir / f"{name}.html"
    copy.write_text(page[:end] + script.replace("'", '"') + page[end:])
    png = workdir / f"{name}.png"
    profile = workdir / f"profile_{name}"
    subprocess.run(
        [CHROMIUM, *FLAGS, f"--user-data-dir={profile}", f"--screenshot={png}", copy.as_uri()],
        check=True,
        capture_output=True,
        timeout=120,
    )
    return matplotlib.image.imread(png)[..., :3]


def changed_fraction(a: np.ndarray, b: np.ndarray, threshold: float = 0.1) -> float:
    """Fraction of pixels whose colour differs by more than ``threshold`` in some channel."""
    return float(np.mean(np.max(np.abs(a - b), axis=-1) > threshold))


@pytest.fixture(scope="module")
def replay(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("replay")
    html = out / "pick.html"
    env = dict(os.environ, PYTHONPATH=str(PICK.parents[1]))
    subprocess.run(
        [sys.executable, "-m", "maples_drake.cli", "simulate", str(PICK), "--controller", "mpc"]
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
    page = replay.read_text()
    assert not re.search(r"<script[^>]*\ssrc=", page, re.IGNORECASE)
    assert not re.search(r"<link[^>]*\shref=", page, re.IGNORECASE)


def test_replay_renders_the_scene_and_the_robot_moves(replay, empty_scene, tmp_path):
    empty = screenshot(empty_scene, tmp_path)
    start = screenshot(replay, tmp_path, time_s=0.0)
    assert start.std() > 0.05  # not one flat colour
    assert changed_fraction(start, empty) > 0.10  # robot, table, blocks, box cover the view
    # The robot moves: the overlay hidden, so only the animated robot can change the picture.
    still = screenshot(replay, tmp_path, time_s=0.0, hide=["/maples"])
    later = screenshot(replay, tmp_path, time_s=2.5, hide=["/maples"])
    assert changed_fraction(still, later) > 0.003
    # The overlay is part of the replay.
    assert changed_fraction(start, still) > 0.0005
