"""``gazed mock-robot`` and ``gazed run``; process-level signal handling lives
with the run command (:func:`serve`)."""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING

import structlog

from gazed.cli.options import Subparsers, config_options, non_negative, positive
from gazed.config import load_config
from gazed.errors import (
    EXIT_OK,
    DependencyError,
    OutputError,
    UsageError,
    VideoError,
)
from gazed.logs import configure_logging

if TYPE_CHECKING:
    # Imported where used: every command loads this module, and only run and demo need the
    # daemon (with the vision path and the robot adapters behind it).
    from gazed.service.daemon import Daemon

log = structlog.get_logger("gazed")
# The stop's log events have always been the daemon's own.
daemon_log = structlog.get_logger("gazed.daemon")


def register(commands: Subparsers) -> None:
    """Add ``gazed mock-robot`` and ``gazed run``."""
    mock = commands.add_parser(
        "mock-robot",
        help="a NAOqi-speaking fake Pepper (a real qi server)",
        description="Serve ALVideoDevice (frames from --video), ALTabletService, "
        "ALTextToSpeech and ALMemory over NAOqi until SIGINT or SIGTERM; log every call as "
        "a JSON line. Needs qi: pip install 'gazed[pepper]'.",
    )
    mock.add_argument(
        "--listen", default="tcp://127.0.0.1:9559", help="the NAOqi address (default %(default)s)"
    )
    mock.add_argument("--video", type=Path, required=True, help="a video file or image folder")
    mock.add_argument("--fps", type=positive, default=10.0, help="camera rate (10)")
    mock.add_argument("--log", type=Path, help="append every call as a JSON line here")
    mock.add_argument("--seconds-per-word", type=non_negative, default=0.3, help="speech (0.3)")
    mock.add_argument("--close-after", type=positive, help="fault: close after S seconds")
    mock.add_argument("--stall-after", type=non_negative, help="fault: stall frames after S s")
    mock.add_argument("--wrong-size", action="store_true", help="fault: half-size images")
    mock.set_defaults(handler=_mock_robot)

    run = commands.add_parser(
        "run",
        help="the daemon",
        description="Serve: capture, inference, the core, the robot, events, tablet pages and "
        "recordings. SIGTERM or SIGINT stops it cleanly within 5 s.",
    )
    config_options(run)
    run.add_argument(
        "--once", action="store_true", help="run one session at start-up and exit when it ends"
    )
    run.set_defaults(handler=_run)


def serve(daemon: Daemon) -> int:
    """Run the daemon until it stops, with SIGTERM and SIGINT as a clean stop.

    A second SIGINT forces the exit; so does a shutdown that overruns :data:`SHUTDOWN_S`
    (a robot call that never returns must not keep systemd waiting). The caller should
    leave with ``os._exit`` afterwards: worker threads may still be in robot calls.
    """
    from gazed.service.daemon import SHUTDOWN_S

    async def main() -> int:
        loop = asyncio.get_running_loop()
        signals: list[int] = []

        def on_signal(number: int) -> None:
            signals.append(number)
            if len(signals) > 1 and number == signal.SIGINT:
                daemon_log.warning("second SIGINT: forced exit")
                os._exit(130)
            if len(signals) == 1:
                daemon_log.info("stopping", signal=signal.Signals(number).name)
                force = threading.Timer(SHUTDOWN_S, os._exit, (1,))
                force.daemon = True
                force.start()
            daemon.request_stop()

        for number in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(number, on_signal, number)
        return await daemon.run()

    loop = asyncio.new_event_loop()
    try:
        return loop.run_until_complete(main())
    finally:
        # Not asyncio.run: it would wait, without a bound, for robot calls still running in
        # worker threads (a sentence being said, a call to a robot that went away).
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()


def _run(args: argparse.Namespace) -> int:
    from gazed.service.daemon import Daemon

    config = load_config(args.config, args.overrides)
    if args.log_level is None:
        json_output = {"auto": None, "json": True, "console": False}[config.logging.format]
        configure_logging(config.logging.level, json_output=json_output)
    return serve(Daemon(config, once=args.once))


def _mock_robot(args: argparse.Namespace) -> int:
    try:
        from robot_adapters.call_log import CallLog
        from robot_adapters.mock_robot import Faults, MockRobot, load_frames
    except ImportError:
        raise DependencyError("gazed mock-robot needs qi: pip install 'gazed[pepper]'") from None
    try:
        frames = load_frames(args.video)
    except ValueError as why:
        raise VideoError(f"--video {why}") from None
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    try:
        log_file = args.log.open("a", encoding="utf-8") if args.log else None
    except OSError as why:
        raise OutputError(f"--log {args.log}: cannot append to it: {why.strerror}") from None
    faults = Faults(args.close_after, args.stall_after, args.wrong_size)
    robot = MockRobot(
        frames,
        fps=args.fps,
        log=CallLog(log_file),
        faults=faults,
        seconds_per_word=args.seconds_per_word,
        tablet_loads=True,
    )
    try:
        try:
            url = robot.start(args.listen)
        except RuntimeError as why:
            raise UsageError(f"--listen {args.listen}: cannot listen ({why})") from None
        log.info("mock robot listening", url=url, frames=len(frames), fps=args.fps)
        stop.wait()
    finally:
        # Close every qi session before the interpreter exits, or qi may abort it.
        robot.close()
        if log_file is not None:
            log_file.close()
    # qi's native threads can still abort the interpreter's own teardown ("terminate
    # called without an active exception", naoqi.md): everything is closed and flushed,
    # so leave without it.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(EXIT_OK)
