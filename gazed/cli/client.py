"""``gazed events`` and ``gazed control``: a client of a running daemon's sockets."""

from __future__ import annotations

import argparse
import asyncio
import json

import structlog
import zmq

from gazed.cli.options import Subparsers, count
from gazed.core.pages import Mode
from gazed.errors import EXIT_FAILED, EXIT_OK, RequestError, UsageError
from gazed.service.control import Command, request
from gazed.service.events import Topic, decode, format_event

log = structlog.get_logger("gazed")

CALIBRATE_WAIT_S = 120.0
"""How long ``gazed control calibrate`` waits for the check (``gazed calibrate`` knows the
configuration's own bound)."""


def register(commands: Subparsers) -> None:
    """Add ``gazed events`` and ``gazed control``."""
    events = commands.add_parser(
        "events",
        help="print a running daemon's live events",
        description="Subscribe to the daemon's ZeroMQ events and print one line per event.",
    )
    events.add_argument(
        "--endpoint", default="tcp://127.0.0.1:5570", help="the PUB socket (events.pub)"
    )
    events.add_argument(
        "--topic",
        action="append",
        default=[],
        choices=[t.value for t in Topic],
        help="only these topics (repeatable; default all)",
    )
    events.add_argument("--json", action="store_true", help="one JSON object per line")
    events.add_argument("--count", type=count(1, 10**9), help="exit after N events")
    events.set_defaults(handler=_events)

    control = commands.add_parser(
        "control",
        help="ask a running daemon for its status, start or stop a session",
        description="Send one request to the control socket and print the reply as JSON; "
        "exit 1 when the daemon answers ok = false.",
    )
    control.add_argument("cmd", choices=[c.value for c in Command])
    control.add_argument(
        "--endpoint", default="tcp://127.0.0.1:5571", help="the control socket (events.control)"
    )
    control.add_argument("--participant", default="", help="start, calibrate: the participant id")
    control.add_argument(
        "--condition", choices=[m.value for m in Mode], help="start: the condition"
    )
    control.set_defaults(handler=_control)


def _events(args: argparse.Namespace) -> int:
    context = zmq.Context()
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    for topic in args.topic or [""]:
        socket.setsockopt(zmq.SUBSCRIBE, topic.encode())
    try:
        socket.connect(args.endpoint)
    except zmq.ZMQError as why:
        raise UsageError(f"--endpoint {args.endpoint!r}: {why}") from None
    seen = 0
    try:
        while args.count is None or seen < args.count:
            try:
                topic, payload = decode(socket.recv_multipart())
            except ValueError as why:
                log.warning("not a gazed event", why=str(why))
                continue
            line = (
                json.dumps({"topic": topic, **payload})
                if args.json
                else format_event(topic, payload)
            )
            print(line, flush=True)
            seen += 1
    except KeyboardInterrupt:
        pass
    finally:
        socket.close()
        context.term()
    return EXIT_OK


def _control(args: argparse.Namespace) -> int:
    message: dict[str, object] = {"cmd": args.cmd}
    if args.cmd in {Command.START, Command.CALIBRATE}:
        message["participant"] = args.participant
    if args.cmd == Command.START and args.condition:
        message["condition"] = args.condition
    wait_s = CALIBRATE_WAIT_S if args.cmd == Command.CALIBRATE else 5.0
    try:
        reply = asyncio.run(request(args.endpoint, message, wait_s))
    except TimeoutError as why:
        raise RequestError(str(why)) from None
    print(json.dumps(reply))
    return EXIT_OK if reply.get("ok") else EXIT_FAILED
