"""``gazed run``: one asyncio process, every task owned by one TaskGroup.

    capture (adapter.frames) -> latest-frame slot -> inference (worker thread) -> core
        -> actions (robot), events (ZeroMQ PUB), recorder

Start-up loads the scenario and the model and binds the sockets (events, control, pages),
then tells systemd ``READY=1``; the robot is connected afterwards, retried while it is
away, so a robot that is off does not stop the service from starting. While the loop and
the stages answer, ``WATCHDOG=1`` goes out, also while the robot is away. A stop
(``SIGTERM``, ``SIGINT``, ``{"cmd": "stop"}`` for the session) ends the session, flushes
its recording, unsubscribes the camera and closes the sockets within :data:`SHUTDOWN_S`.
"""

from __future__ import annotations

import asyncio
import contextlib
import re
import statistics
import time
from collections import deque
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import structlog
import zmq
import zmq.asyncio

import gazed
from gazed.checksum import sha256_of
from gazed.config import Config, to_toml
from gazed.config.builders import gaze_mapper
from gazed.core.clock import ClockSteps, FrameClock
from gazed.core.pages import Mode
from gazed.core.timebase import to_s, to_us
from gazed.errors import RequestError
from gazed.record.writer import Recorder
from gazed.service.control import ControlServer
from gazed.service.events import EventPublisher, Listener
from gazed.service.latest_slot import LatestSlot
from gazed.service.pages import PageServer, TabletState
from gazed.service.scenario_folder import ScenarioFolder, load_scenario
from gazed.service.session import FrameResult, LiveSession
from gazed.service.systemd import Notifier
from gazed.vision.estimator import Estimator, GazeEstimate, estimator_from_config, finite
from robot_adapters import adapter_from_config
from robot_adapters.base import Frame, RobotAdapter, retried

log = structlog.get_logger("gazed.daemon")

SHUTDOWN_S = 5.0
CLOSE_ROBOT_S = 3.5
CLOCK_HORIZON_S = 10.0
STALL_S = 10.0
"""An inference call running longer than this means the stage no longer answers."""
TAKE_TIMEOUT_S = 1.0
CONNECT_RETRY_S = (0.5, 1.0, 2.0, 5.0)
MAX_PARTICIPANT = 64
TIMING_WINDOW = 50


def host_us() -> int:
    """The host clock, integer microseconds (monotonic)."""
    return time.monotonic_ns() // 1000


class Daemon:
    """The service. ``estimator`` and ``robot`` default to what the configuration names;
    ``listeners`` see every event as it is published (the demo's timeline)."""

    def __init__(
        self,
        config: Config,
        *,
        once: bool = False,
        estimator: Estimator | None = None,
        environ: Mapping[str, str] | None = None,
        listeners: Sequence[Listener] = (),
    ) -> None:
        self.config = config
        self._listeners = list(listeners)
        self.once = once
        self._estimator = estimator
        self._robot: RobotAdapter | None = None
        self._notifier = Notifier(environ)
        self._clock = FrameClock(to_us(CLOCK_HORIZON_S))
        self._slot: LatestSlot[tuple[Frame, int, int]] = LatestSlot()
        """(frame, host receive time, capture time on the continuous clock)."""
        self._steps: ClockSteps | None = None
        self._held_back = 0
        self._stop = asyncio.Event()
        self._session: LiveSession | None = None
        self._session_task: asyncio.Task[None] | None = None
        self._finishing: dict[str, asyncio.Task[None]] = {}
        self._tasks: asyncio.TaskGroup | None = None
        self._monitor = gaze_mapper(config)
        self._inference_ms: deque[float] = deque(maxlen=TIMING_WINDOW)
        """The latest frames' inference times, for health."""
        self._busy_since: float | None = None
        self._beat = time.monotonic()
        self._model_sha256 = ""
        self.scenario: ScenarioFolder | None = None
        self.publisher: EventPublisher | None = None
        self.control: ControlServer | None = None
        self.pages: PageServer | None = None
        self.exit_code = 1 if once else 0
        """``--once``: 0 only when the session's last page advanced."""
        self.finished_sessions: list[LiveSession] = []
        self.ready = asyncio.Event()
        """Set once the model is loaded and the sockets are bound."""

    @property
    def session(self) -> LiveSession | None:
        """The session running now."""
        return self._session

    # --- life -----------------------------------------------------------------------

    def request_stop(self) -> None:
        """Shut down (a signal, the end of a ``--once`` session)."""
        self._stop.set()

    async def run(self) -> int:
        """Serve until stopped; returns the exit code (0: clean)."""
        config = self.config
        self.scenario = await asyncio.to_thread(load_scenario, config.scenario.path)
        if self._estimator is None:
            self._estimator = await asyncio.to_thread(estimator_from_config, config)
            self._model_sha256 = config.model.sha256 or await asyncio.to_thread(
                sha256_of, Path(config.model.path)
            )
        robot = self._robot = adapter_from_config(config)
        # Only a robot's own clock steps (NTP): a file's or a webcam's never does.
        self._steps = ClockSteps() if robot.own_clock else None
        context = zmq.Context()
        async_context = zmq.asyncio.Context()
        executor = ThreadPoolExecutor(1, thread_name_prefix="gazed-inference")
        try:
            self.publisher = EventPublisher(context, config.events.pub, config.events.hwm)
            for listener in self._listeners:
                self.publisher.listen(listener)
            self.control = ControlServer(async_context, config.events.control, self._on_request)
            self.pages = PageServer(self.scenario, state=self._tablet_state, press=self._press)
            base = await self.pages.start(config.pages.listen, config.pages.public_url)
            log.info(
                "ready",
                events=self.publisher.endpoint,
                control=self.control.endpoint,
                pages=base,
                provider=self._estimator.provider,
            )
            self._notifier.send("READY=1", "STATUS=model loaded, sockets bound")
            self.ready.set()
            try:
                await self._serve(robot, executor)
            except ExceptionGroup as group:
                # A stage that fails ends the service; say why in one line, not a group.
                for error in group.exceptions[1:]:
                    log.error("stage failed", error=repr(error))
                raise group.exceptions[0] from None
        finally:
            await self._close(robot, context, async_context, executor)
        return self.exit_code

    async def _serve(self, robot: RobotAdapter, executor: ThreadPoolExecutor) -> None:
        """The stages, under one TaskGroup, until a stop."""
        config = self.config
        assert self.control is not None
        try:
            async with asyncio.TaskGroup() as tasks:
                self._tasks = tasks
                stages = [
                    tasks.create_task(self._capture(robot)),
                    tasks.create_task(self._inference(executor)),
                    tasks.create_task(self._health()),
                    tasks.create_task(self.control.serve()),
                ]
                if (self.once or config.scenario.autostart) and not self._stop.is_set():
                    self._start_session(config.scenario.participant, config.scenario.mode)
                await self._stop.wait()
                self._notifier.send("STOPPING=1")
                await self._end_session("shutdown")
                for task in stages:
                    task.cancel()
        finally:
            self._tasks = None

    async def _close(
        self,
        robot: RobotAdapter,
        context: zmq.Context[Any],
        async_context: zmq.asyncio.Context,
        executor: ThreadPoolExecutor,
    ) -> None:
        """Release everything, each step bounded so the whole stays within SHUTDOWN_S."""
        try:
            await asyncio.wait_for(robot.close(), CLOSE_ROBOT_S)
        except TimeoutError:
            log.warning("the robot did not close in time", timeout_s=CLOSE_ROBOT_S)
        if self.pages is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.pages.close(), 1.0)
        for closer in (self.control, self.publisher):
            if closer is not None:
                closer.close()
        context.term()
        async_context.term()
        executor.shutdown(wait=False, cancel_futures=True)
        self._notifier.close()
        log.info("stopped")

    # --- stages -----------------------------------------------------------------------

    async def _capture(self, robot: RobotAdapter) -> None:
        if robot.comes_back:
            await retried(robot.connect, CONNECT_RETRY_S, "connect")
        else:  # a video file or a webcam does not come back by waiting
            await robot.connect()
        async for frame in robot.frames():
            received = host_us()
            steps = self._steps
            step = 0 if steps is None else steps.correction_us
            captured = to_us(frame.t_capture_s)
            t_us = captured if steps is None else steps.correct(self._clock, received, captured)
            if t_us is None:  # a possible step in the robot's clock: held back
                self._held_back += 1
                continue
            if steps is not None and steps.correction_us != step:
                log.warning(
                    "the robot's clock stepped: capture times corrected",
                    step_s=to_s(steps.correction_us - step),
                )
                if self._session is not None and self._session.recorder is not None:
                    self._session.recorder.record(
                        "clock_step", correction_us=steps.correction_us, host_us=received
                    )
            self._clock.observe(received, t_us)
            self._slot.put((frame, received, t_us))
        log.warning("the camera stream ended; pages now advance by their watchdog")

    async def _inference(self, executor: ThreadPoolExecutor) -> None:
        loop = asyncio.get_running_loop()
        estimator = self._estimator
        assert estimator is not None
        while True:
            self._beat = time.monotonic()
            item = await self._slot.take(TAKE_TIMEOUT_S)
            if item is None:
                continue
            frame, received, t_capture_us = item
            self._busy_since = time.monotonic()
            try:
                estimate: GazeEstimate = await loop.run_in_executor(
                    executor, estimator.estimate, frame.image, to_s(t_capture_us)
                )
            except Exception:  # one bad frame must not end the service
                log.exception("inference failed on a frame", seq=frame.seq)
                continue
            finally:
                self._busy_since = None
            estimate = finite(estimate)
            took = estimate.timings_ms
            self._inference_ms.append(sum(took.values()))
            result = FrameResult(t_capture_us, frame.seq, estimate, received)
            session = self._session
            if session is not None and not session.finished:
                session.on_frame(result)
                if session.recorder is not None:
                    session.recorder.frame_image(frame.seq, frame.image)
            else:
                self._monitor_frame(result)

    def _monitor_frame(self, result: FrameResult) -> None:
        """Between sessions the gaze is still published, to place a participant."""
        estimate = result.estimate
        sample = self._monitor.label(result.t_us, estimate)
        assert self.publisher is not None
        latency_ms = (self._clock.to_frame_time(host_us()) - result.t_us) / 1e3
        self.publisher.publish("gaze", to_s(result.t_us), **sample.fields(), latency_ms=latency_ms)

    async def _health(self) -> None:
        interval = self.config.events.health_s
        if self._notifier.watchdog_s is not None:
            interval = min(interval, self._notifier.watchdog_s / 2)
        while True:
            await asyncio.sleep(interval)
            assert self.publisher is not None
            self.publisher.publish("health", self._frame_now_s(), **self.health())
            if self.stages_answer():
                self._notifier.send("WATCHDOG=1")
            else:
                log.warning("a stage does not answer: no watchdog ping", **self.health())

    def stages_answer(self) -> bool:
        """Whether the inference stage is alive (waiting for frames counts, as while the
        robot is away); the event loop is, since this runs on it."""
        now = time.monotonic()
        busy = self._busy_since
        return now - self._beat < STALL_S + TAKE_TIMEOUT_S and (
            busy is None or now - busy < STALL_S
        )

    def health(self) -> dict[str, Any]:
        """The health event's fields."""
        assert self._robot is not None
        assert self._estimator is not None
        robot = self._robot.health()
        timings = self._inference_ms
        return {
            "frames_in": robot.frames_received,
            "frames_rejected": robot.frames_rejected + self._held_back,
            "frames_skipped": self._slot.skipped,
            "inference_ms": round(statistics.median(timings), 3) if timings else None,
            "provider": self._estimator.provider,
            "robot_connected": robot.connected,
        }

    def _frame_now_s(self) -> float | None:
        t_us = self._clock.frame_time_or_none(host_us())
        return None if t_us is None else to_s(t_us)

    # --- sessions ---------------------------------------------------------------------

    def _start_session(self, participant: str, condition: str) -> LiveSession:
        assert self._tasks is not None
        assert self.scenario is not None
        assert self.publisher is not None
        assert self.pages is not None
        assert self._robot is not None
        config = self.config
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")
        name = re.sub(r"[^A-Za-z0-9_-]+", "_", participant) or "anonymous"
        session_id = f"{stamp}-{name}-{condition}"
        recorder = None
        if config.recording.dir:
            recorder = Recorder.create(
                Path(config.recording.dir),
                session_id,
                config_toml=to_toml(config),
                meta=self._meta(session_id, participant, condition),
                frames=config.recording.frames,
            )
            recorder.record_start(
                config,
                session=session_id,
                participant=participant,
                condition=condition,
                timeouts_us=self.scenario.timeouts_us(config.scenario.timeout_s),
                host_us=host_us(),
            )
        self.publisher.begin(session_id)
        session = LiveSession(
            session_id=session_id,
            participant=participant,
            mode=Mode(condition),
            config=config,
            scenario=self.scenario,
            robot=self._robot,
            clock=self._clock,
            host_us=host_us,
            publisher=self.publisher,
            pages=self.pages,
            recorder=recorder,
        )
        self._session = session
        self._session_task = self._tasks.create_task(self._run_session(session))
        log.info(
            "session started",
            session=session_id,
            participant=participant,
            condition=condition,
            recording=None if recorder is None else str(recorder.folder),
        )
        return session

    async def _run_session(self, session: LiveSession) -> None:
        recorder = session.recorder
        flusher = asyncio.create_task(recorder.run()) if recorder is not None else None
        try:
            await session.run()
        except asyncio.CancelledError:
            session.stop("stopped")
        finally:
            # Shielded: a stop that arrives now must not cut the recording's last flush.
            await asyncio.shield(self._finish(session, flusher))

    def _finish(
        self, session: LiveSession, flusher: asyncio.Task[None] | None
    ) -> asyncio.Task[None]:
        """The one closing of a session (whoever asks first starts it, all wait for it)."""
        task = self._finishing.get(session.session_id)
        if task is None:
            task = asyncio.create_task(self._finish_session(session, flusher))
            self._finishing[session.session_id] = task
        return task

    async def _finish_session(
        self, session: LiveSession, flusher: asyncio.Task[None] | None
    ) -> None:
        """Close a session: its recording flushed, the end announced, the slot freed."""
        self.finished_sessions.append(session)
        if self._session is session:
            self._session = None
            self._session_task = None
        if flusher is not None:
            flusher.cancel()
            await asyncio.gather(flusher, return_exceptions=True)
        reason = session.end_reason or "stopped"
        assert self.publisher is not None
        self.publisher.publish("session", self._frame_now_s(), event="ended", reason=reason)
        self.publisher.begin("")  # between sessions
        recorder = session.recorder
        if recorder is not None:
            recorder.record("end", reason=reason, host_us=host_us())
            await recorder.close()
        log.info("session ended", session=session.session_id, reason=reason)
        if self.once:
            self.exit_code = 0 if session.finished else 1
            self.request_stop()

    async def _end_session(self, reason: str) -> str | None:
        session, task = self._session, self._session_task
        if session is None or task is None:
            return None
        if not task.done() and not session.finished:
            session.stop(reason)
            task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        # Cancelled before it ever ran, its own cleanup did not start either.
        await self._finish(session, None)
        return session.session_id

    def _meta(self, session_id: str, participant: str, condition: str) -> dict[str, Any]:
        config = self.config
        assert self._estimator is not None
        assert self.scenario is not None
        return {
            "session": session_id,
            "participant": participant,
            "condition": condition,
            "gazed_version": gazed.__version__,
            "started_utc": datetime.now(UTC).isoformat(),
            "model": (
                {"path": config.model.path, "sha256": self._model_sha256}
                if self._model_sha256
                else None
            ),
            "provider": self._estimator.provider,
            "robot": {"adapter": config.robot.adapter, "url": config.robot.url},
            "scenario": {
                "title": self.scenario.title,
                "root": str(self.scenario.root),
                "pages": [
                    {"page": p.number, "file": p.file, "url": p.url, "say": p.say}
                    for p in self.scenario.pages
                ],
            },
        }

    # --- control, tablet ----------------------------------------------------------------

    async def _on_request(self, request: dict[str, Any]) -> dict[str, Any]:
        cmd = request["cmd"]
        if cmd == "status":
            return {"ok": True, **self.status()}
        if cmd == "mark":
            session = self._session
            marked = None if session is None else session.mark()
            if session is None or marked is None:
                raise RequestError("no page is on screen to mark")
            return {"ok": True, "session": session.session_id, "page": marked}
        if cmd == "stop":
            ended = await self._end_session("stopped")
            if ended is None:
                raise RequestError("no session is running")
            return {"ok": True, "session": ended}
        participant = request.get("participant", "")
        condition = request.get("condition", self.config.scenario.mode)
        if not isinstance(participant, str) or len(participant) > MAX_PARTICIPANT:
            raise RequestError(
                f"participant must be a string of at most {MAX_PARTICIPANT} characters"
            )
        if condition not in ("gaze", "button"):
            raise RequestError(f"condition = {condition!r}: must be gaze or button")
        if self._stop.is_set():
            raise RequestError("gazed is shutting down")
        if self._session is not None:
            raise RequestError(f"session {self._session.session_id} is running; stop it first")
        session = self._start_session(participant, condition)
        return {"ok": True, "session": session.session_id}

    def status(self) -> dict[str, Any]:
        """What ``{"cmd": "status"}`` answers besides ``ok``."""
        session = self._session
        return {
            "session": None if session is None else session.session_id,
            "participant": None if session is None else session.participant,
            "condition": None if session is None else session.mode.value,
            "page": None if session is None else session.sequence.page,
            "state": None if session is None else session.sequence.state.value,
            **self.health(),
        }

    def _tablet_state(self) -> TabletState:
        session = self._session
        if session is None:
            return TabletState("", 0, button=False)
        return TabletState(session.session_id, session.sequence.page, session.mode is Mode.BUTTON)

    def _press(self, page: int) -> bool:
        session = self._session
        return session is not None and session.press(page)


def serve(daemon: Daemon) -> int:
    """Run the daemon until it stops, with SIGTERM and SIGINT as a clean stop.

    A second SIGINT forces the exit; so does a shutdown that overruns :data:`SHUTDOWN_S`
    (a robot call that never returns must not keep systemd waiting). The caller should
    leave with ``os._exit`` afterwards: worker threads may still be in robot calls.
    """
    import os
    import signal
    import threading

    async def main() -> int:
        loop = asyncio.get_running_loop()
        signals: list[int] = []

        def on_signal(number: int) -> None:
            signals.append(number)
            if len(signals) > 1 and number == signal.SIGINT:
                log.warning("second SIGINT: forced exit")
                os._exit(130)
            if len(signals) == 1:
                log.info("stopping", signal=signal.Signals(number).name)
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
