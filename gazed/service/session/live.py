"""One live session: the scenario's pages through the robot, frames through the core.

Everything here runs on the event loop, so a page advances exactly once whatever comes
first: a gaze completion from a frame, the watchdog, or the tablet button. For each page the
robot says the transition and shows the page, the detector is reset at the moment it is shown
(on the frame clock), and in ``gaze`` mode the page watchdog is armed (algorithm.md 7).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from typing import Any

import structlog

from gazed.config import Config
from gazed.config.builders import calibrator, gaze_mapper, page_sequence
from gazed.core.adaptive import AnchorKind
from gazed.core.detector import State
from gazed.core.labels import LabelledSample
from gazed.core.pages import Event, Mode, PageAdvanced, StateChanged
from gazed.core.timebase import to_s, to_us
from gazed.core.watchdog import PageWatchdog
from gazed.record import schema
from gazed.record.schema import Record
from gazed.record.writer import Recorder
from gazed.service.bus import payloads
from gazed.service.host_clock import wait_within
from gazed.service.pipeline import FrameResult
from gazed.service.scenario_folder import ScenarioFolder
from gazed.service.session.calibration import Calibration
from gazed.service.session.stage import Stage
from robot_adapters.base import retried

log = structlog.get_logger("gazed.session")

WAIT_STEP_S = 0.05
"""The longest sleep of a timer between looks at the frame clock (its offset moves)."""
RETRY_S = (0.2, 0.5, 1.0, 2.0)


class LiveSession:
    """Runs one scenario; feed frames with :meth:`on_frame`, presses with :meth:`press`."""

    def __init__(
        self,
        *,
        session_id: str,
        participant: str,
        mode: Mode,
        config: Config,
        scenario: ScenarioFolder,
        stage: Stage,
        recorder: Recorder | None,
        anchors: Calibration | None = None,
    ) -> None:
        self.session_id = session_id
        self.participant = participant
        self.mode = mode
        self._config = config
        self._scenario = scenario
        self._stage = stage
        self._robot = stage.robot
        self._clock = stage.clock
        self.recorder = recorder
        """Where the session is written, None when recording is off."""
        self.calibrator = calibrator(config)
        """The adaptive detector's offset estimate; None for the paper's detector."""
        self.mapper = gaze_mapper(config, self.calibrator)
        self.sequence = page_sequence(
            config,
            len(scenario.pages),
            mode=mode,
            timeouts_us=scenario.timeouts_us(config.scenario.timeout_s),
            calibrator=self.calibrator,
        )
        self.anchors = None if self.calibrator is None else anchors
        """The calibration check the adaptive detector starts from, None without one."""
        if self.anchors is not None:
            self._seed(self.anchors)
        self._grace_us = to_us(config.scenario.watchdog_grace_s)
        self._advanced = asyncio.Event()
        self._progress = asyncio.Event()
        self.last_frame_us: int | None = None
        """Capture time of the newest frame the core has processed."""
        self.advances: list[PageAdvanced] = []
        self.end_reason = ""

    @property
    def finished(self) -> bool:
        """Whether the last page has advanced."""
        return self.sequence.finished

    def _seed(self, check: Calibration) -> None:
        """Start the adaptive detector from a calibration check's frames, recorded first,
        before any frame or page, in the order a replay gives them back."""
        self._record(schema.anchors(check.check_id, check.face, check.tablet))
        for kind, frames in ((AnchorKind.FACE, check.face), (AnchorKind.TABLET, check.tablet)):
            for yaw_raw, pitch_raw, eye in frames:
                self.mapper.anchor(kind, yaw_raw, pitch_raw, eye)

    def frame_now_us(self) -> int:
        """Now, on the frame clock."""
        return self._stage.frame_now_us()

    # --- the page loop ----------------------------------------------------------------

    async def run(self) -> None:
        """Show every page in turn until the last one has advanced."""
        started = payloads.session_started(self.participant, self.mode, len(self._scenario.pages))
        self._stage.publish(started, None)
        while self._clock.offset_us is None:  # the frame clock starts with the first frame
            await self._stage.host.sleep(WAIT_STEP_S)
        previous_us: int | None = None
        for page in self._scenario.pages:
            if page.say:
                start_us = self.frame_now_us()
                await self._robot_call("say", self._robot.say, page.say)
                end_us = self.frame_now_us()
                self._record(schema.say(page.number, page.say, start_us=start_us, end_us=end_us))
                if self.calibrator is not None:  # known before the page, as in a replay
                    self.calibrator.say(start_us, end_us)
            url = self._stage.pages.page_url(page, button=self.mode is Mode.BUTTON)
            await self._robot_call("show_page", self._robot.show_page, url)
            shown = self.sequence.show(self._show_time_us())
            watchdog = self.sequence.watchdog
            assert watchdog is not None
            transition_us = None if previous_us is None else shown.t_us - previous_us
            self._record(
                schema.page_shown(
                    shown,
                    transition_us=transition_us,
                    deadline_us=watchdog.deadline_us,
                    url=self._stage.pages.recorded_url(url),
                )
            )
            self._stage.publish(payloads.page_shown(shown.page, watchdog.deadline_us), shown.t_us)
            self._checkpoint()
            self._advanced.clear()
            await self._until_advanced(shown.page, watchdog)
            previous_us = self.advances[-1].t_us
        self.end_reason = "finished"

    async def _until_advanced(self, page: int, watchdog: PageWatchdog) -> None:
        """Wait for the page's advance, with its watchdog running beside (a watchdog that
        failed is an error here, not a page that never ends)."""
        advanced = asyncio.create_task(self._advanced.wait())
        waits: set[asyncio.Task[Any]] = {advanced}
        if watchdog.deadline_us is not None:
            waits.add(asyncio.create_task(self._watch(page, watchdog)))
        try:
            while not advanced.done():
                done, _ = await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
                for task in done - {advanced}:
                    task.result()  # raises what the watchdog raised
                    waits.discard(task)
        finally:
            for task in waits:
                task.cancel()
            await asyncio.gather(*waits, return_exceptions=True)

    def _show_time_us(self) -> int:
        """Now on the frame clock, and after every frame already processed: the clock's
        offset can grow (its minimum slides), and a frame the core has seen must not
        count for a page shown after it, in a replay as live."""
        now = self.frame_now_us()
        newest = self.last_frame_us
        return now if newest is None or now > newest else newest + 1

    async def _robot_call(
        self, what: str, call: Callable[[str], Awaitable[None]], arg: str
    ) -> None:
        """A robot command, retried while the robot is away (the session waits for it)."""
        await retried(lambda: call(arg), RETRY_S, what)

    async def _watch(self, page: int, watchdog: PageWatchdog) -> None:
        """The page watchdog with its grace for frames captured before the deadline."""
        deadline_us = watchdog.deadline_us
        assert deadline_us is not None
        host = self._stage.host
        while not watchdog.expired(now := self.frame_now_us()):
            await host.sleep(min(WAIT_STEP_S, to_s(deadline_us - now)))
        while self._on(page):
            newest = self.last_frame_us
            now = self.frame_now_us()
            if (newest is not None and watchdog.expired(newest)) or watchdog.grace_over(
                now, self._grace_us
            ):
                break
            self._progress.clear()
            grace_left_us = deadline_us + self._grace_us - now
            await wait_within(host, self._progress, min(WAIT_STEP_S, to_s(grace_left_us)))
        if self._on(page):
            fired_us = self.frame_now_us()
            event = self.sequence.timeout()
            # The newest frame the core had seen: frames captured before the deadline that
            # arrive after this did not count (``late`` in their records).
            self._record(
                schema.watchdog(
                    page,
                    deadline_us=deadline_us,
                    fired_us=fired_us,
                    newest_frame_us=self.last_frame_us,
                )
            )
            self._advance(event)

    def _on(self, page: int) -> bool:
        return self.sequence.active and self.sequence.page == page

    # --- inputs ---------------------------------------------------------------------

    def on_frame(self, frame: FrameResult) -> LabelledSample:
        """One frame through the core: label it, feed the page, act on what it decides."""
        started = time.perf_counter()
        estimate = frame.estimate
        t_us = frame.t_us
        sample = self.mapper.label(t_us, estimate)
        page = self.sequence.page if self.sequence.counts(t_us, sample.aoi) else None
        events = self.sequence.sample(t_us, sample.aoi)
        timings_ms = {**estimate.timings_ms, "core": (time.perf_counter() - started) * 1e3}
        latency_ms = (self.frame_now_us() - t_us) / 1e3
        # Captured before the last advance yet processed after it (a stall longer than the
        # watchdog's grace): it did not count, though its time says it could have.
        late = page is None and bool(self.advances) and t_us < self.advances[-1].t_us
        try:
            self._frame_out(
                frame,
                sample=sample,
                page=page,
                late=late,
                timings_ms=timings_ms,
                latency_ms=latency_ms,
            )
        finally:  # whatever happens to the record, the page's decision is acted on
            self._handle(events)
            self.last_frame_us = t_us
            self._progress.set()
        return sample

    def _frame_out(
        self,
        frame: FrameResult,
        *,
        sample: LabelledSample,
        page: int | None,
        late: bool,
        timings_ms: dict[str, float],
        latency_ms: float,
    ) -> None:
        self._record(
            frame.record(sample, page=page, latency_ms=latency_ms, timings_ms=timings_ms, late=late)
        )
        gaze = payloads.gaze(
            sample,
            spread_deg=frame.estimate.spread_deg,
            latency_ms=latency_ms,
            evidence=self.sequence.evidence(),
        )
        self._stage.publish(gaze, frame.t_us)

    def press(self, page: int) -> bool:
        """The tablet button on ``page``; True when it advanced the page."""
        if self._clock.offset_us is None:  # no frame yet: no page can be on screen
            return False
        t_us = self.frame_now_us()
        self._record(schema.button(page, t_us, on_page=self.sequence.page))
        if self.mode is not Mode.BUTTON or not self._on(page):
            return False
        self._advance(self.sequence.press(t_us))
        return True

    def mark(self, label: str | None = None) -> int | None:
        """The experimenter's mark: the participant finished reading the page on screen
        now (ground truth for tune and report). Returns the page, None when none is on.

        Between an advance and the next page the advanced page is still on the tablet (the
        robot speaks the transition): a mark then counts for it, recorded as after its
        advance. It is what an experimenter sends after a premature advance."""
        if self._clock.offset_us is None or self.sequence.page == 0:
            return None
        page = self.sequence.page
        late = not self.sequence.active
        t_us = self.frame_now_us()
        self._record(schema.mark(page, t_us, after_advance=late, label=label))
        self._stage.publish(payloads.mark(page, after_advance=late, label=label), t_us)
        return page

    def stop(self, reason: str) -> None:
        """Note why the session ended early."""
        if not self.end_reason:
            self.end_reason = reason

    # --- outputs ----------------------------------------------------------------------

    def _handle(self, events: list[Event]) -> None:
        for event in events:
            if isinstance(event, StateChanged):
                self._record(schema.state(event))
                self._stage.publish(payloads.state_changed(event), event.t_us)
                if event.to_state is State.DISENGAGED and self.mode is Mode.BUTTON:
                    # Shadow mode: the gaze detector's would-be completion of this page.
                    self._record(schema.completion(event.page, event.t_us))
            elif isinstance(event, PageAdvanced):
                self._advance(event)

    def _advance(self, event: PageAdvanced) -> None:
        self.advances.append(event)
        self._record(schema.advance(event, acted_us=self.frame_now_us()))
        self._stage.publish(payloads.page_advanced(event), event.t_us)
        log.info("page advanced", page=event.page, reason=event.reason.value, t=to_s(event.t_us))
        self._checkpoint()
        self._advanced.set()

    def _record(self, record: Record) -> None:
        if self.recorder is not None:
            self.recorder.write(record)

    def _checkpoint(self) -> None:
        """A page boundary: the recording so far goes to the disk (fsync)."""
        if self.recorder is not None:
            self.recorder.checkpoint()
