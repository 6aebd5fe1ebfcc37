"""The gate every connection to one of gazed's HTTP listeners (the tablet's pages, the
console) passes before aiohttp sees it (docs/security.md).

A listener serves at most ``max_connections`` at once: one more is answered 503 at once and
closed, and past as many again waiting for their answer, dropped unanswered, so a flood
holds at most twice the cap in descriptors, and :data:`BACKLOG` more for a moment. A client
the listener does not serve gets 403
the same way. A connection idle for ``idle_timeout_s``, or still sending its request's
headers then, is closed: aiohttp's keep-alive timeout runs from a connection's start until
its first request is whole, so it is the idle and the header timeout in one.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import structlog
from aiohttp import web

from gazed.errors import ConfigError
from gazed.logs import worth_logging

log = structlog.get_logger("gazed.gate")

REFUSE_HOLD_S = 1.0
"""How long a refused connection is held for its request, to answer it, at most."""
BACKLOG = 32
"""The listen backlog, and so the most connections asyncio accepts in one turn of the loop:
a refused one is aborted, but its descriptor is freed on the loop's next turn, so a flood
holds up to this many beyond what the gate counts."""


class ConnectionGate:
    """The cap, the clients and the timeouts of one aiohttp listener, ``name`` in the logs
    (``pages``, ``console``). ``refuses(peer)`` says why a client is not served (a 403's
    reason), None to serve it."""

    def __init__(
        self,
        name: str,
        *,
        max_connections: int,
        idle_timeout_s: float,
        refuses: Callable[[object], str | None] = lambda peer: None,
    ) -> None:
        self.name = name
        self.max_connections = max_connections
        """Connections served at once, at most."""
        self.idle_timeout_s = idle_timeout_s
        self._refuses = refuses
        self._runner: web.AppRunner | None = None
        self._listener: asyncio.Server | None = None
        self.refusals_held = 0
        """Refused connections held open until their answer goes out (at most
        ``max_connections`` of them: beyond, they are dropped unanswered)."""
        self.refused_connections = 0
        """Connections closed at once (503) because ``max_connections`` were open."""

    @property
    def open_connections(self) -> int:
        """The connections served now."""
        server = None if self._runner is None else self._runner.server
        return 0 if server is None else len(server.connections)

    async def start(self, app: web.Application, host: str, port: int, key: str) -> asyncio.Server:
        """Serve ``app`` on ``host:port`` through the gate; a failure to bind is one
        ConfigError line naming the configuration ``key``."""
        runner = web.AppRunner(
            app, access_log=None, handle_signals=False, keepalive_timeout=self.idle_timeout_s
        )
        await runner.setup()
        server = runner.server
        assert server is not None  # set up
        try:
            # Not a TCPSite: every connection goes through the gate first.
            listener = await asyncio.get_running_loop().create_server(
                lambda: _Gate(self, server),
                host.strip("[]"),
                port,
                reuse_address=True,
                backlog=BACKLOG,
            )
        except OSError as why:
            await runner.cleanup()
            raise ConfigError(f"{key} = '{host}:{port}': cannot bind ({why.strerror})") from None
        self._runner, self._listener = runner, listener
        return listener

    async def close(self) -> None:
        """Stop listening and close every connection."""
        listener, self._listener = self._listener, None
        runner, self._runner = self._runner, None
        if listener is not None:
            listener.close()
        if runner is not None:
            await runner.cleanup()

    def admit(self, peer: object) -> tuple[int, str] | None:
        """Why a new connection from ``peer`` is refused (status, reason), None to serve it."""
        why = self._refuses(peer)
        if why is not None:
            return 403, why
        if self.open_connections >= self.max_connections:
            self.refused_connections += 1
            if worth_logging(self.refused_connections):
                log.warning(
                    "connections at their cap: one refused",
                    listener=self.name,
                    max_connections=self.max_connections,
                    refused=self.refused_connections,
                )
            return 503, "too many connections"
        return None


class _Gate(asyncio.Protocol):
    """A connection as the gate sees it first: served by aiohttp's handler, or answered at
    once (403, 503) and closed, holding no slot."""

    __slots__ = ("_factory", "_gate", "_handler", "_refusal", "_timer", "_transport")

    def __init__(self, gate: ConnectionGate, factory: Callable[[], asyncio.Protocol]) -> None:
        self._gate = gate
        self._factory = factory
        self._handler: asyncio.Protocol | None = None
        self._transport: asyncio.Transport | None = None
        self._refusal = b""
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        peer = transport.get_extra_info("peername")
        refused = self._gate.admit(peer[0] if peer else None)
        if refused is None:
            self._handler = self._factory()
            self._handler.connection_made(transport)
            return
        if self._gate.refusals_held >= self._gate.max_connections:
            transport.abort()  # a flood: no answer, no descriptor held
            return
        self._gate.refusals_held += 1
        status, reason = refused
        text = f"{reason}\n".encode()
        self._refusal = (
            f"HTTP/1.1 {status} {reason}\r\nContent-Type: text/plain\r\n"
            f"Content-Length: {len(text)}\r\nConnection: close\r\n\r\n"
        ).encode() + text
        self._transport = transport
        # Answered once its request arrives (closing before would reset it unread).
        self._timer = asyncio.get_running_loop().call_later(REFUSE_HOLD_S, transport.abort)

    def data_received(self, data: bytes) -> None:
        if self._handler is not None:
            self._handler.data_received(data)
        elif self._transport is not None and not self._transport.is_closing():
            self._transport.write(self._refusal)
            self._transport.close()

    def eof_received(self) -> bool | None:
        return None if self._handler is None else self._handler.eof_received()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._timer is not None:
            self._timer.cancel()
            self._gate.refusals_held -= 1
        if self._handler is not None:
            self._handler.connection_lost(exc)

    def pause_writing(self) -> None:
        if self._handler is not None:
            self._handler.pause_writing()

    def resume_writing(self) -> None:
        if self._handler is not None:
            self._handler.resume_writing()
