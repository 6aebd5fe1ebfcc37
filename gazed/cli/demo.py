"""``gazed demo``: the mock robot, the daemon and a simulated participant, in closed loop.

The daemon talks to the mock robot (a real NAOqi server on loopback) through the Pepper
adapter, exactly as to a robot; a scripted estimator answers for the participant
(:mod:`gazed.study.scripted`), or, with a model file, the real vision path runs on the mock's
video. The calibration check runs first (docs/calibration.md); the README says the rest.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import shutil
import sys
import tempfile
import threading
import urllib.request
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from gazed.cli.options import Subparsers, config_options, non_negative, positive, typed
from gazed.cli.service import serve
from gazed.config import Config, load_config
from gazed.core.pages import Reason
from gazed.errors import DependencyError, VideoError
from gazed.logs import configure_logging
from gazed.service.bus import payloads
from gazed.service.bus.events import Event, Topic
from gazed.study.scripted import page_of, participant_for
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
    demo.add_argument(
        "--condition",
        choices=["gaze", "button"],
        help="the session's condition (scenario.mode); in button, the participant presses "
        "the tablet's button once they have read each page",
    )
    demo.add_argument(
        "--once",
        action="store_true",
        help="exit when the session ends (the default without a terminal on stdin: CI, a "
        "pipe, docker run without -it); otherwise the daemon stays up after it, for the "
        "console, until Ctrl-C",
    )
    demo.set_defaults(handler=_demo)


def _demo(args: argparse.Namespace) -> int:
    from gazed.service.daemon import Daemon

    try:
        from robot_adapters.call_log import CallLog
        from robot_adapters.mock_robot import MockRobot, load_frames
    except ImportError:
        raise DependencyError("gazed demo needs qi: pip install 'gazed[pepper]'") from None
    import qi

    # qi's start-up warnings (no Application) and service registrations are not the demo's.
    qi.logging.setLevel(qi.logging.ERROR)
    if args.log_level is None:
        # Rejected and skipped frames are summed up at the end, not logged mid-timeline.
        configure_logging("error")
    overrides = list(args.overrides)
    if args.condition is not None:
        overrides.append(f"scenario.mode={json.dumps(args.condition)}")
    base = load_config(args.config, overrides)
    estimator = None
    if args.model is None:
        estimator = participant_for(base, seed=args.seed, reading_s=args.reading_s)
    presser = Presser(estimator, args.reading_s) if base.scenario.mode == "button" else None
    try:
        frames = load_frames(args.video) if args.video else synthetic_frames()
    except ValueError as why:
        raise VideoError(f"--video {why}") from None
    listeners = [each.robot_did for each in (estimator, presser) if each is not None]

    def robot_did(call: dict[str, Any]) -> None:
        for listener in listeners:
            listener(call)

    robot = MockRobot(
        frames,
        fps=10.0,
        log=CallLog(listener=robot_did),
        seconds_per_word=args.seconds_per_word,
    )
    url = robot.start("tcp://127.0.0.1:0")
    scratch = Path(tempfile.mkdtemp(prefix="gazed-demo-"))
    try:
        token_keys, token = console_token(base, scratch)
        demo_keys = [
            "robot.adapter=pepper",
            f"robot.url={json.dumps(url)}",
            "calibration.at_start=true",
            *token_keys,
        ]
        if args.model is not None:
            demo_keys.append(f"model.path={json.dumps(str(args.model))}")
        else:
            demo_keys.append("face.detector=none")  # the scripted estimator needs no face
        config = load_config(args.config, [*overrides, *demo_keys])
        who = (
            "the participant reads each page, then looks at the robot"
            if estimator is not None
            else f"the vision path runs {args.model} on the mock robot's camera"
        )
        if presser is not None:
            who += ", and presses the tablet's button once a page is read"
        print(f"mock robot at {url}; {who}")
        timeline = Timeline(sys.stdout, shadow=config.scenario.mode == "button")
        once = args.once or not sys.stdin.isatty()
        if not once:  # the session starts by itself, and the daemon serves on after it
            config = load_config(args.config, [*overrides, *demo_keys, "scenario.autostart=true"])
        ended = Ended(sys.stdout, stays_up=not once)
        daemon = Daemon(config, once=once, estimator=estimator, listeners=[timeline], on_end=ended)

        def where_to_look() -> list[str]:  # asked once the daemon runs: its sockets are up
            events, control = daemon.publisher.endpoint, daemon.control.endpoint
            console = daemon.console
            keyed = "" if token is None else f"?token={token}"
            return [
                f"the tablet, in a browser: {daemon.pages.tablet_url()}",
                *([f"the console, in a browser: {console.url}{keyed}"] if console else []),
                f"the live events:  {typed(f'events --endpoint {events}')}",
                f"the daemon:       {typed(f'control status --endpoint {control}')}",
            ]

        timeline.where_to_look = where_to_look
        code = serve(daemon)
        health = daemon.health()
        print(frames_line(health))
        return code
    finally:
        robot.close()
        shutil.rmtree(scratch, ignore_errors=True)


def frames_line(health: Any) -> str:
    """The frames the daemon took in, in a line; each count with its explanation when it
    is not 0 (a count of 0 needs none)."""
    rejected, skipped = health.frames_rejected, health.frames_skipped
    return (
        f"frames: {health.frames_in} from the robot's camera, {rejected} rejected"
        + (" (a repeated capture time: the mock's camera under load)" if rejected else "")
        + f", {skipped} skipped"
        + (" (inference was busy with the one before)" if skipped else "")
    )


def console_token(config: Config, folder: Path) -> tuple[list[str], str | None]:
    """A console the demo binds beyond loopback without a token file (the Docker image's,
    reached through ``docker run -p``) gets a fresh token, in a file of the demo's own that
    only this user can read: the override naming that file, and the token for the URL the
    demo prints (as Jupyter prints its own). Otherwise nothing."""
    from gazed.service.web.console import is_loopback

    console = config.console
    host = console.listen.rpartition(":")[0].strip("[]")
    if not console.enabled or console.token_file or is_loopback(host):
        return [], None
    token = secrets.token_urlsafe(24)
    path = folder / "console-token"
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(descriptor, "w", encoding="utf-8") as file:
        file.write(token + "\n")
    return [f"console.token_file={json.dumps(str(path))}"], token


def summary(session: Any, mode: str) -> str:
    """The session's turns in a line: a turn is a page left for the next one, so the last
    page, which ends the session, is none."""
    turns = session.advances[:-1]
    pages = len(session.advances)
    if mode == "button":
        pressed = sum(a.reason == Reason.BUTTON for a in turns)
        what = f"{pressed} of {len(turns)} turns by the participant's button"
    else:
        by_gaze = sum(a.reason == Reason.GAZE for a in turns)
        what = f"{by_gaze} of {len(turns)} turns by gaze"
    where = "" if session.recorder is None else f"; recording: {session.recorder.folder}"
    return f"{what} (of {pages} pages; page {pages}, the last, ends the session){where}"


STAYS_UP = (
    "the session is over; the daemon stays up so you can try the console: Start, Mark, "
    "the calibration check. Ctrl-C to stop"
)


class Ended:
    """Prints each session's summary as it ends; after the first, when the daemon stays
    up, that it does and how to stop it."""

    def __init__(self, out: TextIO, *, stays_up: bool) -> None:
        self._out = out
        self._stays_up = stays_up

    def __call__(self, session: Any) -> None:
        """A session ended (the daemon's ``on_end``)."""
        lines = [summary(session, session.mode)]
        if self._stays_up:
            lines.append(STAYS_UP)
            self._stays_up = False  # said once: later sessions are the experimenter's own
        self._out.write("".join(f"{line}\n" for line in lines))
        self._out.flush()


class Presser:
    """The participant's finger in the button condition: presses the button of each page
    shown, as the tablet's own page does (``POST /<key>/button``), once the scripted
    participant has read it and looked at the robot (or ``reading_s`` after it appeared,
    without one)."""

    LOOK_S = 2.0
    """How long the participant looks at the robot, once they have read a page, before
    they press: twice the shadow detector's disengagement window (``detector.w_d``, 1 s,
    over half of it on the face), so that it sees the look even on a loaded machine, as the
    demo says: they read, look at the robot, and press."""

    def __init__(self, reader: Any, reading_s: float) -> None:
        self._reader = reader
        self._reading_s = reading_s

    def robot_did(self, call: Mapping[str, Any]) -> None:
        """The mock robot's call log: a page with a button was shown."""
        if call.get("method") != "showWebview":
            return
        url = str(call["args"][0])
        page = page_of(url)
        if page is None:
            return
        looked = None if self._reader is None else self._reader.looked_s(page, self.LOOK_S)
        delay = self._reading_s + self.LOOK_S
        if looked is not None:
            delay = max(0.0, looked - float(call["t"]))
        timer = threading.Timer(delay, self._press, (url, page))
        timer.daemon = True
        timer.start()

    @staticmethod
    def _press(url: str, page: int) -> None:
        keyed = "/".join(url.split("/")[:4])  # http:, "", host:port, the session's key
        request = urllib.request.Request(
            f"{keyed}/button", data=f"page={page}".encode(), method="POST"
        )
        # bandit B310: the page server's own http URL, which the daemon gave the tablet.
        with contextlib.suppress(OSError), urllib.request.urlopen(request, timeout=5):  # nosec B310
            pass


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

    def __init__(self, out: TextIO, *, shadow: bool = False) -> None:
        self._out = out
        self._shadow = shadow
        """A button session: the detector's states are the shadow detector's."""
        self._start: float | None = None
        self.where_to_look: Callable[[], list[str]] | None = None
        """The tablet's URL (with the page server's key) and the sockets, with the
        commands that watch them: printed at the first event, when they are all up."""

    def __call__(self, event: Event[Any]) -> None:
        """An event listener (see :meth:`gazed.service.bus.publisher.EventPublisher.listen`)."""
        if self.where_to_look is not None:  # the first event: everything is up by now
            lines = ["where to look:", *(f"  {line}" for line in self.where_to_look())]
            self.where_to_look = None
            self._out.write("".join(f"{line}\n" for line in lines))
        p = event.payload
        if event.topic == Topic.CALIBRATION:
            self._calibration(p)
            return
        if isinstance(p, payloads.SessionStarted):
            # A session the console starts has its own condition and its own time zero.
            self._shadow, self._start = p.condition == "button", None
            self._out.write(f"session {event.session}: {p.pages} pages\n")
            self._out.flush()
            return
        if event.topic not in {Topic.PAGE, Topic.STATE, Topic.SESSION} or event.t is None:
            return
        if self._start is None:
            self._start = event.t
        at = f"{event.t - self._start:7.2f} s"
        if isinstance(p, payloads.PageShown):
            what = f"page {p.page} shown"
        elif isinstance(p, payloads.PageAdvanced):
            what = f"page {p.page} advanced" + (f" by {p.reason}" if p.reason else "")
        elif isinstance(p, payloads.StateChanged):
            what = f"page {p.page}: {p.from_state} -> {p.to_state}"
            if self._shadow:
                what += " (shadow detector)"
        else:
            what = f"session ended ({p.reason})"
        self._out.write(f"{at}  {what}\n")
        self._out.flush()

    def _calibration(
        self,
        p: payloads.CalibrationStarted | payloads.CalibrationFinished | payloads.CalibrationFailed,
    ) -> None:
        from gazed.core.calibration import describe

        if isinstance(p, payloads.CalibrationStarted):
            lines = ["calibration check: the robot asks for a look at its eyes, then at its tablet"]
        elif isinstance(p, payloads.CalibrationFinished):
            lines = ["calibration check:", *(f"  {line}" for line in describe(p.fields()))]
        else:
            lines = [f"{p.error}; the session goes on without it"]
        self._out.write("".join(f"{line}\n" for line in lines))
        self._out.flush()
