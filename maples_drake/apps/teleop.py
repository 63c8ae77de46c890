"""What ``maples-drake teleop`` does: a person drives the assisted UR5 live, in real time.

The diagram is the simulation's (docs/architecture.md, 'The diagram') with a live operator source in place of the
replayed trajectory:

- ``--input meshcat`` (default): :class:`~maples_drake.systems.meshcat_operator.MeshcatOperatorSource`,
  a cursor moved from the Meshcat page by the keys W/S (±x), A/D (±y), E/Q (±z), a gamepad's
  sticks, or the three position sliders (in yaw mode also turned by Z/C, the right stick's
  horizontal axis and a yaw slider; with a gripper the space bar opens and closes it and a
  gamepad's right trigger sets the grip);
- ``--input udp``: :class:`~maples_drake.systems.udp_operator.UdpOperatorSource`, positions from a
  pose stream (:mod:`maples_drake.model.pose_stream`; try ``maples-drake send-poses``), which stops the
  robot smoothly when the stream does; with a gripper the stream's grip drives it (held while the
  stream is lost).

The simulator is paced at ``realtime_rate`` × wall-clock time and advanced in short chunks until
``duration`` (0: until Ctrl-C). The assistance takes over near goals exactly as in simulation.
"""

import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

from maples_drake.apps.teleop_outputs import TeleopOutputs
from maples_drake.assembly import arguments
from maples_drake.assembly.diagram import MaplesDiagram, build_diagram
from maples_drake.assembly.recording import write_replay
from maples_drake.assembly.scenario import load_scenario
from maples_drake.base.errors import InputError
from maples_drake.model.goals import split_goals_vector

INPUTS = ("meshcat", "udp")
#: Simulated seconds per call to ``Simulator.AdvanceTo`` (how quickly Ctrl-C is honoured).
CHUNK_S = 0.1


@dataclass
class TeleopResult:
    """The end of a teleoperation session."""

    simulated_time_s: float
    tool_position: np.ndarray  # (3,) m
    nearest_goal: int
    goal_distance_m: float
    maples: MaplesDiagram
    gripper_width_m: float | None = None  # the gripper's measured width (None: no gripper)
    grip_command: float | None = None  # the grip command it was given last (0 open … 1 closed)


def make_live_source(scenario, kind: str, *, meshcat: Meshcat, port: int | None) -> LeafSystem:
    """The live operator source ``kind`` ("meshcat" or "udp") configured from the scenario."""
    if kind == "meshcat":
        from maples_drake.systems.meshcat_operator import MeshcatOperatorSource

        live = scenario.live_input
        return MeshcatOperatorSource(
            meshcat=meshcat,
            speed=live.speed,
            key_step=live.key_step,
            gamepad_deadzone=live.gamepad_deadzone,
            workspace_min=live.workspace_min,
            workspace_max=live.workspace_max,
            slider_step=live.slider_step,
            period=scenario.control_period,
            initial_position=arguments.home_tool_position(scenario.robot),
            yaw=scenario.yaw.enabled,
            yaw_speed=live.yaw_speed,
            key_yaw_step_deg=live.key_yaw_step_deg,
            grip=scenario.gripper is not None,
        )
    if kind == "udp":
        import dataclasses

        from maples_drake.systems.udp_operator import UdpOperatorSource

        config = scenario.pose_stream
        if port is not None:
            config = dataclasses.replace(config, port=port)
        try:
            return UdpOperatorSource(
                config=config,
                period=scenario.control_period,
                initial_position=arguments.home_tool_position(scenario.robot),
                yaw=scenario.yaw.enabled,
            )
        except OSError as error:
            raise InputError(
                f"cannot listen on {config.host}:{config.port}: {error.strerror}", field="port"
            ) from None
    raise InputError(f"unknown input {kind!r}; use one of {INPUTS}", field="input")


def run_teleop(
    scenario_path: str | Path,
    *,
    controller: str | None = None,
    duration: float = 0.0,
    input_kind: str = "meshcat",
    port: int | None = None,
    html: str | Path | None = None,
    realtime_rate: float = 1.0,
    meshcat: Meshcat | None = None,
    quiet: bool = False,
    until: Callable[[], bool] | None = None,
    mcap: str | Path | None = None,
    foxglove_port: int | None = None,
) -> TeleopResult:
    """Runs a live teleoperation session; returns where the robot ended.

    Args:
        scenario_path: the scenario YAML (goals, weights, controller, ``live_input``,
            ``pose_stream``).
        controller: override the scenario's controller.
        duration: simulated seconds to run; 0 runs until Ctrl-C.
        input_kind: "meshcat" (keyboard, gamepad, sliders) or "udp" (pose stream).
        port: the UDP port for ``input_kind="udp"`` (default: the scenario's).
        html: also record the session and write a self-contained replay here.
        realtime_rate: simulator pace, × wall-clock time.
        meshcat: a Meshcat to use (default: a new one; its URL is printed).
        quiet: print nothing.
        until: also ends the session once this returns True (asked every ``CHUNK_S`` of
            simulated time; an embedding application's stop button, say).
        mcap: also write the session as ``episode.mcap`` here at the end
            (:mod:`maples_drake.apps.teleop_outputs`).
        foxglove_port: also stream the live loop to Foxglove on ``127.0.0.1:foxglove_port``
            (0: a free port), as :mod:`maples_drake.apps.teleop_outputs` says; None: no stream.
    """
    if duration < 0.0:
        raise InputError(f"must be ≥ 0, got {duration}", field="duration")
    if not realtime_rate > 0.0:
        raise InputError(f"must be positive, got {realtime_rate}", field="realtime_rate")
    scenario = load_scenario(scenario_path)
    meshcat = meshcat or Meshcat()
    source = make_live_source(scenario, input_kind, meshcat=meshcat, port=port)
    outputs = None
    try:
        maples = build_diagram(
            scenario, controller=controller, operator_source=source, meshcat=meshcat
        )
        outputs = TeleopOutputs(maples, mcap=mcap, foxglove_port=foxglove_port)
        if not quiet:
            print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
            if input_kind == "meshcat":
                turn = ", Z/C (±yaw)" if scenario.yaw.enabled else ""
                grip = ", Space (open/close the gripper)" if scenario.gripper else ""
                print(
                    f"Drive the orange cursor with W/S (±x), A/D (±y), E/Q (±z){turn}{grip} in"
                    " the Meshcat page, a gamepad, or the sliders; Ctrl-C ends.",
                    file=sys.stderr,
                )
            else:
                print(
                    f"Listening for poses on udp://{source.config.host}:{source.port}; Ctrl-C ends.",
                    file=sys.stderr,
                )
            outputs.announce()
        if html:
            meshcat.StartRecording()
        simulator = Simulator(maples.diagram)
        simulator.set_target_realtime_rate(realtime_rate)
        simulator.Initialize()
        context = simulator.get_mutable_context()
        try:
            while duration == 0.0 or context.get_time() < duration - 1e-9:
                if until is not None and until():
                    break
                end = context.get_time() + CHUNK_S
                simulator.AdvanceTo(min(end, duration) if duration else end)
                outputs.after_chunk(context)
        except KeyboardInterrupt:
            pass
        outputs.finish(context)
        if html:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            write_replay(meshcat, html)
    finally:
        if outputs is not None:
            outputs.close()
        close = getattr(source, "close", None)
        if close is not None:
            close()
    tool = maples.robot.tool_position.Eval(
        maples.diagram.GetSubsystemContext(maples.robot.tool_sensor, context)
    )
    goal_source = maples.diagram.GetSubsystemByName("goals")  # where the goals are now
    goals, _, valid = split_goals_vector(
        goal_source.GetOutputPort("goals").Eval(
            maples.diagram.GetSubsystemContext(goal_source, context)
        )
    )
    distances = np.where(valid, np.linalg.norm(goals - tool, axis=1), np.inf)
    j = int(np.argmin(distances))
    result = TeleopResult(context.get_time(), np.array(tool), j, float(distances[j]), maples)
    if maples.robot.gripper is not None:
        gripper_context = maples.diagram.GetSubsystemContext(maples.robot.gripper, context)
        result.gripper_width_m = float(maples.robot.gripper_width.Eval(gripper_context)[0])
        result.grip_command = float(maples.robot.grip_command.Eval(gripper_context)[0])
    grip = ""
    if result.gripper_width_m is not None:
        grip = (
            f", gripper {result.gripper_width_m * 1e3:.1f} mm wide"
            f" (grip command {result.grip_command:g})"
        )
    if not quiet:
        print(
            f"teleop ended at t = {result.simulated_time_s:.2f} s: tool at"
            f" {np.array2string(result.tool_position, precision=3)} m, nearest goal {j}"
            f" ({result.goal_distance_m * 1e3:.1f} mm){grip}"
            + (f"; replay in {html}" if html else "")
            + (f"; episode in {mcap}" if mcap else "")
        )
    return result
