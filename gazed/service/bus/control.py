"""The control socket (``events.control``): msgpack maps in, msgpack maps out.

A ROUTER serves REQ and DEALER clients alike and gives every request, however malformed,
exactly one reply, each in its own task, at most :data:`MAX_ANSWERING` at once. On a
``tcp://`` address gazed's own gated listener (:func:`gazed.service.connection_gate.pipe`)
accepts the connections for it (docs/events.md, "Control"; docs/security.md, "Control and events").
"""

from __future__ import annotations

import asyncio
import shutil
import socket
import tempfile
import time
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass
from typing import Any

import msgpack
import structlog
import zmq
import zmq.asyncio

from gazed.errors import ConfigError, GazedError, RequestError
from gazed.service.bus.curve import (
    ClientCurve,
    ServerCurve,
    make_client,
    make_server,
    refused_hint,
)
from gazed.service.bus.requests import Refusal, Request, parse_request
from gazed.service.bus.sockets import bind, bind_quietly, set_option, warn_if_exposed
from gazed.service.connection_gate import ConnectionCap, listening, pipe
from gazed.text import refusal, unencodable

log = structlog.get_logger("gazed.control")

Handler = Callable[[Request], Awaitable[dict[str, Any]]]
"""The daemon's side: answers a typed request (:func:`gazed.service.bus.requests.
parse_request` made it) with its reply map, or raises :class:`GazedError` to refuse it."""
MAX_ANSWERING = 32
"""The most requests answered at once. Every command but ``calibrate`` is answered without
waiting, and only one check runs at a time, so this is never reached but by a flood."""
MAX_CONNECTIONS = 64
"""TCP connections the control socket serves at once; one more is closed as it is
accepted."""
HANDSHAKE_S = 3.0
"""How long a connection has to complete its ZeroMQ handshake (``ZMQ_HANDSHAKE_IVL``)."""
KEY = "events.control"
"""The configuration key of the control socket's address, as errors name it."""
MAX_REQUEST_BYTES = 65_536
"""The largest request read: ZeroMQ drops the connection of a peer that sends a longer one,
so no client can make the daemon take in more than this at a time."""
UNPACK_LIMITS: dict[str, int] = {
    "max_str_len": 4096,
    "max_bin_len": 4096,
    "max_array_len": 64,
    "max_map_len": 32,
    "max_ext_len": 0,
}
"""msgpack's limits on what one request may hold: its requests are maps of a few short
fields, so a hostile one within :data:`MAX_REQUEST_BYTES` cannot make thousands of
objects."""


@dataclass(slots=True)
class Pace:
    """A token bucket: ``burst`` requests at once, then one every ``every_s`` seconds."""

    burst: int
    every_s: float
    _tokens: float = 0.0
    _at: float | None = None

    def take(self, now: float) -> bool:
        """Whether a request at ``now`` (monotonic seconds) is within the pace; if so it
        takes its token."""
        if self._at is None:
            self._tokens = float(self.burst)
        else:
            self._tokens = min(float(self.burst), self._tokens + (now - self._at) / self.every_s)
        self._at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    def give_back(self) -> None:
        """Return the token of a request the handler refused: only what was done counts."""
        self._tokens = min(float(self.burst), self._tokens + 1.0)


PACES: dict[str, tuple[int, float]] = {"mark": (1, 0.5), "start": (3, 1.0), "stop": (3, 1.0)}
"""Per paced command, its burst and its interval: a ``mark`` within 0.5 s of the previous
one is refused; ``start`` and ``stop`` allow three in a row, then one a second."""


class Answerer:
    """Answers requests with ``handler``, paced by ``clock`` (monotonic seconds): the
    control socket and the console share one, so their ``mark``, ``start`` and ``stop``
    share one pace. Every request gets a reply, never an exception."""

    def __init__(self, handler: Handler, clock: Callable[[], float] = time.monotonic) -> None:
        self._handler = handler
        self._clock = clock
        self._paces = {cmd: Pace(burst, every_s) for cmd, (burst, every_s) in PACES.items()}

    async def answer(self, message: Mapping[Any, Any]) -> dict[str, Any]:
        """The reply to a received map: ``{"ok": true, ...}`` or ``{"ok": false, "error":
        ...}``."""
        return await self.reply(parse_request(message))

    async def reply(self, parsed: Request | Refusal) -> dict[str, Any]:
        """The reply to what :func:`parse_request` made of a map. A paced command is paced
        first, its fields refused or not: one past its pace (:data:`PACES`) never reaches
        the handler, so no script can mark faster than an experimenter presses a key, nor
        start sessions in a loop. A refusal gives its token back."""
        command = parsed.command
        pace = None if command is None else self._paces.get(command)
        try:
            if pace is not None and not pace.take(self._clock()):
                burst, every_s = pace.burst, pace.every_s
                pace = None  # refused here: no token was taken
                raise RequestError(
                    f"{command}: too soon after the previous one; at most {burst} in a "
                    f"row, then one every {every_s:g} s"
                )
            if isinstance(parsed, Refusal):
                raise RequestError(parsed.reason)
            reply = await self._handler(parsed)
            if pace is not None and not reply.get("ok"):
                pace.give_back()
            return reply
        except GazedError as why:
            if pace is not None:
                pace.give_back()  # a refusal, or a request the service cannot carry out
            return {"ok": False, "error": str(why)}
        except asyncio.CancelledError:
            raise
        except Exception as why:  # a handler bug must not leave the client without a reply
            if pace is not None:
                pace.give_back()
            log.exception("control request failed")
            return {"ok": False, "error": f"internal error: {why}"}


class ControlServer:
    """Serves requests with ``handler`` until cancelled; ``clock`` (monotonic seconds)
    paces ``start``, ``stop`` and ``mark``. With ``curve`` the socket is a CURVE server
    (its context's authenticator decides who may send requests)."""

    def __init__(
        self,
        context: zmq.asyncio.Context,
        endpoint: str,
        handler: Handler,
        *,
        clock: Callable[[], float] = time.monotonic,
        curve: ServerCurve | None = None,
    ) -> None:
        # A client that vanished cannot make sends block: ROUTER drops what it cannot route.
        router = context.socket(zmq.ROUTER)
        set_option(router, zmq.MAXMSGSIZE, MAX_REQUEST_BYTES, KEY)
        set_option(router, zmq.HANDSHAKE_IVL, round(HANDSHAKE_S * 1000), KEY)
        if curve is not None:
            make_server(router, curve)
        self._socket = router
        self.gate = ConnectionCap("control", max_connections=MAX_CONNECTIONS)
        """The TCP connections piped now, and those refused at the cap."""
        self._listener: socket.socket | None = None
        self._folder: str | None = None
        if endpoint.startswith("tcp://"):
            self._listener, self._folder = _listen(router, endpoint)
            bound = _address(self._listener)
            warn_if_exposed(endpoint, KEY, secured=curve is not None)
        else:
            bound = bind(router, endpoint, KEY, secured=curve is not None)
        self.endpoint = bound
        """The address clients connect to (``tcp://127.0.0.1:0`` with its real port)."""
        self.answerer = Answerer(handler, clock)
        """Also the console's: one pace for both."""

    async def serve(self) -> None:
        """Answer requests until cancelled, each in its own task; cancelling this cancels
        the requests still being answered, and waits for them."""
        slots = asyncio.Semaphore(MAX_ANSWERING)
        async with asyncio.TaskGroup() as answering:
            if self._listener is not None:
                assert self._folder is not None  # made with the listener
                answering.create_task(pipe(self.gate, self._listener, _ipc_path(self._folder)))
            while True:
                await slots.acquire()  # no slot, no read: the flood waits in ZeroMQ
                try:
                    frames = await self._socket.recv_multipart()
                except BaseException:
                    slots.release()
                    raise
                answering.create_task(self._reply(frames, slots))

    async def _reply(self, frames: list[bytes], slots: asyncio.Semaphore) -> None:
        """Answer one request on its own envelope (the peer's identity, and REQ's empty
        delimiter), and free its slot."""
        try:
            # [identity, (empty delimiter from REQ), body...]
            split = frames.index(b"", 1) + 1 if b"" in frames[1:] else 1
            envelope, body = frames[:split], frames[split:]
            reply = _packed(await self._answer(body))
            await self._socket.send_multipart([*envelope, reply])
        finally:
            slots.release()

    async def _answer(self, body: list[bytes]) -> dict[str, Any]:
        try:
            message = unpack_request(body)
        except GazedError as why:
            return {"ok": False, "error": str(why)}
        return await self.answerer.answer(message)

    def close(self) -> None:
        """Close the socket, its listener and its folder."""
        self._socket.close()
        if self._listener is not None:
            self._listener.close()  # closed by serve() already, unless it never ran
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)  # libzmq unlinks in its thread


def _listen(router: zmq.asyncio.Socket, endpoint: str) -> tuple[socket.socket, str]:
    """For a ``tcp://`` endpoint: gazed's listener on its address, and the private folder
    where ``router`` is bound (``ipc://``) for :func:`pipe` to reach it. A failure closes
    ``router`` and is one ConfigError line naming ``events.control``."""
    host, sep, port = endpoint.removeprefix("tcp://").rpartition(":")
    try:
        if not sep or not host or not (port.isdigit() or port == "*"):
            raise ConfigError(f"{KEY} = {endpoint!r}: cannot bind (not tcp://host:port)")
        # libzmq's words: "*" is every IPv4 interface, port "*" any free port. bandit B104:
        # the wildcard is the configuration's, and warn_if_exposed says it at bind.
        host = "0.0.0.0" if host == "*" else host.strip("[]")  # nosec B104
        listener = listening(host, 0 if port == "*" else int(port), KEY, endpoint)
    except ConfigError:
        router.close()
        raise
    folder = tempfile.mkdtemp(prefix="gazed-control-")  # 0700: only this user reaches it
    try:
        bind_quietly(router, f"ipc://{_ipc_path(folder)}", KEY)
    except ConfigError:
        listener.close()
        shutil.rmtree(folder, ignore_errors=True)
        raise
    return listener, folder


def _ipc_path(folder: str) -> str:
    return f"{folder}/control"


def _address(listener: socket.socket) -> str:
    """The ``tcp://`` address a client reaches ``listener`` at, with its real port."""
    host, port = listener.getsockname()[:2]
    return f"tcp://[{host}]:{port}" if ":" in host else f"tcp://{host}:{port}"


def _packed(reply: dict[str, Any]) -> bytes:
    """The reply as msgpack; a handler's reply that msgpack cannot carry is answered as the
    internal error it is, not left unanswered (nor allowed to end the server's tasks)."""
    try:
        return bytes(msgpack.packb(reply, use_bin_type=True))
    except (TypeError, ValueError, OverflowError) as why:
        log.error("control reply cannot be packed", why=str(why))
        return bytes(msgpack.packb({"ok": False, "error": f"internal error: {why}"}))


def unpack_request(body: list[bytes]) -> dict[Any, Any]:
    """The map a message body holds, or :class:`RequestError`. Done on the loop: the body is
    at most :data:`MAX_REQUEST_BYTES` and unpacked within :data:`UNPACK_LIMITS`, so decoding
    it is bounded in memory and time."""
    if len(body) != 1:
        raise RequestError(f"a request is one msgpack map, got {len(body)} message parts")
    try:
        request = msgpack.unpackb(body[0], raw=False, **UNPACK_LIMITS)
    except UnicodeDecodeError:  # msgpack, but a str in it is no UTF-8 (a packed "\ud800")
        raise RequestError(refusal("a string in the request")) from None
    except (ValueError, msgpack.UnpackException) as why:
        if "exceeds" in str(why):  # msgpack names the limit: "N exceeds max_map_len(32)"
            raise RequestError(
                "a request is a small msgpack map: at most "
                f"{UNPACK_LIMITS['max_map_len']} keys, lists of at most "
                f"{UNPACK_LIMITS['max_array_len']} items, strings of at most "
                f"{UNPACK_LIMITS['max_str_len']} bytes"
            ) from None
        raise RequestError("a request is one msgpack map; this is not msgpack") from None
    if not isinstance(request, dict):
        raise RequestError(f"a request is a msgpack map, got {type(request).__name__}")
    return request


async def request(
    endpoint: str,
    message: dict[str, Any],
    timeout_s: float = 5.0,
    *,
    curve: ClientCurve | None = None,
) -> dict[str, Any]:
    """Send one request and wait for its reply (for ``gazed`` clients and tests); with
    ``curve`` over CURVE. No reply within ``timeout_s`` is a TimeoutError whose line says
    what was seen: nothing that took the connection (is gazed run there, on this
    address?), a handshake the daemon refused (CURVE, then the keys), or silence. Text that
    is not UTF-8 (a command line's ``$'\xff'``) is a :class:`RequestError`, before anything
    is sent."""
    if (where := unencodable(message)) is not None:
        raise RequestError(refusal(where))
    context = zmq.asyncio.Context.instance()
    socket = context.socket(zmq.REQ)
    socket.setsockopt(zmq.LINGER, 0)
    monitor = socket.get_monitor_socket(zmq.EVENT_CONNECTED | HANDSHAKE_FAILED)
    seen: set[int] = set()
    watching = asyncio.ensure_future(_watch(monitor, seen))
    try:
        if curve is not None:
            make_client(socket, curve)
        socket.connect(endpoint)
        # One deadline for both: a REQ socket's send waits for a peer too, and a peer whose
        # handshake failed (a refused CURVE key) may never come, so it can wait for ever.
        try:
            async with asyncio.timeout(timeout_s):
                await socket.send(msgpack.packb(message, use_bin_type=True))
                answer = await socket.recv()
        except TimeoutError:
            raise TimeoutError(_unanswered(endpoint, timeout_s, seen, curve)) from None
        reply = msgpack.unpackb(answer, raw=False)
    finally:
        watching.cancel()
        try:
            await asyncio.gather(watching, return_exceptions=True)
        finally:  # a caller's cancellation may land in the gather: close them all the same
            socket.disable_monitor()
            monitor.close()
            socket.close()
    if not isinstance(reply, dict):
        raise ValueError(f"{endpoint}: the reply is not a map")
    return reply


HANDSHAKE_FAILED = (
    zmq.EVENT_HANDSHAKE_FAILED_AUTH
    | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
)


async def _watch(monitor: zmq.asyncio.Socket, seen: set[int]) -> None:
    """Adds to ``seen`` each kind of event of the client's connection (until cancelled)."""
    from zmq.utils.monitor import parse_monitor_message

    while True:
        seen.add(parse_monitor_message(await monitor.recv_multipart())["event"])


def _unanswered(endpoint: str, timeout_s: float, seen: set[int], curve: ClientCurve | None) -> str:
    """Why nothing answered, from what the connection saw: nothing took it, the daemon
    refused its handshake (CURVE), or what took it said nothing."""
    if any(event & HANDSHAKE_FAILED for event in seen):
        return f"{endpoint}: the daemon refused the connection{refused_hint(curve)}"
    if zmq.EVENT_CONNECTED not in seen:
        return (
            f"{endpoint}: nothing accepted the connection within {timeout_s:g} s: is gazed run "
            f"running, and is this its {KEY}?"
        )
    return f"{endpoint}: connected, but no reply within {timeout_s:g} s: is this gazed run's {KEY}?"
