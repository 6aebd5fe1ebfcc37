"""The gate every connection to one of gazed's TCP listeners passes first: the tablet's
pages and the console before aiohttp sees it (:class:`ConnectionGate`), the control socket
before libzmq does (:func:`pipe`).

A listener serves at most ``max_connections`` at once and refuses the rest as it accepts
them, so no flood of connections can take the daemon's descriptors (docs/security.md).
"""

from __future__ import annotations

import asyncio
import errno
import socket
from collections.abc import Callable

import structlog
from aiohttp import web

from gazed.errors import ConfigError
from gazed.logs import worth_logging
from gazed.service.loop_errors import OUT_OF_RESOURCES

log = structlog.get_logger("gazed.gate")

REFUSE_HOLD_S = 1.0
"""How long a refused connection is held for its request, to answer it, at most."""
BACKLOG = 32
"""The listen backlog, and so the most connections asyncio accepts in one turn of the loop:
a refused one is aborted, but its descriptor is freed on the loop's next turn, so a flood
holds up to this many beyond what the gate counts."""
PIPE_BUFFER = 65_536
"""How much a piped connection's end may hold unsent: above it the other end is not read
until it drains, so a peer that floods, or one that does not read, is held back by TCP's
window instead of growing the daemon's memory (one read, 256 KiB at most, comes on top)."""
ACCEPT_RETRY_S = 1.0
"""How soon a listener that could not accept (no descriptor free) tries again: asyncio's."""
OUT_OF = frozenset({errno.EMFILE, errno.ENFILE, errno.ENOBUFS, errno.ENOMEM})
"""The errors of an ``accept`` for lack of descriptors or memory."""
CLOSE_S = 1.0
"""How long a piped end whose other end closed may take to send what it holds before it
is aborted: a peer that does not read cannot keep its slot."""


class ConnectionCap:
    """The cap of one listener, ``name`` in the logs: :meth:`take` a slot for each
    connection served, :meth:`release` it once the connection's descriptors are closed."""

    def __init__(self, name: str, *, max_connections: int) -> None:
        self.name = name
        self.max_connections = max_connections
        """Connections served at once, at most."""
        self.open_connections = 0
        """The connections served now."""
        self.refused_connections = 0
        """Connections refused at once because ``max_connections`` were open."""

    def take(self) -> bool:
        """Take a slot for a new connection; False at the cap (counted, and logged at the
        1st, 2nd, 4th... refusal: a flood cannot flood the journal)."""
        if self.open_connections >= self.max_connections:
            self.refused_connections += 1
            if worth_logging(self.refused_connections):
                log.warning(
                    "connections at their cap: one refused",
                    listener=self.name,
                    max_connections=self.max_connections,
                    refused=self.refused_connections,
                )
            return False
        self.open_connections += 1
        return True

    def release(self) -> None:
        """Give back the slot of a connection that is closed."""
        self.open_connections -= 1


class ConnectionGate(ConnectionCap):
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
        super().__init__(name, max_connections=max_connections)
        self.idle_timeout_s = idle_timeout_s
        self._refuses = refuses
        self._runner: web.AppRunner | None = None
        self._listener: asyncio.Server | None = None
        self.refusals_held = 0
        """Refused connections held open until their answer goes out (at most
        ``max_connections`` of them: beyond, they are dropped unanswered)."""

    async def start(self, app: web.Application, host: str, port: int, key: str) -> asyncio.Server:
        """Serve ``app`` on ``host:port`` through the gate; a failure to bind is one
        ConfigError line naming the configuration ``key``."""
        # aiohttp's keep-alive timeout runs from a connection's start until its first
        # request is whole: the idle and the header timeout in one.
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
        """Why a new connection from ``peer`` is refused (status, reason), None to serve it
        (it has taken its slot)."""
        why = self._refuses(peer)
        if why is not None:
            return 403, why
        if not self.take():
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
            self._gate.release()
            self._handler.connection_lost(exc)

    def pause_writing(self) -> None:
        if self._handler is not None:
            self._handler.pause_writing()

    def resume_writing(self) -> None:
        if self._handler is not None:
            self._handler.resume_writing()


def in_use(key: str) -> str:
    """What a bind that found its port taken adds to its line: what may hold the port, and
    the key to change."""
    return (
        "; another program holds the port (another gazed run or demo? ss -ltnp names it): "
        f"stop it, or give {key} another port (--set or the configuration file)"
    )


def listening(host: str, port: int, key: str, value: str) -> socket.socket:
    """A TCP socket bound to ``host:port`` and listening (:data:`BACKLOG`), for
    :func:`pipe`: bound at once, where the listener is made, so that an address in use is
    one ConfigError line naming the configuration ``key`` (set to ``value``)."""
    try:
        family, kind, proto, _, address = socket.getaddrinfo(
            host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )[0]
        listener = socket.socket(family, kind, proto)
    except OSError as why:  # socket.gaierror too: a host that is no address
        raise ConfigError(f"{key} = {value!r}: cannot bind ({why.strerror})") from None
    try:
        # As libzmq did: a restart binds again at once, whatever is left in TIME_WAIT.
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        listener.bind(address)
        listener.listen(BACKLOG)
    except OSError as why:
        listener.close()
        taken = in_use(key) if why.errno == errno.EADDRINUSE else ""
        raise ConfigError(f"{key} = {value!r}: cannot bind ({why.strerror}){taken}") from None
    listener.setblocking(False)
    return listener


async def pipe(cap: ConnectionCap, listener: socket.socket, path: str) -> None:
    """Accept ``listener``'s connections until cancelled, and pipe each one ``cap`` admits
    both ways to the unix socket at ``path``; one past the cap is closed as it is accepted,
    never handed on. A pipe holds its slot from its accept until both its ends are closed,
    so the cap counts descriptors: three a pipe (its two ends, and the unix socket's
    server's end). Cancelling this closes the listener and aborts every pipe."""
    loop = asyncio.get_running_loop()
    pipes = _Pipes(cap, path)
    fd = listener.fileno()
    async with asyncio.TaskGroup() as connecting:

        def accept() -> None:
            # Not asyncio's create_server: it makes a transport of each connection it
            # accepts, turns later, and a refused one closes a turn after that: a flood
            # would hold three backlogs' worth beyond the cap. Here a refusal holds nothing.
            for _ in range(BACKLOG):
                try:
                    conn, _ = listener.accept()
                except (BlockingIOError, InterruptedError, ConnectionAbortedError):
                    return  # none waiting
                except OSError as why:
                    if why.errno in OUT_OF:  # as asyncio does: counted, tried again later
                        loop.call_exception_handler(
                            {"message": OUT_OF_RESOURCES, "exception": why, "socket": listener}
                        )
                        loop.remove_reader(fd)
                        loop.call_later(ACCEPT_RETRY_S, resume)
                    return
                if pipes.closed or not cap.take():
                    conn.close()
                    continue
                conn.setblocking(False)
                connecting.create_task(_Pipe(pipes, conn).connect())

        def resume() -> None:
            if not pipes.closed:
                loop.add_reader(fd, accept)

        loop.add_reader(fd, accept)
        try:
            await asyncio.Future()  # until cancelled
        finally:
            pipes.closed = True
            loop.remove_reader(fd)
            listener.close()
            for each in list(pipes.open):
                each.abort()


class _Pipes:
    """The pipes of one listener: its cap, where they lead, and those open."""

    __slots__ = ("cap", "closed", "open", "path")

    def __init__(self, cap: ConnectionCap, path: str) -> None:
        self.cap = cap
        self.path = path
        self.open: set[_Pipe] = set()
        self.closed = False
        """Set once the listener is closed."""


class _Pipe:
    """One accepted connection (``outer``) and its connection to the unix socket
    (``inner``): it holds its slot until both ends are closed."""

    __slots__ = ("_conn", "_connecting", "_ends", "_pipes", "inner", "outer")

    def __init__(self, pipes: _Pipes, conn: socket.socket) -> None:
        self._pipes = pipes
        self._conn: socket.socket | None = conn
        """The accepted socket until :meth:`connect` makes it the outer end's."""
        self.outer = _End(self)
        self.inner = _End(self)
        self.outer.other, self.inner.other = self.inner, self.outer
        self._ends = 0
        """Ends whose connection is open."""
        self._connecting = True
        pipes.open.add(self)

    async def connect(self) -> None:
        """Make the accepted socket the outer end, connect the inner one, then pipe."""
        conn, self._conn = self._conn, None  # from here on asyncio closes it
        assert conn is not None
        loop = asyncio.get_running_loop()
        try:
            await loop.connect_accepted_socket(lambda: self.outer, conn)
            await loop.create_unix_connection(lambda: self.inner, self._pipes.path)
        except OSError:  # the peer left, the unix socket's backlog is full, or it is closed
            self.abort()
            return
        finally:
            self._connecting = False
            self._done()
        outer = self.outer.transport
        if outer is None or outer.is_closing():  # the peer left while the inner end connected
            self.abort()
        else:
            outer.resume_reading()

    def made(self, end: _End, transport: asyncio.Transport) -> None:
        """An end is connected; the outer one is not read until the inner one is."""
        self._ends += 1
        if self._pipes.closed:
            transport.abort()
        elif end is self.outer:
            transport.pause_reading()

    def lost(self, end: _End) -> None:
        """An end is closed: the other one is closed too, after what it holds is sent (at
        most :data:`CLOSE_S`)."""
        self._ends -= 1
        end.other.close_soon()
        self._done()

    def _done(self) -> None:
        if self._ends == 0 and not self._connecting and self in self._pipes.open:
            self._pipes.open.discard(self)
            self._pipes.cap.release()

    def abort(self) -> None:
        """Abort both ends (close the accepted socket if it is none's yet)."""
        if self._conn is not None:  # its task never ran: cancelled with the listener
            self._conn.close()
            self._conn = None
            self._connecting = False
            self._done()
        for end in (self.outer, self.inner):
            if end.transport is not None:
                end.transport.abort()


class _End(asyncio.Protocol):
    """One end of a pipe: what it reads is written to the other end, and while the other
    end holds more than :data:`PIPE_BUFFER` unsent, this one is not read."""

    __slots__ = ("_pipe", "_timer", "other", "transport")

    def __init__(self, pipe: _Pipe) -> None:
        self._pipe = pipe
        self.other = self
        self.transport: asyncio.Transport | None = None
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        self.transport = transport
        transport.set_write_buffer_limits(high=PIPE_BUFFER)
        self._pipe.made(self, transport)

    def data_received(self, data: bytes) -> None:
        other = self.other.transport
        if other is not None and not other.is_closing():
            other.write(data)

    def eof_received(self) -> bool:
        return False  # ZMTP has no half-closed connection: the pipe ends

    def pause_writing(self) -> None:
        if self.other.transport is not None:
            self.other.transport.pause_reading()

    def resume_writing(self) -> None:
        if self.other.transport is not None:
            self.other.transport.resume_reading()

    def connection_lost(self, exc: Exception | None) -> None:
        if self._timer is not None:
            self._timer.cancel()
        self._pipe.lost(self)

    def close_soon(self) -> None:
        """Close once what it holds is sent, or abort after :data:`CLOSE_S`."""
        transport = self.transport
        if transport is not None and not transport.is_closing():
            transport.close()
            self._timer = asyncio.get_running_loop().call_later(CLOSE_S, transport.abort)
