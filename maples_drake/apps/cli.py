"""The ``maples-drake`` command line.

Each subcommand parses its arguments here and calls one function of the library. Bad input raises
:class:`maples_drake.base.errors.InputError`; it is printed as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from maples_drake.assembly import controller_registry
from maples_drake.base.errors import InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: one line, exit 2
        raise InputError(message, source="arguments")


def _controller(value: str) -> str:
    """``--controller``'s type: a registered name or ``MODULE:CALLABLE`` (imported when used)."""
    try:
        return controller_registry.check_spec(value)
    except InputError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _add_controller_argument(parser: argparse.ArgumentParser, what: str, *, many: bool) -> None:
    """``--controller NAME|MODULE:CALLABLE`` (repeatable when ``many``), read from the registry."""
    parser.add_argument(
        "--controller",
        type=_controller,
        action="append" if many else "store",
        default=None,
        metavar="NAME|MODULE:CALLABLE",
        help=f"{what}: {controller_registry.choices_text()}, where CALLABLE(scenario) returns the"
        f" controller block ({controller_registry.help_text()})",
    )


def _add_bag_arguments(parser: argparse.ArgumentParser, what: str | None) -> None:
    """``--operator-bag FILE`` (when ``what``), ``--topic T`` and ``--child-frame F``."""
    if what is not None:
        parser.add_argument("--operator-bag", metavar="BAG", help=f"operator recording: {what}")
    parser.add_argument(
        "--topic",
        metavar="T",
        help="the bag's topic of the operator pose (PoseStamped, TransformStamped, TFMessage or"
        " Odometry), e.g. /vr/right_controller/pose",
    )
    parser.add_argument(
        "--child-frame",
        metavar="F",
        help="the operator's child frame on a TFMessage topic (default: the scenario's"
        " operator.child_frame)",
    )


#: The conditioned policy's ranges: (option, unit, default shown in the help).
_CONDITIONING_OPTIONS = (
    ("goal-speed", "m/s", "0 0.12"),
    ("takeover-distance", "m, beta/alpha", "0.05 0.2"),
    ("sharpness", "1/m, alpha", "20 100"),
    ("goal-pull", "P/Q", "0.5 5"),
)


def _add_format_arguments(parser: argparse.ArgumentParser, what: str) -> None:
    """``--format`` and the conditioned policy's ranges (``--goal-speed LOW HIGH``, ...), the same
    for ``train`` and ``generate`` (read by :func:`_conditioning`)."""
    from maples_drake.policy.network import CONDITIONED_POLICY_FORMAT, POLICY_FORMAT

    parser.add_argument(
        "--format",
        choices=(POLICY_FORMAT, CONDITIONED_POLICY_FORMAT),
        help=f"the policy format {what}: the paper's 9 inputs (default) or the conditioned"
        " policy's 15 (goal velocity and tuning; moving goals and drawn tunings)",
    )
    for name, unit, default in _CONDITIONING_OPTIONS:
        parser.add_argument(
            f"--{name}",
            type=float,
            nargs=2,
            metavar=("LOW", "HIGH"),
            help=f"conditioned policy: the range drawn per demonstration ({unit}; default"
            f" {default})",
        )


def _conditioning(args: argparse.Namespace):
    """The policy format and the :class:`Conditioning` of the ranges given (None where none is)
    from the options of :func:`_add_format_arguments`; a range without ``--format
    maples-policy-conditioned-2`` or an empty one is an :class:`InputError`."""
    from maples_drake.learning.demonstrations import Conditioning
    from maples_drake.policy.network import CONDITIONED_POLICY_FORMAT, POLICY_FORMAT

    policy_format = args.format or POLICY_FORMAT
    ranges = {
        name: tuple(getattr(args, name))
        for name in ("goal_speed", "takeover_distance", "sharpness", "goal_pull")
        if getattr(args, name) is not None
    }
    if policy_format != CONDITIONED_POLICY_FORMAT:
        if ranges:
            raise InputError(
                f"--{next(iter(ranges)).replace('_', '-')} is the conditioned policy's: add"
                f" --format {CONDITIONED_POLICY_FORMAT}",
                source="arguments",
            )
        return policy_format, None
    if not ranges:
        return policy_format, None
    conditioning = dataclasses.replace(Conditioning(), **ranges)
    try:
        conditioning.validate()
    except ValueError as error:
        raise InputError(str(error), source="arguments") from None
    return policy_format, conditioning


def _cmd_solve(args: argparse.Namespace) -> int:
    from maples_drake.solver.problem_io import run_solve

    return run_solve(args.problem)


def _cmd_bench(args: argparse.Namespace) -> int:
    from maples_drake.apps.bench import run_bench

    return run_bench(
        as_json=args.json,
        repeats=args.repeats,
        only=args.only,
        controllers=args.controller,
        markdown=args.markdown,
    )


def _cmd_simulate(args: argparse.Namespace) -> int:
    from maples_drake.apps.runs import simulate_to_directory, summary

    _, metrics, out = simulate_to_directory(
        args.scenario,
        controller=args.controller,
        operator_csv=args.operator_csv,
        operator_bag=args.operator_bag,
        topic=args.topic,
        child_frame=args.child_frame,
        out_dir=args.out,
        meshcat=args.meshcat,
        html=args.html,
        mcap=args.mcap,
    )
    print(summary(metrics, out))
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.learning.generate import generate_dataset
    from maples_drake.policy.network import load_policy

    if args.demos < 1:
        raise InputError(f"--demos must be >= 1, got {args.demos}", source="arguments")
    if not 0.0 <= args.alpha <= 1.0:
        raise InputError(f"--alpha must be in [0, 1], got {args.alpha}", source="arguments")
    if args.alpha < 1.0 and not args.policy:
        raise InputError("--alpha < 1 needs --policy", source="arguments")
    policy_format, conditioning = _conditioning(args)
    scenario = load_scenario(args.scenario)
    samples, stats = generate_dataset(
        scenario,
        demos=args.demos,
        seed=args.seed,
        driver=args.driver,
        alpha=args.alpha,
        policy=load_policy(args.policy) if args.policy else None,
        step_noise_std=args.noise,
        progress=not args.quiet,
        policy_format=policy_format,
        conditioning=conditioning,
    )
    samples.save(args.out)
    print(
        f"{args.out}: {stats['samples']} {stats['format']} samples from {stats['demos']}"
        f" demonstrations ({stats['driver']} driver), {stats['solves']} MPC solves in {stats['seconds']:.1f} s"
        f" = {stats['solves_per_s']:.0f} solves/s, {stats['samples_per_s']:.0f} samples/s;"
        f" dropped: {stats['unconverged']} unconverged, {stats['invalid_input']} invalid input"
    )
    return 0


def _cmd_input_monitor(args: argparse.Namespace) -> int:
    import hashlib
    import shlex

    from maples_drake.learning.samples import HamiltonianSamples
    from maples_drake.learning.train import TrainConfig
    from maples_drake.policy.monitor import CARD_FIELD, fit_monitor, write_to_card
    from maples_drake.policy.network import load_policy, read_card

    if not 0.0 < args.quantile <= 1.0:
        raise InputError(f"--quantile must be in (0, 1], got {args.quantile}", source="arguments")
    if not args.margin >= 1.0:
        raise InputError(f"--margin must be >= 1, got {args.margin}", source="arguments")
    weights = load_policy(args.policy)  # a valid policy file, or a clear error
    card = read_card(args.policy)
    if card.get("config", {}).get("input_scale") is None:
        raise InputError("the policy card has no config.input_scale", source=args.policy)
    try:  # the scales training divides the inputs by (the conditioned policy's 15)
        scale = TrainConfig.from_dict(card["config"]).network_scales(False)[0]
    except (TypeError, ValueError, KeyError) as error:
        raise InputError(
            f"unreadable config ({error})", source=args.policy, field="config"
        ) from None
    samples = HamiltonianSamples.load(args.dataset)
    if samples.policy_format != weights.format:
        raise InputError(
            f"the dataset holds {samples.format!r} samples, the inputs of a"
            f" {samples.policy_format!r} policy, but {Path(args.policy).name} is a"
            f" {weights.format!r} policy; write its dataset with `maples-drake generate --format"
            f" {weights.format}`",
            source=args.dataset,
            field="format",
        )
    digest = hashlib.sha256(Path(args.dataset).read_bytes()).hexdigest()
    name = Path(args.dataset).name
    command = shlex.join(
        ["maples-drake", "input-monitor", Path(args.policy).name, "--dataset", name]
        + ["--quantile", f"{args.quantile:g}", "--margin", f"{args.margin:g}"]
    )
    try:
        monitor = fit_monitor(  # in the goal's moving frame where the samples carry v̂
            samples.features()[:, : len(scale)],
            scale,
            quantile=args.quantile,
            margin=args.margin,
            source=f"{command}: {len(samples)} samples of {name} (sha256 {digest})"
            + (f"; {name}: {args.note}" if args.note else ""),
        )
    except ValueError as error:
        raise InputError(str(error), source=args.dataset) from None
    path = write_to_card(args.policy, monitor)
    print(
        f"{path}: {CARD_FIELD} from {len(samples)} samples: threshold d_max = "
        f"{monitor.threshold:.3f} ({args.margin:g} x the {args.quantile:g} quantile); "
        "the policy weights are unchanged"
    )
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.learning.demonstrations import load_recordings
    from maples_drake.learning.train import TrainConfig, train

    fraction = args.synthetic_fraction
    if fraction is not None and not 0.0 <= fraction <= 1.0:
        raise InputError(
            f"--synthetic-fraction must be in [0, 1], got {fraction}", source="arguments"
        )
    if fraction is not None and fraction < 1.0 and not args.demos and not args.resume:
        raise InputError(
            f"--synthetic-fraction {fraction:g} < 1 needs --demos (recordings for the rest)",
            source="arguments",
        )
    if args.max_goal_distance is not None and not args.max_goal_distance > 0.0:
        raise InputError(
            f"--max-goal-distance must be positive, got {args.max_goal_distance}",
            source="arguments",
        )
    scenario = load_scenario(args.scenario)
    config = TrainConfig()
    names = ("seed", "rounds", "demos_per_round", "steps_per_round", "synthetic_fraction")
    for name in (*names, "max_goal_distance"):
        if getattr(args, name) is not None:
            setattr(config, name, getattr(args, name))
    config.evaluate_diagram = not args.no_gate
    config.policy_format, conditioning = _conditioning(args)
    if conditioning is not None:
        config.conditioning = conditioning
    try:
        config.validate()
    except ValueError as error:
        raise InputError(str(error), source="arguments") from None
    if args.minutes is not None and not args.minutes > 0.0:
        raise InputError(f"--minutes must be positive, got {args.minutes}", source="arguments")
    # Every recording is read and checked here, before train() writes anything.
    recordings = None
    if args.demos:
        recordings = load_recordings(
            args.demos,
            scenario,
            max_goal_distance=config.max_goal_distance,
            topic=args.topic,
            child_frame=args.child_frame,
        )
    out = args.out or f"out/train_{scenario.name}"
    result = train(
        scenario,
        config,
        out,
        resume=args.resume,
        minutes=args.minutes,
        progress=not args.quiet,
        export=args.export,
        recordings=recordings,
    )
    card = result.card
    held = card["evaluation"]["heldout"]
    lines = [
        f"policy: {result.policy_path} (card {result.policy_path.with_suffix('.json')})",
        f"  training {card['training']['wall_time_s']:.0f} s, rounds"
        f" {card['training']['rounds_done']}/{card['training']['rounds']},"
        f" {card['data']['samples']} samples at {card['data']['solves_per_s']:.0f} MPC solves/s",
        f"  held-back: excess Hamiltonian {held['heldout_excess_hamiltonian']:.3g},"
        f" command RMSE {1e3 * held['heldout_u_rmse']:.1f} mm/s, point-mass success"
        f" {held['pointmass']['success_rate']:.2f}",
    ]
    used = card["demonstrations"]
    if used["recordings"]:
        lines.append(
            f"  demonstrations: {used['recorded']} from {len(used['recordings'])} recordings,"
            f" {used['synthetic']} synthetic (synthetic fraction {used['synthetic_fraction']:g})"
        )
    if "grasp_success_rate" in held["pointmass"]:  # a yaw policy
        lines.append(
            f"  held-back yaw: rate RMSE {held['heldout_omega_rmse']:.3g} rad/s, point-mass grasp"
            f" success {held['pointmass']['grasp_success_rate']:.2f}"
        )
    gate = card["evaluation"].get("diagram_gate")
    if gate is not None and gate.get("counts") == "grasp_success":  # a yaw policy
        lines.append(
            f"  diagram gate: {gate['default']['successes']}/{gate['default']['episodes']} seeds"
            f" within 1 cm and {scenario.yaw.align_tolerance_deg:g}° of a grasp"
            f" -> {'passed' if gate['passed'] else 'FAILED'}"
        )
    elif gate is not None:
        packed = gate["packed_goals"]
        lines.append(
            f"  diagram gate: {gate['default']['successes']}/{gate['default']['episodes']} seeds"
            f" within 1 cm, packed goals {'reached' if packed and packed['success'] else 'missed'}"
            f" -> {'passed' if gate['passed'] else 'FAILED'}"
        )
    if args.export:
        lines.append(f"  exported to {args.export}")
    if not card["training"]["complete"]:
        lines.append(f"  stopped by --minutes; continue with --resume --out {out}")
    print("\n".join(lines))
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from maples_drake.apps.teleop import run_teleop

    run_teleop(
        args.scenario,
        controller=args.controller,
        duration=args.duration,
        input_kind=args.input,
        port=args.port,
        html=args.html,
        mcap=args.mcap,
        foxglove_port=args.foxglove_port if args.foxglove else None,
    )
    return 0


def _cmd_study(args: argparse.Namespace) -> int:
    from maples_drake.apps.study import run_study

    run_study(
        args.study,
        args.participant,
        studies_dir=args.studies,
        resume=args.resume,
        host=args.host,
        port=args.port,
        token=args.token,
        input_kind=args.input,
        udp_port=args.udp_port,
    )
    return 0


def _cmd_study_report(args: argparse.Namespace) -> int:
    from maples_drake.evaluation.study_report import write_report

    report, _ = write_report(args.studies_dir, args.out)
    print(f"{report} (tidy tables trials.csv, answers.csv; figures/ beside it)")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from maples_drake.evaluation.markdown import summary
    from maples_drake.evaluation.numbers import safety_violations
    from maples_drake.evaluation.pipeline import evaluate

    out = args.out or ("out/evaluation_quick" if args.quick else "out/evaluation")
    numbers, out = evaluate(
        out,
        quick=args.quick,
        workers=args.workers,
        ray_address=args.ray,
        replay=args.replay,
        controllers=args.controller,
        scenario=args.scenario,
        only=args.experiment or None,
        replay_mcap=args.mcap,
    )
    print(summary(numbers, out))
    if safety_violations(numbers):
        print("maples-drake: safety check failed (see report.md)", file=sys.stderr)
        return 1
    return 0


def _cmd_send_poses(args: argparse.Namespace) -> int:
    from maples_drake.apps.send_poses import run

    return run(args)


def _checked(name: str) -> str:
    try:
        return controller_registry.check_spec(name)
    except InputError as error:
        raise InputError(str(error), source="arguments", field="--controllers") from None


def _cmd_soak(args: argparse.Namespace) -> int:
    from pathlib import Path

    from maples_drake.assembly.scenario import load_scenario
    from maples_drake.evaluation.soak import run_soak, summary

    controllers = list(args.controller or [])
    if args.controllers:
        controllers += [_checked(name.strip()) for name in args.controllers.split(",")]
    report = run_soak(
        load_scenario(args.scenario),
        hours=args.hours,
        controllers=tuple(dict.fromkeys(controllers)) or None,
        out=Path(args.out),
    )
    print(summary(report))
    return 0


def _cmd_export_policy(args: argparse.Namespace) -> int:
    from maples_drake.learning.onnx_export import export_policy, summary

    print(summary(export_policy(args.policy, args.onnx, float32=args.float32), args.policy))
    return 0


def make_parser() -> argparse.ArgumentParser:
    from maples_drake.evaluation.experiments import EXPERIMENTS as EXPERIMENT_NAMES

    parser = _Parser(prog="maples-drake", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    solve = commands.add_parser("solve", help="solve one MPC problem given as JSON")
    solve.add_argument("problem", help="PROBLEM.json")
    solve.set_defaults(run=_cmd_solve)

    simulate = commands.add_parser("simulate", help="simulate one episode of a scenario")
    simulate.add_argument("scenario", help="SCENARIO.yaml")
    _add_controller_argument(simulate, "the controller (default: the scenario's)", many=False)
    simulate.add_argument("--operator-csv", help="operator trajectory CSV (t,x,y,z) to replay")
    _add_bag_arguments(simulate, "a ROS bag (.bag, ROS 2 folder, .db3, .mcap) to replay")
    simulate.add_argument("--out", help="output directory (default out/<scenario>_<controller>)")
    simulate.add_argument(
        "--meshcat", action="store_true", help="show live in Meshcat, save replay"
    )
    simulate.add_argument("--html", help="write a self-contained Meshcat replay to this file")
    simulate.add_argument(
        "--mcap", action="store_true", help="also write OUT/episode.mcap (for Foxglove)"
    )
    simulate.set_defaults(run=_cmd_simulate)

    generate = commands.add_parser(
        "generate", help="Hamiltonian training data by Algorithm 1 into an .npz"
    )
    generate.add_argument("scenario", help="SCENARIO.yaml")
    generate.add_argument("--out", required=True, help="DATASET.npz to write")
    generate.add_argument("--demos", type=int, default=256, help="demonstrations (default 256)")
    generate.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    generate.add_argument(
        "--driver",
        choices=("fast", "diagram"),
        default="fast",
        help="batched point-mass loop (default) or the full Drake diagram",
    )
    generate.add_argument(
        "--alpha", type=float, default=1.0, help="MPC share of the behaviour policy (default 1)"
    )
    generate.add_argument("--policy", help="policy .npz of the behaviour policy (alpha < 1)")
    generate.add_argument(
        "--noise", type=float, default=0.0, help="state noise per control step, m (default 0)"
    )
    _add_format_arguments(generate, "whose samples are written")
    generate.add_argument("--quiet", action="store_true", help="no progress bar")
    generate.set_defaults(run=_cmd_generate)

    train = commands.add_parser("train", help="train the MAPLES policy by Algorithm 1")
    train.add_argument("scenario", help="SCENARIO.yaml")
    train.add_argument("--out", help="run directory (default out/train_<scenario>)")
    train.add_argument("--resume", action="store_true", help="continue from DIR/checkpoint.pt")
    train.add_argument("--minutes", type=float, help="wall-time budget of this call")
    train.add_argument("--seed", type=int, help="the run's one seed (default 0)")
    train.add_argument("--rounds", type=int, help="Algorithm 1 rounds")
    train.add_argument("--demos-per-round", type=int, help="demonstrations per round")
    train.add_argument("--steps-per-round", type=int, help="optimiser steps per round")
    train.add_argument("--export", help="also write the policy and its card here")
    train.add_argument(
        "--demos",
        nargs="+",
        metavar="PATH",
        help="operator recordings to train on: CSV files (t,x,y,z), ROS bags (.bag, ROS 2"
        " folders, .db3, .mcap; with --topic) or folders of them",
    )
    _add_bag_arguments(train, None)
    train.add_argument(
        "--synthetic-fraction",
        type=float,
        metavar="F",
        help="share of each round's demonstrations that are synthetic reaches, 0..1"
        " (default 0 with --demos: recordings only; 1 without)",
    )
    train.add_argument(
        "--max-goal-distance",
        type=float,
        metavar="M",
        help="a recording must end within this many metres of a goal (default 0.1)",
    )
    train.add_argument(
        "--no-gate", action="store_true", help="skip the full-diagram quality gate at the end"
    )
    _add_format_arguments(train, "trained")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(run=_cmd_train)

    input_monitor = commands.add_parser(
        "input-monitor",
        help="write the guarded policy's input monitor into a policy card, from a dataset",
    )
    input_monitor.add_argument("policy", help="POLICY.npz (its card POLICY.json is updated)")
    input_monitor.add_argument(
        "--dataset", required=True, help="DATASET.npz of `maples-drake generate` (its inputs)"
    )
    input_monitor.add_argument(
        "--quantile", type=float, default=0.9999, help="quantile of the threshold (0.9999)"
    )
    input_monitor.add_argument(
        "--margin", type=float, default=1.0, help="factor on that quantile (default 1)"
    )
    input_monitor.add_argument("--note", default="", help="how the dataset was made, recorded")
    input_monitor.set_defaults(run=_cmd_input_monitor)

    export_policy = commands.add_parser(
        "export-policy", help="write a policy .npz as an ONNX graph (for a C++ controller)"
    )
    export_policy.add_argument("policy", help="POLICY.npz")
    export_policy.add_argument(
        "--onnx", required=True, metavar="OUT.onnx", help="ONNX file to write"
    )
    export_policy.add_argument(
        "--float32", action="store_true", help="float32 graph (default float64, as numpy)"
    )
    export_policy.set_defaults(run=_cmd_export_policy)

    teleop = commands.add_parser(
        "teleop", help="drive the assisted robot live from the Meshcat page or a pose stream"
    )
    teleop.add_argument("scenario", help="SCENARIO.yaml")
    _add_controller_argument(teleop, "the controller (default: the scenario's)", many=False)
    teleop.add_argument(
        "--duration", type=float, default=0.0, help="simulated seconds (default: until Ctrl-C)"
    )
    teleop.add_argument(
        "--input",
        choices=("meshcat", "udp"),
        default="meshcat",
        help="keyboard/gamepad/sliders in the Meshcat page, or a UDP pose stream",
    )
    teleop.add_argument("--port", type=int, help="UDP port of --input udp (default: scenario's)")
    teleop.add_argument("--html", help="record the session as a self-contained replay here")
    teleop.add_argument(
        "--mcap", metavar="FILE", help="also write the session as an episode.mcap here (Foxglove)"
    )
    teleop.add_argument(
        "--foxglove",
        action="store_true",
        help="also stream the live loop to Foxglove (WebSocket on 127.0.0.1; needs foxglove-sdk)",
    )
    teleop.add_argument(
        "--foxglove-port",
        type=int,
        default=8765,
        help="port of --foxglove (default 8765; 0: any free port, printed)",
    )
    teleop.set_defaults(run=_cmd_teleop)

    study = commands.add_parser(
        "study", help="run one participant of a user study (STUDY.yaml) on a local web page"
    )
    study.add_argument("study", help="STUDY.yaml")
    study.add_argument("--participant", required=True, help="participant id, e.g. P07")
    study.add_argument("--resume", action="store_true", help="continue a participant's session")
    study.add_argument(
        "--studies", default="studies", help="participant folders (default studies/)"
    )
    study.add_argument(
        "--host", default="127.0.0.1", help="page address (default 127.0.0.1; others need a token)"
    )
    study.add_argument("--port", type=int, default=8700, help="page port (0: any free one)")
    study.add_argument(
        "--token", help="the page's token (default: random when --host is not local)"
    )
    study.add_argument(
        "--input",
        choices=("meshcat", "udp"),
        default="meshcat",
        help="page keys/gamepad or UDP poses",
    )
    study.add_argument("--udp-port", type=int, help="UDP port of --input udp (default: scenario's)")
    study.set_defaults(run=_cmd_study)

    study_report = commands.add_parser(
        "study-report", help="statistics, tidy tables and figures of a user study's participants"
    )
    study_report.add_argument("studies_dir", help="the folder of participant folders")
    study_report.add_argument("--out", help="output folder (default STUDIES_DIR/report)")
    study_report.set_defaults(run=_cmd_study_report)

    from maples_drake.apps.send_poses import add_arguments as add_send_poses_arguments

    send_poses = commands.add_parser(
        "send-poses", help="send an operator CSV as a UDP pose stream (loopback, for testing)"
    )
    add_send_poses_arguments(send_poses)
    send_poses.set_defaults(run=_cmd_send_poses)

    evaluate = commands.add_parser(
        "evaluate", help="the paper's experiments with every controller: report.md, metrics.json"
    )
    evaluate.add_argument("--out", help="output directory (default out/evaluation[_quick])")
    evaluate.add_argument("--quick", action="store_true", help="few episodes per experiment (CI)")
    evaluate.add_argument(
        "--scenario",
        help="pick-task SCENARIO.yaml whose robot, goals and operator the experiments use"
        " (default diagrams/pick_four_blocks.yaml; the packed goals run on its robot)",
    )
    evaluate.add_argument(
        "--workers", type=int, help="worker processes (default: every CPU of this process)"
    )
    evaluate.add_argument("--ray", metavar="ADDRESS", help="run on Ray (local, auto, ray://...)")
    evaluate.add_argument(
        "--replay",
        action="append",
        default=[],
        metavar="SELECTOR",
        help="also write a self-contained Meshcat replay of these episodes to OUT/replays/:"
        " EXPERIMENT/CONTROLLER/INDEX (operator index), any part * (e.g. noise/mpc/3,"
        " '*/policy/0' for the first of each experiment); repeatable",
    )
    evaluate.add_argument(
        "--mcap",
        action="store_true",
        help="with --replay, also write each replayed episode as an .mcap beside its replay",
    )
    _add_controller_argument(
        evaluate, "evaluate only these controllers, repeatable (default: every one)", many=True
    )
    evaluate.add_argument(
        "--experiment",
        action="append",
        default=[],
        metavar="NAME",
        help="run only these experiments, repeatable (default: every one): "
        + ", ".join(n for n in EXPERIMENT_NAMES if n != "computation"),
    )
    evaluate.set_defaults(run=_cmd_evaluate)

    soak = commands.add_parser("soak", help="hours of simulated teleoperation (a benchmark)")
    soak.add_argument("scenario", help="SCENARIO.yaml")
    soak.add_argument("--hours", type=float, default=1.0, help="simulated hours in all")
    _add_controller_argument(
        soak, "soak these controllers, repeatable (default: every one)", many=True
    )
    soak.add_argument(
        "--controllers", help="the same as a comma-separated list (default: every controller)"
    )
    soak.add_argument("--out", default="out/soak.json", help="report file (JSON)")
    soak.set_defaults(run=_cmd_soak)

    bench = commands.add_parser("bench", help="timing figures measured in one run")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=int, default=50, help="timed repeats per figure")
    bench.add_argument(
        "--markdown",
        metavar="PATH",
        help="also write the printed tables to this markdown file (e.g. docs/results/bench.md)",
    )
    bench.add_argument(
        "--only",
        metavar="SECTION[,SECTION]",
        help="run only these sections (mpc, realtime_factor, policy, ...); default: all",
    )
    _add_controller_argument(
        bench, "time the real-time factor of these, repeatable (default: every one)", many=True
    )
    bench.set_defaults(run=_cmd_bench)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A policy trained for another problem is one line on stderr, as an error is; other warnings
    as Python shows them."""
    from maples_drake.assembly.arguments import PolicyMismatchWarning

    if issubclass(category, PolicyMismatchWarning):
        print(f"maples-drake: warning: {message}", file=sys.stderr if file is None else file)
        return
    _python_show_warning(message, category, filename, lineno, file, line)


_python_show_warning = warnings.showwarning


def main(argv: Sequence[str] | None = None) -> int:
    warnings.showwarning = _show_warning
    try:
        args = make_parser().parse_args(argv)
        return args.run(args)
    except InputError as error:
        print(f"maples-drake: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
