"""The ``gazed`` command line: thin over the library, distinct exit codes, errors in one line.

Each command group is a module with ``register(subparsers)``, which adds its commands and
sets each one's ``handler``; :func:`main` parses, runs the handler and maps every
:class:`~gazed.errors.GazedError` to one line on stderr and its exit code.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import NoReturn

from gazed import __version__
from gazed.cli import (
    calibrate,
    check,
    client,
    config,
    demo,
    detect,
    keys,
    models,
    replay,
    service,
    simulate,
    study,
    tune,
)
from gazed.cli.options import Parser
from gazed.errors import EXIT_BAD_INPUT, EXIT_OK, GazedError, RobotError
from gazed.logs import configure_logging
from robot_adapters.base import AdapterError

# The order of `gazed --help`.
GROUPS = (
    replay,
    models,
    service,
    check,
    demo,
    client,
    calibrate,
    keys,
    tune,
    study,
    config,
    simulate,
    detect,
)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    args = _parser().parse_args(argv)
    configure_logging(args.log_level or "info")
    try:
        try:
            code: int = args.handler(args)
        except AdapterError as why:
            # robot_adapters imports nothing of gazed: its errors become gazed's here.
            raise RobotError(str(why)) from why
    except BrokenPipeError:  # before OSError, which it is
        # The reader went away (`gazed replay --json | head`): nothing of ours failed.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except GazedError as why:
        # One line each: a configuration's every bad key is a line of its own.
        for line in str(why).splitlines() or [""]:
            print(f"gazed {args.command}: {line}", file=sys.stderr)
        return why.exit_code
    except OSError as why:
        # The known file problems are GazedErrors where they happen; one that still gets
        # here (a permission, a full disk) is told in one line, with the exit code such
        # failures have always had.
        print(f"gazed {args.command}: {why}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return code


def entry() -> NoReturn:
    """The ``gazed`` console script."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Everything of ours is closed and flushed by now. qi's native threads can still abort
    # the interpreter's own teardown ("terminate called without an active exception",
    # naoqi.md), and the daemon's worker threads may still be in a robot call that nobody
    # waits for: leave without the teardown, with our exit code.
    os._exit(code)


def _parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="gazed",
        description="A robot-side service that notices, from the robot's RGB camera alone, "
        "when a person has finished reading a page on its tablet: the daemon (gazed run) with "
        "its live events, control socket and experimenter's console; gazed demo and a mock "
        "robot to try it without one; the tools to check a setup, calibrate, record, replay, "
        "simulate, tune and report a study.",
    )
    parser.add_argument("--version", action="version", version=f"gazed {__version__}")
    parser.add_argument(
        "--log-level",
        choices=["debug", "info", "warning", "error"],
        help="log level (default info; gazed run: logging.level)",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    for group in GROUPS:
        group.register(commands)
    return parser
