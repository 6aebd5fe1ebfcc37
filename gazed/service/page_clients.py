"""Who gets a connection to the page server (docs/security.md): ``pages.allow`` and its
default, the clients it names (looked up again while a name fails), and the gate every
connection passes before aiohttp sees it, which answers a refused one at once and keeps a
flood from holding descriptors. What is served, and to whom with which key, is
:mod:`gazed.service.pages`'."""

from __future__ import annotations

import asyncio
import ipaddress
import math
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Final
from urllib.parse import urlsplit

import structlog

from gazed.config import Config

if TYPE_CHECKING:  # the gate asks the server it guards whether to admit a peer
    from gazed.service.pages import PageServer

log = structlog.get_logger("gazed.pages")

LOOPBACK: Final = ("127.0.0.0/8", "::1/128")
"""The clients served when nothing else is said: this machine only."""
REFUSE_HOLD_S = 1.0
"""How long a refused connection is held for its request, to answer it, at most."""
RESOLVE_RETRY_S = 5.0
"""How often a name in the allowed clients is looked up again while it does not resolve."""
_ADDRESS = ipaddress.IPv4Address | ipaddress.IPv6Address
_NETWORK = ipaddress.IPv4Network | ipaddress.IPv6Network


def allowed_clients(config: Config) -> tuple[str, ...]:
    """``pages.allow``, or when empty its default: the robot's host for Pepper (an address
    or a name, looked up when serving starts), loopback otherwise."""
    if config.pages.allow:
        return config.pages.allow
    if config.robot.adapter == "pepper":
        host = urlsplit(config.robot.url).hostname
        if host:
            return (host,)
    return LOOPBACK


class Clients:
    """The clients served: networks, and names looked up (again, while they fail)."""

    def __init__(self, entries: Iterable[str]) -> None:
        self.networks: list[_NETWORK] = []
        self.names: list[str] = []
        for entry in entries:
            try:
                self.networks.append(ipaddress.ip_network(entry, strict=False))
            except ValueError:
                self.names.append(entry)
        self.resolved: set[_ADDRESS] = set()
        self._tried = -math.inf
        self._lookup: asyncio.Task[None] | None = None

    def allows(self, host: object) -> bool:
        """Whether a peer's address is served; a refusal looks the names up again."""
        try:
            address = ipaddress.ip_address(str(host))
        except ValueError:
            return False
        if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
            address = address.ipv4_mapped
        if address in self.resolved or any(address in n for n in self.networks):
            return True
        idle = self._lookup is None or self._lookup.done()
        if self.names and idle and time.monotonic() - self._tried >= RESOLVE_RETRY_S:
            self._lookup = asyncio.get_running_loop().create_task(self.resolve())
        return False

    async def resolve(self) -> None:
        """Look the names up; one that does not resolve is logged and tried again later."""
        self._tried = time.monotonic()
        loop = asyncio.get_running_loop()
        for name in self.names:
            try:
                found = await loop.getaddrinfo(name, None)
            except OSError as why:
                log.warning("an allowed client's name does not resolve", name=name, error=str(why))
                continue
            self.resolved.update(ipaddress.ip_address(info[4][0]) for info in found)

    def close(self) -> None:
        if self._lookup is not None:
            self._lookup.cancel()


class Gate(asyncio.Protocol):
    """A connection as the page server sees it first: served by aiohttp's handler, or
    answered at once (403, 503) and closed, holding no slot."""

    __slots__ = ("_factory", "_handler", "_pages", "_refusal", "_timer", "_transport")

    def __init__(self, pages: PageServer, factory: Callable[[], asyncio.Protocol]) -> None:
        self._pages = pages
        self._factory = factory
        self._handler: asyncio.Protocol | None = None
        self._transport: asyncio.Transport | None = None
        self._refusal = b""
        self._timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        assert isinstance(transport, asyncio.Transport)
        peer = transport.get_extra_info("peername")
        refused = self._pages._admit(peer[0] if peer else None)
        if refused is None:
            self._handler = self._factory()
            self._handler.connection_made(transport)
            return
        if self._pages.refusals_held >= self._pages.max_connections:
            transport.abort()  # a flood: no answer, no descriptor held
            return
        self._pages.refusals_held += 1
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
            self._pages.refusals_held -= 1
        if self._handler is not None:
            self._handler.connection_lost(exc)

    def pause_writing(self) -> None:
        if self._handler is not None:
            self._handler.pause_writing()

    def resume_writing(self) -> None:
        if self._handler is not None:
            self._handler.resume_writing()
