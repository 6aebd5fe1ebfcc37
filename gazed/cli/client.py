"""``gazed events`` and ``gazed control``: a client of a running daemon's sockets."""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from typing import Any

import structlog
import zmq

from gazed.cli.event_lines import HEALTH_COUNTS, TABLE_HEADER, format_event
from gazed.cli.options import Subparsers, count, json_line, typed
from gazed.config import EventsConfig
from gazed.core.pages import Mode
from gazed.errors import EXIT_FAILED, EXIT_OK, RequestError, UsageError
from gazed.service.bus.control import request
from gazed.service.bus.curve import (
    HANDSHAKE_S,
    ClientCurve,
    client_curve,
    make_client,
    refused_hint,
)
from gazed.service.bus.events import Event, Topic, decode
from gazed.service.bus.payloads import Health, SessionStarted, read
from gazed.service.bus.requests import REQUESTS, Calibrate, Command, Mark, Request, Start

log = structlog.get_logger("gazed")

HINT_AFTER_S = 3.0
"""How long ``gazed events`` waits, with nothing heard (no handshake, no event), before it
says where gazed may be."""
ANSWER_S = 3.0
"""How long ``gazed control`` waits for the reply to any command but ``calibrate``: the
daemon answers those at once, so nothing in that time means no daemon there."""
CALIBRATE_WAIT_S = 120.0
"""How long ``gazed control calibrate`` waits for the check (``gazed calibrate`` knows the
configuration's own bound)."""


def register(commands: Subparsers) -> None:
    """Add ``gazed events`` and ``gazed control``."""
    events = commands.add_parser(
        "events",
        help="print a running daemon's live events",
        description="Subscribe to the daemon's ZeroMQ events and print them as a table, one "
        "row per event: seconds since the session started, the topic, the session's event "
        "counter, what happened. gaze (ten a second) only with --topic gaze or --all. health "
        f"(every second) only when the robot, the recording, the provider or a count of "
        f"trouble changes, and every {HEALTH_EVERY}th otherwise: --health prints each one. "
        "--json prints every event.",
    )
    events.add_argument(
        "--endpoint",
        default=EventsConfig().pub,
        help="the PUB socket (events.pub; default %(default)s)",
    )
    which = events.add_mutually_exclusive_group()
    which.add_argument(
        "--topic",
        action="append",
        default=[],
        choices=[t.value for t in Topic],
        help="only these topics (repeatable; default all but gaze, and all with --json)",
    )
    which.add_argument("--all", action="store_true", help="every topic, gaze included")
    events.add_argument(
        "--json",
        action="store_true",
        help="one JSON object per event, as sent (times on the frame clock)",
    )
    events.add_argument(
        "--health",
        action="store_true",
        help="the table: every health event, not only those that change (as --topic health)",
    )
    events.add_argument("--count", type=count(1, 10**9), help="exit after N events")
    curve_options(events)
    events.set_defaults(handler=_events)

    control = commands.add_parser(
        "control",
        help="ask a running daemon for its status, start or stop a session",
        description="Send one request to the control socket and print the reply as JSON; "
        "exit 1 when the daemon answers ok = false.",
    )
    control.add_argument("cmd", choices=[c.value for c in Command])
    control.add_argument(
        "--endpoint",
        default=EventsConfig().control,
        help="the control socket (events.control; default %(default)s)",
    )
    control.add_argument("--participant", default="", help="start, calibrate: the participant id")
    control.add_argument(
        "--condition", choices=[m.value for m in Mode], help="start: the condition"
    )
    control.add_argument("--label", help="mark: the experimenter's words for the moment")
    curve_options(control)
    control.set_defaults(handler=_control)


def curve_options(parser: argparse.ArgumentParser) -> None:
    """``--key`` and ``--server-key``: the client's side of CURVE (docs/security.md)."""
    parser.add_argument(
        "--key",
        metavar="FILE",
        help="CURVE: this client's .key_secret file (gazed keys new); with --server-key",
    )
    parser.add_argument(
        "--server-key",
        metavar="FILE",
        help="CURVE: the daemon's public .key file (gazed keys new); with --key",
    )


def _events(args: argparse.Namespace) -> int:
    curve = client_curve(args.key, args.server_key)
    context = zmq.Context()
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    # The table needs every session event for its times: it takes everything and shows
    # what was asked; --json subscribes to just what it prints.
    for topic in args.topic if args.json and args.topic else [""]:
        socket.setsockopt(zmq.SUBSCRIBE, topic.encode())
    if curve is not None:
        make_client(socket, curve)
    # The handshake's outcome, so that a refused key is told instead of waited on for ever.
    monitor = socket.get_monitor_socket(HANDSHAKE_EVENTS)
    try:
        socket.connect(args.endpoint)
    except zmq.ZMQError as why:
        socket.disable_monitor()
        monitor.close()
        socket.close()
        context.term()
        raise UsageError(f"--endpoint {args.endpoint!r}: {why}") from None
    try:
        _print_events(args, socket, monitor, curve)
    except KeyboardInterrupt:
        pass
    finally:
        socket.disable_monitor()
        monitor.close()
        socket.close()
        context.term()
    return EXIT_OK


HANDSHAKE_EVENTS = (
    zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


def _print_events(
    args: argparse.Namespace,
    socket: zmq.Socket[Any],
    monitor: zmq.Socket[Any],
    curve: ClientCurve | None,
) -> None:
    """Print events until ``--count``, having said on stderr what it listens on; with
    nothing heard for :data:`HINT_AFTER_S`, where gazed may be. With CURVE, the handshake
    must succeed within :data:`HANDSHAKE_S`, and one that fails is one RequestError line."""
    from zmq.utils.monitor import recv_monitor_message

    poller = zmq.Poller()
    poller.register(socket, zmq.POLLIN)
    poller.register(monitor, zmq.POLLIN)
    started = time.monotonic()
    deadline = started + HANDSHAKE_S if curve is not None else None
    hint_at = started + HINT_AFTER_S if curve is None else None
    table = None if args.json else SessionTimes()
    every_health = args.json or args.health or Topic.HEALTH in args.topic
    health_rows = None if every_health else HealthRows()
    _say(f"listening on {args.endpoint} ({_shown(args)}); waiting for gazed run to publish")
    seen = 0
    while args.count is None or seen < args.count:
        wakes = [at for at in (deadline, hint_at) if at is not None]
        wait_ms = max(0, int(1000 * (min(wakes) - time.monotonic()))) if wakes else None
        ready = dict(poller.poll(wait_ms))
        if monitor in ready:
            event = recv_monitor_message(monitor)["event"]
            if event != zmq.EVENT_HANDSHAKE_SUCCEEDED:
                raise RequestError(
                    f"{args.endpoint}: the daemon refused the connection{refused_hint(curve)}"
                )
            deadline = hint_at = None  # something that speaks ZeroMQ answered
        if deadline is not None and time.monotonic() >= deadline:
            raise RequestError(
                f"{args.endpoint}: no CURVE handshake within {HANDSHAKE_S:g} s: gazed run "
                "may not be there, or may require CURVE and not answer this --key"
            )
        if hint_at is not None and time.monotonic() >= hint_at:
            hint_at = None
            _say(
                f"nothing from {args.endpoint} after {HINT_AFTER_S:g} s: is gazed run running "
                f"({typed('control status')}), and is this its events.pub "
                f"({typed('config --config FILE')} shows it; give it with --endpoint)?"
            )
        if socket not in ready:
            continue
        try:
            topic, payload = decode(socket.recv_multipart())
            message = read(topic, payload)
        except ValueError as why:
            log.warning("not a gazed event", why=str(why))
            continue
        # Every event goes by the table's clock, shown or not: a session's start may be hidden.
        when = "" if table is None else table.time_of(message)
        if not _shows(args, topic):
            continue
        if health_rows is not None and not health_rows.shows(message.payload):
            continue
        if table is None:  # as sent: every field in its order, those of a newer daemon too
            print(json.dumps({"topic": topic, **payload}), flush=True)
        else:
            if not seen:  # with the first row: stdout holds nothing but a table
                print(TABLE_HEADER)
            print(format_event(message, when), flush=True)
        seen += 1


def _shows(args: argparse.Namespace, topic: str) -> bool:
    """Whether ``topic`` is printed: those of ``--topic``; else all with --all or --json,
    and all but gaze in the table."""
    if args.topic:
        return topic in args.topic
    return bool(args.all or args.json) or topic != Topic.GAZE


def _shown(args: argparse.Namespace) -> str:
    """What will be printed, in words, for the first line."""
    if args.topic:
        return "topics " + ", ".join(args.topic)
    if args.all or args.json:
        return "every topic"
    return "every topic but gaze: --topic gaze or --all for it"


def _say(line: str) -> None:
    """One line on stderr: the table on stdout stays a table."""
    print(f"gazed events: {line}", file=sys.stderr, flush=True)


HEALTH_EVERY = 30
"""The table prints every this many health events even when nothing in them changed."""


class HealthRows:
    """Which health events the table prints: the first, each whose robot, recording,
    provider or counts of trouble differ from the last printed, and every
    :data:`HEALTH_EVERY`th; frames and rates alone change every second."""

    def __init__(self) -> None:
        self._last: tuple[Any, ...] | None = None
        self._since = 0

    def shows(self, payload: Any) -> bool:
        """Whether this event's row is printed (any other topic's always is)."""
        if not isinstance(payload, Health):
            return True
        key = (
            payload.robot_connected,
            payload.recording_ok,
            payload.recording_error,
            payload.provider,
            *(getattr(payload, name) for name in HEALTH_COUNTS),
        )
        self._since += 1
        if key == self._last and self._since < HEALTH_EVERY:
            return False
        self._last, self._since = key, 0
        return True


NO_SESSION = "no session"
"""The time column between sessions."""


class SessionTimes:
    """The table's time column: seconds since the event's session started.

    The origin is the ``t`` of the session's ``started`` event; gazed run sends that one
    before it has a frame of the session (``t`` null), and then the session's first event
    with a ``t`` is the origin. A session already running when ``gazed events`` started
    counts from its first event seen, which is said once on stderr."""

    def __init__(self) -> None:
        self._session = ""
        self._origin: float | None = None

    def time_of(self, event: Event[Any]) -> str:
        """The time column for this event (every event received, shown or not)."""
        session, t = event.session, event.t
        if not session:
            return NO_SESSION
        starts = isinstance(event.payload, SessionStarted)
        if session != self._session:
            self._session, self._origin = session, None
            if not starts:
                _say(
                    f"session {session} was running already: its times count from its first "
                    "event seen here, not from its start"
                )
        if self._origin is None:
            self._origin = t
        if self._origin is None or t is None:
            return "0.000" if starts else "-"
        return f"{t - self._origin:.3f}"


def _control(args: argparse.Namespace) -> int:
    asked = _request(args)
    wait_s = CALIBRATE_WAIT_S if asked.command == Command.CALIBRATE else ANSWER_S
    curve = client_curve(args.key, args.server_key)
    try:
        reply = asyncio.run(request(args.endpoint, asked.message(), wait_s, curve=curve))
    except TimeoutError as why:
        raise RequestError(str(why)) from None
    print(json_line(reply))
    return EXIT_OK if reply.get("ok") else EXIT_FAILED


def _request(args: argparse.Namespace) -> Request:
    """The request ``gazed control``'s arguments ask for; the daemon checks its fields."""
    command = Command(args.cmd)
    if command == Command.START:
        condition = None if args.condition is None else Mode(args.condition)
        return Start(args.participant, condition)
    if command == Command.CALIBRATE:
        return Calibrate(args.participant)
    if command == Command.MARK:
        return Mark(args.label)
    return REQUESTS[command]()
