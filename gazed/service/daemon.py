"""``gazed run``: one asyncio process, every task owned by one TaskGroup.

    capture (adapter.frames) -> latest-frame slot -> inference (worker thread) -> core
        -> actions (robot), events (ZeroMQ PUB), recorder

Start-up loads the scenario and the model and binds the sockets (events, control, pages),
then tells systemd ``READY=1``; the robot is connected afterwards, retried while it is
away, so a robot that is off does not stop the service from starting. While the loop and
the stages answer, ``WATCHDOG=1`` goes out, also while the robot is away. A stop
(``SIGTERM``, ``SIGINT``, ``{"cmd": "stop"}`` for the session) ends the session, flushes
its recording, unsubscribes the camera and closes the sockets within :data:`SHUTDOWN_S`.

The frames go through :mod:`gazed.service.pipeline`, the sessions are
:mod:`gazed.service.sessions`; the daemon holds what they use, answers the control
socket and talks to systemd.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog
import zmq
import zmq.asyncio

from gazed.checksum import sha256_of
from gazed.config import Config
from gazed.core.clock import FrameClock
from gazed.core.pages import Mode
from gazed.core.timebase import to_us
from gazed.errors import RequestError
from gazed.service.control import Command, ControlServer, Handler, command_of, start_fields
from gazed.service.events import EventPublisher, Listener, Topic
from gazed.service.pages import PageServer
from gazed.service.pipeline import Pipeline, frame_now_s
from gazed.service.robot import adapter_from_config
from gazed.service.scenario_folder import load_scenario
from gazed.service.session import LiveSession
from gazed.service.sessions import SessionManager
from gazed.service.systemd import Notifier
from gazed.vision.estimator import Estimator, estimator_from_config
from robot_adapters.base import RobotAdapter

log = structlog.get_logger("gazed.daemon")

SHUTDOWN_S = 5.0
CLOSE_ROBOT_S = 3.5
CLOSE_PAGES_S = 1.0
CLOCK_HORIZON_S = 10.0


@dataclass(frozen=True, slots=True)
class _Live:
    """What :meth:`Daemon.run` opened for the stages."""

    notifier: Notifier
    publisher: EventPublisher
    control: ControlServer
    clock: FrameClock
    pipeline: Pipeline
    sessions: SessionManager
    tasks: asyncio.TaskGroup
    """Not entered yet: :meth:`Daemon._serve` runs the stages in it, the sessions theirs."""


class Daemon:
    """The service. ``estimator`` defaults to the model the configuration names (the robot
    is always the one it names); ``listeners`` see every event as it is published (the
    demo's timeline)."""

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
        self.once = once
        self._estimator = estimator
        self._environ = environ
        self._listeners = list(listeners)
        self._stop = asyncio.Event()
        self._live: _Live | None = None
        self._handlers: dict[Command, Handler] = {
            Command.STATUS: self._status_request,
            Command.START: self._start_request,
            Command.STOP: self._stop_request,
            Command.MARK: self._mark_request,
        }
        self.exit_code = 1 if once else 0
        """``--once``: 0 only when the session's last page advanced."""
        self.ready = asyncio.Event()
        """Set once the model is loaded and the sockets are bound."""

    @property
    def _parts(self) -> _Live:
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
    def session(self) -> LiveSession | None:
        """The session running now."""
        return None if self._live is None else self._live.sessions.session

    @property
    def finished_sessions(self) -> tuple[LiveSession, ...]:
        """The latest sessions that ended, oldest first."""
        return () if self._live is None else self._live.sessions.finished

    # --- life -------------------------------------------------------------------------

    def request_stop(self) -> None:
        """Shut down (a signal, the end of a ``--once`` session)."""
        self._stop.set()

    async def run(self) -> int:
        """Serve until stopped; returns the exit code (0: clean)."""
        async with contextlib.AsyncExitStack() as stack:
            live = self._live = await self._open(stack)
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

    async def _open(self, stack: contextlib.AsyncExitStack) -> _Live:
        """Load, bind and start what the stages use; ``stack`` releases it all in reverse,
        each step bounded so the whole stays within SHUTDOWN_S."""
        config = self.config
        scenario = await asyncio.to_thread(load_scenario, config.scenario.path)
        estimator, model_sha256 = self._estimator, ""
        if estimator is None:
            estimator = await asyncio.to_thread(estimator_from_config, config)
            model_sha256 = config.model.sha256 or await asyncio.to_thread(
                sha256_of, Path(config.model.path)
            )
        robot = adapter_from_config(config)
        stack.callback(log.info, "stopped")
        notifier = stack.enter_context(contextlib.closing(Notifier(self._environ)))
        executor = ThreadPoolExecutor(1, thread_name_prefix="gazed-inference")
        stack.callback(executor.shutdown, wait=False, cancel_futures=True)
        async_context = zmq.asyncio.Context()
        stack.callback(async_context.term)
        context: zmq.Context[Any] = zmq.Context()
        stack.callback(context.term)
        publisher = stack.enter_context(
            contextlib.closing(EventPublisher(context, config.events.pub, config.events.hwm))
        )
        for listener in self._listeners:
            publisher.listen(listener)
        control = stack.enter_context(
            contextlib.closing(
                ControlServer(async_context, config.events.control, self._on_request)
            )
        )
        clock = FrameClock(to_us(CLOCK_HORIZON_S))
        tasks = asyncio.TaskGroup()
        sessions = SessionManager(
            config,
            scenario=scenario,
            robot=robot,
            clock=clock,
            publisher=publisher,
            tasks=tasks,
            provider=estimator.provider,
            model_sha256=model_sha256,
            on_end=self._session_ended,
        )
        stack.push_async_callback(_close_pages, sessions.pages)
        # The robot goes first: it is connected only once the stages run.
        stack.push_async_callback(_close_robot, robot)
        base = await sessions.pages.start(config.pages.listen, config.pages.public_url)
        log.info(
            "ready",
            events=publisher.endpoint,
            control=control.endpoint,
            pages=base,
            provider=estimator.provider,
        )
        pipeline = Pipeline(robot, estimator, executor, clock, sessions)
        return _Live(notifier, publisher, control, clock, pipeline, sessions, tasks)

    async def _serve(self, live: _Live) -> None:
        """The stages, under one TaskGroup, until a stop."""
        config = self.config
        async with live.tasks as tasks:
            stages = [
                tasks.create_task(live.pipeline.capture()),
                tasks.create_task(live.pipeline.inference()),
                tasks.create_task(self._health(live)),
                tasks.create_task(live.control.serve()),
            ]
            if (self.once or config.scenario.autostart) and not self._stop.is_set():
                live.sessions.start(config.scenario.participant, Mode(config.scenario.mode))
            await self._stop.wait()
            live.notifier.send("STOPPING=1")
            await live.sessions.end("shutdown")
            for task in stages:
                task.cancel()

    def _session_ended(self, session: LiveSession) -> None:
        if self.once:
            self.exit_code = 0 if session.finished else 1
            self.request_stop()

    # --- health -----------------------------------------------------------------------

    async def _health(self, live: _Live) -> None:
        interval = self.config.events.health_s
        if live.notifier.watchdog_s is not None:
            interval = min(interval, live.notifier.watchdog_s / 2)
        while True:
            await asyncio.sleep(interval)
            live.publisher.publish(Topic.HEALTH, frame_now_s(live.clock), **self.health())
            if self.stages_answer():
                live.notifier.send("WATCHDOG=1")
            else:
                log.warning("a stage does not answer: no watchdog ping", **self.health())

    def stages_answer(self) -> bool:
        """Whether the pipeline's stages answer (the event loop does, since this runs on it)."""
        return self._parts.pipeline.stages_answer()

    def health(self) -> dict[str, Any]:
        """The health event's fields."""
        return self._parts.pipeline.health()

    # --- control ----------------------------------------------------------------------

    async def _on_request(self, request: dict[str, Any]) -> dict[str, Any]:
        return await self._handlers[command_of(request)](request)

    async def _status_request(self, request: dict[str, Any]) -> dict[str, Any]:
        return {"ok": True, **self.status()}

    async def _start_request(self, request: dict[str, Any]) -> dict[str, Any]:
        participant, mode = start_fields(request, self.config.scenario.mode)
        if self._stop.is_set():
            raise RequestError("gazed is shutting down")
        session = self._parts.sessions.start(participant, mode)
        return {"ok": True, "session": session.session_id}

    async def _stop_request(self, request: dict[str, Any]) -> dict[str, Any]:
        ended = await self._parts.sessions.end("stopped")
        if ended is None:
            raise RequestError("no session is running")
        return {"ok": True, "session": ended}

    async def _mark_request(self, request: dict[str, Any]) -> dict[str, Any]:
        session, page = self._parts.sessions.mark()
        return {"ok": True, "session": session, "page": page}

    def status(self) -> dict[str, Any]:
        """What ``{"cmd": "status"}`` answers besides ``ok``."""
        return {**self._parts.sessions.status(), **self.health()}


async def _close_robot(robot: RobotAdapter) -> None:
    try:
        await asyncio.wait_for(robot.close(), CLOSE_ROBOT_S)
    except TimeoutError:
        log.warning("the robot did not close in time", timeout_s=CLOSE_ROBOT_S)


async def _close_pages(pages: PageServer) -> None:
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(pages.close(), CLOSE_PAGES_S)
