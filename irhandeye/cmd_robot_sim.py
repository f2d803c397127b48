"""``handeye robot-sim --trajectory ROBOT.csv [--hold SECONDS] [--host 127.0.0.1] [--rate 125] [--loop]``.

Serves a recorded robot trajectory over RTDE (protocol version 2, port
30004) the way a Universal Robots controller does, so that ``ur://HOST``
sources (``handeye record``/``calibrate``) and any ``ur_rtde`` client can be
dry-run without a robot. With ``--hold`` the CSV is a stop-and-go log, served
standing still that long at each station (``robot.rtde_server.hold_trajectory``),
so that ``record --mode stopgo`` over the session's images takes one frame per
station. Runs until interrupted (Ctrl-C) or ``--duration``.
"""

from __future__ import annotations

from irhandeye.calib.errors import HandeyeError

import argparse
import sys

#: Longest --duration, seconds (11.6 days); without --duration the server runs until Ctrl-C.
MAX_DURATION = 1e6

HELP = "serve a robot.csv trajectory over RTDE like a UR controller (dry runs without a robot)"


def _segment(text: str) -> tuple[float, float]:
    import math

    try:
        a, b = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T_START:T_END in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise argparse.ArgumentTypeError(f"expected finite seconds T_START:T_END, got {text!r}")
    if not b > a:
        raise argparse.ArgumentTypeError(f"expected T_START < T_END, got {text!r}")
    return a, b


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--trajectory", metavar="ROBOT.csv",
                     help="robot.csv to serve (header t,x,y,z,rx,ry,rz)")
    src.add_argument("--generate", type=float, metavar="SECONDS",
                     help="serve a generated smooth trajectory of this duration instead")
    parser.add_argument("--hold", type=float, default=None, metavar="SECONDS",
                        help="with --trajectory: a stop-and-go robot.csv, served standing still SECONDS at each "
                             "station (1 s at the first) and moving to the next in 0.06 s (a dry run of record "
                             "--mode stopgo over the session's images)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1; any 127.0.0.x works locally)")
    parser.add_argument("--port", type=int, default=30004, help="TCP port (default 30004, the one ur_rtde uses)")
    parser.add_argument("--rate", type=float, default=125.0,
                        help="controller rate in Hz: 125 (CB3) or 500 (e-Series) (default 125)")
    parser.add_argument("--loop", action="store_true",
                        help="start the trajectory again at its end (default: hold the last pose)")
    parser.add_argument("--resample", action="store_true",
                        help="interpolate the CSV on a grid at --rate instead of serving one row per tick")
    parser.add_argument("--protective-stop", type=_segment, action="append", default=[], metavar="T0:T1",
                        help="report safety_mode 3 (protective stop) for T0 <= t < T1 (repeatable)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="stop serving after this many seconds (default: until Ctrl-C)")
    parser.add_argument("--quiet", action="store_true", help="do not log connections on stderr")
    faults = parser.add_argument_group("fault injection (to test a client's error handling)")
    faults.add_argument("--drop-after", type=int, default=None, metavar="K",
                        help="close the first connection after K data packages")
    faults.add_argument("--stall-after", type=int, default=None, metavar="K",
                        help="stop sending on the first connection after K data packages, keeping it open")
    faults.add_argument("--silent", action="store_true", help="accept connections and never answer")


def run(args: argparse.Namespace) -> int:
    import threading

    from irhandeye.robot.rtde_server import (MAX_RATE, MAX_ROWS, RTDEServer, ServedTrajectory, ServerConfig,
                                             hold_trajectory)

    if not (args.rate > 0 and args.rate <= MAX_RATE):  # also refuses nan and inf
        raise HandeyeError(f"--rate: expected a controller rate in (0, {MAX_RATE:g}] Hz (125 for a CB3, "
                           f"500 for an e-Series), got {args.rate:g}")
    if args.generate is not None and args.generate > 0 and args.generate * args.rate < 1:
        raise HandeyeError(f"--generate: {args.generate:g} s at --rate {args.rate:g} Hz is less than one pose")
    if args.generate is not None and not (args.generate > 0 and args.generate * args.rate <= MAX_ROWS):
        raise HandeyeError(f"--generate: expected a duration in (0, {MAX_ROWS / args.rate:g}] s at --rate "
                           f"{args.rate:g} (at most {MAX_ROWS} poses; --loop serves it for ever), "
                           f"got {args.generate:g}")
    if args.duration is not None and not (args.duration > 0 and args.duration <= MAX_DURATION):
        raise HandeyeError(f"--duration: expected seconds in (0, {MAX_DURATION:g}] (leave it out to serve until "
                           f"Ctrl-C), got {args.duration:g}")
    if args.hold is not None:
        if args.trajectory is None:
            raise HandeyeError("--hold: only with --trajectory (a stop-and-go robot.csv)")
        if args.resample:
            raise HandeyeError("--hold: not with --resample (the held trajectory is made at --rate)")
        if not (args.hold > 0 and args.hold * args.rate <= MAX_ROWS):
            raise HandeyeError(f"--hold: expected seconds in (0, {MAX_ROWS / args.rate:g}] at --rate "
                               f"{args.rate:g}, got {args.hold:g}")
    if not 0 < args.port < 65536:
        raise HandeyeError(f"--port: expected a TCP port in 1..65535, got {args.port}")
    if not args.host.strip():  # "" would listen on every interface of the machine
        raise HandeyeError("--host: expected an address to listen on (such as 127.0.0.1), got an empty one")
    import socket

    try:
        socket.getaddrinfo(args.host, args.port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise HandeyeError(f"--host: {args.host!r} is not an address of this machine's network "
                           f"({getattr(exc, 'strerror', None) or exc})") from None
    for name in ("drop_after", "stall_after"):
        value = getattr(args, name)
        if value is not None and value < 0:
            raise HandeyeError(f"--{name.replace('_', '-')}: expected a number of packages >= 0, got {value}")
    config = ServerConfig(host=args.host, port=args.port, rate=args.rate, loop=args.loop,
                          drop_after=args.drop_after, stall_after=args.stall_after, silent=args.silent)
    stops = tuple(args.protective_stop)
    note = ""
    if args.hold is not None:
        t, vec = hold_trajectory(args.trajectory, rate=args.rate, hold=args.hold)
        trajectory = ServedTrajectory.from_arrays(t, vec, protective_stops=stops)
        what = f"{len(trajectory)} poses holding each station of {args.trajectory} for {args.hold:g} s"
    elif args.trajectory is not None:
        trajectory = ServedTrajectory.from_csv(args.trajectory, rate=args.rate if args.resample else None,
                                               protective_stops=stops)
        what = f"{len(trajectory)} poses from {args.trajectory}"
        steps = [b - a for a, b in zip(trajectory.t[:-1], trajectory.t[1:])]
        steps = sorted(x for x in steps if x > 0)
        if not args.resample and steps:
            step = steps[len(steps) // 2]
            if abs(step * args.rate - 1.0) > 0.1:
                note = (f"robot-sim: note: {args.trajectory} has a median step of {step:.4g} s, not "
                        f"1/{args.rate:g} s: its time runs faster or slower than real time at one row per tick "
                        "(--resample serves it in real time)")
    else:
        trajectory = ServedTrajectory.generated(args.generate, args.rate, protective_stops=stops)
        what = f"a generated {args.generate:g} s trajectory ({len(trajectory)} poses)"

    def log(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    server = RTDEServer(trajectory, config, log=log)
    server.bind()
    span = f"t={trajectory.t[0]:.3f}..{trajectory.t[-1]:.3f} s"
    print(f"robot-sim: serving {what} ({span}) at {args.rate:g} Hz on {args.host}:{args.port}"
          f"{' in a loop' if args.loop else ''} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    if note:
        print(note, file=sys.stderr, flush=True)
    if args.duration is not None:
        timer = threading.Timer(args.duration, server.stop)
        timer.daemon = True
        timer.start()
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        server.stop()
        print("robot-sim: stopped", file=sys.stderr)
    return 0
