"""RobotMDM command line: one subcommand per user task, each a thin wrapper over a library call.

User errors (bad paths, corrupt files, invalid arguments) print one line on stderr and exit with
status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

COMMANDS: dict[str, Callable[[argparse.Namespace], int | None]] = {}


def command(name: str):
    def register(fn):
        COMMANDS[name] = fn
        return fn

    return register


class _Parser(argparse.ArgumentParser):
    """argparse that reports errors as one line with exit status 2 (argparse's own convention)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


# ----------------------------------------------------------------------------------------------
# robot
# ----------------------------------------------------------------------------------------------
@command("robot info")
def _robot_info(args: argparse.Namespace) -> int:
    from robotmdm.robot.info import robot_info_text

    print(robot_info_text(args.mjcf))
    return 0


def _add_robot(sub) -> None:
    p = sub.add_parser("robot", help="the robot description")
    s = p.add_subparsers(dest="robot_cmd", required=True, parser_class=_Parser)
    info = s.add_parser("info", help="DoFs, joint limits, actuators, mass, height")
    info.add_argument("--mjcf", default=None, help="MJCF file (default: the shipped biped)")


# ----------------------------------------------------------------------------------------------
# parser and entry point
# ----------------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="robotmdm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser)
    _add_robot(sub)
    return parser


def _command_name(args: argparse.Namespace) -> str:
    name = args.cmd
    nested = getattr(args, f"{args.cmd}_cmd", None)
    return f"{name} {nested}" if nested else name


def main(argv: list[str] | None = None) -> int:
    from robotmdm.robot.errors import InputError

    args = build_parser().parse_args(argv)
    try:
        code = COMMANDS[_command_name(args)](args)
    except InputError as err:
        print(f"robotmdm: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("robotmdm: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
