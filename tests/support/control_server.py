"""A control server on loopback for the tests of the control socket
(gazed/service/bus/control.py): :func:`serving` runs one on the test's loop, and
:class:`RecordingHandler` answers it, keeping what reached it."""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import zmq.asyncio

from gazed.service.bus.control import ControlServer, Handler
from gazed.service.bus.curve import ServerCurve, start_authenticator, stop_authenticator
from gazed.service.bus.requests import Request


class RecordingHandler:
    """A handler that keeps every request that reaches it (past the server's own checks);
    ``refuse`` makes it answer ok = false."""

    def __init__(self) -> None:
        self.seen: list[Request] = []
        self.refuse = False

    async def __call__(self, request: Request) -> dict[str, Any]:
        self.seen.append(request)
        return {"ok": not self.refuse}


@contextlib.asynccontextmanager
async def serving(
    handler: Handler,
    endpoint: str = "tcp://127.0.0.1:0",
    *,
    clock: Callable[[], float] = time.monotonic,
    curve: ServerCurve | None = None,
) -> AsyncIterator[str]:
    """A :class:`ControlServer` answering with ``handler`` at ``endpoint`` (a free loopback
    port unless given) on the running loop, its pace kept on ``clock``; yields the endpoint
    it bound, and closes it on the way out. With ``curve`` it allows only those clients'
    keys."""
    # A context's authenticator lets in whom it allows for every socket of the context: a
    # CURVE server gets a context of its own, not the shared instance the other tests use.
    context = zmq.asyncio.Context() if curve else zmq.asyncio.Context.instance()
    authenticator = start_authenticator(context, curve) if curve else None
    server = ControlServer(context, endpoint, handler, clock=clock, curve=curve)
    task = asyncio.create_task(server.serve())
    try:
        yield server.endpoint
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        server.close()
        if authenticator is not None:
            await stop_authenticator(authenticator)
            context.term()
