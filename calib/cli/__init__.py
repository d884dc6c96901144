"""The `robocal` command line: one sub-command per step of the calibration pipeline.

Each command group is one module of this package (model, simulate, board, check, identify, select, importers,
report) that registers its sub-commands with :func:`command` when imported; the workbench adds `serve`
from app.cli, so that calib never imports app. An argument builder runs only for the sub-command
named on the command line, so `robocal --help` does not import the numerical libraries.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Callable, Sequence

from calib.errors import CalibrationError

Command = Callable[[argparse.Namespace], int]
ArgumentBuilder = Callable[[argparse.ArgumentParser], None]
#: The command groups, in the pipeline's order (the order `robocal --help` lists their sub-commands).
COMMAND_MODULES = ("simulate", "model", "board", "camera", "measure", "identify", "check", "select", "importers",
                   "report", "handeye", "compensate")
_COMMANDS: dict[str, tuple[Command, ArgumentBuilder, str]] = {}


def command(name: str, help_text: str) -> Callable[[ArgumentBuilder], Callable[[Command], Command]]:
    """Register a sub-command: decorate its argument builder, then its body."""
    def with_args(add_args: ArgumentBuilder) -> Callable[[Command], Command]:
        def with_body(body: Command) -> Command:
            _COMMANDS[name] = (body, add_args, help_text)
            return body
        return with_body
    return with_args


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    """The parser for `argv`: every sub-command with its help, and the arguments of the one `argv` names
    only (building them imports the numerical libraries, half a second for all of them)."""
    for module in COMMAND_MODULES:  # importing a command module registers its sub-commands
        importlib.import_module(f"calib.cli.{module}")
    parser = argparse.ArgumentParser(prog="robocal", description="Camera-aided robot calibration workbench")
    parser.add_argument("-v", "--verbose", action="store_true", help="log progress details")
    sub = parser.add_subparsers(dest="command", required=True)
    named = next((a for a in argv if a in _COMMANDS), None)
    for name, (_, add_args, help_text) in _COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if name == named:
            add_args(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(message)s")
    body = _COMMANDS[args.command][0]
    try:
        return body(args)
    except CalibrationError as exc:
        print(f"robocal {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"robocal {args.command}: cancelled", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and closed early: not an error of ours
        sys.stderr.close()
        return 0
