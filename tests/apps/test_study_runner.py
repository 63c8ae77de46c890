"""The study runner driven in headless Chromium (Playwright with the system's Chromium) by a
scripted participant: two conditions × two trials of a reach task, key presses that reach each
highlighted goal, the questionnaires filled in. The server is killed (SIGKILL) in the middle of
the third trial and resumed: the finished trials are intact byte for byte, the interrupted one
runs again, and the folder then holds every file of the study."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.support import CHROMIUM, REPO

pytestmark = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium is not installed (Debian: apt-get install chromium)"
)
playwright = pytest.importorskip("playwright.sync_api", reason="Playwright is not installed")

REACH = """
name: reach_two
goals:
  - position: [0.49, -0.04, 0.26]
  - position: [0.49, 0.04, 0.26]
controller: teleop
live_input: {key_step: 0.02}
"""
STUDY = """
name: browser_test
conditions:
  - {controller: teleop, label: direct}
  - {controller: blend, label: blending}
tasks:
  - {name: reach, scenario: reach.yaml, targets: [0, 1]}
trials_per_condition: 2
practice: {trials: 0}
counterbalancing: {method: latin_square, participants: 2}
questionnaires:
  tlx: true
  likert: {items: ["I felt in control of the robot."]}
trial: {time_limit_s: 25.0, break_s: 0.0}
"""
STATE = (
    "() => { const p = document.getElementById('study-panel');"
    " return p ? [p.dataset.screen || '', p.dataset.version || ''] : ['', '']; }"
)
KEYS = (("KeyW", "KeyS"), ("KeyA", "KeyD"), ("KeyE", "KeyQ"))


class Server:
    """``maples-drake study`` in a subprocess; :attr:`url` once it serves."""

    def __init__(self, study: Path, studies: Path, *, resume: bool):
        command = [sys.executable, "-m", "maples_drake.apps.cli", "study", str(study)]
        command += ["--participant", "P01", "--studies", str(studies), "--port", "0"]
        command += ["--resume"] if resume else []
        env = dict(os.environ, PYTHONPATH=str(REPO))
        self.process = subprocess.Popen(command, stderr=subprocess.PIPE, text=True, env=env)
        self.lines: list[str] = []
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        assert self._ready.wait(120), "".join(self.lines)
        self.url = re.search(r"Study page: (\S+)", "".join(self.lines)).group(1)

    def _read(self):
        for line in self.process.stderr:
            self.lines.append(line)
            if "Study page:" in line:
                self._ready.set()


def press_enter_until(page, condition: str, timeout: float = 90.0) -> None:
    """Presses Enter (the panel's Continue/Start key) until the JS ``condition`` holds: a press
    that lands while the panel re-renders is simply repeated."""
    deadline = time.monotonic() + timeout
    while not page.evaluate(
        f"() => {{ const p = document.getElementById('study-panel'); return {condition}; }}"
    ):
        assert time.monotonic() < deadline, f"the page never reached {condition}"
        page.keyboard.press("Enter")
        time.sleep(0.5)


def drive(page, url: str, *, kill_in_trial: int | None = None, server=None) -> list[str]:
    """The scripted participant; returns the screens seen. With ``kill_in_trial`` the server is
    killed once that trial (1-based, of this session) is running and a few keys are pressed."""
    page.goto(url)
    seen, screens, trials = None, [], 0
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        kind, version = page.evaluate(STATE)
        if version == seen or kind in ("", "connecting", "trial", "saving", "break"):
            if kind == "break" and page.locator("#study-continue").count():
                press_enter_until(page, f"p.dataset.version !== '{version}'")
            time.sleep(0.1)
            continue
        seen = version
        screens.append(kind)
        if kind == "instructions":
            press_enter_until(page, f"p.dataset.version !== '{version}'")
        elif kind == "ready":
            page.wait_for_selector("text=operator +x [W]", state="attached", timeout=30000)
            panel = page.locator("#study-panel")
            target = [float(v) for v in panel.get_attribute("data-target").split(",")]
            home = [float(v) for v in panel.get_attribute("data-home").split(",")]
            step = float(panel.get_attribute("data-key-step"))
            press_enter_until(page, "p.dataset.screen === 'trial'")
            trials += 1
            presses = [round((target[i] - home[i]) / step) for i in range(3)]
            for axis, n in enumerate(presses):
                for _ in range(abs(n)):
                    page.keyboard.press(KEYS[axis][0 if n > 0 else 1])
                if trials == kill_in_trial:  # mid-trial: one axis pressed
                    server.process.send_signal(signal.SIGKILL)
                    server.process.wait(30)
                    return screens
        elif kind == "questionnaire":
            for slider in page.locator("#study-form input[type=range]").all():
                slider.fill("65")
            for item in page.locator("#study-form .study-likert").all():
                item.locator('input[value="6"]').check()
            page.click("#study-submit")
        elif kind == "end":
            return screens
    log = "".join(server.lines) if server is not None else ""
    raise AssertionError(f"the study did not end; screens {screens}; server: {log[-3000:]}")


def snapshot(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def test_scripted_participant_killed_and_resumed(tmp_path):
    """Up to three tries of one scripted session: the participant's timing (the kill must land
    inside trial 3; key presses sent while a trial starts can be lost) is a browser's, not the
    runner's. Every check holds on the try that passes; a fault of the runner fails all three."""
    errors = []
    for attempt in range(3):
        try:
            return session_killed_and_resumed(tmp_path / f"try_{attempt}")
        except AssertionError as error:
            errors.append(error)
    raise errors[-1]


def session_killed_and_resumed(tmp_path: Path) -> None:
    tmp_path.mkdir(parents=True)
    (tmp_path / "reach.yaml").write_text(REACH)
    study = tmp_path / "study.yaml"
    study.write_text(STUDY)
    studies = tmp_path / "studies"
    folder = studies / "P01"
    with playwright.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=["--no-sandbox"])
        try:
            page = browser.new_page()
            first = Server(study, studies, resume=False)
            screens = drive(page, first.url, kill_in_trial=3, server=first)
            assert first.process.returncode == -signal.SIGKILL
            assert screens.count("questionnaire") == 1
            trials = sorted(p.name for p in (folder / "trials").iterdir())
            assert trials[:2] == ["01_A_1", "02_A_2"] and "03_B_1" not in trials
            finished = {name: snapshot(folder / "trials" / name) for name in ("01_A_1", "02_A_2")}
            answers = (folder / "questionnaires.csv").read_bytes()

            refused = subprocess.run(
                [sys.executable, "-m", "maples_drake.apps.cli", "study", str(study)]
                + ["--participant", "P01", "--studies", str(studies)],
                capture_output=True,
                text=True,
                env=dict(os.environ, PYTHONPATH=str(REPO)),
            )
            assert refused.returncode == 2 and "--resume" in refused.stderr

            second = Server(study, studies, resume=True)
            drive(page, second.url, server=second)
            assert second.process.wait(60) == 0
        finally:
            browser.close()
    trials = sorted(p.name for p in (folder / "trials").iterdir())
    assert trials == ["01_A_1", "02_A_2", "03_B_1", "04_B_2"]  # no partial folder left
    for name, files in finished.items():
        assert snapshot(folder / "trials" / name) == files
    for name in trials:
        files = {p.name for p in (folder / "trials" / name).iterdir()}
        assert files == {"trial.json", "metrics.json", "trajectory.csv", "replay.html"}
        record = json.loads((folder / "trials" / name / "trial.json").read_text())
        assert record["outcome"] == "success", record
        assert record["time_to_goal_s"] < 25.0 and record["input_effort_m"] > 0.05
    manifest = json.loads((folder / "manifest.json").read_text())
    assert [c["label"] for c in manifest["condition_order"]] == ["direct", "blending"]
    assert manifest["ended_at"] and len(manifest["sessions"]) == 2
    assert manifest["study_sha256"] and manifest["package_version"]
    text = (folder / "questionnaires.csv").read_text()
    assert text.startswith(answers.decode())  # block A's answers kept as they were
    lines = text.strip().splitlines()
    assert len(lines) == 1 + 2 * 7
    assert sum(",tlx,mental_demand,65," in line for line in lines) == 2
    assert sum(",likert,I felt in control of the robot.,6," in line for line in lines) == 2
