"""``gazed run``: one asyncio process; the stages and the sessions are tasks of one TaskGroup.

What it uses is opened by :mod:`gazed.service.resources` onto its ``AsyncExitStack``; the
frames go through :mod:`gazed.service.pipeline` to :mod:`gazed.service.session.manager`.
The daemon runs the stages, answers the control requests and tells systemd ``READY=1``
before the robot is connected (docs/architecture.md, "Inside the service").
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, assert_never

import structlog

from gazed.config import Config
from gazed.core.pages import Mode
from gazed.errors import GazedError, OutputError, RequestError
from gazed.record.writer import check_room
from gazed.service.bus import payloads
from gazed.service.bus.control import ControlServer
from gazed.service.bus.events import Listener
from gazed.service.bus.publisher import EventPublisher
from gazed.service.bus.requests import Calibrate, Mark, Request, Start, Status, Stop
from gazed.service.descriptors import ensure_budget
from gazed.service.host_clock import MONOTONIC, HostClock
from gazed.service.loop_errors import LoopErrors
from gazed.service.pipeline import FrameResult, frame_now_s
from gazed.service.resources import Resources, open_resources
from gazed.service.session.live import LiveSession
from gazed.service.web.console import ConsoleServer
from gazed.service.web.tablet import PageServer
from gazed.vision.estimator import Estimator
from robot_adapters.base import Image, RobotAdapter

log = structlog.get_logger("gazed.daemon")

SHUTDOWN_S = 5.0
"""The longest a clean stop takes; :mod:`gazed.service.resources` bounds each step within it."""


class Daemon:
    """The service. ``estimator`` and ``robot`` default to the model and the robot the
    configuration names, ``host`` to the host's monotonic clock (a test rig steps its own
    with the frames); ``listeners`` see every event as it is published (the demo's
    timeline), ``taps`` every processed frame with its image, ``on_end`` every session as it
    ends (the demo's summary)."""

    def __init__(
        self,
        config: Config,
        *,
        once: bool = False,
        estimator: Estimator | None = None,
        robot: RobotAdapter | None = None,
        host: HostClock = MONOTONIC,
        environ: Mapping[str, str] | None = None,
        listeners: Sequence[Listener] = (),
        taps: Sequence[Callable[[FrameResult, Image], None]] = (),
        on_end: Callable[[LiveSession], None] | None = None,
    ) -> None:
        self.config = config
        self.once = once
        self._estimator = estimator
        self._robot = robot
        self._host = host
        self._taps = tuple(taps)
        self._environ = environ
        self._listeners = list(listeners)
        self._on_end = on_end
        self._stop = asyncio.Event()
        self._live: Resources | None = None
        self._loop_errors = LoopErrors()
        self.exit_code = 1 if once else 0
        """``--once``: 0 only when the session's last page advanced and it was all recorded."""
        self.ready = asyncio.Event()
        """Set once the model is loaded and the sockets are bound."""

    @property
    def _parts(self) -> Resources:
        if self._live is None:
            raise RuntimeError("the daemon is not running: await run() first")
        return self._live

    @property
    def publisher(self) -> EventPublisher:
        """The events socket (once :attr:`ready` is set)."""
        return self._parts.publisher

    @property
    def control(self) -> ControlServer:
        """The control socket (once :attr:`ready` is set)."""
        return self._parts.control

    @property
    def pages(self) -> PageServer:
        """The tablet's pages (once :attr:`ready` is set)."""
        return self._parts.sessions.pages

    @property
    def console(self) -> ConsoleServer | None:
        """The experimenter's console (once :attr:`ready` is set); None when it is off."""
        return self._parts.console

    @property
    def session(self) -> LiveSession | None:
        """The session running now."""
        return None if self._live is None else self._live.sessions.session

    @property
    def finished_sessions(self) -> tuple[LiveSession, ...]:
        """The latest sessions that ended, oldest first."""
        return () if self._live is None else self._live.sessions.finished

    # --- life -------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Shut down (a signal, the end of a ``--once`` session): the session ends, its
        recording flushed, the camera is unsubscribed and the sockets closed, within
        :data:`SHUTDOWN_S`."""
        self._stop.set()

    async def run(self) -> int:
        """Serve until stopped; returns the exit code (0: clean). File descriptors too few for
        every listener's cap are one ConfigError line (:mod:`gazed.service.descriptors`).
        A ``recording.dir`` that
        is not writable or lacks room is said at once in one line; the service serves on,
        and each start checks again (the disk may have room by then)."""
        ensure_budget(self.config)
        if self.config.recording.dir:
            try:
                check_room(Path(self.config.recording.dir), self.config.recording.min_free_mb)
            except OutputError as why:
                log.error("sessions cannot be recorded", why=str(why))
        async with contextlib.AsyncExitStack() as stack:
            self._loop_errors.install()
            stack.callback(self._loop_errors.remove)
            live = self._live = await open_resources(
                stack,
                self.config,
                estimator=self._estimator,
                robot=self._robot,
                host=self._host,
                taps=self._taps,
                environ=self._environ,
                listeners=self._listeners,
                on_request=self._on_request,
                on_end=self._session_ended,
            )
            live.notifier.send("READY=1", "STATUS=model loaded, sockets bound")
            self.ready.set()
            try:
                await self._serve(live)
            except ExceptionGroup as group:
                # A stage that fails ends the service; say why in one line, not a group.
                for error in group.exceptions[1:]:
                    log.error("stage failed", error=repr(error))
                raise group.exceptions[0] from None
        return self.exit_code

    async def _serve(self, live: Resources) -> None:
        """The stages, under one TaskGroup, until a stop."""
        async with live.tasks as tasks:
            stages = [
                tasks.create_task(live.pipeline.capture()),
                tasks.create_task(live.pipeline.inference()),
                tasks.create_task(self._health(live)),
                tasks.create_task(live.control.serve()),
                tasks.create_task(live.publisher.guard()),
            ]
            if live.console is not None:
                stages.append(tasks.create_task(live.console.serve()))
            if not self._stop.is_set():
                stages.append(tasks.create_task(self._begin(live)))
            await self._stop.wait()
            live.notifier.send("STOPPING=1")
            await live.sessions.end("shutdown")
            for task in stages:
                task.cancel()

    async def _begin(self, live: Resources) -> None:
        """What the daemon does by itself at start-up: the calibration check
        (``calibration.at_start``), then the session (``--once``, ``scenario.autostart``)."""
        config = self.config
        participant = config.scenario.participant
        if config.calibration.at_start:
            try:
                await live.sessions.calibrate(participant)
            except GazedError as why:  # the session starts anyway, knowing nothing yet
                log.warning("the calibration check at start-up failed", why=str(why))
        if (self.once or config.scenario.autostart) and not self._stop.is_set():
            try:
                live.sessions.start(participant, Mode(config.scenario.mode))
            except RequestError as why:  # one was started from the control socket meanwhile
                log.warning("no session started at start-up", why=str(why))

    def _session_ended(self, session: LiveSession) -> None:
        if self.once:
            recorded = session.recorder is None or session.recorder.ok
            self.exit_code = 0 if session.finished and recorded else 1
            self.request_stop()
        if self._on_end is not None:
            self._on_end(session)

    # --- health -----------------------------------------------------------------------

    async def _health(self, live: Resources) -> None:
        """The health beat: the health event, and ``WATCHDOG=1`` while the loop and the
        stages answer (also while the robot is away)."""
        interval = self.config.events.health_s
        if live.notifier.watchdog_s is not None:
            interval = min(interval, live.notifier.watchdog_s / 2)
        while True:
            await asyncio.sleep(interval)
            now_s = frame_now_s(live.clock, self._host)
            live.publisher.publish(self.health(), now_s)
            if self.stages_answer():
                live.notifier.send("WATCHDOG=1")
            else:
                log.warning("a stage does not answer: no watchdog ping", **self.health().fields())

    def stages_answer(self) -> bool:
        """Whether the pipeline's stages answer (the event loop does, since this runs on it)."""
        return self._parts.pipeline.stages_answer()

    def health(self) -> payloads.Health:
        """The health event: the pipeline's counters, whether the recording writes, the
        events socket's resets for subscription floods and its connections, the events
        that could not be packed, the connections that could not be accepted, the control
        socket's connections refused at its cap."""
        return payloads.health(
            self._parts.pipeline.health(),
            self._parts.sessions.recording(),
            subscription_floods=self._parts.publisher.floods,
            subscribers=self._parts.publisher.subscribers,
            events_unpublishable=self._parts.publisher.unpublishable,
            accept_failures=self._loop_errors.accept_failures,
            control_refused=self._parts.control.gate.refused_connections,
        )

    # --- control ----------------------------------------------------------------------

    async def _on_request(self, request: Request) -> dict[str, Any]:
        """Each command's one handler, given the request the parser made
        (:mod:`gazed.service.bus.requests`); a refusal is a :class:`RequestError`."""
        match request:
            case Status():
                return self._status_request(request)
            case Start():
                return self._start_request(request)
            case Stop():
                return await self._stop_request(request)
            case Mark():
                return self._mark_request(request)
            case Calibrate():
                return await self._calibrate_request(request)
            case _:
                assert_never(request)

    def _status_request(self, request: Status) -> dict[str, Any]:
        return {"ok": True, **self.status()}

    def _start_request(self, request: Start) -> dict[str, Any]:
        mode = Mode(self.config.scenario.mode) if request.condition is None else request.condition
        if self._stop.is_set():
            raise RequestError("gazed is shutting down")
        session = self._parts.sessions.start(
            request.participant, mode, calibrated=request.calibration
        )
        anchors = session.anchors
        reply = {
            "ok": True,
            "session": session.session_id,
            "calibration": None if anchors is None else anchors.check_id,
        }
        robot = self._robot_away()
        return reply if robot is None else {**reply, "robot": robot}

    def _robot_away(self) -> str | None:
        """What a start that goes ahead without the robot says of it (the pages and the
        detector need its camera); None when its frames come."""
        pipeline = self._parts.pipeline.health()
        if not pipeline["robot_connected"]:
            return "not connected: no camera frame yet"
        if pipeline["frames_in"] == 0:
            return "connected, no camera frame yet"
        return None

    async def _calibrate_request(self, request: Calibrate) -> dict[str, Any]:
        if self._stop.is_set():
            raise RequestError("gazed is shutting down")
        calibration = await self._parts.sessions.calibrate(request.participant)
        return {"ok": True, **calibration.fields()}

    async def _stop_request(self, request: Stop) -> dict[str, Any]:
        ended = await self._parts.sessions.end("stopped")
        if ended is None:
            raise RequestError("no session is running")
        return {"ok": True, "session": ended}

    def _mark_request(self, request: Mark) -> dict[str, Any]:
        session, page = self._parts.sessions.mark(request.label)
        return {"ok": True, "session": session, "page": page}

    def status(self) -> dict[str, Any]:
        """What ``{"cmd": "status"}`` answers besides ``ok``."""
        return {**self._parts.sessions.status(), **self.health().fields()}
