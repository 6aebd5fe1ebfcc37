"""``gazed check``: every check before a study, one line each: ok, FAIL, warn or skip.

The checks run in the order of the work; one that depends on a check that failed is a
``skip`` with the reason. Where the robot is, how to probe it, what to fix and whether it has
a tablet, its adapter says (:class:`robot_adapters.base.Description`). The checks, their
lines and the exit code: docs/pepper.md, 5.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from gazed.cli.options import Subparsers, config_options, typed
from gazed.config import load_config
from gazed.errors import EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, GazedError, ModelError
from gazed.logs import configure_logging

if TYPE_CHECKING:
    from gazed.config import Config
    from robot_adapters.base import Description, Frame, RobotAdapter

FRAME_S = 5.0
"""How long the camera has to deliver a frame of the right size."""
CLOSE_S = 3.0
"""How long the robot has to let go (unsubscribe the camera, close the session)."""
FRAME_SIZE = (640, 480)
"""The frame size the camera model and the paper's geometry are for (Pepper's top camera,
VGA)."""
RATE_RUNS = 5
RATE_S = 3.0
"""The inference-rate check times RATE_RUNS inferences, or as many as fit in RATE_S."""
TABLET_S = 10.0
"""How long the tablet has to load the check page (Pepper's browser is slow to start)."""


class Report:
    """The check's lines, as they are found; ``failed`` once any says FAIL."""

    def __init__(self, out: TextIO) -> None:
        self._out = out
        self.failed = False

    def ok(self, what: str, detail: str) -> None:
        """A check that passed."""
        print(f"ok    {what}: {detail}", file=self._out, flush=True)

    def fail(self, what: str, detail: str, step: str) -> None:
        """A check that failed, and what to do about it."""
        self.failed = True
        # A detail of several lines (a configuration's every bad key): one FAIL line each.
        for line in detail.splitlines() or [""]:
            print(f"FAIL  {what}: {line}", file=self._out, flush=True)
        print(f"      next: {step}", file=self._out, flush=True)

    def warn(self, what: str, detail: str, step: str) -> None:
        """A check that passed, but not as well as a study wants, and what to do about it."""
        print(f"warn  {what}: {detail}", file=self._out, flush=True)
        print(f"      next: {step}", file=self._out, flush=True)

    def skip(self, what: str, why: str) -> None:
        """A check not run, and why."""
        print(f"skip  {what}: {why}", file=self._out, flush=True)


def register(commands: Subparsers) -> None:
    """Add ``gazed check``."""
    check = commands.add_parser(
        "check",
        help="check everything a study needs, one line each",
        description="Check the configuration, the scenario, the gaze model (file, sha256, an "
        "inference), the face model, the recording folder, the robot, a camera frame, a "
        "face in it and, for Pepper, that the tablet reaches the page server; start no "
        "session. One line each: ok, FAIL (with the next step), warn or skip. Exit 0 when "
        "nothing failed, 1 when a check failed, 2 when the configuration cannot be read.",
    )
    config_options(check)
    check.set_defaults(handler=_check)


def _check(args: argparse.Namespace) -> int:
    if args.log_level is None:  # the lines below say it all; the loaders' logs would not
        configure_logging("error")
    report = Report(sys.stdout)
    try:
        config = load_config(args.config, args.overrides)
    except GazedError as why:
        report.fail(
            "configuration",
            str(why),
            f"fix what the line names ({typed('config')} shows every key)",
        )
        return EXIT_BAD_INPUT
    report.ok("configuration", str(args.config) if args.config else "the built-in defaults")
    run_checks(config, report)
    return EXIT_FAILED if report.failed else EXIT_OK


def run_checks(config: Config, report: Report) -> None:
    """Every check after the configuration's, in order, onto ``report``."""
    _scenario(config, report)
    model = _gaze_model(config, report)
    _inference_rate(config, model, report)
    faces = _face_model(config, report)
    _recording(config, report)
    # Not asyncio.run: it would wait, without a bound, for a qi call that never returns
    # (a connection to something that is not NAOqi can hang in qi's own thread).
    loop = asyncio.new_event_loop()
    try:
        loop.run_until_complete(_robot(config, report, model, faces))
    finally:
        loop.run_until_complete(loop.shutdown_asyncgens())
        loop.close()


def _scenario(config: Config, report: Report) -> None:
    from gazed.service.scenario_folder import load_scenario

    try:
        scenario = load_scenario(config.scenario.path)
    except GazedError as why:
        report.fail("scenario", str(why), "fix scenario.path or its scenario.toml (README)")
        return
    report.ok("scenario", f"{scenario.title!r}, {len(scenario.pages)} pages in {scenario.root}")


def _gaze_model(config: Config, report: Report) -> Any:
    """The opened model, None when it failed."""
    from gazed.checksum import sha256_of
    from gazed.vision.gaze_model import GazeModel

    m = config.model
    path = Path(m.path)
    if not path.is_file():
        report.fail(
            "gaze model",
            f"model.path = {str(path)!r}: no such file",
            f"export it: {typed(f'export-l2cs L2CSNet_gaze360.pkl {shlex.quote(str(path))}')} "
            "(docs/pepper.md, step 1)",
        )
        return None
    actual = sha256_of(path)
    if m.sha256 and actual != m.sha256:
        report.fail(
            "gaze model",
            f"{path}: sha256 is {actual}, model.sha256 expects {m.sha256}",
            "export the model again, or put the sha256 of the file you trust in model.sha256",
        )
        return None
    try:
        model = GazeModel.from_config(m, verify=False)  # its sha256 was checked above
        angles = model.angles(model.tensor([_grey()]))
    except ModelError as why:
        # The line says what to do for what it found (a layout, an int8 target, the file).
        report.fail("gaze model", str(why), "do what the line above says (models/README.md)")
        return None
    except GazedError as why:
        report.fail("gaze model", str(why), "export it again with gazed export-l2cs")
        return None
    if not (np.isfinite(angles.yaw_deg).all() and np.isfinite(angles.pitch_deg).all()):
        report.fail(
            "gaze model",
            f"{path}: an inference gave no finite angles",
            "export it again with gazed export-l2cs; the file may be damaged",
        )
        return None
    pinned = "pinned by model.sha256" if m.sha256 else "not pinned: put it in model.sha256"
    report.ok(
        "gaze model",
        f"{path} on {model.provider}, one inference: yaw {angles.yaw_deg[0]:+.1f}, "
        f"pitch {angles.pitch_deg[0]:+.1f} deg; sha256 {actual} ({pinned})",
    )
    return model


def _grey() -> Any:
    """A face crop for the model checks: mid-grey, the size the model takes."""
    from gazed.vision.preprocess import INPUT_SIZE

    return np.full((INPUT_SIZE, INPUT_SIZE, 3), 128, dtype=np.uint8)


def _inference_rate(config: Config, model: Any, report: Report) -> None:
    """How many inferences a second the model alone runs here, against ``model.min_fps``."""
    import time

    if model is None:
        report.skip("inference rate", "no gaze model to run")
        return
    tensor = model.tensor([_grey()])  # the gaze model's check ran the first, allocating
    spent: list[float] = []
    started = time.perf_counter()
    # Five inferences, or as many as fit in RATE_S when each is slow (at least two).
    while len(spent) < RATE_RUNS and (len(spent) < 2 or time.perf_counter() - started < RATE_S):
        t0 = time.perf_counter()
        model.run(tensor)
        spent.append(time.perf_counter() - t0)
    median_s = float(np.median(spent))
    fps = 1.0 / median_s
    detail = (
        f"{fps:.1f} inferences/s of the model alone on {model.provider} "
        f"({median_s * 1e3:.1f} ms, median of {len(spent)})"
    )
    minimum = config.model.min_fps
    if fps >= minimum:
        report.ok("inference rate", f"{detail}; model.min_fps is {minimum:g}")
        return
    report.warn(
        "inference rate",
        f"{detail}, below model.min_fps = {minimum:g}: the detector's windows will hold few "
        "samples, and the face detector takes its share of each frame too",
        "an int8 model (scripts/quantize_int8.py, exact on any x86-64 CPU, models/README.md), "
        "a GPU provider in model.providers (README), or a lighter model",
    )


def _face_model(config: Config, report: Report) -> Any:
    """The face detector, None when it failed or there is none."""
    from gazed.vision.faces import detector_from_config

    if config.face.detector == "none":
        report.skip("face model", 'face.detector = "none": the whole frame is the face')
        return None
    try:
        detector = detector_from_config(config.face)
    except GazedError as why:
        report.fail("face model", str(why), f"{typed('models fetch')} puts YuNet in models/")
        return None
    report.ok("face model", f"{config.face.model_path} (YuNet)")
    return detector


def _recording(config: Config, report: Report) -> None:
    from gazed.record.writer import check_room

    if not config.recording.dir:
        report.skip("recording folder", "recording.dir is empty: sessions are not recorded")
        return
    try:
        check_room(Path(config.recording.dir), config.recording.min_free_mb)
    except GazedError as why:
        report.fail(
            "recording folder",
            str(why),
            "make the folder writable by the user gazed runs as, free room, or set "
            "recording.dir (as a service: /var/lib/gazed/recordings, docs/pepper.md)",
        )
        return
    report.ok(
        "recording folder",
        f"{config.recording.dir} writable, at least {config.recording.min_free_mb} MB free",
    )


async def _robot(config: Config, report: Report, model: Any, faces: Any) -> None:
    from gazed.service.robot import adapter_from_config, described
    from robot_adapters.base import AdapterError

    adapter = config.robot.adapter
    description = described(config)
    probe = description.probe
    if probe is not None:
        unreached = await probe.reach()
        if unreached is not None:
            report.fail("robot", unreached, probe.step)
            for what in ("camera frame", "face in the frame", "tablet"):
                report.skip(what, "the robot does not answer")
            return
    try:
        robot = adapter_from_config(config)
    except (AdapterError, GazedError) as why:  # a webcam or a video file opens here
        report.fail("robot", str(why), description.fix)
        for what in ("camera frame", "face in the frame", "tablet"):
            report.skip(what, "the robot did not connect")
        return
    try:
        try:
            await asyncio.wait_for(robot.connect(), config.robot.connect_timeout_s + 1.0)
        except (AdapterError, GazedError, TimeoutError) as why:
            detail = str(why) or f"no answer within {config.robot.connect_timeout_s:g} s"
            if probe is not None:  # the probe found something there: not the robot
                detail = f"{probe.answered} ({detail})"
            report.fail("robot", detail, description.fix)
            for what in ("camera frame", "face in the frame", "tablet"):
                report.skip(what, "the robot did not connect")
            return
        report.ok("robot", f"{adapter} answers ({description.where})")
        frame = await _camera(config, report, robot)
        _face_in(frame, report, model, faces)
        await _tablet(config, report, robot, description)
    finally:
        # Said above already, if it fails; bounded, as a hung qi call would hold it.
        with contextlib.suppress(AdapterError, GazedError, TimeoutError):
            await asyncio.wait_for(robot.close(), CLOSE_S)


async def _camera(config: Config, report: Report, robot: RobotAdapter) -> Frame | None:
    """The first frame, if one of the size the camera model is for comes in time."""
    frames = robot.frames()
    try:
        frame = await asyncio.wait_for(anext(frames), FRAME_S)
    except (TimeoutError, StopAsyncIteration):
        health = robot.health()
        report.fail(
            "camera frame",
            f"none within {FRAME_S:g} s ({health.frames_received} received, "
            f"{health.frames_rejected} rejected for their size or a repeated time)",
            "is the camera in use by another program (Choregraphe, a browser)? Free it "
            "or restart NAOqi; a webcam must give 640x480",
        )
        return None
    finally:
        await frames.aclose()  # type: ignore[attr-defined]
    height, width = frame.image.shape[:2]
    if (width, height) != FRAME_SIZE:
        report.fail(
            "camera frame",
            f"{width}x{height}, not {FRAME_SIZE[0]}x{FRAME_SIZE[1]}",
            "the camera model ([camera]) and the paper's geometry are for 640x480: set "
            "the camera to it (robot.resize = true for a video file)",
        )
        return frame
    report.ok("camera frame", f"{width}x{height}")
    return frame


def _face_in(frame: Frame | None, report: Report, model: Any, faces: Any) -> None:
    if frame is None:
        report.skip("face in the frame", "no camera frame")
        return
    if faces is None:
        report.skip("face in the frame", "no face detector (face.detector, or it failed)")
        return
    found = faces.detect(frame.image)
    if not found:
        report.fail(
            "face in the frame",
            "no face in the camera's frame",
            f"sit in front of the robot at about 1 m, face lit, and run {typed('check')} again",
        )
        return
    best = max(found, key=lambda face: face.score)
    x0, y0, x1, y1 = (round(v) for v in best.box)
    report.ok("face in the frame", f"{len(found)} found, the best at ({x0},{y0})-({x1},{y1})")


async def _tablet(
    config: Config, report: Report, robot: RobotAdapter, description: Description
) -> None:
    """A robot with a tablet only: the tablet loads gazed's check page from ``pages.listen``."""
    from gazed.service.scenario_folder import load_scenario
    from gazed.service.web.tablet import PageServer, TabletState

    if not description.tablet:
        report.skip("tablet", f"robot.adapter = {config.robot.adapter!r} has no tablet")
        return
    try:
        scenario = load_scenario(config.scenario.path)
    except GazedError:
        report.skip("tablet", "the scenario did not load")
        return
    pages = PageServer.from_config(
        config, scenario, state=lambda: TabletState("", 0, False), press=lambda _: False
    )
    try:
        await pages.start(config.pages.listen, config.pages.public_url)
    except GazedError as why:
        report.fail("tablet", str(why), "set pages.listen to an address of this laptop")
        return
    try:
        url = pages.check_url()
        shown = pages.recorded_url(url)  # the key is nobody's business
        await robot.show_page(url)
        if await pages.wait_checked(TABLET_S):
            report.ok("tablet", f"loaded {shown} (from {pages.checked_by[0]})")
            return
        refused = f"; {pages.refused_requests} refused" if pages.refused_requests else ""
        report.fail(
            "tablet",
            f"the tablet did not load {shown} within {TABLET_S:g} s{refused}",
            "the robot must reach this laptop: set pages.listen to the laptop's address on "
            "the robot's network (or pages.public_url), open its port in the firewall "
            "(sudo ufw allow PORT/tcp), and keep the robot's address in pages.allow",
        )
    finally:
        with contextlib.suppress(Exception):
            await robot.show_page("about:blank")
        await pages.close()
