"""The ``maples-drake`` command line.

Each subcommand parses its arguments here and calls one function of the library. Bad input raises
:class:`maples_drake.errors.InputError`; it is printed as one line on stderr with exit code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from maples_drake.errors import InputError

CONTROLLERS = ("policy", "mpc", "teleop", "blend")


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: one line, exit 2
        raise InputError(message, source="arguments")


def _cmd_solve(args: argparse.Namespace) -> int:
    from maples_drake.problem_io import run_solve

    return run_solve(args.problem)


def _cmd_bench(args: argparse.Namespace) -> int:
    from maples_drake.bench import run_bench

    return run_bench(as_json=args.json, repeats=args.repeats)


def _cmd_simulate(args: argparse.Namespace) -> int:
    from maples_drake.runs import simulate_to_directory, summary

    _, metrics, out = simulate_to_directory(
        args.scenario,
        controller=args.controller,
        operator_csv=args.operator_csv,
        out_dir=args.out,
        meshcat=args.meshcat,
        html=args.html,
    )
    print(summary(metrics, out))
    return 0


def _cmd_teleop(args: argparse.Namespace) -> int:
    from maples_drake.teleop import run_teleop

    run_teleop(
        args.scenario,
        controller=args.controller,
        duration=args.duration,
        input_kind=args.input,
        port=args.port,
        html=args.html,
    )
    return 0


def _cmd_send_poses(args: argparse.Namespace) -> int:
    from maples_drake.tools.send_poses import run

    return run(args)


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="maples-drake", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    solve = commands.add_parser("solve", help="solve one MPC problem given as JSON (spec 7)")
    solve.add_argument("problem", help="PROBLEM.json")
    solve.set_defaults(run=_cmd_solve)

    simulate = commands.add_parser("simulate", help="simulate one episode of a scenario (spec 7)")
    simulate.add_argument("scenario", help="SCENARIO.yaml")
    simulate.add_argument("--controller", choices=CONTROLLERS, help="override the scenario's")
    simulate.add_argument("--operator-csv", help="operator trajectory CSV (t,x,y,z) to replay")
    simulate.add_argument("--out", help="output directory (default out/<scenario>_<controller>)")
    simulate.add_argument(
        "--meshcat", action="store_true", help="show live in Meshcat, save replay"
    )
    simulate.add_argument("--html", help="write a self-contained Meshcat replay to this file")
    simulate.set_defaults(run=_cmd_simulate)

    teleop = commands.add_parser(
        "teleop", help="drive the assisted robot live from the Meshcat page or a pose stream"
    )
    teleop.add_argument("scenario", help="SCENARIO.yaml")
    teleop.add_argument("--controller", choices=CONTROLLERS, help="override the scenario's")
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
    teleop.set_defaults(run=_cmd_teleop)

    from maples_drake.tools.send_poses import add_arguments as add_send_poses_arguments

    send_poses = commands.add_parser(
        "send-poses", help="send an operator CSV as a UDP pose stream (loopback, for testing)"
    )
    add_send_poses_arguments(send_poses)
    send_poses.set_defaults(run=_cmd_send_poses)

    bench = commands.add_parser("bench", help="timing figures measured in one run (spec 9)")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--repeats", type=int, default=50, help="timed repeats per figure")
    bench.set_defaults(run=_cmd_bench)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = make_parser().parse_args(argv)
        return args.run(args)
    except InputError as error:
        print(f"maples-drake: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
