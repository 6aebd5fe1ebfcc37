"""``gazed mock-robot``, ``gazed run`` and ``gazed check``; process-level signal handling lives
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
    EXIT_FAILED,
    EXIT_OK,
    ConfigError,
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
    """Add ``gazed mock-robot``, ``gazed run`` and ``gazed check``."""
    mock = commands.add_parser(
        "mock-robot",
        help="a NAOqi-speaking fake Pepper (a real qi server)",
        description="Serve ALVideoDevice (frames from --video), ALTabletService, "
        "ALTextToSpeech and ALMemory over NAOqi until SIGINT or SIGTERM; log every call as "
        "a JSON line. Needs qi: pip install 'gazed[pepper]'.",
    )
    mock.add_argument("--listen", default="tcp://127.0.0.1:9559", help="the NAOqi address")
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

    check = commands.add_parser(
        "check",
        help="validate a config, the model files and that the robot answers",
        description="Load the configuration, the scenario, the model and face detector, check "
        "that recording.dir is writable with recording.min_free_mb free, and "
        "connect to the robot once; start no session. Exit 0 when all is well, 1 when the "
        "robot does not answer, 2 for a bad configuration or model.",
    )
    config_options(check)
    check.set_defaults(handler=_check)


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


def _check(args: argparse.Namespace) -> int:
    from gazed.record.writer import check_room
    from gazed.service.robot import adapter_from_config
    from gazed.service.scenario_folder import load_scenario
    from gazed.vision.estimator import estimator_from_config
    from robot_adapters.base import AdapterError

    config = load_config(args.config, args.overrides)
    scenario = load_scenario(config.scenario.path)
    print(f"ok    scenario: {scenario.title!r}, {len(scenario.pages)} pages in {scenario.root}")
    if config.recording.dir:
        check_room(Path(config.recording.dir), config.recording.min_free_mb)
        print(f"ok    recording: {config.recording.dir} writable, room enough")
    if config.robot.adapter == "file" and not config.robot.video:
        raise ConfigError('robot.adapter = "file" needs robot.video (a video file or folder)')
    estimator = estimator_from_config(config)
    print(f"ok    model: {config.model.path} on {estimator.provider}")
    robot = adapter_from_config(config)

    async def reach() -> str | None:
        try:
            await asyncio.wait_for(robot.connect(), config.robot.connect_timeout_s + 1.0)
        except AdapterError as why:
            return str(why)
        except TimeoutError:
            return f"no answer within {config.robot.connect_timeout_s:g} s"
        finally:
            await robot.close()
        return None

    problem = asyncio.run(reach())
    if problem is not None:
        print(f"FAIL  robot ({config.robot.adapter}): {problem}")
        return EXIT_FAILED
    print(f"ok    robot: {config.robot.adapter} answers")
    return EXIT_OK


def _mock_robot(args: argparse.Namespace) -> int:
    try:
        from robot_adapters.mock_robot import CallLog, Faults, MockRobot, load_frames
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
