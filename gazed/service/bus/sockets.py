"""ZeroMQ socket helpers: options checked, binds that fail in one line, exposed endpoints
logged as the risk they are."""

from __future__ import annotations

from typing import Any

import structlog
import zmq

from gazed.errors import ConfigError
from gazed.service.connection_gate import in_use

# The events' logger: these warnings have always been the events'.
log = structlog.get_logger("gazed.events")

INT32_MAX = 2**31 - 1
"""The largest value of ZeroMQ's integer socket options (a C ``int``)."""
LOOPBACK = ("tcp://127.", "tcp://localhost:", "tcp://[::1]:", "ipc://", "inproc://")
"""Endpoints only this machine can reach."""


def check_option(value: int, key: str) -> None:
    """A value for an integer socket option; one ConfigError line naming ``key`` if
    ZeroMQ cannot take it."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= INT32_MAX:
        raise ConfigError(f"{key} = {value!r}: must be an integer from 0 to {INT32_MAX}")


def set_option(socket: zmq.Socket[Any], option: int, value: int, key: str) -> None:
    """Set an integer socket option; a value ZeroMQ cannot take closes the socket (an open
    one would hold ``context.term()`` for ever) and is one ConfigError line naming ``key``."""
    try:
        check_option(value, key)
        socket.setsockopt(option, value)
    except ConfigError:
        socket.close()
        raise
    except zmq.ZMQError as why:
        socket.close()
        raise ConfigError(f"{key} = {value!r}: {why}") from None


def bind(socket: zmq.Socket[Any], endpoint: str, key: str, *, secured: bool = False) -> str:
    """:func:`bind_quietly`, and :func:`warn_if_exposed`."""
    bound = bind_quietly(socket, endpoint, key)
    warn_if_exposed(endpoint, key, secured=secured)
    return bound


def bind_quietly(socket: zmq.Socket[Any], endpoint: str, key: str) -> str:
    """Bind with LINGER 0 (closing never waits for unsent messages); returns the address
    bound (``tcp://127.0.0.1:0`` resolves to its real port). A failure closes the socket
    and is one ConfigError line naming the configuration ``key``."""
    set_option(socket, zmq.LINGER, 0, key)
    try:
        socket.bind(endpoint)
    except zmq.ZMQError as why:
        socket.close()
        taken = in_use(key) if why.errno == zmq.EADDRINUSE else ""
        raise ConfigError(f"{key} = {endpoint!r}: cannot bind ({why}){taken}") from None
    last = socket.getsockopt(zmq.LAST_ENDPOINT)
    return last.decode() if isinstance(last, bytes) and last else endpoint


def warn_if_exposed(endpoint: str, key: str, *, secured: bool) -> None:
    """Log an address other machines can reach as the risk it is unless the socket is
    ``secured`` (a CURVE server): without CURVE these sockets authenticate no one."""
    if not secured and not endpoint.startswith(LOOPBACK):
        log.warning(
            "socket reachable from the network without authentication: anyone who can "
            "reach it can read the live events or start, stop and mark sessions; bind "
            "127.0.0.1 and tunnel it (ssh -L), firewall it to the lab's machines, or set "
            "events.curve_server_secret (docs/security.md)",
            key=key,
            endpoint=endpoint,
        )
