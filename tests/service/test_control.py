"""The control socket on its own, over real ZeroMQ on loopback: each request in its own
task, never more than MAX_ANSWERING at once, every reply on its own peer's envelope, and
one reply however bad the request or the handler's answer."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import Any

import msgpack
import zmq
import zmq.asyncio

from gazed.service.control import MAX_ANSWERING, ControlServer, request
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
