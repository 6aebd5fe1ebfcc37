"""``gazed demo``: the mock robot, the daemon and a simulated participant, in closed loop.

The mock robot is a real NAOqi server on loopback and the daemon talks to it through the
Pepper adapter, exactly as to a robot. The participant watches the mock's tablet and a
scripted estimator answers for them (:mod:`gazed.study.scripted`). With a model file the
real vision path runs instead, on the mock robot's video. The calibration check runs first
(``calibration.at_start``), and its summary is printed before the session.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gazed.cli.options import Subparsers, config_options, non_negative, positive
from gazed.cli.service import serve
from gazed.config import load_config
from gazed.core.pages import Reason
from gazed.errors import DependencyError, VideoError
from gazed.logs import configure_logging
from gazed.study.scripted import participant_for
from gazed.vision.estimator import Image

SYNTHETIC_FRAMES = 10


def register(commands: Subparsers) -> None:
    """Add ``gazed demo``."""
    demo = commands.add_parser(
        "demo",
        help="mock robot + daemon + simulated participant: no robot, no weights, no network",
        description="Start a mock Pepper on loopback, the daemon against it, and a simulated "
        "participant who reads the pages the robot shows; run the calibration check, then "
        "the session, and print the check's summary and the session's timeline. With "
        "--model the real vision path runs on the mock robot's video instead. Needs qi: "
        "pip install 'gazed[pepper]'.",
    )
    config_options(demo)
    demo.add_argument("--model", type=Path, help="an L2CS ONNX model: run the vision path")
    demo.add_argument("--video", type=Path, help="the mock robot's camera (default: synthetic)")
    demo.add_argument("--seed", type=int, default=1, help="the participant's seed (1)")
    demo.add_argument(
        "--reading-s", type=positive, default=4.0, help="mean reading time per page (4)"
    )
    demo.add_argument(
        "--seconds-per-word", type=non_negative, default=0.08, help="robot speech (0.08)"
    )
    demo.set_defaults(handler=_demo)


def _demo(args: argparse.Namespace) -> int:
    from gazed.service.daemon import Daemon

    try:
        from robot_adapters.mock_robot import CallLog, MockRobot, load_frames
    except ImportError:
        raise DependencyError("gazed demo needs qi: pip install 'gazed[pepper]'") from None
    import qi

    qi.logging.setLevel(qi.logging.WARNING)  # the timeline, not qi's service registrations
    if args.log_level is None:
        configure_logging("warning")
    base = load_config(args.config, args.overrides)
    estimator = None
    if args.model is None:
        estimator = participant_for(base, seed=args.seed, reading_s=args.reading_s)
    try:
        frames = load_frames(args.video) if args.video else synthetic_frames()
    except ValueError as why:
        raise VideoError(f"--video {why}") from None
    robot = MockRobot(
        frames,
        fps=10.0,
        log=CallLog(listener=None if estimator is None else estimator.robot_did),
        seconds_per_word=args.seconds_per_word,
    )
    url = robot.start("tcp://127.0.0.1:0")
    try:
        demo_keys = [
            "robot.adapter=pepper",
            f"robot.url={json.dumps(url)}",
            "calibration.at_start=true",
        ]
        if args.model is not None:
            demo_keys.append(f"model.path={json.dumps(str(args.model))}")
        else:
            demo_keys.append("face.detector=none")  # the scripted estimator needs no face
        config = load_config(args.config, [*args.overrides, *demo_keys])
        who = (
            "the participant reads each page, then looks at the robot"
            if estimator is not None
            else f"the vision path runs {args.model} on the mock robot's camera"
        )
        print(f"mock robot at {url}; {who}")
        timeline = Timeline(sys.stdout)
        daemon = Daemon(config, once=True, estimator=estimator, listeners=[timeline])

        def tablet_url() -> str:  # asked once the daemon runs: its page server is up then
            return daemon.pages.tablet_url()

        timeline.tablet_url = tablet_url
        code = serve(daemon)
        for session in daemon.finished_sessions:
            turns = session.advances[:-1]
            by_gaze = sum(a.reason == Reason.GAZE for a in turns)
            where = "" if session.recorder is None else f"; recording: {session.recorder.folder}"
            print(f"{by_gaze} of {len(turns)} turns by gaze{where}")
        return code
    finally:
        robot.close()


def synthetic_frames(width: int = 640, height: int = 480) -> list[Image]:
    """Camera frames for the mock robot when there is no video (the scripted estimator
    does not look at them)."""
    frames: list[Image] = []
    ramp = np.linspace(40, 200, width, dtype=np.float32)
    for i in range(SYNTHETIC_FRAMES):
        grey = np.clip(ramp + 4 * i, 0, 255).astype(np.uint8)
        frames.append(
            np.ascontiguousarray(np.broadcast_to(grey[None, :, None], (height, width, 3)))
        )
    return frames


class Timeline:
    """Prints the session as it happens: the calibration check's summary, pages shown,
    state changes, advances."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self._start: float | None = None
        self.tablet_url: Callable[[], str] | None = None
        """Where a browser can watch the tablet (its URL carries the page server's key)."""

    def __call__(self, topic: str, payload: Mapping[str, Any]) -> None:
        """An event listener (see :meth:`gazed.service.events.EventPublisher.listen`)."""
        t = payload.get("t")
        if topic == "calibration":
            self._calibration(payload)
            return
        if topic not in {"page", "state", "session"}:
            return
        if topic == "session" and payload.get("event") == "started":
            self._out.write(f"session {payload['session']}: {payload.get('pages')} pages\n")
            self._out.flush()
            return
        if t is None:
            return
        if self._start is None:
            self._start = float(t)
        at = f"{float(t) - self._start:7.2f} s"
        if topic == "page":
            what = f"page {payload['page']} {payload['event']}"
            if payload.get("reason"):
                what += f" by {payload['reason']}"
        elif topic == "state":
            what = f"page {payload['page']}: {payload['from']} -> {payload['to']}"
        else:
            what = f"session {payload.get('event')} ({payload.get('reason')})"
        self._out.write(f"{at}  {what}\n")
        self._out.flush()

    def _calibration(self, payload: Mapping[str, Any]) -> None:
        from gazed.core.calibration import describe

        event = payload.get("event")
        if event == "started":
            lines = ["calibration check: the robot asks for a look at its eyes, then at its tablet"]
            if self.tablet_url is not None:  # the first event: the page server is up
                lines.insert(0, f"watch the tablet in a browser: {self.tablet_url()}")
        elif event == "finished":
            lines = ["calibration check:", *(f"  {line}" for line in describe(payload))]
        else:
            lines = [f"{payload.get('error')}; the session goes on without it"]
        self._out.write("".join(f"{line}\n" for line in lines))
        self._out.flush()
