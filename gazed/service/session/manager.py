"""The daemon's sessions: one at a time, each with its recording, closed exactly once.

Whoever ends a session (its last page, a stop, the shutdown) waits for its one closing,
shielded so that no stop can cut the recording's last flush; a recording that cannot be
written stops its session (docs/recording.md, "Safety"). Between sessions the gaze is still
published and the calibration check may run (:mod:`gazed.service.session.calibration`).
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from gazed.config import Config
from gazed.config.builders import gaze_mapper
from gazed.core.clock import FrameClock
from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.errors import OutputError, RequestError
from gazed.record import schema
from gazed.record.writer import Recorder
from gazed.service.bus import payloads
from gazed.service.bus.publisher import EventPublisher
from gazed.service.host_clock import HostClock
from gazed.service.pipeline import FrameResult, frame_now_s
from gazed.service.scenario_folder import ScenarioFolder
from gazed.service.session import calibration
from gazed.service.session.calibration import Calibration, CalibrationCheck
from gazed.service.session.live import LiveSession
from gazed.service.session.recording_start import RecordingStart, new_id
from gazed.service.session.stage import Stage
from gazed.service.web.tablet import PageServer, TabletState
from robot_adapters.base import Image, RobotAdapter

# The daemon's logger: these lines have always been the daemon's.
log = structlog.get_logger("gazed.daemon")

FINISHED_KEPT = 16
"""How many finished sessions are kept (for the demo's summary and the tests)."""
CALIBRATIONS_KEPT = 256
"""How many participants' latest calibration checks are kept, the most recent."""
RECORDING_FAILED = "recording_failed"
"""The end reason of a session whose recording could not be written."""
RECORDING_FAILED_SAY = "I am sorry, we have to stop here. Thank you very much."
"""What the robot says to the participant when a session stops for its recording, or for
an internal error."""
INTERNAL_ERROR = "internal_error"
"""The end reason of a session that failed inside gazed (a bug): the service goes on."""
BLANK_PAGE = "about:blank"
TELL_S = 10.0
"""The longest the robot's sentence and blank page may take after a failed recording."""


@dataclass(eq=False, slots=True)
class _Running:
    """A session with its pages' task, its recording's flusher, and its closing once one
    has begun."""

    session: LiveSession
    pages: asyncio.Task[None] | None = None
    flusher: asyncio.Task[None] | None = None
    closing: asyncio.Task[None] | None = None


class SessionManager:
    """Starts, runs and ends sessions; the sink of the frame pipeline and the tablet's
    state and button (:attr:`pages`)."""

    def __init__(
        self,
        config: Config,
        *,
        scenario: ScenarioFolder,
        robot: RobotAdapter,
        clock: FrameClock,
        host: HostClock,
        publisher: EventPublisher,
        tasks: asyncio.TaskGroup,
        provider: str,
        model_sha256: str,
        on_end: Callable[[LiveSession], None],
    ) -> None:
        self._config = config
        self._scenario = scenario
        self._robot = robot
        self._clock = clock
        self._host = host
        self._publisher = publisher
        self._tasks = tasks
        self._start = RecordingStart(
            config, scenario, host, provider=provider, model_sha256=model_sha256
        )
        self._on_end = on_end
        self.pages = PageServer.from_config(
            config, scenario, state=self.tablet_state, press=self.press
        )
        """The tablet's pages (not yet serving: the daemon starts and closes it)."""
        self._stage = Stage(robot, clock, host, publisher, self.pages)
        self._monitor = gaze_mapper(config)
        self._current: tuple[_Running, asyncio.Task[None]] | None = None
        self._finished: deque[LiveSession] = deque(maxlen=FINISHED_KEPT)
        self._check: CalibrationCheck | None = None
        self._calibrations: OrderedDict[str, Calibration] = OrderedDict()
        self._recording_error: str | None = None

    @property
    def session(self) -> LiveSession | None:
        """The session running now (None once its closing has begun)."""
        running = None if self._current is None else self._current[0]
        return None if running is None or running.closing is not None else running.session

    @property
    def finished(self) -> tuple[LiveSession, ...]:
        """The latest finished sessions, oldest first (at most :data:`FINISHED_KEPT`)."""
        return tuple(self._finished)

    @property
    def recorder(self) -> Recorder | None:
        """The recording of the session (or the calibration check) running now, None
        without one."""
        session = self.session
        if session is None:
            return None if self._check is None else self._check.recorder
        return session.recorder

    def calibration(self, participant: str) -> Calibration | None:
        """The participant's latest calibration check, None without one."""
        return self._calibrations.get(participant)

    def recording(self) -> dict[str, Any]:
        """``recording_ok`` and ``recording_error`` (None, or why the latest recording
        stopped being written, or could not be made), and ``images_dropped`` (camera images
        of ``recording.frames`` a slow disk could not take), for the health event and
        status."""
        recorder = self.recorder
        error = self._recording_error if recorder is None else recorder.error
        dropped = 0 if recorder is None else recorder.images_dropped
        return {"recording_ok": error is None, "recording_error": error, "images_dropped": dropped}

    def status(self) -> dict[str, Any]:
        """The session running now, as the control socket's status tells it."""
        session = self.session
        return {
            "session": None if session is None else session.session_id,
            "participant": None if session is None else session.participant,
            "condition": None if session is None else session.mode.value,
            "page": None if session is None else session.sequence.page,
            "state": None if session is None else session.sequence.state.value,
            "calibration": None if self._check is None else self._check.check_id,
        }

    # --- start, end -------------------------------------------------------------------

    def start(self, participant: str, mode: Mode, *, calibrated: bool = True) -> LiveSession:
        """Start a session now; :class:`RequestError` while one (or a calibration check) is
        running. With ``detector.kind = "adaptive"`` it starts from the participant's latest
        calibration check, unless ``calibrated`` is false."""
        if self._current is not None:
            busy = self._current[0].session.session_id
            if self._current[0].closing is not None:
                raise RequestError(f"session {busy} is ending; start again once it has ended")
            raise RequestError(f"session {busy} is running; stop it first")
        if self._check is not None:
            raise RequestError(f"calibration check {self._check.check_id} is running; wait for it")
        config = self._config
        session_id = new_id(participant, mode.value)
        meta = self._start.meta(session_id, participant, mode)
        recorder = self._recorder(Path(config.recording.dir), session_id, participant, mode, meta)
        self._publisher.begin(session_id)
        self.pages.new_token()
        session = LiveSession(
            session_id=session_id,
            participant=participant,
            mode=mode,
            config=config,
            scenario=self._scenario,
            stage=self._stage,
            recorder=recorder,
            anchors=self.calibration(participant) if calibrated else None,
        )
        running = _Running(session)
        self._current = (running, self._tasks.create_task(self._run(running)))
        log.info(
            "session started",
            session=session_id,
            participant=participant,
            condition=mode.value,
            recording=None if recorder is None else str(recorder.folder),
        )
        return session

    async def calibrate(self, participant: str) -> Calibration:
        """Run the calibration check now and keep it as the participant's latest;
        :class:`RequestError` while a session or another check is running, or when the
        check fails."""
        if self._current is not None:
            busy = self._current[0].session.session_id
            raise RequestError(
                f"session {busy} is running; the calibration check runs between sessions"
            )
        if self._check is not None:
            raise RequestError(f"calibration check {self._check.check_id} is running already")
        config = self._config
        check_id = new_id(participant, "calibration")
        meta = self._start.meta(check_id, participant, config.scenario.mode)
        del meta["condition"], meta["scenario"]  # a check has neither
        recorder = self._recorder(
            Path(config.recording.dir) / calibration.FOLDER,
            check_id,
            participant,
            config.scenario.mode,
            {**meta, "kind": "calibration"},
        )
        check = self._check = CalibrationCheck(
            check_id=check_id,
            participant=participant,
            config=config,
            stage=self._stage,
            recorder=recorder,
        )
        try:
            result = await check.run()
        finally:
            self._check = None
            if recorder is not None:  # health and status tell of it until the next one
                self._recording_error = recorder.error
        self._calibrations[participant] = result
        self._calibrations.move_to_end(participant)
        while len(self._calibrations) > CALIBRATIONS_KEPT:
            self._calibrations.popitem(last=False)
        return result

    async def end(self, reason: str) -> str | None:
        """End the session running now and wait for its closing; returns its id, None
        when none was running."""
        if self._current is None:
            return None
        running, task = self._current
        session = running.session
        if not task.done() and not session.finished:
            session.stop(reason)
            task.cancel()
        # asyncio.wait: the task's cancellation is not raised here, a cancellation of ours is.
        await asyncio.wait([task])
        if not task.cancelled():
            task.result()  # what the session raised, if it failed
        # Cancelled before it ever ran, its own cleanup did not start either.
        await self._finish(running)
        return session.session_id

    async def _run(self, running: _Running) -> None:
        session = running.session
        pages = running.pages = asyncio.create_task(session.run())
        waits: set[asyncio.Task[None]] = {pages}
        if session.recorder is not None:
            running.flusher = asyncio.create_task(session.recorder.run())
            waits.add(running.flusher)
        try:
            # The flusher returns only when the recording failed (and raises only for a bug):
            # the session stops then.
            done, _ = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            if pages in done:
                # Cancelled here only by on_frame, for a frame the session failed on.
                if not pages.cancelled() and (failure := pages.exception()) is not None:
                    self._failed(session, failure)
                if session.end_reason == INTERNAL_ERROR:
                    await self._tell_stopped()
            else:
                running.flusher = None  # it has ended
                failure = done.pop().exception()
                if failure is None:
                    session.stop(RECORDING_FAILED)
                else:
                    self._failed(session, failure)
                pages.cancel()
                await asyncio.gather(pages, return_exceptions=True)
                await self._tell_stopped()
        except asyncio.CancelledError:
            session.stop("stopped")
            raise
        finally:
            pages.cancel()
            # Shielded: a stop that arrives now must not cut the recording's last flush.
            await asyncio.shield(self._finish(running))

    def _failed(self, session: LiveSession, failure: BaseException) -> None:
        """A session that failed inside gazed ends as ``internal_error``; the service, and
        the next session, go on."""
        session.stop(INTERNAL_ERROR)
        log.error(
            "the session failed: it ends, gazed goes on",
            session=session.session_id,
            exc_info=failure,
        )

    async def _tell_stopped(self) -> None:
        """The participant is told the session stops, and the tablet goes blank (a robot
        that does not answer must not keep the session from closing)."""
        try:
            async with asyncio.timeout(TELL_S):
                await self._robot.say(RECORDING_FAILED_SAY)
                await self._robot.show_page(BLANK_PAGE)
        except (TimeoutError, OSError, ValueError) as why:  # AdapterError is a ValueError
            log.warning("the robot was not told the session stopped", why=str(why))

    def _finish(self, running: _Running) -> asyncio.Task[None]:
        """The one closing of a session (whoever asks first starts it, all wait for it)."""
        if running.closing is None:
            running.closing = asyncio.create_task(self._close(running))
        return running.closing

    async def _close(self, running: _Running) -> None:
        """Close a session: its recording flushed, the end announced, the slot freed."""
        session = running.session
        if running.flusher is not None:
            running.flusher.cancel()
            await asyncio.gather(running.flusher, return_exceptions=True)
        reason = session.end_reason or "stopped"
        # The recording is whole and closed before anyone is told the session ended (a
        # listener may open it then), and the slot stays taken until then: a start that
        # comes meanwhile is refused, never given this session's events.
        recorder = session.recorder
        if recorder is not None:
            recorder.write(schema.end(reason, host_us=self._host.now_us()))
            await recorder.close()
            self._recording_error = recorder.error
        self._publisher.publish(
            payloads.session_ended(reason), frame_now_s(self._clock, self._host)
        )
        self._publisher.begin("")  # between sessions
        self._finished.append(session)
        if self._current is not None and self._current[0] is running:
            self._current = None
        log.info("session ended", session=session.session_id, reason=reason)
        self._on_end(session)

    def _recorder(
        self, root: Path, name: str, participant: str, mode: Mode, meta: dict[str, Any]
    ) -> Recorder | None:
        """:meth:`RecordingStart.open`, keeping why it failed for ``health``."""
        try:
            recorder = self._start.open(root, name, participant, mode, meta)
        except OutputError as why:
            self._recording_error = str(why)
            raise
        self._recording_error = None
        return recorder

    # --- inputs -----------------------------------------------------------------------

    def on_frame(self, result: FrameResult, image: Image) -> None:
        """A frame through the session running now; between sessions, its gaze only."""
        session = self.session
        # A session that failed takes no more frames: they could fail it again, and what it
        # recorded ends with the frame before the one it failed on.
        if session is not None and not session.finished and session.end_reason != INTERNAL_ERROR:
            try:
                session.on_frame(result)
            except Exception as failure:  # that session ends, never the pipeline
                self._failed(session, failure)
                assert self._current is not None  # session is the running one
                pages = self._current[0].pages
                if pages is not None:
                    pages.cancel()
                return
            if session.recorder is not None:
                session.recorder.frame_image(result.seq, image)
            return
        sample = self._monitor.label(result.t_us, result.estimate)
        latency_ms = (self._clock.to_frame_time(self._host.now_us()) - result.t_us) / 1e3
        check = self._check
        if check is not None:
            check.on_frame(result, sample, latency_ms=latency_ms)
            if check.recorder is not None:
                check.recorder.frame_image(result.seq, image)
        gaze = payloads.gaze(
            sample, spread_deg=result.estimate.spread_deg, latency_ms=latency_ms, evidence=None
        )
        self._publisher.publish(gaze, to_s(result.t_us))

    def mark(self, label: str | None = None) -> tuple[str, int]:
        """The experimenter's mark on the page on screen, with its ``label``: (session,
        page)."""
        session = self.session
        marked = None if session is None else session.mark(label)
        if session is None or marked is None:
            raise RequestError("no page is on screen to mark")
        return session.session_id, marked

    def press(self, page: int) -> bool:
        """The tablet button on ``page``; True when it advanced the page."""
        session = self.session
        return session is not None and session.press(page)

    def tablet_state(self) -> TabletState:
        """What the tablet should show now."""
        session = self.session
        if session is None:
            check = self._check
            if check is None:
                return TabletState("", 0, button=False)
            return TabletState(
                "", 0, button=False, target=check.target_shown, check=check.instruction
            )
        return TabletState(session.session_id, session.sequence.page, session.mode is Mode.BUTTON)
