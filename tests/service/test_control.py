"""The control socket on its own, over real ZeroMQ on loopback: each request in its own
task, never more than MAX_ANSWERING at once, every reply on its own peer's envelope, one
reply however bad the request or the handler's answer (a hostile one refused unread, one
past the size cap dropped), and idle connections that never hold it. The paces of marks,
starts and stops: test_control_pacing.py."""

from __future__ import annotations

import asyncio
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import msgpack
import pytest
import zmq
import zmq.asyncio

from gazed.errors import ConfigError
from gazed.service.bus.control import (
    HANDSHAKE_S,
    MAX_ANSWERING,
    MAX_CONNECTIONS,
    MAX_REQUEST_BYTES,
    ControlServer,
    request,
)
from gazed.service.bus.requests import Calibrate, Request, Status
from gazed.service.descriptors import CONTROL_HELD
from tests.support.control_server import RecordingHandler, serving
from tests.support.scripts import IDLE_CONNECTIONS
from tests.support.streams import until

FLOOD = 3 * MAX_ANSWERING
"""Requests each of two clients sends at once."""


class Held:
    """A handler that holds every check asked for until released, counting how many it
    holds; a check's participant names its client and number (``a/3``)."""

    def __init__(self) -> None:
        self.inside = 0
        self.most = 0
        self.release = asyncio.Event()

    async def __call__(self, request: Request) -> dict[str, Any]:
        if isinstance(request, Status):
            return {"ok": True}
        assert isinstance(request, Calibrate), request  # the only command not paced
        if request.participant == "odd":
            return {"ok": True, "value": object()}  # nothing msgpack can carry
        self.inside += 1
        self.most = max(self.most, self.inside)
        try:
            await self.release.wait()
        finally:
            self.inside -= 1
        client, n = request.participant.split("/")
        return {"ok": True, "client": client, "n": int(n)}


def _dealer(endpoint: str) -> zmq.asyncio.Socket:
    socket = zmq.asyncio.Context.instance().socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(endpoint)
    return socket


async def test_a_flood_is_held_to_max_answering_and_each_reply_goes_to_its_sender() -> None:
    handler = Held()
    async with serving(handler) as endpoint:
        clients = {name: _dealer(endpoint) for name in ("a", "b")}
        try:
            for name, socket in clients.items():
                for n in range(FLOOD):
                    body = msgpack.packb({"cmd": "calibrate", "participant": f"{name}/{n}"})
                    await socket.send(body)
            await until(lambda: handler.inside == MAX_ANSWERING, 20)
            # The rest wait unread in ZeroMQ's queues, not as tasks of the daemon.
            await asyncio.sleep(0.2)
            assert handler.most == MAX_ANSWERING
            handler.release.set()
            for name, socket in clients.items():
                got = []
                for _ in range(FLOOD):
                    assert await socket.poll(20_000)
                    reply = msgpack.unpackb(await socket.recv(), raw=False)
                    got.append((reply["client"], reply["n"]))
                assert sorted(got) == [(name, n) for n in range(FLOOD)]
            assert handler.most == MAX_ANSWERING
            # A REQ client (its envelope has the empty delimiter) is answered too.
            assert await request(endpoint, {"cmd": "status"}) == {"ok": True}
        finally:
            for socket in clients.values():
                socket.close()


async def test_a_reply_msgpack_cannot_carry_is_one_error_and_the_server_goes_on() -> None:
    async with serving(Held()) as endpoint:
        reply = await request(endpoint, {"cmd": "calibrate", "participant": "odd"})
        assert reply["ok"] is False
        assert "internal error" in reply["error"]
        assert await request(endpoint, {"cmd": "status"}) == {"ok": True}


@pytest.mark.parametrize(
    "message", [{"cmd": "start", "participant": "\ud800"}, {"cmd": "status", "\udcff": 1}]
)
async def test_msgpack_whose_text_is_not_utf8_is_refused_as_such(message: dict[str, Any]) -> None:
    # A client that packs a lone surrogate (msgpack's unicode_errors="surrogatepass") sends
    # well-formed msgpack whose str is not UTF-8: it was refused as "not msgpack".
    async with serving(Held()) as endpoint:
        socket = _dealer(endpoint)
        try:
            await socket.send(msgpack.packb(message, unicode_errors="surrogatepass"))
            assert await socket.poll(5000)
            reply = msgpack.unpackb(await socket.recv(), raw=False)
        finally:
            socket.close()
        assert await request(endpoint, {"cmd": "status"}) == {"ok": True}
    assert reply == {
        "ok": False,
        "error": "a string in the request: not UTF-8 text (a lone surrogate such as \\ud800, "
        "or bytes that are not UTF-8); every string must be valid UTF-8",
    }


async def test_a_hostile_request_within_the_size_cap_is_refused_unread() -> None:
    handler = RecordingHandler()
    hostile = {"cmd": "status", "junk": [{}] * 20_000}  # 20,000 maps in 20 KB
    assert len(msgpack.packb(hostile)) < MAX_REQUEST_BYTES
    async with serving(handler) as endpoint:
        for message in (hostile, {"cmd": "status", **{f"k{i}": i for i in range(1000)}}):
            reply = await request(endpoint, message)
            assert reply["ok"] is False
            assert "a request is a small msgpack map" in reply["error"]
        assert handler.seen == []
        assert (await request(endpoint, {"cmd": "status"}))["ok"]


async def test_an_oversized_request_is_dropped_and_the_server_goes_on() -> None:
    handler = RecordingHandler()
    async with serving(handler) as endpoint:
        socket = _dealer(endpoint)
        try:
            await socket.send(msgpack.packb({"cmd": "status", "pad": "x" * MAX_REQUEST_BYTES}))
            # ZeroMQ drops the peer: no reply, and the server answers the next client.
            assert (await request(endpoint, {"cmd": "status"}))["ok"]
            assert not await socket.poll(200)
        finally:
            socket.close()
        assert handler.seen == [Status()]


async def _busy_loop() -> None:
    """The loop kept busy, as the pages' and the console's floods and the pipeline keep it:
    blocking steps of 100 ms, back to back."""
    while True:
        time.sleep(0.1)
        await asyncio.sleep(0)


@pytest.mark.parametrize(
    ("count", "loaded"), [(MAX_CONNECTIONS // 2, False), (1100, False), (1100, True)]
)
async def test_idle_connections_never_hold_the_control_socket(count: int, loaded: bool) -> None:
    # libzmq accepts every connection and, by default, waits 30 s for its greeting: 1100 of
    # them took the daemon's descriptors; and the cap it was given, counted on the loop,
    # held about 400 with the loop busy. gazed's own listener accepts them now: at most the
    # cap piped, each gone within HANDSHAKE_S, one more aborted at once, loaded or not, and
    # requests are answered meanwhile.
    server = ControlServer(zmq.asyncio.Context.instance(), "tcp://127.0.0.1:0", Held())
    serving = asyncio.create_task(server.serve())
    busy = asyncio.create_task(_busy_loop()) if loaded else None
    before = most = len(os.listdir("/proc/self/fd"))

    async def descriptors() -> None:
        nonlocal most
        while True:
            most = max(most, len(os.listdir("/proc/self/fd")))
            await asyncio.sleep(0.002)

    watching = asyncio.create_task(descriptors())
    tasks = [watching, serving] if busy is None else [watching, serving, busy]
    try:
        port = server.endpoint.rsplit(":", 1)[1]
        flood = await asyncio.create_subprocess_exec(
            sys.executable, "-c", IDLE_CONNECTIONS, port, str(count), stdout=asyncio.subprocess.PIPE
        )
        assert flood.stdout is not None
        opened = json.loads(await flood.stdout.readline())["opened"]
        status = await request(server.endpoint, {"cmd": "status"}, 10.0)
        done = json.loads(await flood.stdout.readline())
        await flood.wait()
        await until(lambda: server.gate.open_connections == 0, 5)  # every slot given back
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        server.close()
    assert status == {"ok": True}
    # Three a connection piped, none for one refused: CONTROL_HELD (192). Measured here
    # with 1100: 193-195 quiet and loaded alike (the status client's own on top); libzmq's
    # listener, reset at the cap the monitor counted, held 64-134 quiet and 367 loaded.
    assert most - before <= CONTROL_HELD + 8
    assert done["closed"] == opened  # every idle one closed by the server...
    assert done["s"] < HANDSHAKE_S + 5  # ...within its handshake's time
    assert (server.gate.refused_connections > 0) == (count > MAX_CONNECTIONS)


async def test_a_client_is_answered_once_idle_connections_at_the_cap_are_dropped() -> None:
    # At the cap a new connection is refused, the client's too; ZeroMQ connects again by
    # itself, and once libzmq drops the idle ones (HANDSHAKE_S) it is served.
    async with serving(Held()) as endpoint:
        port = int(endpoint.rsplit(":", 1)[1])
        idle = [await asyncio.open_connection("127.0.0.1", port) for _ in range(MAX_CONNECTIONS)]
        try:
            started = time.monotonic()
            reply = await request(endpoint, {"cmd": "status"}, HANDSHAKE_S + 3)
            waited = time.monotonic() - started
        finally:
            for _, writer in idle:
                writer.close()
    assert reply == {"ok": True}
    assert waited > HANDSHAKE_S / 2  # it waited for the idle ones to go


async def test_ipc_and_inproc_endpoints_are_bound_as_they_are(tmp_path: Path) -> None:
    for endpoint in (f"ipc://{tmp_path}/control", "inproc://gazed-control-test"):
        async with serving(Held(), endpoint) as bound:
            assert bound == endpoint
            assert await request(endpoint, {"cmd": "status"}) == {"ok": True}


def test_a_control_port_in_use_is_one_line_naming_events_control() -> None:
    context = zmq.asyncio.Context.instance()
    server = ControlServer(context, "tcp://127.0.0.1:0", Held())
    try:
        with pytest.raises(ConfigError) as raised:
            ControlServer(context, server.endpoint, Held())
    finally:
        server.close()
    assert str(raised.value) == (
        f"events.control = {server.endpoint!r}: cannot bind (Address already in use); "
        "another program holds the port (another gazed run or demo? ss -ltnp names it): "
        "stop it, or give events.control another port (--set or the configuration file)"
    )
    assert "\n" not in str(raised.value)
