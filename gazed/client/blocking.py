"""The blocking client of a running daemon: commands on its control socket, its typed
events, one call each (docs/client.md).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

import msgpack
import zmq

from gazed.client import endpoints as where
from gazed.client.link import Where, close_events, event_of, open_events, topics_of
from gazed.client.replies import (
    CALIBRATE_S,
    CONTROL_S,
    Status,
    answered,
    calibration_of,
    mode_of,
    status_of,
    unavailable,
)
from gazed.errors import WaitTimeout
from gazed.service.bus.curve import ClientCurve, make_client
from gazed.service.bus.events import Event
from gazed.service.bus.payloads import CalibrationFinished, Health
from gazed.service.bus.requests import Calibrate, Mark, Request, Start
from gazed.service.bus.requests import Status as AskStatus
from gazed.service.bus.requests import Stop as AskStop


class Client:
    """A running daemon, reached at ``events`` (``events.pub``) and ``control``
    (``events.control``); ``curve``: the client's keys by path, ``Keys(key,
    server_key)``, when the daemon requires CURVE. ``timeout`` bounds every wait for a
    control reply but ``calibrate``'s. Its events socket is connected from the start, so
    no event of a session it starts is missed; close it, or use it as a context manager."""

    def __init__(
        self,
        events: str = where.EVENTS,
        control: str = where.CONTROL,
        curve: where.Keys | tuple[str | Path, str | Path] | ClientCurve | None = None,
        *,
        timeout: float = CONTROL_S,
    ) -> None:
        self.endpoints = where.Endpoints(events, control, where.curve_of(curve))
        self.timeout = timeout
        self._context: zmq.Context[Any] = zmq.Context()
        self._events, self._link, self._monitor = open_events(
            self._context, events, self.endpoints.curve
        )
        self._readers = 0

    @classmethod
    def from_config(
        cls,
        path: str | Path,
        *,
        key: str | Path | None = None,
        server_key: str | Path | None = None,
        timeout: float = CONTROL_S,
    ) -> Client:
        """The client of the daemon that runs with the configuration at ``path``
        (:func:`gazed.client.endpoints.from_config`)."""
        found = where.from_config(path, key, server_key)
        return cls(found.events, found.control, found.curve, timeout=timeout)

    # --- commands ---------------------------------------------------------------------

    def start(
        self, participant: str = "", condition: str | None = None, *, calibration: bool = True
    ) -> str:
        """Start a session (``condition``: ``gaze`` or ``button``, None for the daemon's
        ``scenario.mode``); returns its id. Events queued before it that no read is taking
        are dropped: a read after it begins with this session's."""
        asked = Start(participant, mode_of(condition), calibration)
        self._fresh()
        return str(self._ask(asked)["session"])

    def stop(self) -> str:
        """End the running session; returns its id."""
        return str(self._ask(AskStop())["session"])

    def mark(self, label: str | None = None) -> int:
        """The experimenter's mark on the page on screen, with ``label`` (at most 64
        characters) if given; returns the page."""
        return int(self._ask(Mark(label))["page"])

    def calibrate(
        self, participant: str = "", *, timeout: float = CALIBRATE_S
    ) -> CalibrationFinished:
        """Run the calibration check and wait for its result (docs/calibration.md)."""
        self._fresh()
        return calibration_of(self._ask(Calibrate(participant), timeout))

    def status(self) -> tuple[Status, Health]:
        """What the daemon does now, and its health."""
        return status_of(self._ask(AskStatus()))

    def _ask(self, request: Request, timeout: float | None = None) -> dict[str, Any]:
        """One request and its reply; :class:`DaemonUnavailable` without one in time,
        :class:`CommandRefused` for ``ok: false``."""
        wait_s = self.timeout if timeout is None else timeout
        socket = self._context.socket(zmq.REQ)  # a fresh one: a timed-out REQ is stuck
        socket.setsockopt(zmq.LINGER, 0)
        try:
            if self.endpoints.curve is not None:
                make_client(socket, self.endpoints.curve)
            socket.connect(self.endpoints.control)
            socket.send(msgpack.packb(request.message(), use_bin_type=True))
            if not socket.poll(round(wait_s * 1000), zmq.POLLIN):
                raise unavailable(self.endpoints.control, wait_s, self.endpoints.curve)
            reply = msgpack.unpackb(socket.recv(), raw=False)
        finally:
            socket.close()
        return answered(request.command.value, reply)

    # --- events -----------------------------------------------------------------------

    def events(self, topics: Iterable[str] | str | None = None) -> Iterator[Event[Any]]:
        """The daemon's events of ``topics`` (None: every topic), typed
        (:mod:`gazed.service.bus.payloads`), as they come, for ever: from where the last
        read stopped. A daemon that restarts is said once, and read on."""
        asked = topics_of(topics)
        self._link.reading(self._events, asked)
        self._readers += 1
        try:
            while True:
                event = self._next(asked, None)
                if event is not None:
                    yield event
        finally:
            self._readers -= 1
            self._link.done(self._events, asked)

    def wait_for(
        self, topic: str, where: Where | None = None, timeout: float | None = None
    ) -> Event[Any]:
        """The first event of ``topic`` for which ``where(event)`` is true (any, without
        it); :class:`~gazed.errors.WaitTimeout` after ``timeout`` seconds (None: no
        bound)."""
        asked = topics_of(topic)
        deadline = None if timeout is None else time.monotonic() + timeout
        self._link.reading(self._events, asked)
        try:
            while True:
                event = self._next(asked, deadline)
                if event is None:
                    if deadline is not None and time.monotonic() >= deadline:
                        raise WaitTimeout(
                            f"no {topic!r} event{' as asked' if where else ''} within "
                            f"{timeout:g} s from {self.endpoints.events}"
                        )
                elif where is None or where(event):
                    return event
        finally:
            self._link.done(self._events, asked)

    def _next(self, topics: frozenset[str], deadline: float | None) -> Event[Any] | None:
        """The next event of ``topics``, or None at ``deadline`` or for another topic."""
        wait_ms = None if deadline is None else max(0, round(1000 * (deadline - time.monotonic())))
        poller = zmq.Poller()
        poller.register(self._events, zmq.POLLIN)
        poller.register(self._monitor, zmq.POLLIN)
        ready = dict(poller.poll(wait_ms))
        if self._monitor in ready:
            self._link.monitored(self._monitor.recv_multipart())
        if self._events not in ready:
            return None
        return event_of(self._events.recv_multipart(), topics)

    def _fresh(self) -> None:
        """Drop the events queued, unless a read is under way (it takes them)."""
        while not self._readers and self._events.poll(0):
            self._events.recv_multipart()

    # --- closing ----------------------------------------------------------------------

    def close(self) -> None:
        """Close its sockets."""
        close_events(self._context, self._events, self._monitor)

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()
