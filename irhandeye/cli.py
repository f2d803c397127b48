"""``handeye`` command line: one parser, one subcommand per module.

Each subcommand lives in ``handeye/cmd_<name>.py`` and defines ``HELP`` (one
line), ``add_arguments(parser)`` and ``run(args) -> int``. Command modules
import only the standard library at module level; the pipeline stages are
imported inside ``run`` so that ``handeye --help`` stays fast.

Errors (evo's ``KNOWN_EXCEPTIONS`` is the model): a
:class:`calib.errors.HandeyeError` (bad input, raised where input is checked)
or an ``OSError`` (a file that cannot be opened, an unreachable robot, a full
disk) that reaches this level is a known error. It is printed as one line on
stderr and the exit status is 2. Anything else, a ``ValueError`` from numpy
included, is a bug: one line too, exit status 1, and the traceback with
``--debug`` (or ``HANDEYE_DEBUG=1``).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

#: (subcommand, module) in the order ``handeye --help`` lists them.
COMMANDS = (
    ("track", "irhandeye.cmd_track"),
    ("solve", "irhandeye.cmd_solve"),
    ("replay", "irhandeye.cmd_replay"),
    ("record", "irhandeye.cmd_record"),
    ("calibrate", "irhandeye.cmd_calibrate"),
    ("marker", "irhandeye.cmd_marker"),
    ("plan", "irhandeye.cmd_plan"),
    ("simulate", "irhandeye.cmd_simulate"),
    ("render", "irhandeye.cmd_render"),
    ("rig", "irhandeye.cmd_rig"),
    ("robot-sim", "irhandeye.cmd_robot_sim"),
    ("report", "irhandeye.cmd_report"),
)


class _Parser(argparse.ArgumentParser):
    """argparse with the tool's error format: one line, ``handeye CMD: error: ...`` (no usage block)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())} (see {self.prog} --help)\n")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """Build the ``handeye`` parser with every available subcommand.

    With ``command``, only that subcommand gets its options (the others are
    listed with their help line): the parser a run needs, in a tenth of the
    time of every subcommand's ~200 options."""
    from irhandeye import __version__

    parser = _Parser(
        prog="handeye",
        description="Online hand-eye calibration of a stereo IR camera on a robot gripper.",
    )
    parser.add_argument("--version", action="version", version=f"handeye {__version__}")
    parser.add_argument("--debug", action="store_true",
                        help="show the traceback of an error (also HANDEYE_DEBUG=1)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module_name in COMMANDS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        if command is None or command == name:
            module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``handeye`` with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    from irhandeye.calib.errors import HandeyeError

    argv = sys.argv[1:] if argv is None else list(argv)
    # the subcommand: the first word that is not an option (handeye's own options take no value)
    parser = build_parser(next((a for a in argv if not a.startswith("-")), None))
    args, extra = parser.parse_known_args(argv)
    if extra:  # name the subcommand whose options they are not (argparse names only "handeye")
        print(f"handeye {args.command}: error: unrecognized arguments: {' '.join(extra)} "
              f"(see handeye {args.command} --help)", file=sys.stderr)
        return 2
    debug = args.debug or bool(os.environ.get("HANDEYE_DEBUG"))
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print(f"handeye {args.command}: interrupted", file=sys.stderr)
        return 130
    except (HandeyeError, OSError) as exc:
        if debug:
            raise
        print(f"handeye {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except Exception as exc:  # a bug: still one line unless debugging
        if debug:
            raise
        print(
            f"handeye {args.command}: internal error: {type(exc).__name__}: {_one_line(exc)}"
            " (--debug shows the traceback)",
            file=sys.stderr,
        )
        return 1


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    return " ".join(text.split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
