"""What the daemon holds while it runs, opened in order onto one ``AsyncExitStack``.

:func:`open_resources` loads the scenario and the model, binds the sockets (events, control,
pages, console) and builds the pipeline and the session manager over them; the stack
releases everything in reverse, each step bounded, within the daemon's ``SHUTDOWN_S``
(docs/architecture.md, "How a frame goes from the camera to the robot's command").
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Awaitable, Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import structlog
import zmq
import zmq.asyncio

from gazed.checksum import sha256_of
from gazed.config import Config
from gazed.core.clock import FrameClock
from gazed.core.timebase import to_s, to_us
from gazed.service.bus.control import ControlServer, Handler
from gazed.service.bus.curve import server_curve, start_authenticator, stop_authenticator
from gazed.service.bus.events import Listener
from gazed.service.bus.lsl import LslOutlets
from gazed.service.bus.publisher import EventPublisher
from gazed.service.host_clock import HostClock
from gazed.service.pipeline import FrameResult, Pipeline, frame_now_s
from gazed.service.robot import adapter_from_config
from gazed.service.scenario_folder import load_scenario
from gazed.service.session.live import LiveSession
from gazed.service.session.manager import SessionManager
from gazed.service.systemd import Notifier
from gazed.service.web.console import ConsoleServer
from gazed.service.web.console_view import ConsoleView
from gazed.vision.estimator import Estimator, estimator_from_config
from robot_adapters.base import Image, RobotAdapter

# The daemon's logger: "ready" and "stopped" have always been the daemon's lines.
log = structlog.get_logger("gazed.daemon")

CLOSE_ROBOT_S = 3.5
CLOSE_PAGES_S = 1.0
CLOSE_CONSOLE_S = 1.0
CLOCK_HORIZON_S = 10.0


@dataclass(frozen=True, slots=True)
class Resources:
    """What the stages use, ready: none of it is optional."""

    notifier: Notifier
    publisher: EventPublisher
    control: ControlServer
    clock: FrameClock
    pipeline: Pipeline
    sessions: SessionManager
    console: ConsoleServer | None
    """None with ``console.enabled = false``."""
    tasks: asyncio.TaskGroup
    """Not entered yet: the daemon runs the stages in it, the sessions theirs."""


async def open_resources(
    stack: contextlib.AsyncExitStack,
    config: Config,
    *,
    estimator: Estimator | None,
    robot: RobotAdapter | None,
    host: HostClock,
    taps: Sequence[Callable[[FrameResult, Image], None]],
    environ: Mapping[str, str] | None,
    listeners: Sequence[Listener],
    on_request: Handler,
    on_end: Callable[[LiveSession], None],
) -> Resources:
    """Load, bind and start what the stages use; ``stack`` releases it all in reverse,
    each step bounded so the whole stays within SHUTDOWN_S: the console (1 s), the robot
    (3.5 s), the page server (1 s), the Lab Streaming Layer outlets, the control and events
    sockets, the CURVE authenticator (1 s), the ZeroMQ context, the inference executor,
    the systemd notifier."""
    scenario = await asyncio.to_thread(load_scenario, config.scenario.path)
    model_sha256 = ""
    if estimator is None:
        estimator = await asyncio.to_thread(estimator_from_config, config)
        model_sha256 = config.model.sha256 or await asyncio.to_thread(
            sha256_of, Path(config.model.path)
        )
    if robot is None:
        robot = adapter_from_config(config)
    stack.callback(log.info, "stopped")
    notifier = stack.enter_context(contextlib.closing(Notifier(environ)))
    executor = ThreadPoolExecutor(1, thread_name_prefix="gazed-inference")
    stack.callback(executor.shutdown, wait=False, cancel_futures=True)
    async_context = zmq.asyncio.Context()
    stack.callback(async_context.term)
    curve = server_curve(config.events.curve_server_secret, config.events.curve_allowed_clients)
    if curve is not None:
        # The control socket's handshakes ask its context's ZAP handler (the events
        # relay runs its own). Closed after the socket, before the context ends.
        stack.push_async_callback(stop_authenticator, start_authenticator(async_context, curve))
    # Starting the events relay waits for its process to bind: not on the loop.
    publisher = stack.enter_context(
        contextlib.closing(
            await asyncio.to_thread(
                EventPublisher, config.events.pub, config.events.hwm, curve=curve
            )
        )
    )
    for listener in listeners:
        publisher.listen(listener)
    control = stack.enter_context(
        contextlib.closing(
            ControlServer(async_context, config.events.control, on_request, curve=curve)
        )
    )
    clock = FrameClock(to_us(CLOCK_HORIZON_S))
    if config.lsl.enabled:
        outlets = LslOutlets(
            clock,
            config.robot.fps,
            events=publisher.endpoint,
            host_clock=host,
            config_file=config.lsl.config_file,
        )
        stack.enter_context(contextlib.closing(outlets))
        publisher.listen(outlets.on_event)
    tasks = asyncio.TaskGroup()
    sessions = SessionManager(
        config,
        scenario=scenario,
        robot=robot,
        clock=clock,
        host=host,
        publisher=publisher,
        tasks=tasks,
        provider=estimator.provider,
        model_sha256=model_sha256,
        on_end=on_end,
    )
    stack.push_async_callback(_close_within, sessions.pages.close, CLOSE_PAGES_S)
    # The robot goes first: it is connected only once the stages run.
    stack.push_async_callback(_close_robot, robot)
    base = await sessions.pages.start(config.pages.listen, config.pages.public_url)
    console = None
    if config.console.enabled:
        view = ConsoleView(
            config,
            scenario,
            now_s=lambda: frame_now_s(clock, host),
            host_s=lambda: to_s(host.now_us()),
        )
        publisher.listen(view.on_event)
        console = ConsoleServer.from_config(config, view, control.answerer, scenario)
        stack.push_async_callback(_close_within, console.close, CLOSE_CONSOLE_S)
        await console.start(config.console.listen)
    log.info(
        "ready",
        events=publisher.endpoint,
        control=control.endpoint,
        pages=base,
        console=None if console is None else console.url,
        provider=estimator.provider,
    )
    if console is not None and config.console.preview:
        taps = (console.on_frame, *taps)
    pipeline = Pipeline(robot, estimator, executor, clock, sessions, host=host, taps=taps)
    return Resources(notifier, publisher, control, clock, pipeline, sessions, console, tasks)


async def _close_robot(robot: RobotAdapter) -> None:
    try:
        await asyncio.wait_for(robot.close(), CLOSE_ROBOT_S)
    except TimeoutError:
        log.warning("the robot did not close in time", timeout_s=CLOSE_ROBOT_S)


async def _close_within(close: Callable[[], Awaitable[None]], timeout_s: float) -> None:
    """A listener's close, given up after ``timeout_s`` (the service stops in bounded time)."""
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(close(), timeout_s)
