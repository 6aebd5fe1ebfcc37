"""``gazed keys new``: private key files, a clients folder of public keys only, and the lines
to put in the configuration."""

from __future__ import annotations

import os
from pathlib import Path

import zmq.auth

from gazed.config import load_config
from tests.support.cli import run_cli
from tests.support.paths import file_mode


def test_keys_new_makes_private_files_and_prints_the_config(tmp_path: Path) -> None:
    folder = tmp_path / "deep" / "keys"
    old = os.umask(0o022)  # a usual umask: the files must be private anyway
    try:
        result = run_cli("keys", "new", folder)
    finally:
        os.umask(old)
    assert result.code == 0, result.err
    files = sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())
    assert files == ["client.key_secret", "clients/client.key", "server.key", "server.key_secret"]
    assert file_mode(folder) == 0o700
    assert file_mode(folder / "clients") == 0o700
    assert {file_mode(folder / f) for f in files} == {0o600}
    # The allowed clients are the client's public key, never the server's.
    allowed = zmq.auth.load_certificates(folder / "clients")
    client_public, client_secret = zmq.auth.load_certificate(folder / "client.key_secret")
    assert set(allowed) == {client_public}
    assert client_secret is not None
    assert zmq.auth.load_certificate(folder / "server.key")[1] is None
    # The printed lines are a configuration that loads.
    lines = [line.strip() for line in result.out.splitlines() if line.strip().startswith("curve_")]
    config_file = tmp_path / "gazed.toml"
    config_file.write_text("[events]\n" + "\n".join(lines) + "\n")
    events = load_config(config_file).events
    assert events.curve_server_secret == str(folder.absolute() / "server.key_secret")
    assert events.curve_allowed_clients == str(folder.absolute() / "clients")
    assert "--key" in result.out
    assert "--server-key" in result.out


def test_keys_new_never_overwrites_keys(tmp_path: Path) -> None:
    assert run_cli("keys", "new", tmp_path / "keys").code == 0
    before = (tmp_path / "keys" / "server.key_secret").read_bytes()
    again = run_cli("keys", "new", tmp_path / "keys")
    assert again.code != 0
    assert "not empty" in again.err
    assert again.err.count("\n") == 1
    assert (tmp_path / "keys" / "server.key_secret").read_bytes() == before


def test_keys_new_into_an_unwritable_place_is_one_line(tmp_path: Path) -> None:
    (tmp_path / "file").write_text("")
    result = run_cli("keys", "new", tmp_path / "file" / "keys")
    assert result.code != 0
    assert "cannot make the keys" in result.err
    assert result.err.count("\n") == 1
