"""CURVE on the events and control sockets over real ZeroMQ on loopback: the right key gets
replies and events; a wrong key, or none, gets nothing, and the right one is still served;
the clients say why in one line; the daemon runs with CURVE from its configuration."""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zmq
import zmq.asyncio
from zmq.utils.monitor import recv_monitor_message

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.service.bus.control import request
from gazed.service.bus.curve import (
    ClientCurve,
    ServerCurve,
    client_curve,
    make_client,
    server_curve,
)
from gazed.service.bus.events import Topic, decode
from gazed.service.bus.publisher import EventPublisher
from gazed.service.bus.requests import Status
from tests.support import events
from tests.support.cli import run_cli
from tests.support.control_server import RecordingHandler, serving
from tests.support.streams import free_port, until

NO_REPLY_S = 1.0
"""How long a refused client waits: a refusal is no reply at all, so any bound will do."""


@pytest.fixture
def keys(tmp_path: Path) -> Path:
    """The daemon's and a client's keys, as ``gazed keys new`` makes them."""
    assert run_cli("keys", "new", tmp_path / "keys").code == 0
    return tmp_path / "keys"


@pytest.fixture
def intruder(tmp_path: Path) -> Path:
    """Keys of another installation: their client is not allowed, their server not ours."""
    assert run_cli("keys", "new", tmp_path / "other").code == 0
    return tmp_path / "other"


def server_of(keys: Path) -> ServerCurve:
    curve = server_curve(str(keys / "server.key_secret"), str(keys / "clients"))
    assert curve is not None
    return curve


def client_of(client: Path, server: Path) -> ClientCurve:
    curve = client_curve(str(client / "client.key_secret"), str(server / "server.key"))
    assert curve is not None
    return curve


async def test_only_an_allowed_client_key_gets_replies(keys: Path, intruder: Path) -> None:
    handler = RecordingHandler()
    async with serving(handler, curve=server_of(keys)) as endpoint:
        right = client_of(keys, keys)
        assert (await request(endpoint, {"cmd": "status"}, curve=right))["ok"]
        refused = {
            "a client key not allowed": client_of(intruder, keys),
            "another server's key": client_of(keys, intruder),
            "no key": None,
        }
        for why, curve in refused.items():
            with pytest.raises(TimeoutError, match="CURVE") as caught:
                await request(endpoint, {"cmd": "mark"}, NO_REPLY_S, curve=curve)
            assert "\n" not in str(caught.value), why
        assert handler.seen == [Status()]  # nothing refused got through
        assert (await request(endpoint, {"cmd": "status"}, curve=right))["ok"]
        assert handler.seen == [Status(), Status()]


def subscriber(
    context: zmq.Context[Any], endpoint: str, curve: ClientCurve | None
) -> tuple[zmq.Socket[Any], zmq.Socket[Any]]:
    """A SUB socket to everything, and the monitor of its handshakes."""
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    socket.setsockopt(zmq.SUBSCRIBE, b"")
    if curve is not None:
        make_client(socket, curve)
    monitor = socket.get_monitor_socket(
        zmq.EVENT_HANDSHAKE_SUCCEEDED
        | zmq.EVENT_HANDSHAKE_FAILED_AUTH
        | zmq.EVENT_HANDSHAKE_FAILED_NO_DETAIL
        | zmq.EVENT_HANDSHAKE_FAILED_PROTOCOL
    )
    socket.connect(endpoint)
    return socket, monitor


def handshake(monitor: zmq.Socket[Any]) -> int:
    assert monitor.poll(10_000), "no handshake at all"
    event: int = recv_monitor_message(monitor)["event"]
    return event


def test_only_an_allowed_subscriber_gets_events(keys: Path, intruder: Path) -> None:
    curve = server_of(keys)
    publisher = EventPublisher("tcp://127.0.0.1:0", curve=curve)
    clients: zmq.Context[Any] = zmq.Context()
    sockets: list[zmq.Socket[Any]] = []
    try:
        cases = {
            "right": client_of(keys, keys),
            "not allowed": client_of(intruder, keys),
            "wrong server": client_of(keys, intruder),
            "no key": None,
        }
        pairs = {name: subscriber(clients, publisher.endpoint, c) for name, c in cases.items()}
        sockets = [s for pair in pairs.values() for s in pair]
        outcomes = {name: handshake(monitor) for name, (_, monitor) in pairs.items()}
        assert outcomes["right"] == zmq.EVENT_HANDSHAKE_SUCCEEDED
        assert outcomes["not allowed"] == zmq.EVENT_HANDSHAKE_FAILED_AUTH
        assert outcomes["wrong server"] != zmq.EVENT_HANDSHAKE_SUCCEEDED
        assert outcomes["no key"] != zmq.EVENT_HANDSHAKE_SUCCEEDED
        right = pairs["right"][0]
        # Past the slow join: publish until the right subscriber has one, then some more.
        while not right.poll(50):
            publisher.publish(events.health(fps_processed=1.0), None)
        for _ in range(10):
            publisher.publish(events.health(fps_processed=1.0), None)
        topic, payload = decode(right.recv_multipart())
        assert topic == "health"
        assert payload["fps_processed"] == 1.0
        for name in ("not allowed", "wrong server", "no key"):
            assert not pairs[name][0].poll(200), f"{name}: got an event"
    finally:
        for socket in sockets:
            socket.close()
        clients.term()
        publisher.close()


@contextlib.contextmanager
def serving_in_a_thread(keys: Path) -> Iterator[tuple[str, str]]:
    """A CURVE control server and publisher on their own loop and thread (the CLI runs its
    own loop); yields their endpoints."""
    curve = server_of(keys)
    ready = threading.Event()
    stop = threading.Event()
    endpoints: list[str] = []

    async def serve() -> None:
        publisher = EventPublisher("tcp://127.0.0.1:0", curve=curve)
        try:
            async with serving(RecordingHandler(), curve=curve) as control:
                endpoints.extend([control, publisher.endpoint])
                ready.set()
                while not stop.is_set():
                    publisher.publish(events.health(fps_processed=2.0), None)
                    await asyncio.sleep(0.05)
        finally:
            publisher.close()

    thread = threading.Thread(target=asyncio.run, args=(serve(),), daemon=True)
    thread.start()
    assert ready.wait(10)
    try:
        yield endpoints[0], endpoints[1]
    finally:
        stop.set()
        thread.join(10)
        assert not thread.is_alive()


def test_the_clients_take_the_keys_and_say_why_when_refused(keys: Path, intruder: Path) -> None:
    right: list[str | Path] = [
        "--key",
        keys / "client.key_secret",
        "--server-key",
        keys / "server.key",
    ]
    wrong: list[str | Path] = [
        "--key",
        intruder / "client.key_secret",
        "--server-key",
        keys / "server.key",
    ]
    with serving_in_a_thread(keys) as (control, pub):
        status = run_cli("control", "status", "--endpoint", control, *right)
        assert status.code == 0
        assert json.loads(status.out)["ok"]
        events = run_cli("events", "--endpoint", pub, "--count", "2", "--json", *right)
        assert events.code == 0
        assert [e["topic"] for e in events.json_lines()] == ["health", "health"]
        for result in (
            run_cli("control", "status", "--endpoint", control, *wrong),
            run_cli("events", "--endpoint", pub, *wrong),
            run_cli("events", "--endpoint", pub),
        ):
            assert result.code != 0
            assert not result.out
            # One line says why (gazed events has said what it listens on before it).
            *before, why = result.err.splitlines()
            assert all(line.startswith("gazed events: listening on ") for line in before)
            assert len(before) <= 1, result.err
            assert "CURVE" in why, result.err
        again = run_cli("control", "status", "--endpoint", control, *right)
        assert again.code == 0
        assert json.loads(again.out)["ok"]
    nobody = run_cli("events", "--endpoint", f"tcp://127.0.0.1:{free_port()}", *right)
    assert nobody.code != 0
    assert "no CURVE handshake within" in nobody.err
    half = run_cli("control", "status", "--key", keys / "client.key_secret")
    assert half.code != 0
    assert "--key and --server-key go together" in half.err
    public_only = run_cli("control", "status", "--key", keys / "server.key", *right[2:])
    assert public_only.code != 0
    assert "holds no secret key" in public_only.err


def curve_config(folder: Path, *lines: str) -> Path:
    path = folder / "gazed.toml"
    path.write_text("[events]\n" + "".join(f"{line}\n" for line in lines))
    return path


def test_the_curve_keys_are_checked_at_load(keys: Path, tmp_path: Path) -> None:
    config = load_config(
        curve_config(
            keys.parent,
            'curve_server_secret = "keys/server.key_secret"',
            'curve_allowed_clients = "keys/clients"',
        )
    )
    # Relative to the configuration file, wherever gazed starts.
    assert config.events.curve_server_secret == str(keys / "server.key_secret")
    assert config.events.curve_allowed_clients == str(keys / "clients")
    assert load_config().events.curve_server_secret == ""  # off by default
    empty = tmp_path / "empty"
    empty.mkdir()
    for lines, error in (
        (['curve_server_secret = "keys/server.key_secret"'], "not its partner"),
        (['curve_allowed_clients = "keys/clients"'], "not its partner"),
        (
            ['curve_server_secret = "keys/nothing"', 'curve_allowed_clients = "keys/clients"'],
            r"curve_server_secret = .*nothing.*: cannot read it \(No such file",
        ),
        (
            ['curve_server_secret = "keys/server.key_secret"', 'curve_allowed_clients = "nope"'],
            r"curve_allowed_clients = .*nope.*: cannot read the folder",
        ),
        (
            ['curve_server_secret = "keys/server.key_secret"', 'curve_allowed_clients = "empty"'],
            "holds no public .key file",
        ),
    ):
        with pytest.raises(ConfigError, match=error) as caught:
            load_config(curve_config(tmp_path, *lines))
        assert str(tmp_path / "gazed.toml") in str(caught.value)


def test_a_secret_key_others_may_read_is_refused_with_its_mode(keys: Path) -> None:
    secret = keys / "server.key_secret"
    secret.chmod(0o640)
    config = curve_config(
        keys.parent,
        'curve_server_secret = "keys/server.key_secret"',
        'curve_allowed_clients = "keys/clients"',
    )
    with pytest.raises(ConfigError) as refused:
        load_config(config)
    assert str(refused.value) == (
        f"{config}: events.curve_server_secret = '{secret}': mode 0640 lets group read it; "
        f"allowed: 0600 or 0400 (chmod 600 {secret})"
    )
    with pytest.raises(ConfigError, match=r"curve_server_secret = .*: mode 0640 lets group"):
        server_of(keys)
    # A client's key too, in one line and exit code 2.
    client = keys / "client.key_secret"
    client.chmod(0o604)
    loose = run_cli("control", "status", "--key", client, "--server-key", keys / "server.key")
    assert loose.code == 2
    assert loose.err == (
        f"gazed control: --key = '{client}': mode 0604 lets others read it; "
        f"allowed: 0600 or 0400 (chmod 600 {client})\n"
    )
    client.chmod(0o400)
    assert client_curve(str(client), str(keys / "server.key")) is not None


def test_a_secret_file_that_is_not_a_key_is_one_config_error(keys: Path) -> None:
    with pytest.raises(ConfigError, match="holds no secret key"):
        server_curve(str(keys / "server.key"), str(keys / "clients"))
    (keys / "junk").write_text("not a certificate\n")
    (keys / "junk").chmod(0o600)
    with pytest.raises(ConfigError, match=r"curve_server_secret = .*junk"):
        server_curve(str(keys / "junk"), str(keys / "clients"))


async def test_the_daemon_serves_only_the_allowed_key(
    tmp_path: Path, robot: Any, keys: Path, intruder: Path
) -> None:
    from gazed.service.daemon import Daemon
    from tests.support.live import live_config

    config = live_config(
        tmp_path,
        robot.url,
        2,
        f"events.curve_server_secret={json.dumps(str(keys / 'server.key_secret'))}",
        f"events.curve_allowed_clients={json.dumps(str(keys / 'clients'))}",
    )
    daemon = Daemon(config)
    task = asyncio.create_task(daemon.run())
    context: zmq.Context[Any] = zmq.Context()
    sockets: list[zmq.Socket[Any]] = []
    try:
        await until(lambda: daemon.ready.is_set() or task.done(), 20)
        if task.done():
            task.result()
        right = client_of(keys, keys)
        endpoint = daemon.control.endpoint
        with pytest.raises(TimeoutError, match="CURVE"):
            await request(endpoint, {"cmd": "status"}, NO_REPLY_S)
        with pytest.raises(TimeoutError, match="CURVE"):
            await request(endpoint, {"cmd": "status"}, NO_REPLY_S, curve=client_of(intruder, keys))
        assert (await request(endpoint, {"cmd": "status"}, curve=right))["ok"]
        pub = daemon.publisher.endpoint
        good, good_monitor = subscriber(context, pub, right)
        bad, bad_monitor = subscriber(context, pub, None)
        sockets = [good, good_monitor, bad, bad_monitor]
        assert handshake(good_monitor) == zmq.EVENT_HANDSHAKE_SUCCEEDED
        assert handshake(bad_monitor) != zmq.EVENT_HANDSHAKE_SUCCEEDED
        await until(lambda: bool(good.poll(0)), 20)  # the live events arrive
        assert decode(good.recv_multipart())[0] in set(Topic)
        assert not bad.poll(0)
    finally:
        for socket in sockets:
            socket.close()
        context.term()
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
