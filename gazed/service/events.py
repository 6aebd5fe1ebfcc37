"""Live events on a ZeroMQ PUB socket: multipart ``[topic, msgpack map]`` (docs/events.md).

Every payload carries ``v`` (the schema version), ``seq`` (one counter per session, across
topics), ``t`` (seconds on the frame clock) and ``session``. Sending never waits: a
subscriber that does not keep up loses messages beyond the high-water mark, the pipeline
never slows down for it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any

import msgpack
import structlog
import zmq

from gazed.errors import ConfigError
from gazed.service.curve import ServerCurve, make_server

log = structlog.get_logger("gazed.events")

SCHEMA_VERSION = 1


class Topic(StrEnum):
    """The events' topics (docs/events.md); on the wire, the value as plain text."""

    SESSION = "session"
    PAGE = "page"
    STATE = "state"
    GAZE = "gaze"
    HEALTH = "health"
    CALIBRATION = "calibration"


Listener = Callable[[str, Mapping[str, Any]], None]


class EventPublisher:
    """Numbers, stamps and publishes events; also hands each one to in-process listeners.
    With ``curve`` the socket is a CURVE server (its context's authenticator decides who
    may subscribe)."""

    def __init__(
        self,
        context: zmq.Context[Any],
        endpoint: str,
        hwm: int = 1000,
        *,
        curve: ServerCurve | None = None,
    ) -> None:
        socket = context.socket(zmq.PUB)
        set_option(socket, zmq.SNDHWM, hwm, "events.hwm")
        if curve is not None:
            make_server(socket, curve)
        self.endpoint = bind(socket, endpoint, "events.pub", secured=curve is not None)
        self._socket = socket
        self.session = ""
        self._seq = 0
        self._listeners: list[Listener] = []

    def listen(self, listener: Listener) -> None:
        """Call ``listener(topic, payload)`` for every event, in order (the demo's timeline)."""
        self._listeners.append(listener)

    def begin(self, session: str) -> None:
        """A new session: its own id and a sequence counter from 0."""
        self.session = session
        self._seq = 0

    def publish(self, topic: Topic, t_s: float | None, **fields: Any) -> dict[str, Any]:
        """Send one event now, never blocking; returns the payload as sent (``t_s`` None:
        the frame clock is not known yet, no frame has arrived)."""
        payload = {"v": SCHEMA_VERSION, "seq": self._seq, "t": t_s, "session": self.session}
        payload.update(fields)
        self._seq += 1
        # A PUB socket drops what a subscriber's queue cannot hold; it never waits.
        self._socket.send_multipart(
            [topic.encode(), msgpack.packb(payload, use_bin_type=True)], flags=zmq.NOBLOCK
        )
        for listener in self._listeners:
            listener(topic.value, payload)
        return payload

    def close(self) -> None:
        """Close the socket (unsent messages are dropped: LINGER 0)."""
        self._socket.close()


INT32_MAX = 2**31 - 1
"""The largest value of ZeroMQ's integer socket options (a C ``int``)."""
LOOPBACK = ("tcp://127.", "tcp://localhost:", "tcp://[::1]:", "ipc://", "inproc://")
"""Endpoints only this machine can reach."""


def set_option(socket: zmq.Socket[Any], option: int, value: int, key: str) -> None:
    """Set an integer socket option; a value ZeroMQ cannot take closes the socket (an open
    one would hold ``context.term()`` for ever) and is one ConfigError line naming ``key``."""
    try:
        if isinstance(value, bool) or not 0 <= value <= INT32_MAX:
            raise ValueError(f"must be an integer from 0 to {INT32_MAX}")
        socket.setsockopt(option, value)
    except (ValueError, OverflowError, zmq.ZMQError) as why:
        socket.close()
        raise ConfigError(f"{key} = {value!r}: {why}") from None


def bind(socket: zmq.Socket[Any], endpoint: str, key: str, *, secured: bool = False) -> str:
    """Bind with LINGER 0 (closing never waits for unsent messages); returns the address
    bound (``tcp://127.0.0.1:0`` resolves to its real port). A failure closes the socket
    and is one ConfigError line naming the configuration ``key``. An address other
    machines can reach is logged as the risk it is unless the socket is ``secured`` (a
    CURVE server): without CURVE these sockets authenticate no one."""
    set_option(socket, zmq.LINGER, 0, key)
    try:
        socket.bind(endpoint)
    except zmq.ZMQError as why:
        socket.close()
        raise ConfigError(f"{key} = {endpoint!r}: cannot bind ({why})") from None
    if not secured and not endpoint.startswith(LOOPBACK):
        log.warning(
            "socket reachable from the network without authentication: anyone who can "
            "reach it can read the live events or start, stop and mark sessions; bind "
            "127.0.0.1 and tunnel it (ssh -L), firewall it to the lab's machines, or set "
            "events.curve_server_secret (docs/security.md)",
            key=key,
            endpoint=endpoint,
        )
    last = socket.getsockopt(zmq.LAST_ENDPOINT)
    return last.decode() if isinstance(last, bytes) and last else endpoint


def decode(frames: list[bytes]) -> tuple[str, dict[str, Any]]:
    """A received ``[topic, payload]`` message; ValueError when it is not one."""
    if len(frames) != 2:
        raise ValueError(f"expected [topic, payload], got {len(frames)} frames")
    try:
        payload = msgpack.unpackb(frames[1], raw=False)
    except (ValueError, msgpack.UnpackException) as why:
        raise ValueError(f"payload is not msgpack: {why}") from None
    if not isinstance(payload, dict):
        raise ValueError("payload is not a map")
    return frames[0].decode("utf-8", "replace"), payload


def format_event(topic: str, payload: Mapping[str, Any]) -> str:
    """One readable line for ``gazed events``."""
    head = f"{payload.get('t', 0.0):14.3f}  {topic:<7} #{payload.get('seq', '?')}"
    if topic == Topic.PAGE:
        reason = f" ({payload['reason']})" if payload.get("reason") else ""
        return f"{head}  page {payload.get('page')} {payload.get('event')}{reason}"
    if topic == Topic.STATE:
        return f"{head}  page {payload.get('page')} {payload.get('from')} -> {payload.get('to')}"
    if topic == Topic.GAZE:
        yaw, pitch = payload.get("yaw"), payload.get("pitch")
        angles = "no gaze" if yaw is None or pitch is None else f"yaw {yaw:6.1f} pitch {pitch:6.1f}"
        return f"{head}  {angles}  {payload.get('aoi'):<9} {payload.get('latency_ms', 0):5.1f} ms"
    if topic == Topic.CALIBRATION:
        return f"{head}  {_calibration(payload)}"
    rest = {k: v for k, v in payload.items() if k not in {"v", "seq", "t", "session"}}
    return f"{head}  " + " ".join(f"{k}={v}" for k, v in rest.items())


def _calibration(payload: Mapping[str, Any]) -> str:
    """A calibration event in a line: its hit rates, before and after the correction."""
    who = payload.get("participant")
    what = f"check {payload.get('calibration')} ({who!r}) {payload.get('event')}"
    if payload.get("event") == "failed":
        return f"{what}: {payload.get('error')}"
    if payload.get("event") != "finished":
        return what
    rates = []
    for target in ("face", "tablet"):
        numbers = payload.get(target) or {}
        before, after = numbers.get("hit_rate"), numbers.get("corrected_hit_rate")
        if before is None or after is None:
            rates.append(f"{target} no gaze")
        else:
            rates.append(f"{target} {100 * before:.0f} % -> {100 * after:.0f} %")
    if payload.get("estimated") is False:  # too few looks at the tablet for an offset
        rates.append("no correction estimated")
    return f"{what}: " + ", ".join(rates) + f", improves={payload.get('improves')}"
