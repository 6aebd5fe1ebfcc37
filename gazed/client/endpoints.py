"""Where a client finds a running daemon: its events and control sockets and, with CURVE,
the keys to reach them, given or read from the daemon's configuration (docs/client.md).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from gazed.errors import ConfigError
from gazed.service.bus.curve import ClientCurve, public_key, secret_key_pair

EVENTS = "tcp://127.0.0.1:5570"
"""``events.pub``'s default."""
CONTROL = "tcp://127.0.0.1:5571"
"""``events.control``'s default."""


class Keys(NamedTuple):
    """A client's CURVE keys by path, as ``gazed keys new`` made them (docs/security.md)."""

    key: str | Path
    """The client's ``.key_secret`` file (its key pair), like ``--key``."""
    server_key: str | Path
    """The daemon's public ``.key`` file, like ``--server-key``."""


@dataclass(frozen=True, slots=True)
class Endpoints:
    """A daemon's two sockets, and the client's CURVE settings when it requires them."""

    events: str = EVENTS
    """The PUB socket (``events.pub``)."""
    control: str = CONTROL
    """The control socket (``events.control``)."""
    curve: ClientCurve | None = None


def curve_of(
    curve: Keys | tuple[str | Path, str | Path] | ClientCurve | None,
) -> ClientCurve | None:
    """The CURVE settings of a client's ``curve`` argument: key files read, or as given."""
    if curve is None or isinstance(curve, ClientCurve):
        return curve
    key, server_key = curve
    return ClientCurve(secret_key_pair(key, "key"), public_key(server_key, "server_key"))


def from_config(
    path: str | Path, key: str | Path | None = None, server_key: str | Path | None = None
) -> Endpoints:
    """The endpoints of the daemon that runs with the configuration at ``path`` (read as
    ``gazed run`` reads it), a wildcard address (``tcp://*:5570``) reached on loopback.

    With CURVE on (``events.curve_server_secret``), ``key`` defaults to the
    ``client.key_secret`` and ``server_key`` to the ``server.key`` beside the server's
    secret (the folder ``gazed keys new`` made); a key that is not there is one
    :class:`~gazed.errors.ConfigError` line saying to give it."""
    from gazed.config import load_config

    events = load_config(Path(path)).events
    curve = None
    if events.curve_server_secret or key is not None or server_key is not None:
        folder = Path(events.curve_server_secret).parent
        key = _given(key, folder / "client.key_secret", "key")
        server_key = _given(server_key, folder / "server.key", "server_key")
        curve = curve_of(Keys(key, server_key))
    return Endpoints(_reachable(events.pub), _reachable(events.control), curve)


def _given(path: str | Path | None, beside: Path, what: str) -> str | Path:
    if path is not None:
        return path
    if not beside.is_file():
        raise ConfigError(
            f"{what}: the daemon requires CURVE and {str(beside)!r} is not there; give "
            f"{what}= (the file of gazed keys new)"
        )
    return beside


def _reachable(endpoint: str) -> str:
    """A bound address as a client connects to it: ``*`` and ``0.0.0.0`` on 127.0.0.1,
    ``[::]`` on ``[::1]``."""
    host, sep, port = endpoint.removeprefix("tcp://").rpartition(":")
    if not endpoint.startswith("tcp://") or not sep:
        return endpoint
    # bandit B104: these are the wildcards read, each replaced by loopback, never bound.
    wildcards = {"*": "127.0.0.1", "0.0.0.0": "127.0.0.1", "[::]": "[::1]"}  # nosec B104
    host = wildcards.get(host, host)
    return f"tcp://{host}:{port}"
