"""The control socket on its own, over real ZeroMQ on loopback: each request in its own
task, never more than MAX_ANSWERING at once, every reply on its own peer's envelope, and
one reply however bad the request or the handler's answer."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import sys
from collections.abc import AsyncIterator
from typing import Any

import msgpack
import pytest
import zmq
import zmq.asyncio

from gazed.service.control import (
    HANDSHAKE_S,
    MAX_ANSWERING,
    MAX_CONNECTIONS,
    ControlServer,
    request,
)
from tests.support.streams import until

FLOOD = 3 * MAX_ANSWERING
"""Requests each of two clients sends at once."""


class Held:
    """A handler that holds every request until released, counting how many it holds."""

    def __init__(self) -> None:
        self.inside = 0
        self.most = 0
        self.release = asyncio.Event()

    async def __call__(self, message: dict[str, Any]) -> dict[str, Any]:
        if message.get("cmd") == "status":
            return {"ok": True}
        if message.get("cmd") == "odd":
            return {"ok": True, "value": object()}  # nothing msgpack can carry
        self.inside += 1
        self.most = max(self.most, self.inside)
        try:
            await self.release.wait()
        finally:
            self.inside -= 1
        return {"ok": True, "client": message["client"], "n": message["n"]}


@contextlib.asynccontextmanager
async def serving(handler: Held) -> AsyncIterator[str]:
    server = ControlServer(zmq.asyncio.Context.instance(), "tcp://127.0.0.1:0", handler)
    task = asyncio.create_task(server.serve())
    try:
        yield server.endpoint
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        server.close()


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
                    body = msgpack.packb({"cmd": "slow", "client": name, "n": n})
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
        reply = await request(endpoint, {"cmd": "odd"})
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


_IDLE_FLOOD = """
import json, socket, sys, time
port, count = int(sys.argv[1]), int(sys.argv[2])
held = []
for _ in range(count):  # connections that never send a greeting
    try:
        held.append(socket.create_connection(("127.0.0.1", port), timeout=0.5))
    except OSError:
        pass
print(json.dumps({"opened": len(held)}), flush=True)
start, closed = time.monotonic(), 0
for sock in held:
    sock.settimeout(max(0.1, 10 - (time.monotonic() - start)))
    try:
        while sock.recv(4096):  # the server's greeting, then its close
            pass
        closed += 1
    except ConnectionResetError:
        closed += 1
    except OSError:
        pass
print(json.dumps({"closed": closed, "s": round(time.monotonic() - start, 2)}), flush=True)
"""


@pytest.mark.parametrize("count", [MAX_CONNECTIONS // 2, 1100])
async def test_idle_connections_never_hold_the_control_socket(count: int) -> None:
    # libzmq accepts every connection and, by default, waits 30 s for its greeting: 1100 of
    # them took the daemon's descriptors. Capped and timed out, they hold at most about the
    # cap, each goes within HANDSHAKE_S, and requests are answered meanwhile.
    server = ControlServer(zmq.asyncio.Context.instance(), "tcp://127.0.0.1:0", Held())
    serving = asyncio.create_task(server.serve())
    before = most = len(os.listdir("/proc/self/fd"))

    async def descriptors() -> None:
        nonlocal most
        while True:
            most = max(most, len(os.listdir("/proc/self/fd")))
            await asyncio.sleep(0.002)

    watching = asyncio.create_task(descriptors())
    try:
        port = server.endpoint.rsplit(":", 1)[1]
        flood = await asyncio.create_subprocess_exec(
            sys.executable, "-c", _IDLE_FLOOD, port, str(count), stdout=asyncio.subprocess.PIPE
        )
        assert flood.stdout is not None
        opened = json.loads(await flood.stdout.readline())["opened"]
        status = await request(server.endpoint, {"cmd": "status"}, 10.0)
        done = json.loads(await flood.stdout.readline())
        await flood.wait()
    finally:
        for task in (watching, serving):
            task.cancel()
        await asyncio.gather(watching, serving, return_exceptions=True)
        server.close()
    assert status == {"ok": True}
    # The cap, and what libzmq accepted before the reset (112-134 descriptors in all here;
    # the loop's latency decides it): far from one per connection.
    assert most - before < max(count // 2, MAX_CONNECTIONS)
    assert done["closed"] == opened  # every idle one closed by the server...
    assert done["s"] < HANDSHAKE_S + 5  # ...within its handshake's time
    assert (server.resets > 0) == (count > MAX_CONNECTIONS)


_RESET_WITHOUT_DESCRIPTORS = """
import asyncio, os, resource, zmq.asyncio
from gazed.service.control import ControlServer, MAX_CONNECTIONS

async def handler(request):
    return {"ok": True}

async def main():
    resource.setrlimit(resource.RLIMIT_NOFILE, (256, 256))
    server = ControlServer(zmq.asyncio.Context(), "tcp://127.0.0.1:0", handler)
    held = []
    try:
        while True:
            held.append(open(os.devnull))
    except OSError:  # EMFILE: what a flood of connections leaves
        pass
    reset = asyncio.create_task(server._reset())
    await asyncio.sleep(0.5)
    print("waiting" if not reset.done() else "bound", flush=True)
    for file in held[:64]:
        file.close()
    await asyncio.wait_for(reset, 5)
    print("bound again", server.resets, flush=True)

asyncio.run(main())
"""


def test_a_reset_with_no_descriptor_free_waits_for_one_rather_than_abort() -> None:
    # libzmq's bind aborted the process (ip_resolver.cpp: getifaddrs found no descriptor)
    # when the idle flood under ulimit -n 1024 had taken them all: the soak's daemon died.
    import subprocess

    done = subprocess.run(
        [sys.executable, "-c", _RESET_WITHOUT_DESCRIPTORS],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.splitlines()[-2:] == ["waiting", "bound again 1"]  # after its log line
