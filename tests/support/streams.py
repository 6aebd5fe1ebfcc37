"""Helpers for the adapter tests: bounded waits on streams and conditions, a free port."""

from __future__ import annotations

import asyncio
import socket
import time
from collections.abc import AsyncIterator, Callable

from robot_adapters.base import Frame


async def take(stream: AsyncIterator[Frame], count: int, timeout: float = 20.0) -> list[Frame]:
    """Up to ``count`` frames (fewer if the stream ends); a stream that hangs fails the test."""
    frames: list[Frame] = []

    async def collect() -> None:
        async for frame in stream:
            frames.append(frame)
            if len(frames) >= count:
                return

    await asyncio.wait_for(collect(), timeout)
    return frames


async def until(condition: Callable[[], bool], timeout: float = 10.0) -> None:
    """Wait until ``condition`` holds (polling), failing after ``timeout``."""
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "the condition never held"
        await asyncio.sleep(0.05)


def free_port() -> int:
    """A loopback port nobody listens on (at the time of asking)."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


def closed_by_the_server(sock: socket.socket) -> bool:
    """Whether the server closed ``sock`` (read in a thread: it blocks up to 30 s, and a
    server that never closes it fails the test with a timeout)."""
    sock.settimeout(30)
    with sock:
        return sock.recv(1024) == b""
