"""The asyncio client of a running daemon: :class:`~gazed.client.blocking.Client`'s
methods, awaited (docs/client.md).
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterable
from pathlib import Path
from types import TracebackType
from typing import Any

import msgpack
import zmq
import zmq.asyncio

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


class AsyncClient:
    """:class:`~gazed.client.blocking.Client` for asyncio: the same arguments and
    methods, each a coroutine, ``events`` an async iterator. One task reads its events at a
    time (two readers would share them out); another reader makes a client of its own."""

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
        self._context = zmq.asyncio.Context()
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
    ) -> AsyncClient:
        """The client of the daemon that runs with the configuration at ``path``."""
        found = where.from_config(path, key, server_key)
        return cls(found.events, found.control, found.curve, timeout=timeout)

    async def start(
        self, participant: str = "", condition: str | None = None, *, calibration: bool = True
    ) -> str:
        """Start a session; returns its id (:meth:`Client.start`)."""
        asked = Start(participant, mode_of(condition), calibration)
        await self._fresh()
        return str((await self._ask(asked))["session"])

    async def stop(self) -> str:
        """End the running session; returns its id."""
        return str((await self._ask(AskStop()))["session"])

    async def mark(self, label: str | None = None) -> int:
        """The experimenter's mark, with ``label`` if given; returns the page."""
        return int((await self._ask(Mark(label)))["page"])

    async def calibrate(
        self, participant: str = "", *, timeout: float = CALIBRATE_S
    ) -> CalibrationFinished:
        """Run the calibration check and wait for its result."""
        await self._fresh()
        return calibration_of(await self._ask(Calibrate(participant), timeout))

    async def status(self) -> tuple[Status, Health]:
        """What the daemon does now, and its health."""
        return status_of(await self._ask(AskStatus()))

    async def _ask(self, request: Request, timeout: float | None = None) -> dict[str, Any]:
        wait_s = self.timeout if timeout is None else timeout
        socket = self._context.socket(zmq.REQ)
        socket.setsockopt(zmq.LINGER, 0)
        try:
            if self.endpoints.curve is not None:
                make_client(socket, self.endpoints.curve)
            socket.connect(self.endpoints.control)
            try:
                async with asyncio.timeout(wait_s):
                    await socket.send(msgpack.packb(request.message(), use_bin_type=True))
                    answer = await socket.recv()
            except TimeoutError:
                raise unavailable(self.endpoints.control, wait_s, self.endpoints.curve) from None
            reply = msgpack.unpackb(answer, raw=False)
        finally:
            socket.close()
        return answered(request.command.value, reply)

    async def events(self, topics: Iterable[str] | str | None = None) -> AsyncIterator[Event[Any]]:
        """The daemon's events of ``topics``, typed, as they come (:meth:`Client.events`)."""
        asked = topics_of(topics)
        self._link.reading(self._events, asked)
        self._readers += 1
        try:
            while True:
                event = await self._next(asked, None)
                if event is not None:
                    yield event
        finally:
            self._readers -= 1
            self._link.done(self._events, asked)

    async def wait_for(
        self, topic: str, where: Where | None = None, timeout: float | None = None
    ) -> Event[Any]:
        """The first event of ``topic`` for which ``where(event)`` is true;
        :class:`~gazed.errors.WaitTimeout` after ``timeout`` seconds."""
        asked = topics_of(topic)
        self._link.reading(self._events, asked)
        self._readers += 1
        try:
            async with asyncio.timeout(timeout):
                while True:
                    event = await self._next(asked, None)
                    if event is not None and (where is None or where(event)):
                        return event
        except TimeoutError:
            raise WaitTimeout(
                f"no {topic!r} event{' as asked' if where else ''} within {timeout:g} s "
                f"from {self.endpoints.events}"
            ) from None
        finally:
            self._readers -= 1
            self._link.done(self._events, asked)

    async def _next(self, topics: frozenset[str], timeout_ms: int | None) -> Event[Any] | None:
        poller = zmq.asyncio.Poller()
        poller.register(self._events, zmq.POLLIN)
        poller.register(self._monitor, zmq.POLLIN)
        ready = dict(await poller.poll(timeout_ms))
        if self._monitor in ready:
            self._link.monitored(await self._monitor.recv_multipart())
        if self._events not in ready:
            return None
        return event_of(await self._events.recv_multipart(), topics)

    async def _fresh(self) -> None:
        """Drop the events queued, unless a read is under way."""
        while not self._readers and await self._events.poll(0):
            await self._events.recv_multipart()

    def close(self) -> None:
        """Close its sockets."""
        close_events(self._context, self._events, self._monitor)

    async def __aenter__(self) -> AsyncClient:
        return self

    async def __aexit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        trace: TracebackType | None,
    ) -> None:
        self.close()
