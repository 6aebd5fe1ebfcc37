"""Issue 13's findings on the control and events sockets, each reproduced over real ZeroMQ
on loopback: hostile requests within the size cap, flooded marks and starts, and socket
options ZeroMQ cannot take."""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import AsyncIterator
from typing import Any

import msgpack
import pytest
import zmq
import zmq.asyncio

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.service.bus import payloads
from gazed.service.bus.control import MAX_REQUEST_BYTES, PACES, ControlServer, request
from gazed.service.bus.events import Event
from gazed.service.bus.publisher import EventPublisher
from gazed.service.bus.requests import Command, Mark, Request, Status
from gazed.service.bus.sockets import set_option
from tests.support import events


class Clock:
    """A monotonic clock the test moves by hand, so no assert depends on timing."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Recorder:
    """A handler that records what reaches it; ``refuse`` makes it answer ok = false."""

    def __init__(self) -> None:
        self.seen: list[Request] = []
        self.refuse = False

    async def __call__(self, request: Request) -> dict[str, Any]:
        self.seen.append(request)
        return {"ok": not self.refuse}


@contextlib.asynccontextmanager
async def serving(handler: Recorder, clock: Clock) -> AsyncIterator[str]:
    server = ControlServer(
        zmq.asyncio.Context.instance(), "tcp://127.0.0.1:0", handler, clock=clock
    )
    task = asyncio.create_task(server.serve())
    try:
        yield server.endpoint
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
        server.close()


async def test_a_hostile_request_within_the_size_cap_is_refused_unread() -> None:
    handler = Recorder()
    hostile = {"cmd": "status", "junk": [{}] * 20_000}  # 20,000 maps in 20 KB
    assert len(msgpack.packb(hostile)) < MAX_REQUEST_BYTES
    async with serving(handler, Clock()) as endpoint:
        for message in (hostile, {"cmd": "status", **{f"k{i}": i for i in range(1000)}}):
            reply = await request(endpoint, message)
            assert reply["ok"] is False
            assert "a request is a small msgpack map" in reply["error"]
        assert handler.seen == []
        assert (await request(endpoint, {"cmd": "status"}))["ok"]


async def test_an_oversized_request_is_dropped_and_the_server_goes_on() -> None:
    handler = Recorder()
    async with serving(handler, Clock()) as endpoint:
        socket = zmq.asyncio.Context.instance().socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(endpoint)
        try:
            await socket.send(msgpack.packb({"cmd": "status", "pad": "x" * MAX_REQUEST_BYTES}))
            # ZeroMQ drops the peer: no reply, and the server answers the next client.
            assert (await request(endpoint, {"cmd": "status"}))["ok"]
            assert not await socket.poll(200)
        finally:
            socket.close()
        assert handler.seen == [Status()]


async def test_a_mark_within_half_a_second_of_the_previous_one_is_refused() -> None:
    handler, clock = Recorder(), Clock()
    async with serving(handler, clock) as endpoint:
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]
        clock.now += 0.4
        refused = await request(endpoint, {"cmd": "mark"})
        assert refused["ok"] is False
        assert "too soon" in refused["error"]
        clock.now += 0.1  # 0.5 s after the mark that counted
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]
        # Flooding from several clients at once: only the paced ones reach the handler.
        replies = await asyncio.gather(*(request(endpoint, {"cmd": "mark"}) for _ in range(40)))
        assert not any(r["ok"] for r in replies)
        assert handler.seen == [Mark(), Mark()]


async def test_a_mark_the_handler_refuses_does_not_count() -> None:
    handler, clock = Recorder(), Clock()
    async with serving(handler, clock) as endpoint:
        handler.refuse = True  # no page on screen, say
        assert not (await request(endpoint, {"cmd": "mark"}))["ok"]
        handler.refuse = False
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]


async def test_starts_and_stops_past_their_burst_wait_for_their_pace() -> None:
    handler, clock = Recorder(), Clock()
    burst, every_s = PACES["start"]
    async with serving(handler, clock) as endpoint:
        for cmd in ("start", "stop"):
            for _ in range(burst):
                assert (await request(endpoint, {"cmd": cmd}))["ok"]
            assert not (await request(endpoint, {"cmd": cmd}))["ok"]
        clock.now += every_s
        assert (await request(endpoint, {"cmd": "start"}))["ok"]
        assert not (await request(endpoint, {"cmd": "start"}))["ok"]
        # status is never paced.
        for _ in range(10):
            assert (await request(endpoint, {"cmd": "status"}))["ok"]
    assert [m.command for m in handler.seen].count(Command.START) == burst + 1


def test_an_hwm_beyond_int32_is_one_config_error() -> None:
    with pytest.raises(ConfigError, match=r"events\.hwm = 1099511627776: must be an integer"):
        load_config(overrides=["events.hwm=1099511627776"])
    assert load_config(overrides=[f"events.hwm={2**31 - 1}"]).events.hwm == 2**31 - 1


def test_a_socket_whose_option_fails_is_closed_and_the_context_terminates() -> None:
    with pytest.raises(ConfigError, match=r"events\.hwm = 1099511627776"):
        EventPublisher("tcp://127.0.0.1:0", hwm=2**40)
    context: zmq.Context[Any] = zmq.Context()
    socket = context.socket(zmq.PUB)
    with pytest.raises(ConfigError, match=r"events\.hwm = -1"):
        set_option(socket, zmq.SNDHWM, -1, "events.hwm")
    assert socket.closed
    done = threading.Thread(target=context.term, daemon=True)
    done.start()
    done.join(30)
    assert not done.is_alive(), "context.term() hung on a socket left open"


def test_a_non_loopback_bind_warns_of_the_risk(capsys: pytest.CaptureFixture[str]) -> None:
    publisher = EventPublisher("tcp://0.0.0.0:0")
    publisher.close()
    quiet = EventPublisher("tcp://127.0.0.1:0")
    quiet.close()
    err = capsys.readouterr()
    text = err.out + err.err
    assert text.count("without authentication") == 1


def test_a_listener_that_fails_neither_stops_the_event_nor_the_listeners_after_it() -> None:
    # publish() runs per frame inside the pipeline: the console's view or the LSL outlets
    # failing must not end it.
    heard: list[str] = []

    def failing(event: Event[Any]) -> None:
        raise RuntimeError("a listener's bug")

    publisher = EventPublisher("tcp://127.0.0.1:0")
    try:
        publisher.listen(failing)
        publisher.listen(lambda event: heard.append(event.topic.value))
        for _ in range(3):
            assert publisher.publish(events.health(), 1.0).seq >= 0
    finally:
        publisher.close()
    assert heard == ["health"] * 3
    assert publisher.listener_failures == 3


def test_an_event_msgpack_cannot_pack_is_counted_and_the_next_one_is_sent() -> None:
    # A value that got past the checks of what comes in (a lone surrogate, an integer
    # beyond 64 bits) must not end the daemon in publish().
    heard: list[int] = []
    publisher = EventPublisher("tcp://127.0.0.1:0")
    try:
        publisher.listen(lambda event: heard.append(event.seq))
        publisher.publish(payloads.session_ended("\ud800"), 1.0)
        publisher.publish(payloads.mark(2**64, after_advance=False), 1.0)
        publisher.publish(payloads.session_ended("fine"), 1.0)
    finally:
        publisher.close()
    assert publisher.unpublishable == 2
    assert heard == [2]  # the seq of the unpublishable ones stays taken: a visible gap
