"""Sends an operator CSV as a UDP pose stream, paced in real time: a stand-in for a VR bridge.

``maples-drake send-poses CSV [--port 5005] [--rate 50] [--speed 1] [--format json|binary]``
(or ``python -m maples_drake.apps.send_poses``; ``--operator-bag BAG --topic T`` sends a ROS bag's
recording instead, in the recording frame of ``--scenario``). The trajectory (an operator CSV,
``t,x,y,z``, docs/live.md)
is resampled at ``rate`` Hz by linear interpolation and each sample goes out as one datagram in
the format of :mod:`maples_drake.model.pose_stream`, with ``t`` = the sample's time since the CSV's first
row plus ``t0``. A CSV with a ``yaw`` column (``t,x,y,z,yaw``) sends the yaw too (interpolated
the short way round, radians): JSON ``"yaw"`` or the 40-byte binary format; a CSV with a ``grip``
column (after the yaw, if any) sends the grip command too (each sample's, held: JSON ``"grip"``
or the 48-byte binary format). Only loopback
destinations are accepted: this is a test tool for one machine.
"""

import argparse
import ipaddress
import socket
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from maples_drake.base.errors import InputError
from maples_drake.model.operators import OperatorTrajectory, read_operator_csv
from maples_drake.model.pose_stream import DEFAULT_PORT, LOOPBACK, encode_binary, encode_json

FORMATS = {"json": encode_json, "binary": encode_binary}


def check_loopback(host: str) -> str:
    """``host`` as an address if it is a loopback one; raises :class:`InputError` otherwise."""
    try:
        address = socket.gethostbyname(host)
    except OSError:
        raise InputError(f"cannot resolve host {host!r}", field="host") from None
    if not ipaddress.ip_address(address).is_loopback:
        raise InputError(f"{host!r} is not a loopback address (127.0.0.0/8)", field="host")
    return address


def pose_samples(
    trajectory: OperatorTrajectory, *, rate: float, t0: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """``(t (K,), p (K, 3))``: the trajectory resampled every ``1/rate`` s, times from ``t0``."""
    times = np.arange(0.0, trajectory.duration + 1e-9, 1.0 / rate)
    positions = np.asarray(trajectory.position_at(trajectory.start_time + times)).reshape(-1, 3)
    return times + t0, positions


def pose_yaws(trajectory: OperatorTrajectory, *, rate: float) -> np.ndarray | None:
    """(K,) the trajectory's yaw (rad) at the times of :func:`pose_samples`, or None when it has
    no yaw."""
    if not trajectory.has_yaw:
        return None
    times = np.arange(0.0, trajectory.duration + 1e-9, 1.0 / rate)
    return np.asarray(trajectory.yaw_at(trajectory.start_time + times), dtype=float)


def pose_grips(trajectory: OperatorTrajectory, *, rate: float) -> np.ndarray | None:
    """(K,) the trajectory's grip command at the times of :func:`pose_samples` (each the latest
    sample's, :meth:`OperatorTrajectory.grip_at`), or None when it has no grip."""
    if not trajectory.has_grip:
        return None
    times = np.arange(0.0, trajectory.duration + 1e-9, 1.0 / rate)
    return np.asarray(trajectory.grip_at(trajectory.start_time + times), dtype=float)


def send_poses(
    trajectory: OperatorTrajectory,
    *,
    host: str = LOOPBACK,
    port: int = DEFAULT_PORT,
    rate: float = 50.0,
    speed: float = 1.0,
    t0: float = 0.0,
    fmt: str = "json",
    sleep: Callable[[float], None] = time.sleep,
    clock: Callable[[], float] = time.monotonic,
) -> int:
    """Sends the trajectory (with its yaw and grip, if it has them) as pose datagrams, paced at ``speed`` ×
    real time; returns the count.

    Args:
        trajectory: the operator trajectory. host, port: the receiver (loopback only).
        rate: samples per second of trajectory time (Hz). speed: playback speed factor.
        t0: added to every sample time (s). fmt: "json" or "binary".
        sleep, clock: the pacing functions (tests pass fakes).
    """
    if not rate > 0.0:
        raise InputError(f"must be positive, got {rate}", field="rate")
    if not speed > 0.0:
        raise InputError(f"must be positive, got {speed}", field="speed")
    if fmt not in FORMATS:
        raise InputError(f"unknown format {fmt!r}; use one of {tuple(FORMATS)}", field="format")
    address = (check_loopback(host), int(port))
    encode = FORMATS[fmt]
    times, positions = pose_samples(trajectory, rate=rate, t0=t0)
    yaws = pose_yaws(trajectory, rate=rate)
    grips = pose_grips(trajectory, rate=rate)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        start = clock()
        for k, (t, p) in enumerate(zip(times, positions, strict=True)):
            wait = start + (t - t0) / speed - clock()
            if wait > 0.0:
                sleep(wait)
            yaw = None if yaws is None else float(yaws[k])
            grip = None if grips is None else float(grips[k])
            tx.sendto(encode(t, p, yaw, grip), address)
    return len(times)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="maples-drake send-poses", description=__doc__.splitlines()[0]
    )
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except InputError as error:
        print(f"send-poses: error: {error}", file=sys.stderr)
        return 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The command-line arguments (shared with ``maples-drake send-poses``)."""
    parser.add_argument("csv", nargs="?", help="operator trajectory CSV (t,x,y,z[,yaw][,grip])")
    parser.add_argument(
        "--operator-bag",
        metavar="BAG",
        help="send a ROS bag's recording instead (.bag, ROS 2 folder, .db3, .mcap; with --topic)",
    )
    parser.add_argument("--topic", metavar="T", help="the bag's topic of the operator pose")
    parser.add_argument(
        "--child-frame", metavar="F", help="the operator's child frame on a TFMessage topic"
    )
    parser.add_argument(
        "--scenario",
        metavar="SCENARIO.yaml",
        help="with --operator-bag: the recording frame (operator.frame) and yaw mode from here"
        " (default: the bag's frame is W, no yaw)",
    )
    parser.add_argument("--host", default=LOOPBACK, help="receiver address (loopback only)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help="receiver UDP port")
    parser.add_argument("--rate", type=float, default=50.0, help="samples per second (Hz)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed factor")
    parser.add_argument("--t0", type=float, default=0.0, help="added to every sample time (s)")
    parser.add_argument("--format", choices=tuple(FORMATS), default="json", help="datagram format")


def read_trajectory(args: argparse.Namespace) -> OperatorTrajectory:
    """The recording the arguments name: the CSV, or the bag (``--operator-bag``, ``--topic``,
    ``--child-frame``; the frame and yaw mode of ``--scenario``, else W and no yaw)."""
    bag = getattr(args, "operator_bag", None)
    if bool(args.csv) == bool(bag):
        raise InputError("give an operator CSV or --operator-bag (one of them)", source="arguments")
    if not bag:
        if args.topic or args.scenario:
            raise InputError("--topic and --scenario go with --operator-bag", source="arguments")
        return read_operator_csv(Path(args.csv))
    if not args.topic:
        raise InputError("--operator-bag needs --topic", source="arguments")
    if args.scenario:
        from maples_drake.assembly.diagram import read_scenario_bag
        from maples_drake.assembly.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        return read_scenario_bag(scenario, bag, topic=args.topic, child_frame=args.child_frame)
    from maples_drake.model.bags import read_operator_bag

    return read_operator_bag(bag, args.topic, child_frame=args.child_frame or "")


def run(args: argparse.Namespace) -> int:
    trajectory = read_trajectory(args)
    count = send_poses(
        trajectory,
        host=args.host,
        port=args.port,
        rate=args.rate,
        speed=args.speed,
        t0=args.t0,
        fmt=args.format,
    )
    print(f"sent {count} poses to {args.host}:{args.port}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
