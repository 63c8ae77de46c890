"""What ``maples-drake study STUDY.yaml --participant P07`` does: one participant's session.

The runner serves one page (:mod:`maples_drake.apps.study_page`: the Meshcat scene and a study
panel) and walks the participant through the study file (:mod:`maples_drake.assembly.study`):
the welcome, the practice trials, each condition's trials in the participant's counterbalanced
order (the condition shown only as its blind letter), the questionnaire after each condition,
a break between conditions, and the end. A trial is the live teleoperation of
:mod:`maples_drake.apps.teleop` (keyboard, gamepad or sliders on the page, or ``--input udp`` for
a pose stream) at ``trial.realtime_rate``, from the robot's home; the target block is
highlighted; it ends when the tool has stayed within the scenario's ``success_radius`` of the
target for ``trial.hold_s``, at ``trial.time_limit_s``, or when the participant gives up (the
give-up key or button). The experimenter sees the trial, condition and elapsed time in the
terminal.

Every finished trial is written at once (:mod:`maples_drake.assembly.participant`): its folder
holds ``trajectory.csv``, ``metrics.json``, ``replay.html`` and ``trial.json``. ``--resume``
continues at the first unfinished step; the trial a crash interrupted runs again from its start.
"""

from __future__ import annotations

import ipaddress
import math
import secrets
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import build_diagram, context_result
from maples_drake.assembly.participant import Participant, now, open_participant
from maples_drake.assembly.recording import write_replay
from maples_drake.assembly.study import TLX_SCALES, LoadedStudy, PlannedTrial, load_study
from maples_drake.base.errors import InputError
from maples_drake.model.episode import TRAJECTORY_CSV, write_trajectory_csv
from maples_drake.model.goals import split_goals_vector
from maples_drake.model.metrics import METRICS_JSON, episode_metrics, write_metrics_json

#: Simulated seconds per ``AdvanceTo`` between checks of the trial's end.
CHUNK_S = 0.05
TARGET_PATH = "/study/target"
TARGET_RADIUS_M = 0.045
REPLAY_HTML = "replay.html"


@dataclass
class TrialOutcome:
    """How a trial ended."""

    outcome: str  # "success" | "time_limit" | "gave_up"
    time_s: float  # simulated seconds the trial ran
    entered_s: float | None = None  # success: when the tool entered the target's ball (s)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def path_length(points: np.ndarray) -> float:
    """Length (m) of a polyline of (T, 3) points; steps with a NaN (a lost stream) count 0."""
    if len(points) < 2:
        return 0.0
    return float(np.nansum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def last_entry_time(t: np.ndarray, distance: np.ndarray, radius: float) -> float | None:
    """The time from which ``distance`` stays ≤ ``radius`` to the end (None if outside at the
    end): the time to goal."""
    inside = distance <= radius
    if len(inside) == 0 or not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[outside[-1] + 1] - t[0]) if len(outside) else 0.0


class StudyRunner:
    """One participant's session (module docstring); :meth:`run` runs it to the end."""

    def __init__(
        self,
        loaded: LoadedStudy,
        participant: Participant,
        *,
        server,
        meshcat,
        input_kind: str = "meshcat",
        udp_port: int | None = None,
        quiet: bool = False,
    ):
        self.loaded, self.study, self.p = loaded, loaded.study, participant
        self.server, self.state, self.meshcat = server, server.state, meshcat
        self.input_kind, self.udp_port, self.quiet = input_kind, udp_port, quiet
        self.total = len(participant.plan)

    # -- the terminal -----------------------------------------------------------------------

    def say(self, text: str, *, end: str = "\n") -> None:
        if not self.quiet:
            print(text, file=sys.stderr, end=end, flush=True)

    # -- screens ----------------------------------------------------------------------------

    def _format(self, text: str, block: int | None = None) -> str:
        from maples_drake.assembly.study import letter

        return text.format(
            condition=letter(block) if block is not None and block >= 0 else "",
            give_up=self.study.trial.give_up_key.removeprefix("Key"),
        )

    def wait_continue(self, title: str, text: str, *, button: str = "Continue", **extra) -> None:
        """Shows a screen with one button and waits until the participant presses it."""
        kind = extra.pop("kind", "instructions")
        self.state.show(dict(kind=kind, title=title, text=text, button=button, **extra))
        self._wait_for("continue")

    def _wait_for(self, kind: str) -> dict:
        while True:
            action = self.state.next_action(timeout=0.5)
            if action is not None and action.get("action") == kind:
                return action

    def rest(self, block: int) -> None:
        """The break before the ``block``-th condition: a countdown, then Continue."""
        seconds = self.study.trial.break_s
        text = self._format(self.study.instructions.rest, block)
        self.state.show(dict(kind="break", title="Break", text=text, progress=""))
        start = time.monotonic()
        while (left := seconds - (time.monotonic() - start)) > 0:
            self.state.update(progress=f"{math.ceil(left)} s")
            time.sleep(0.2)
        self.state.update(progress="", button="Continue")
        self._wait_for("continue")

    def questionnaire(self, block: int) -> None:
        """Shows the questionnaire of the ``block``-th condition and records the answers."""
        q = self.study.questionnaires
        items = []
        if q.tlx:
            for scale, text in TLX_SCALES:
                anchors = (
                    ["perfect", "failure"] if scale == "performance" else ["very low", "very high"]
                )
                items.append(dict(id=f"tlx:{scale}", kind="tlx", text=text, anchors=anchors))
        for i, text in enumerate(q.likert.items):
            items.append(
                dict(
                    id=f"likert:{i}",
                    kind="likert",
                    text=text,
                    points=q.likert.points,
                    anchors=q.likert.anchors,
                )
            )
        self.state.show(
            dict(
                kind="questionnaire",
                title="Questionnaire",
                text=self._format(self.study.instructions.questionnaire, block),
                items=items,
                block=block,
            )
        )
        self.say(f"{self.p.participant}: questionnaire of condition block {block + 1}")
        while True:
            action = self._wait_for("answers")
            answers = action.get("answers")
            if not isinstance(answers, dict):
                continue
            rows = []
            for item in items:
                value = answers.get(item["id"])
                low, high = (0, 100) if item["kind"] == "tlx" else (1, item["points"])
                if not isinstance(value, int | float) or not low <= value <= high:
                    break
                instrument, key = item["id"].split(":", 1)
                name = key if instrument == "tlx" else q.likert.items[int(key)]
                rows.append((instrument, name, float(value)))
            else:
                self.p.write_answers(block, rows)
                return

    # -- a trial ----------------------------------------------------------------------------

    def run_trial(self, trial: PlannedTrial) -> None:
        """Runs one trial live and writes its folder."""
        from pydrake.geometry import Rgba, Sphere
        from pydrake.math import RigidTransform
        from pydrake.systems.analysis import Simulator

        from maples_drake.apps.teleop import make_live_source

        study, meshcat = self.study, self.meshcat
        scenario = self.loaded.scenarios[(trial.task, trial.condition)]
        task = study.tasks[trial.task]
        label = "practice" if trial.practice else self.p.condition_of_block(trial.block)[0]
        home = arguments.home_tool_position(scenario.robot)
        goals0 = arguments.goal_positions(scenario)
        title = "Practice" if trial.practice else f"Condition {trial.letter}"
        progress = f"Trial {trial.repetition} of " + str(
            study.practice.trials if trial.practice else study.trials_per_condition
        )
        meshcat.Delete()
        meshcat.DeleteAddedControls()
        source = make_live_source(scenario, self.input_kind, meshcat=meshcat, port=self.udp_port)
        try:
            maples = build_diagram(scenario, operator_source=source, meshcat=meshcat)
            meshcat.SetObject(TARGET_PATH, Sphere(TARGET_RADIUS_M), Rgba(0.1, 0.9, 0.2, 0.45))
            meshcat.SetTransform(TARGET_PATH, RigidTransform(goals0[trial.target]))
            simulator = Simulator(maples.diagram)
            context = simulator.get_mutable_context()
            maples.logs.clear(context)
            simulator.Initialize()
            screen = dict(
                title=title,
                progress=progress,
                target=[round(float(v), 6) for v in goals0[trial.target]],
                home=[round(float(v), 6) for v in home],
                key_step=scenario.live_input.key_step,
                give_up_key=study.trial.give_up_key,
                give_up_label=study.trial.give_up_key.removeprefix("Key"),
            )
            text = self._format(study.instructions.trial, trial.block)
            self.state.show(dict(kind="ready", text=text, button="Start", **screen))
            self._wait_for("continue")
            self.state.show(dict(kind="trial", text=text, **screen))
            started_at = now()
            outcome, wall = self._advance(trial, maples, simulator, scenario, screen, label)
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()
        self.state.show(dict(kind="saving", title=title, text="Saving…"))
        result = context_result(maples, context, wall, context.get_time())
        log = result.log
        robot = log.robot
        goal_path = (
            log.goal_path[:, trial.target] if log.goal_path is not None else goals0[trial.target]
        )
        distance = np.linalg.norm(robot - goal_path, axis=-1)
        time_to_goal = None
        if outcome.outcome == "success":  # from the log; else (the last sample logged just
            # before the entry) when the check between chunks saw it
            time_to_goal = last_entry_time(log.t, distance, scenario.success_radius)
            time_to_goal = outcome.entered_s if time_to_goal is None else time_to_goal
        metrics = episode_metrics(
            log,
            success_radius=scenario.success_radius,
            align_tolerance_deg=scenario.yaw.align_tolerance_deg,
        )
        metrics["realtime_factor"] = result.realtime_factor
        metrics["safety_interventions"] = result.safety_summary()
        metrics["scenario"] = scenario.name
        metrics["target_goal"] = trial.target
        record = dict(
            participant=self.p.participant,
            number=trial.number,
            practice=trial.practice,
            block=trial.block,
            letter=trial.letter,
            condition=label,
            controller=scenario.controller,
            task=task.name,
            target=trial.target,
            outcome=outcome.outcome,
            success=outcome.outcome == "success",
            time_s=outcome.time_s,
            time_to_goal_s=time_to_goal,
            tool_path_length_m=path_length(robot),
            input_effort_m=path_length(log.operator),
            final_target_distance_m=float(distance[-1]) if len(distance) else None,
            input=self.input_kind,
            started_at=started_at,
            ended_at=now(),
        )

        def write_files(folder: Path) -> None:
            write_trajectory_csv(log, folder / TRAJECTORY_CSV)
            write_metrics_json(folder / METRICS_JSON, metrics)
            meshcat.StopRecording()
            meshcat.PublishRecording()
            write_replay(meshcat, folder / REPLAY_HTML)

        try:
            self.p.write_trial(trial, record, write_files)
        finally:
            meshcat.DeleteRecording()
        self.say(
            f"\r{self.p.participant}: trial {trial.number}/{self.total} {title} ({label}):"
            f" {outcome.outcome} after {outcome.time_s:.1f} s" + " " * 10
        )

    def _advance(
        self, trial, maples, simulator, scenario, screen, label
    ) -> tuple[TrialOutcome, float]:
        """Runs the trial until its end (module docstring); returns the outcome and wall time."""
        study = self.study
        meshcat = self.meshcat
        # Paced here rather than by the simulator: Drake's pacing sleeps inside AdvanceTo holding
        # Python's GIL, which would stall the page's server threads (and the keys it passes on).
        rate = study.trial.realtime_rate
        context = simulator.get_mutable_context()
        robot, diagram = maples.robot, maples.diagram
        goal_source = diagram.GetSubsystemByName("goals")
        meshcat.StartRecording(set_visualizations_while_recording=True)
        start, inside_since, limit = time.perf_counter(), None, study.trial.time_limit_s
        name = "practice" if trial.practice else f"{trial.letter} ({label})"
        while True:
            t = context.get_time()
            if t >= limit - 1e-9:
                return TrialOutcome("time_limit", t), time.perf_counter() - start
            action = self.state.next_action(timeout=0.0)
            if action is not None and action.get("action") == "give_up":
                return TrialOutcome("gave_up", t), time.perf_counter() - start
            simulator.AdvanceTo(min(t + CHUNK_S, limit))
            t = context.get_time()
            time.sleep(max(0.0, start + t / rate - time.perf_counter()))
            tool = robot.tool_position.Eval(diagram.GetSubsystemContext(robot.tool_sensor, context))
            goals, _, _ = split_goals_vector(
                goal_source.GetOutputPort("goals").Eval(
                    diagram.GetSubsystemContext(goal_source, context)
                )
            )
            target = goals[trial.target]
            if arguments.goals_move(scenario):
                from pydrake.math import RigidTransform

                meshcat.SetTransform(TARGET_PATH, RigidTransform(target), t)
            if np.linalg.norm(np.asarray(tool) - target) <= scenario.success_radius:
                inside_since = t if inside_since is None else inside_since
                if t - inside_since >= study.trial.hold_s - 1e-9:
                    return TrialOutcome("success", t, inside_since), time.perf_counter() - start
            else:
                inside_since = None
            elapsed = f"{t:5.1f} s of {limit:g} s"
            self.state.update(progress=f"{screen['progress']} · {elapsed}")
            self.say(
                f"\r{self.p.participant}: trial {trial.number}/{self.total}, condition {name},"
                f" target {trial.target}: {elapsed}",
                end="",
            )

    # -- the session ------------------------------------------------------------------------

    def run(self) -> None:
        """The session from the first unfinished step to the end."""
        study, p = self.study, self.p
        instructions = study.instructions
        first = p.next_step()
        resumed = len(p.manifest["sessions"]) > 1
        if first.done:
            self.say(f"{p.participant}: every step is finished already")
        else:
            title = "Welcome back" if resumed else "Welcome"
            self.wait_continue(title, self._format(instructions.welcome))
        previous: PlannedTrial | None = None
        shown_practice = False
        while not (step := p.next_step()).done:
            if step.questionnaire_block is not None:
                self.questionnaire(step.questionnaire_block)
                continue
            trial = step.trial
            if trial.practice and not shown_practice:
                self.wait_continue("Practice", self._format(instructions.practice))
                shown_practice = True
            new_block = not trial.practice and (previous is None or previous.block != trial.block)
            if new_block:
                if trial.block > 0 and trial.repetition == 1:
                    self.rest(trial.block)
                self.wait_continue(
                    f"Condition {trial.letter}", self._format(instructions.condition, trial.block)
                )
            self.run_trial(trial)
            previous = trial
        p.end_session()
        end = self.state.show(
            dict(kind="end", title="Thank you", text=self._format(instructions.end))
        )
        deadline = time.monotonic() + 10.0  # keep serving until the page has shown the end
        while self.state.served_version < end and time.monotonic() < deadline:
            time.sleep(0.1)
        self.say(f"{p.participant}: the study is finished; data in {p.folder}")


def run_study(
    study_path: str | Path,
    participant: str,
    *,
    studies_dir: str | Path = "studies",
    resume: bool = False,
    host: str = "127.0.0.1",
    port: int = 8700,
    token: str | None = None,
    input_kind: str = "meshcat",
    udp_port: int | None = None,
    quiet: bool = False,
) -> Path:
    """Runs one participant's session (module docstring); returns the participant folder.

    Args:
        study_path: the study file.
        participant: the participant id (e.g. ``P07``; its number picks the condition order).
        studies_dir: where the participant folders are.
        resume: continue a participant that has data (else refused).
        host: the page's address; anything but the loopback needs a token.
        port: the page's port (0: any free one; the URL is printed).
        token: the token every request must carry; default: none on the loopback, a random
            one otherwise.
        input_kind: "meshcat" (the page's keys, gamepad, sliders) or "udp" (a pose stream).
        udp_port: the UDP port of ``input_kind="udp"`` (default: the scenario's).
        quiet: print nothing.
    """
    from pydrake.geometry import Meshcat, MeshcatParams

    from maples_drake.apps.study_page import StudyServer

    if input_kind not in ("meshcat", "udp"):
        raise InputError(f"unknown input {input_kind!r}; use meshcat or udp", field="--input")
    loaded = load_study(study_path)
    if token is None and not is_loopback(host):
        token = secrets.token_urlsafe(18)
    p = open_participant(studies_dir, loaded, participant, resume=resume)
    meshcat = Meshcat(MeshcatParams(host="localhost"))
    try:
        server = StudyServer(host, port, meshcat_port=meshcat.port(), token=token)
    except OSError as error:
        p.end_session()
        raise InputError(
            f"cannot serve on {host}:{port}: {error.strerror}", field="--port"
        ) from None
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    if not quiet:
        print(f"Study page: {server.url()}", file=sys.stderr, flush=True)
        order = ", ".join(f"{c['letter']} = {c['label']}" for c in p.manifest["condition_order"])
        print(f"{participant}: conditions {order}", file=sys.stderr, flush=True)
    runner = StudyRunner(
        loaded,
        p,
        server=server,
        meshcat=meshcat,
        input_kind=input_kind,
        udp_port=udp_port,
        quiet=quiet,
    )
    try:
        runner.run()
    except KeyboardInterrupt:
        p.end_session()
        runner.say(
            f"\n{participant}: stopped; continue with --resume (the trial in progress runs again)"
        )
    finally:
        server.shutdown()
        server.server_close()
    return p.folder
