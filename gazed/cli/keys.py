"""``gazed keys new DIR``: the CURVE key pairs of the daemon and of one client."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from gazed.cli.options import Subparsers, typed
from gazed.errors import EXIT_OK, UsageError

SERVER = "server"
CLIENT = "client"
CLIENTS_FOLDER = "clients"
"""The allowed clients' folder: only public keys go there (the authenticator lets in every
``.key`` file it holds, so the server's own public key stays out of it)."""


def register(commands: Subparsers) -> None:
    """Add ``gazed keys new``."""
    keys = commands.add_parser(
        "keys",
        help="make CURVE keys for the events and control sockets",
        description="CURVE keys for the daemon's sockets (docs/security.md).",
    )
    actions = keys.add_subparsers(dest="action", required=True)
    new = actions.add_parser(
        "new",
        help="make the daemon's key pair and a client's",
        description="Make in DIR (a new or empty folder, made 0700) the daemon's key pair "
        "(server.key, server.key_secret), a client's (client.key_secret) and the allowed "
        "clients' folder (clients/client.key); every file 0600. Prints what goes into the "
        "configuration and what the client is given.",
    )
    new.add_argument("dir", type=Path, help="the folder to make the keys in")
    new.set_defaults(handler=_new)


def _new(args: argparse.Namespace) -> int:
    import zmq.auth

    folder: Path = args.dir
    clients = folder / CLIENTS_FOLDER
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        if any(folder.iterdir()):
            raise UsageError(
                f"{folder}: not empty; gazed keys new writes into a new or empty folder "
                "(it never overwrites keys)"
            )
        folder.chmod(0o700)  # mkdir's mode is masked by the umask
        clients.mkdir(mode=0o700)
        clients.chmod(0o700)
        # The umask makes each file private as it is written: no moment when it is not.
        old_umask = os.umask(0o077)
        try:
            zmq.auth.create_certificates(folder, SERVER)
            client_public, _ = zmq.auth.create_certificates(folder, CLIENT)
            Path(client_public).replace(clients / f"{CLIENT}.key")
        finally:
            os.umask(old_umask)
        for path in folder.rglob("*"):
            if path.is_file():
                path.chmod(0o600)
    except OSError as why:
        raise UsageError(f"{folder}: cannot make the keys: {why.strerror or why}") from None
    where = folder.absolute()
    print(f"made CURVE keys in {where}")
    print("in the daemon's configuration ([events]):")
    print(f'  curve_server_secret = "{where / f"{SERVER}.key_secret"}"')
    print(f'  curve_allowed_clients = "{where / CLIENTS_FOLDER}"')
    print("give the client (over a private channel; client.key_secret is its secret):")
    print(f"  {where / f'{CLIENT}.key_secret'}  (--key)")
    print(f"  {where / f'{SERVER}.key'}  (--server-key)")
    key, server_key = where / f"{CLIENT}.key_secret", where / f"{SERVER}.key"
    example = f"control status --key {key} --server-key {server_key}"
    print(f"  e.g. {typed(example)}")
    print(f"more clients: put each one's public .key file into {where / CLIENTS_FOLDER}")
    return EXIT_OK
