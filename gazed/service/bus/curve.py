"""CURVE on the events and control sockets: keys, the server side, the client side.

The daemon's sockets are CURVE servers with the key pair of ``events.curve_server_secret``;
a ZAP authenticator (pyzmq's :mod:`zmq.auth`, one per ZeroMQ context: the handshake asks the
context's own) lets in only the public keys in ``events.curve_allowed_clients``. Key files
are those of ``gazed keys new`` (docs/security.md, "CURVE step by step").
"""

from __future__ import annotations

import asyncio
import contextlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog
import zmq
import zmq.asyncio
import zmq.auth
import zmq.auth.asyncio
import zmq.auth.thread

from gazed.errors import ConfigError, UsageError
from robot_adapters.secret_file import loose_mode

log = structlog.get_logger("gazed.curve")

STOP_AUTHENTICATOR_S = 1.0
"""How long an authenticator's thread has to stop (it answers at once, unless stuck)."""
HANDSHAKE_S = 5.0
"""How long ``gazed events`` waits for the CURVE handshake before it says it failed."""


@dataclass(frozen=True, slots=True)
class KeyPair:
    """A CURVE key pair, Z85-encoded (40 bytes each)."""

    public: bytes
    secret: bytes


@dataclass(frozen=True, slots=True)
class ServerCurve:
    """What a daemon's CURVE sockets need: its key pair and the allowed clients' folder."""

    keys: KeyPair
    allowed_clients: Path


@dataclass(frozen=True, slots=True)
class ClientCurve:
    """What a client's CURVE socket needs: its own key pair and the server's public key."""

    keys: KeyPair
    server_public: bytes


def secret_key_pair(path: str | Path, what: str) -> KeyPair:
    """The key pair of a ``.key_secret`` file; ``what`` (a config key or an option) names
    it in the one line that says why it cannot be read. Raises
    :class:`~gazed.errors.ConfigError`, also when group or others may read or write it."""
    loose = None
    with contextlib.suppress(OSError):  # a file that cannot be read is _load's to say
        loose = loose_mode(what, str(path), os.stat(path).st_mode)
    if loose is not None:
        raise ConfigError(loose)
    public, secret = _load(path, what)
    if secret is None:
        raise ConfigError(
            f"{what} = {str(path)!r}: holds no secret key; give the .key_secret file "
            "that gazed keys new made"
        )
    return KeyPair(public, secret)


def public_key(path: str | Path, what: str) -> bytes:
    """The public key of a ``.key`` (or ``.key_secret``) file; raises ConfigError."""
    return _load(path, what)[0]


def _load(path: str | Path, what: str) -> tuple[bytes, bytes | None]:
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (OSError, ValueError) as why:
        raise ConfigError(
            f"{what} = {str(path)!r}: not a key file of gazed keys new ({why})"
        ) from None
    return public, secret


def server_curve(secret_file: str, allowed_clients: str) -> ServerCurve | None:
    """The daemon's CURVE settings from ``events.curve_server_secret`` and
    ``events.curve_allowed_clients`` (None when CURVE is off: the secret is empty)."""
    if not secret_file:
        return None
    keys = secret_key_pair(secret_file, "events.curve_server_secret")
    return ServerCurve(keys, Path(allowed_clients))


def client_curve(key_file: str | None, server_key_file: str | None) -> ClientCurve | None:
    """A client's CURVE settings from ``--key`` and ``--server-key`` (None when neither is
    given); one without the other is a :class:`~gazed.errors.UsageError`."""
    if key_file is None and server_key_file is None:
        return None
    if key_file is None or server_key_file is None:
        raise UsageError(
            "--key and --server-key go together: the client's .key_secret file and the "
            "server's public .key file (gazed keys new)"
        )
    try:
        return ClientCurve(
            secret_key_pair(key_file, "--key"), public_key(server_key_file, "--server-key")
        )
    except ConfigError as why:
        raise UsageError(str(why)) from None


def make_server(socket: zmq.Socket[Any], curve: ServerCurve) -> None:
    """Make ``socket`` a CURVE server (before it binds)."""
    socket.curve_secretkey = curve.keys.secret
    socket.curve_publickey = curve.keys.public
    socket.curve_server = True


def make_client(socket: zmq.Socket[Any], curve: ClientCurve) -> None:
    """Make ``socket`` a CURVE client (before it connects)."""
    socket.curve_secretkey = curve.keys.secret
    socket.curve_publickey = curve.keys.public
    socket.curve_serverkey = curve.server_public


def start_authenticator(
    context: zmq.Context[Any], curve: ServerCurve | None
) -> zmq.auth.thread.ThreadAuthenticator | zmq.auth.asyncio.AsyncioAuthenticator:
    """Start the ZAP handler of ``context``, allowing only the clients' public keys in
    ``curve.allowed_clients`` (without ``curve``: every NULL handshake, but the addresses
    it is told to deny): on the running loop for an asyncio context, in a thread for a
    plain one (the PUB socket's handshakes must not wait for the loop)."""
    authenticator: zmq.auth.thread.ThreadAuthenticator | zmq.auth.asyncio.AsyncioAuthenticator
    if isinstance(context, zmq.asyncio.Context):
        authenticator = zmq.auth.asyncio.AsyncioAuthenticator(context)
    else:
        authenticator = zmq.auth.thread.ThreadAuthenticator(context)
    authenticator.start()
    if curve is None:
        return authenticator
    # Read once, at start: a key added later counts from the next start.
    authenticator.configure_curve(domain="*", location=str(curve.allowed_clients))
    log.info(
        "CURVE on",
        allowed_clients=len(authenticator.certs.get("*", {})),
        folder=str(curve.allowed_clients),
    )
    return authenticator


async def stop_authenticator(
    authenticator: zmq.auth.thread.ThreadAuthenticator | zmq.auth.asyncio.AsyncioAuthenticator,
) -> None:
    """Stop it, within :data:`STOP_AUTHENTICATOR_S` (a thread that does not stop is left:
    it is a daemon thread)."""
    if isinstance(authenticator, zmq.auth.asyncio.AsyncioAuthenticator):
        authenticator.stop()
        return
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(asyncio.to_thread(authenticator.stop), STOP_AUTHENTICATOR_S)
        return
    log.warning("the CURVE authenticator did not stop in time", timeout_s=STOP_AUTHENTICATOR_S)


def refused_hint(curve: ClientCurve | None) -> str:
    """What a client adds to "the daemon refused the connection" (a failed handshake):
    CURVE is the likely cause either way."""
    if curve is None:
        return ": it may require CURVE (events.curve_server_secret); give --key and --server-key"
    return ": it may require CURVE and refuse this --key, or --server-key may not be its public key"
