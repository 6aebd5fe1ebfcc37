"""A subscription flood, over real ZeroMQ on loopback: a subscriber that sends
hundreds of thousands of subscriptions, from its own process, must neither grow the
daemon's memory nor keep real subscribers from their events for long."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Iterator
from typing import Any

import msgpack
import pytest
import zmq

from gazed.errors import ConfigError
from gazed.service.bus import payloads
from gazed.service.bus.events import Topic
from gazed.service.bus.publisher import EventPublisher
from gazed.service.bus.relay import (
    FLOOD_PER_S,
    SUBSCRIPTION_MAX_BYTES,
    GuardedPublisher,
    admitted,
)
from gazed.service.bus.relay import MAX_CONNECTIONS as RELAY_CONNECTIONS
from tests.support.hand_clock import HandClock
from tests.support.scripts import IDLE_CONNECTIONS

FLOOD = 300_000
"""Distinct subscriptions the flooder sends: 50 MB taken in by a plain PUB, for good."""


def rss_mb(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS in /proc/.../status")


@contextlib.asynccontextmanager
async def flooding(endpoint: str, count: int, *, goes_on: bool = False) -> AsyncIterator[None]:
    """A subscriber in its own process (its queue is not in this one's memory) that has
    sent ``count`` distinct subscriptions without a send limit, from an address of its own
    (127.0.0.2), as from another machine: the flood's sender is refused for a while, and
    the real subscribers here must not be. It then stays connected, idle, or with
    ``goes_on`` keeps its socket in use, so that it sends all its subscriptions again at
    every reconnect. Killed on the way out."""
    source = endpoint.replace("tcp://", "tcp://127.0.0.2:0;")
    stay = "while True:\n    s.poll(20)\n" if goes_on else "time.sleep(60)\n"
    code = (
        "import time, zmq\n"
        "s = zmq.Context().socket(zmq.SUB)\n"
        "s.setsockopt(zmq.SNDHWM, 0)\n"
        f"s.connect({source!r})\n"
        f"for i in range({count}):\n"
        "    s.setsockopt(zmq.SUBSCRIBE, b'x%08d' % i)\n"
        "print('sent', flush=True)\n"
    ) + stay
    flood = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
    assert flood.stdout is not None
    try:
        assert await asyncio.to_thread(flood.stdout.readline) == b"sent\n"
        yield
    finally:
        flood.kill()
        flood.wait()
        flood.stdout.close()


@contextlib.contextmanager
def relay_and_reader(*prefixes: bytes) -> Iterator[tuple[EventPublisher, zmq.Socket[Any]]]:
    """An events relay on a free port and a real subscriber of ``prefixes``; both closed
    on the way out."""
    publisher = EventPublisher("tcp://127.0.0.1:0")
    context: zmq.Context[Any] = zmq.Context()
    reader = context.socket(zmq.SUB)
    for prefix in prefixes:
        reader.setsockopt(zmq.SUBSCRIBE, prefix)
    reader.connect(publisher.endpoint)
    try:
        yield publisher, reader
    finally:
        reader.close()
        publisher.close()
        context.term()


def received(socket: zmq.Socket[Any]) -> list[str]:
    topics: list[str] = []
    while True:
        try:
            topic, payload = socket.recv_multipart(zmq.NOBLOCK)
        except zmq.Again:
            return topics
        msgpack.unpackb(payload)
        topics.append(topic.decode())


async def publish_for(publisher: EventPublisher, seconds: float) -> None:
    """Events at 20 Hz, as a session's gaze stream, with the daemon's guard task running."""
    guard = asyncio.create_task(publisher.guard())
    try:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            publisher.publish(payloads.page_shown(1, None), 0.0)
            await asyncio.sleep(0.05)
    finally:
        guard.cancel()
        await asyncio.gather(guard, return_exceptions=True)


async def reaches(publisher: EventPublisher, reader: zmq.Socket[Any], within_s: float) -> bool:
    """Whether events published now reach ``reader`` within ``within_s`` (it may have to
    reconnect and subscribe again first)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        await publish_for(publisher, 0.25)
        if "page" in received(reader):
            return True
    return False


def test_only_prefixes_of_a_topic_are_admitted() -> None:
    assert all(admitted(s) for s in (b"", b"g", b"page", b"health"))
    assert not any(admitted(s) for s in (b"pages", b"x", b"gaze\x00"))


async def test_a_subscription_flood_grows_neither_the_daemon_nor_the_relay() -> None:
    with relay_and_reader(b"page", b"pages-that-match-nothing") as (publisher, reader):
        await publish_for(publisher, 0.5)
        assert "page" in received(reader)
        daemon_before = rss_mb()
        async with flooding(publisher.endpoint, FLOOD):
            await publish_for(publisher, 3.0)
            daemon_grown = rss_mb() - daemon_before
        assert publisher.floods >= 1
        assert daemon_grown < 5, f"the daemon grew {daemon_grown:.1f} MB under the flood"
        received(reader)
        # The real subscriber reconnected by itself and gets its events again.
        assert await reaches(publisher, reader, 10.0)


async def test_a_flooder_that_goes_on_is_refused_and_the_others_are_served() -> None:
    with relay_and_reader(b"page") as (publisher, reader):
        assert await reaches(publisher, reader, 10.0)
        async with flooding(publisher.endpoint, 20_000, goes_on=True):
            await publish_for(publisher, 2.0)
            assert publisher.floods >= 1
            after_ban = publisher.floods
            # Refused at the handshake from now on: no more resets, and the real
            # subscriber (another address) gets its events.
            assert await reaches(publisher, reader, 10.0)
            await publish_for(publisher, 2.0)
            assert publisher.floods == after_ban
            assert "page" in received(reader)


async def test_a_relay_that_dies_is_started_again_at_the_same_address() -> None:
    with relay_and_reader(b"") as (publisher, reader):
        await publish_for(publisher, 0.5)
        assert "page" in received(reader)
        relay = publisher.relay_pid
        assert relay is not None
        os.kill(relay, signal.SIGKILL)  # as the kernel does at RLIMIT_DATA
        assert await reaches(publisher, reader, 10.0)
        assert publisher.relay_pid not in (None, relay)
        assert publisher.floods == 1
    assert publisher.relay_pid is None


def test_subscriptions_within_the_pace_are_all_applied() -> None:
    """Many real subscribers connecting at once stay under the flood limit: none is reset."""
    context: zmq.Context[Any] = zmq.Context()
    floods: list[tuple[int, str | None]] = []
    publisher = GuardedPublisher(
        context,
        "tcp://127.0.0.1:0",
        1000,
        None,
        on_flood=lambda n, who: floods.append((n, who)),
        clock=HandClock(),
    )
    readers = []
    try:
        for _ in range(FLOOD_PER_S // len(Topic) // 2):
            reader = context.socket(zmq.SUB)
            for topic in Topic:
                reader.setsockopt(zmq.SUBSCRIBE, topic.encode())
            reader.connect(publisher.endpoint)
            readers.append(reader)
        for _ in range(40):
            publisher.admit()
            time.sleep(0.05)
        publisher.send(b"health", msgpack.packb({}))
        time.sleep(0.2)
        assert floods == []
        assert all(received(reader) == ["health"] for reader in readers)
    finally:
        for reader in readers:
            reader.close()
        publisher.close()
        context.term()


@pytest.mark.parametrize("size", [1000, 1100])
def test_a_subscription_longer_than_the_cap_disconnects_its_sender(size: int) -> None:
    context: zmq.Context[Any] = zmq.Context()
    publisher = GuardedPublisher(
        context, "tcp://127.0.0.1:0", 1000, None, on_flood=lambda n, who: None
    )
    reader = context.socket(zmq.SUB)
    reader.setsockopt(zmq.SUBSCRIBE, b"p" * size)
    reader.setsockopt(zmq.SUBSCRIBE, b"page")
    reader.connect(publisher.endpoint)
    try:
        for _ in range(20):
            publisher.admit()
            time.sleep(0.02)
        publisher.send(b"page", msgpack.packb({}))
        time.sleep(0.2)
        # Within the cap the long subscription is dropped and "page" applies.
        assert received(reader) == (["page"] if size < SUBSCRIPTION_MAX_BYTES else [])
    finally:
        reader.close()
        publisher.close()
        context.term()


def test_an_address_the_relay_cannot_bind_is_one_config_error() -> None:
    with pytest.raises(ConfigError, match=r"events\.pub = 'tcp://10\.255\.255\.1:5570'"):
        EventPublisher("tcp://10.255.255.1:5570")


def _descriptors(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


async def test_idle_connections_never_hold_the_events_relay() -> None:
    # libzmq accepts every connection and waited 30 s for its greeting: 1100 idle ones
    # took the relay's descriptors. Capped and timed out, they are dropped, and a real
    # subscriber gets its events again.
    with relay_and_reader(b"page") as (publisher, reader):
        assert await reaches(publisher, reader, 10.0)
        relay = publisher.relay_pid
        assert relay is not None
        before = _descriptors(relay)
        port = publisher.endpoint.rsplit(":", 1)[1]
        idle = subprocess.Popen(
            [sys.executable, "-c", IDLE_CONNECTIONS, port, "1100"],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert idle.stdout is not None
            opened = json.loads(await asyncio.to_thread(idle.stdout.readline))["opened"]
            await publish_for(publisher, 1.0)  # the relay reads its monitor meanwhile
            held = _descriptors(relay) - before
            assert await reaches(publisher, reader, 10.0)
        finally:
            idle.kill()
            idle.communicate()
        assert publisher.relay_pid == relay  # reset, not ended
    assert opened > 0
    assert held < RELAY_CONNECTIONS  # far from one descriptor per idle connection
    assert publisher.floods >= 1


def test_a_ban_that_runs_out_lets_the_address_in_again() -> None:
    # pyzmq's authenticator has no `denylist`: the relay ended each time a ban ran out.
    import zmq

    from gazed.service.bus.curve import start_authenticator
    from gazed.service.bus.relay import BAN_S, Bans

    context: zmq.Context[Any] = zmq.Context()
    authenticator = start_authenticator(context, None)
    now = [0.0]
    bans = Bans(authenticator, clock=lambda: now[0])
    try:
        bans.ban("127.0.0.7")
        assert "127.0.0.7" in authenticator._denied
        now[0] = BAN_S
        bans.lift_expired()
        assert "127.0.0.7" not in authenticator._denied
    finally:
        authenticator.stop()
        context.term()
