"""Who gets a connection to the page server (docs/security.md): ``pages.allow`` and its
default, and the clients it names (looked up again while a name fails), which the page
server's :class:`~gazed.service.connection_gate.ConnectionGate` asks. What is served, and
to whom with which key, is :mod:`gazed.service.web.tablet`."""

from __future__ import annotations

import asyncio
import ipaddress
import math
import time
from collections.abc import Iterable
from typing import Final

import structlog

from gazed.config import Config
from gazed.service.robot import described

log = structlog.get_logger("gazed.pages")

LOOPBACK: Final = ("127.0.0.0/8", "::1/128")
"""The clients served when nothing else is said: this machine only."""
RESOLVE_RETRY_S = 5.0
"""How often a name in the allowed clients is looked up again while it does not resolve."""
_ADDRESS = ipaddress.IPv4Address | ipaddress.IPv6Address
_NETWORK = ipaddress.IPv4Network | ipaddress.IPv6Network


def allowed_clients(config: Config) -> tuple[str, ...]:
    """``pages.allow``, or when empty its default: the host the robot's tablet loads pages
    from (an address or a name, looked up when serving starts), else loopback."""
    if config.pages.allow:
        return config.pages.allow
    host = described(config).tablet_host
    return (host,) if host else LOOPBACK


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
