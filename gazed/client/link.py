"""A client's link to the events socket: what it subscribes to, the typed reading of what
comes, and the one line it says when the daemon goes and when it is back (docs/client.md).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import zmq
from zmq.utils.monitor import parse_monitor_message

from gazed.service.bus.curve import ClientCurve, make_client
from gazed.service.bus.events import Event, Topic, decode
from gazed.service.bus.payloads import read

log = logging.getLogger("gazed.client")

WATCHED = (
    zmq.EVENT_DISCONNECTED
    | zmq.EVENT_HANDSHAKE_SUCCEEDED
    | zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
)
"""The events socket's monitor events a link follows."""
ALWAYS = tuple(t.value for t in Topic if t is not Topic.GAZE)
"""Subscribed from the start: gaze (ten a second) only while a read asks for it, so that a
client that reads now and then finds the queue holding pages and states, not gaze."""

Where = Callable[[Event[Any]], bool]
"""A test of an event, as ``wait_for`` takes it."""

S = TypeVar("S", bound=zmq.Socket[Any])


def open_events(
    context: zmq.Context[S], endpoint: str, curve: ClientCurve | None
) -> tuple[S, Link, S]:
    """A client's events socket, its link and its monitor: subscribed, a CURVE client with
    ``curve``, and connected now, before any command, so that ZeroMQ's slow join loses no
    event of a session the client starts."""
    events = context.socket(zmq.SUB)
    link = Link(endpoint)
    link.subscribe(events)
    if curve is not None:
        make_client(events, curve)
    monitor: S = events.get_monitor_socket(WATCHED)
    events.connect(endpoint)
    return events, link, monitor


def close_events(context: zmq.Context[S], events: S, monitor: S) -> None:
    """Close what :func:`open_events` opened, and the client's context."""
    events.disable_monitor()
    monitor.close()
    events.close()
    context.term()


def topics_of(topics: Iterable[str] | str | None) -> frozenset[str]:
    """The topics a read asks for (None: every topic); an unknown one is a ValueError."""
    if topics is None:
        return frozenset(Topic)
    asked = frozenset([topics] if isinstance(topics, str) else topics)
    unknown = sorted(asked - set(Topic))
    if unknown:
        raise ValueError(f"topic {unknown[0]!r}: must be one of {', '.join(Topic)}")
    return asked


class Link:
    """The state of one events socket: whether the daemon is there, and the reads that
    want gaze. It says once when the daemon is lost, and once when it is back."""

    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self._connected = False
        self._lost = False
        self._gaze_readers = 0

    def subscribe(self, socket: zmq.Socket[Any]) -> None:
        """The subscriptions of a new socket."""
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.RCVHWM, 0)  # the daemon's events.hwm bounds the queue
        for topic in ALWAYS:
            socket.setsockopt(zmq.SUBSCRIBE, topic.encode())

    def reading(self, socket: zmq.Socket[Any], topics: frozenset[str]) -> None:
        """A read of ``topics`` begins: gaze subscribed while one wants it."""
        if Topic.GAZE in topics:
            if not self._gaze_readers:
                socket.setsockopt(zmq.SUBSCRIBE, Topic.GAZE.value.encode())
            self._gaze_readers += 1

    def done(self, socket: zmq.Socket[Any], topics: frozenset[str]) -> None:
        """A read of ``topics`` ended."""
        if Topic.GAZE in topics:
            self._gaze_readers -= 1
            if not self._gaze_readers and not socket.closed:
                socket.setsockopt(zmq.UNSUBSCRIBE, Topic.GAZE.value.encode())

    def monitored(self, frames: list[bytes]) -> None:
        """One monitor event of the socket: a loss or a return said once each."""
        event = parse_monitor_message(frames)["event"]
        if event == zmq.EVENT_HANDSHAKE_SUCCEEDED:
            if self._lost:
                log.warning("gazed.client: the daemon at %s is back", self.endpoint)
            self._connected, self._lost = True, False
        elif event == zmq.EVENT_DISCONNECTED:
            if self._connected and not self._lost:
                log.warning(
                    "gazed.client: lost the daemon at %s; reconnecting (events published "
                    "meanwhile are missed)",
                    self.endpoint,
                )
                self._lost = True
            self._connected = False
        elif not self._lost:  # a failed handshake: CURVE keys the daemon does not take
            log.warning(
                "gazed.client: %s refused the connection: does it require CURVE, and do "
                "the keys match?",
                self.endpoint,
            )
            self._lost = True


def event_of(frames: list[bytes], topics: frozenset[str]) -> Event[Any] | None:
    """A received message as its typed event when it is one of ``topics``; None for
    another topic, or for a message that is no gazed event (said in one line)."""
    try:
        topic, payload = decode(frames)
        if topic not in topics:
            return None
        return read(topic, payload)
    except ValueError as why:
        log.warning("gazed.client: not a gazed event: %s", why)
        return None
