"""``gazed events`` and ``gazed control``: a client of a running daemon's sockets."""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from typing import Any

import structlog
import zmq

from gazed.cli.options import Subparsers, count
from gazed.core.pages import Mode
from gazed.errors import EXIT_FAILED, EXIT_OK, RequestError, UsageError
from gazed.service.control import Command, request
from gazed.service.curve import HANDSHAKE_S, ClientCurve, client_curve, make_client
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
        "--endpoint", default="tcp://127.0.0.1:5571", help="the control socket (events.control)"
    )
    control.add_argument("--participant", default="", help="start, calibrate: the participant id")
    control.add_argument(
        "--condition", choices=[m.value for m in Mode], help="start: the condition"
    )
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
    for topic in args.topic or [""]:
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
    """Print events until ``--count``; with CURVE, the handshake must succeed within
    :data:`HANDSHAKE_S`, and a handshake that fails is one RequestError line."""
    from zmq.utils.monitor import recv_monitor_message

    poller = zmq.Poller()
    poller.register(socket, zmq.POLLIN)
    poller.register(monitor, zmq.POLLIN)
    deadline = time.monotonic() + HANDSHAKE_S if curve is not None else None
    seen = 0
    while args.count is None or seen < args.count:
        wait_ms = None if deadline is None else max(0, int(1000 * (deadline - time.monotonic())))
        ready = dict(poller.poll(wait_ms))
        if monitor in ready:
            event = recv_monitor_message(monitor)["event"]
            if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
                deadline = None
            else:
                raise RequestError(
                    f"{args.endpoint}: the daemon refused the connection{_why(curve)}"
                )
        if not ready and deadline is not None:
            raise RequestError(
                f"{args.endpoint}: no CURVE handshake within {HANDSHAKE_S:g} s: gazed run "
                "may not be there, or may require CURVE and not answer this --key"
            )
        if socket not in ready:
            continue
        try:
            topic, payload = decode(socket.recv_multipart())
        except ValueError as why:
            log.warning("not a gazed event", why=str(why))
            continue
        line = (
            json.dumps({"topic": topic, **payload}) if args.json else format_event(topic, payload)
        )
        print(line, flush=True)
        seen += 1


def _why(curve: ClientCurve | None) -> str:
    """Why a handshake fails: CURVE, the likely cause either way."""
    if curve is None:
        return ": it may require CURVE (events.curve_server_secret); give --key and --server-key"
    return ": it may require CURVE and refuse this --key, or --server-key may not be its public key"


def _control(args: argparse.Namespace) -> int:
    message: dict[str, object] = {"cmd": args.cmd}
    if args.cmd in {Command.START, Command.CALIBRATE}:
        message["participant"] = args.participant
    if args.cmd == Command.START and args.condition:
        message["condition"] = args.condition
    wait_s = CALIBRATE_WAIT_S if args.cmd == Command.CALIBRATE else 5.0
    curve = client_curve(args.key, args.server_key)
    try:
        reply = asyncio.run(request(args.endpoint, message, wait_s, curve=curve))
    except TimeoutError as why:
        raise RequestError(str(why)) from None
    print(json.dumps(reply))
    return EXIT_OK if reply.get("ok") else EXIT_FAILED
