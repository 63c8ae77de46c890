"""``maples-drake teleop`` with a gripper, driven from its live Meshcat page in headless Chromium.

The page is the one the teleop session serves, opened by a real browser over the DevTools
protocol (:class:`tests.support.DevTools`). A scripted person types real key presses: W, D and Q
to bring the cursor down onto block 2, the space bar once the page shows the gripper there, E to
lift. Everything the script waits for is read from the page's own scene (where the browser draws
the gripper, its finger and the block), and the session runs at real-time pace until the script
is done, as ``run_teleop`` runs for a person. The answers:

- the gripper closed on the block: its measured width is the block's 50 mm (not 85 mm open, not
  0 mm closed on air), and the grip command is 1;
- the page shows the block lifted with the gripper (the block's drawn pose), and the block did
  rise in the simulation too;
- the page names the space bar among its controls.

A screenshot of the page after the lift is kept in the test's temporary folder.
"""

import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat

from maples_drake.apps.teleop import run_teleop
from maples_drake.systems.meshcat_operator import GRIP_KEY
from tests.support import REPO, DevTools, needs_chromium, position_in_scene

pytestmark = needs_chromium

SCENARIO = REPO / "diagrams" / "pick_gripper.yaml"
BLOCK = "/drake/illustration/block_2/block"  # (0.55, -0.08), centre 0.025 m up
BASE = "/drake/illustration/robotiq_2f85/gripper_base"  # the TCP is 0.145 m below it
FINGER = "/drake/illustration/robotiq_2f85/left_finger"
#: From the TCP's home (0.45, 0, 0.30): 10 cm forward, 8 cm right, 28 cm down (the table plane
#: stops the TCP 0.019 m up, the fingertips' reach), 1 cm a press.
MOVES = ("KeyW",) * 10 + ("KeyD",) * 8 + ("KeyQ",) * 28
ABOVE_BLOCK = np.array([0.55, -0.08, 0.02 + 0.145])  # the gripper base over a grasp, m
WALL_LIMIT_S = 150.0


class Person:
    """The scripted person: one step each time the teleop loop asks whether to stop."""

    def __init__(self, browser: DevTools, out: Path):
        self.browser, self.out = browser, out
        self.step, self.last, self.still = "connect", None, 0
        self.log: list[str] = []
        self.deadline = time.monotonic() + WALL_LIMIT_S

    def position(self, path: str) -> np.ndarray | None:
        """Where the page draws ``path`` (its Drake pose's translation), m."""
        names = repr(path.split("/")[1:])
        value = self.browser.evaluate(
            f"(function () {{ const p = viewer.scene_tree.find({names}).object.position;"
            " return [p.x, p.y, p.z]; })()"
        )
        return None if value is None else np.array(value)

    def settled(self, path: str) -> bool:
        """True once ``path`` has stayed within 0.1 mm over five polls."""
        p = self.position(path)
        self.still = (
            self.still + 1 if self.last is not None and np.linalg.norm(p - self.last) < 1e-4 else 0
        )
        self.last = p
        return self.still >= 5

    def __call__(self) -> bool:
        """Advances the script; True ends the session (done, or out of time)."""
        if time.monotonic() > self.deadline:
            self.log.append(f"out of time in step {self.step}; block at {self.position(BLOCK)}")
            self.browser.screenshot(self.out / "teleop_out_of_time.png")
            return True
        page = self.browser
        if self.step == "connect":
            ready = page.evaluate(
                "typeof viewer !== 'undefined' && viewer.connection.readyState === 1"
                " && 'Space' in viewer.keydown_callbacks"
            )
            if ready:
                page.evaluate("viewer.gui.open()")  # "Open Controls", as a person would
                self.labels = page.evaluate("document.body.innerText")
                page.evaluate("viewer.gui.close()")  # and closed again, to see the scene
                for code in MOVES:
                    page.press(code)
                self.step = "descend"
        elif self.step == "descend":
            if np.linalg.norm(self.position(BASE) - ABOVE_BLOCK) < 0.01 and self.settled(BASE):
                self.log.append(f"Space with the gripper base at {self.position(BASE)}")
                page.press("Space")
                self.step, self.last, self.still = "close", None, 0
        elif self.step == "close":
            if self.settled(FINGER):
                self.log.append(f"closed: finger at {self.position(FINGER)}")
                for _ in range(6):
                    page.press("KeyE")
                self.step = "lift"
        elif self.step == "lift":
            if self.position(BLOCK)[2] > 0.07:
                self.step, self.last, self.still = "carry", None, 0
        elif self.step == "carry":
            if self.settled(BLOCK):
                self.shown, self.base = self.position(BLOCK), self.position(BASE)
                page.evaluate("window.scrollTo(0, 0)")  # Space scrolled the open controls
                self.picture = page.screenshot(self.out / "teleop_pick.png")
                self.step = "done"
                return True
        return False


def test_a_person_picks_a_block_with_the_keyboard_on_the_live_page(tmp_path):
    meshcat = Meshcat()
    meshcat.SetCameraPose([0.95, -0.55, 0.40], [0.50, -0.05, 0.08])
    browser = DevTools(meshcat.web_url(), tmp_path / "profile", width=640, height=480)
    try:
        person = Person(browser, tmp_path)
        # Direct teleoperation (no assistance) keeps the test cheap on a shared machine; the keys,
        # the page and the gripper are the same with every controller.
        result = run_teleop(
            SCENARIO, controller="teleop", meshcat=meshcat, quiet=True, until=person
        )
    finally:
        browser.close()
    assert person.step == "done", person.log
    assert GRIP_KEY[0] in person.labels  # the page's controls name the space bar
    assert result.grip_command == 1.0
    assert result.gripper_width_m == pytest.approx(0.050, abs=2e-3)  # on the 50 mm block
    # The page shows the block lifted and carried between the fingers (the TCP 0.145 m below
    # the gripper base, the block's centre within a pad's half height of it).
    tcp = person.base - [0.0, 0.0, 0.145]
    assert tcp[2] == pytest.approx(0.02 + 0.06, abs=3e-3)  # lifted 6 cm from the table stop
    np.testing.assert_allclose(person.shown, tcp, atol=0.019)
    assert position_in_scene(meshcat, BLOCK)[2] > 0.07  # and in the simulation
    assert person.picture.std() > 0.05  # a rendered scene, not a blank page
