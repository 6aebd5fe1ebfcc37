"""The calibration check (docs/calibration.md): the paper's pretest, between sessions.

The robot asks for a look at its eyes, then at the tablet's dot (the page server's target),
and the frames of each window are summed up by :mod:`gazed.core.calibration`. It runs on the
event loop, every robot call bounded and the whole by :func:`time_bound_s`; frames arrive
from the pipeline through :meth:`CalibrationCheck.on_frame`.
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from collections.abc import Awaitable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from gazed.config import Config
from gazed.config.builders import anchor_targets, calibrator, gaze_mapper
from gazed.core.adaptive import AnchorKind
from gazed.core.calibration import (
    CalibrationSummary,
    CheckFrame,
    CheckGeometry,
    gaze_frames,
    summarize,
)
from gazed.core.geometry import Vec3
from gazed.core.labels import GazeMapper, LabelledSample
from gazed.core.timebase import to_s, to_us
from gazed.errors import RequestError
from gazed.record import schema
from gazed.record.writer import Recorder
from gazed.service.bus import payloads
from gazed.service.host_clock import wait_within
from gazed.service.pipeline import FrameResult
from gazed.service.session.stage import Stage
from robot_adapters.base import AdapterError

log = structlog.get_logger("gazed.calibration")

FOLDER = "calibrations"
"""The checks' recordings go in this folder of ``recording.dir``, apart from the sessions."""
FIRST_FRAME_S = 10.0
"""The longest the check waits for the camera's first frame (the frame clock)."""
LATE_FRAME_S = 0.5
"""After a window closes, how long (on the host clock) frames captured inside it may still
arrive."""
CALL_S = 5.0
"""The longest a robot call may take, besides speaking."""
SPEECH_S_PER_WORD = 1.0
"""How long a sentence may take to say, per word."""
WAIT_STEP_S = 0.05
ADVICE = "is the robot connected? (gazed control status)"
WAITING_SAY = "Calibration check: waiting for the camera."
FACE_SAY = "Calibration check: please look at the robot's eyes."
TABLET_SAY = "Calibration check: please look at the dot."
"""What the tablet's page says while the check waits for a frame, and in the steps whose
sentence is set empty (the robot says nothing then)."""

Anchor = tuple[float, float, Vec3 | None]
"""A frame at a target as a session starts from it: raw yaw, raw pitch, eye."""


def time_bound_s(config: Config) -> float:
    """The longest the check can take with ``config``: a client waits this long for its
    reply (and a little more)."""
    check = config.calibration
    sentences = (check.face_say, check.tablet_say, check.done_say)
    speech = sum(_say_bound_s(text) for text in sentences if text)
    windows = 2 * (check.settle_s + check.collect_s + LATE_FRAME_S)
    return FIRST_FRAME_S + speech + CALL_S + windows


def _say_bound_s(text: str) -> float:
    return CALL_S + SPEECH_S_PER_WORD * len(text.split())


@dataclass(frozen=True, slots=True)
class Calibration:
    """A finished check: its summary, and the frames a later session starts from."""

    check_id: str
    participant: str
    summary: CalibrationSummary
    face: tuple[Anchor, ...]
    """The frames with gaze at the robot's eyes."""
    tablet: tuple[Anchor, ...]
    """The frames with gaze at the tablet's dot."""
    folder: Path | None
    """Its recording, None when recording is off."""

    def event(self) -> payloads.CalibrationFinished:
        """The ``finished`` event."""
        return payloads.calibration_finished(
            self.check_id, self.participant, self.summary, self.folder
        )

    def fields(self) -> dict[str, Any]:
        """The control reply's fields (besides ``ok``), the ``finished`` event's but its
        ``event``."""
        return {k: v for k, v in self.event().fields().items() if k != "event"}


class CalibrationCheck:
    """One check; run it with :meth:`run`, feed it every frame with :meth:`on_frame`."""

    def __init__(
        self,
        *,
        check_id: str,
        participant: str,
        config: Config,
        stage: Stage,
        recorder: Recorder | None,
    ) -> None:
        self.check_id = check_id
        self.participant = participant
        self._config = config
        self._stage = stage
        self.recorder = recorder
        """Where the check is written, None when recording is off."""
        self.target_shown = False
        """Whether the tablet's dot is on screen (the tablet's state says so)."""
        self.instruction = WAITING_SAY
        """What the participant is asked to do now, for the tablet's page (``/tablet``
        follows it; the robot says it)."""
        self._frames: list[CheckFrame] = []
        self._windows: dict[AnchorKind, tuple[int, int]] = {}
        self._progress = asyncio.Event()

    def on_frame(self, frame: FrameResult, sample: LabelledSample, *, latency_ms: float) -> None:
        """A frame from the pipeline, with the paper's label of it (as published)."""
        estimate = frame.estimate
        yaw, pitch = estimate.yaw_deg, estimate.pitch_deg
        if not (_angle(yaw) and _angle(pitch)):
            # No direction at all: a frame without gaze, so that the anchors a session
            # starts from are always what a recording's anchors record may hold.
            yaw = pitch = None
        self._frames.append(CheckFrame(frame.t_us, yaw, pitch, estimate.eye_m, estimate.spread_deg))
        self._record(frame.record(sample, page=None, latency_ms=latency_ms))
        self._progress.set()

    # --- the check ------------------------------------------------------------------------

    async def run(self) -> Calibration:
        """The whole check; :class:`RequestError` when it cannot be done (no frames, the
        robot gone, too slow). A cancellation (the daemon's shutdown) ends it too; either
        way its recording is closed, shielded from a second cancellation."""
        flusher = None if self.recorder is None else asyncio.create_task(self.recorder.run())
        self._stage.publish(payloads.calibration_started(self.check_id, self.participant), None)
        log.info("calibration check started", calibration=self.check_id)
        bound_s = time_bound_s(self._config)
        try:
            try:
                async with asyncio.timeout(bound_s):
                    await self._steps_while_recorded(flusher)
            except AdapterError as why:
                raise RequestError(f"the robot did not answer: {why}") from None
            except TimeoutError:
                raise RequestError(f"it did not finish within {bound_s:g} s") from None
            calibration = self._summary()
        except RequestError as why:
            error = f"calibration check {self.check_id} failed: {why}"
            self._record(self._result(None, error))
            failed = payloads.calibration_failed(self.check_id, self.participant, error)
            self._stage.publish(failed, None)
            log.warning("calibration check failed", calibration=self.check_id, why=str(why))
            await asyncio.shield(self._close(flusher, "failed"))
            raise RequestError(error) from None
        except asyncio.CancelledError:
            await asyncio.shield(self._close(flusher, "shutdown"))
            raise
        self._record(self._result(calibration.summary, None))
        self._stage.publish(calibration.event(), None)
        log.info("calibration check finished", **calibration.fields())
        await asyncio.shield(self._close(flusher, "finished"))
        return calibration

    async def _steps_while_recorded(self, flusher: asyncio.Task[None] | None) -> None:
        """The steps, ended as a failure as soon as the recording cannot be written: a
        check that cannot be recorded is not kept for later sessions to start from."""
        if flusher is None:
            await self._steps()
            return
        steps = asyncio.ensure_future(self._steps())
        try:
            await asyncio.wait({steps, flusher}, return_when=asyncio.FIRST_COMPLETED)
        finally:  # a cancellation, or the recording's failure, ends the steps
            if not steps.done():
                steps.cancel()
                await asyncio.gather(steps, return_exceptions=True)
        recorder = self.recorder
        if recorder is not None and recorder.error is not None:
            raise RequestError(f"its recording could not be written ({recorder.error})")
        if flusher.done():  # it ended otherwise than by a write failure: its exception
            flusher.result()
        steps.result()

    async def _steps(self) -> None:
        check = self._config.calibration
        await self._first_frame()
        self.instruction = check.face_say or FACE_SAY
        await self._say(check.face_say)
        await self._collect(AnchorKind.FACE)
        self.target_shown = True
        self.instruction = check.tablet_say or TABLET_SAY
        stage = self._stage
        await self._call(stage.robot.show_page(stage.pages.target_url()), CALL_S)
        await self._say(check.tablet_say)
        await self._collect(AnchorKind.TABLET)
        await self._say(check.done_say)

    async def _first_frame(self) -> None:
        deadline = time.monotonic() + FIRST_FRAME_S
        while self._stage.clock.offset_us is None:
            if time.monotonic() > deadline:
                raise RequestError(f"no camera frame within {FIRST_FRAME_S:g} s: {ADVICE}")
            await asyncio.sleep(WAIT_STEP_S)

    async def _say(self, text: str) -> None:
        if not text:
            return
        start_us = self._now_us()
        await self._call(self._stage.robot.say(text), _say_bound_s(text))
        self._record(schema.say(0, text, start_us=start_us, end_us=self._now_us()))

    async def _call(self, call: Awaitable[None], bound_s: float) -> None:
        try:
            async with asyncio.timeout(bound_s):
                await call
        except TimeoutError:
            raise AdapterError(f"a robot call took longer than {bound_s:g} s") from None

    async def _collect(self, target: AnchorKind) -> None:
        """Take the frames of one window, a settle after now, until every frame captured
        in it has arrived (or :data:`LATE_FRAME_S` passed)."""
        check = self._config.calibration
        start_us = self._now_us() + to_us(check.settle_s)
        end_us = start_us + to_us(check.collect_s)
        self._windows[target] = (start_us, end_us)
        while (now_us := self._now_us()) < end_us:
            await self._stage.host.sleep(min(WAIT_STEP_S, to_s(end_us - now_us)))
        # The wait for the window's last frames is on the host clock, as a page's grace is:
        # how many frames it takes follows the frames, not how busy the machine is.
        late_us = end_us + to_us(LATE_FRAME_S)
        while not (self._frames and self._frames[-1].t_us >= end_us):
            left_us = late_us - self._now_us()
            if left_us <= 0:
                break
            self._progress.clear()
            await wait_within(self._stage.host, self._progress, min(WAIT_STEP_S, to_s(left_us)))

    def _summary(self) -> Calibration:
        config = self._config
        adaptive = config_with_adaptive(config)
        estimator = calibrator(adaptive)
        assert estimator is not None  # the configuration's kind is adaptive
        geometry = config.geometry
        scene = CheckGeometry(
            anchor_targets(config),
            geometry.eye_position_m if geometry.eye == "fixed" else None,
            config.gaze.yaw_sign,
            config.gaze.pitch_sign,
        )
        face, tablet = self.frames(AnchorKind.FACE), self.frames(AnchorKind.TABLET)

        def paper() -> GazeMapper:
            return gaze_mapper(config)

        summary = summarize(face, tablet, geometry=scene, paper=paper, calibrator=estimator)
        return Calibration(
            self.check_id,
            self.participant,
            summary,
            _anchors(gaze_frames(face, paper())),
            _anchors(gaze_frames(tablet, paper())),
            None if self.recorder is None else self.recorder.folder,
        )

    def frames(self, target: AnchorKind) -> list[CheckFrame]:
        """The frames taken at ``target``: captured in its window."""
        window = self._windows.get(target)
        if window is None:
            return []
        start_us, end_us = window
        return [f for f in self._frames if start_us <= f.t_us < end_us]

    # --- outputs --------------------------------------------------------------------------

    def _result(self, summary: CalibrationSummary | None, error: str | None) -> schema.Record:
        return schema.calibration(
            self.check_id,
            self.participant,
            windows_us={kind.value: window for kind, window in self._windows.items()},
            summary=None if summary is None else summary.fields(),
            error=error,
        )

    async def _close(self, flusher: asyncio.Task[None] | None, reason: str) -> None:
        recorder = self.recorder
        if flusher is not None:
            flusher.cancel()
            await asyncio.gather(flusher, return_exceptions=True)
        if recorder is not None:
            recorder.write(schema.end(reason, host_us=self._stage.host.now_us()))
            await recorder.close()

    def _now_us(self) -> int:
        return self._stage.frame_now_us()

    def _record(self, record: schema.Record) -> None:
        if self.recorder is not None:
            self.recorder.write(record)


def config_with_adaptive(config: Config) -> Config:
    """``config`` with ``detector.kind = "adaptive"``: the check's correction is the
    adaptive detector's whatever the daemon runs."""
    return dataclasses.replace(
        config, detector=dataclasses.replace(config.detector, kind="adaptive")
    )


def _angle(value: float | None) -> bool:
    """Whether a model angle is a direction (finite, within +-180 degrees)."""
    return value is not None and -180.0 <= value <= 180.0


def _anchors(frames: list[CheckFrame]) -> tuple[Anchor, ...]:
    """Frames with gaze as anchors (the test only narrows the types: they all have angles)."""
    return tuple(
        (f.yaw_raw, f.pitch_raw, f.eye_m)
        for f in frames
        if f.yaw_raw is not None and f.pitch_raw is not None
    )
