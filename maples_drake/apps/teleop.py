"""What ``maples-drake teleop`` does: a person drives the assisted UR5 live, in real time.

The diagram is the simulation's (docs/architecture.md, 'The diagram') with a live operator source in place of the
replayed trajectory:

- ``--input meshcat`` (default): :class:`~maples_drake.systems.meshcat_operator.MeshcatOperatorSource`,
  a cursor moved from the Meshcat page by the keys W/S (±x), A/D (±y), E/Q (±z), a gamepad's
  sticks, or the three position sliders (in yaw mode also turned by Z/C, the right stick's
  horizontal axis and a yaw slider);
- ``--input udp``: :class:`~maples_drake.systems.udp_operator.UdpOperatorSource`, positions from a
  pose stream (:mod:`maples_drake.model.pose_stream`; try ``maples-drake send-poses``), which stops the
  robot smoothly when the stream does.

The simulator is paced at ``realtime_rate`` × wall-clock time and advanced in short chunks until
``duration`` (0: until Ctrl-C). The assistance takes over near goals exactly as in simulation.
"""

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.geometry import Meshcat
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import LeafSystem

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
    """
    if duration < 0.0:
        raise InputError(f"must be ≥ 0, got {duration}", field="duration")
    if not realtime_rate > 0.0:
        raise InputError(f"must be positive, got {realtime_rate}", field="realtime_rate")
    scenario = load_scenario(scenario_path)
    meshcat = meshcat or Meshcat()
    source = make_live_source(scenario, input_kind, meshcat=meshcat, port=port)
    try:
        maples = build_diagram(
            scenario, controller=controller, operator_source=source, meshcat=meshcat
        )
        if not quiet:
            print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
            if input_kind == "meshcat":
                turn = ", Z/C (±yaw)" if scenario.yaw.enabled else ""
                print(
                    f"Drive the orange cursor with W/S (±x), A/D (±y), E/Q (±z){turn} in the"
                    " Meshcat page, a gamepad, or the sliders; Ctrl-C ends.",
                    file=sys.stderr,
                )
            else:
                print(
                    f"Listening for poses on udp://{source.config.host}:{source.port}; Ctrl-C ends.",
                    file=sys.stderr,
                )
        if html:
            meshcat.StartRecording()
        simulator = Simulator(maples.diagram)
        simulator.set_target_realtime_rate(realtime_rate)
        simulator.Initialize()
        context = simulator.get_mutable_context()
        try:
            while duration == 0.0 or context.get_time() < duration - 1e-9:
                end = context.get_time() + CHUNK_S
                simulator.AdvanceTo(min(end, duration) if duration else end)
        except KeyboardInterrupt:
            pass
        if html:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            write_replay(meshcat, html)
    finally:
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
    if not quiet:
        print(
            f"teleop ended at t = {result.simulated_time_s:.2f} s: tool at"
            f" {np.array2string(result.tool_position, precision=3)} m, nearest goal {j}"
            f" ({result.goal_distance_m * 1e3:.1f} mm)" + (f"; replay in {html}" if html else "")
        )
    return result
