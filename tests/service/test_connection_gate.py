"""The control socket's gated listener on its own (gazed/service/connection_gate.py):
what it pipes to a unix socket that does not read stays bounded, and its cap is exact."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

from gazed.service.connection_gate import ConnectionCap, listening, pipe
from tests.support.streams import until

ATTEMPT = 64 * 1024 * 1024
"""What the flooding client tries to send: far more than every buffer on the way."""


async def test_a_client_that_floods_bytes_is_held_back_not_buffered(tmp_path: Path) -> None:
    # The unix socket's server never reads: without flow control the pipe would read all
    # the client sends into its own memory.
    path = str(tmp_path / "unread")
    held: list[asyncio.StreamWriter] = []

    async def never_read(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        held.append(writer)

    server = await asyncio.start_unix_server(never_read, path)
    listener = listening("127.0.0.1", 0, "test.listen", "127.0.0.1:0")
    port = listener.getsockname()[1]
    cap = ConnectionCap("test", max_connections=1)
    piping = asyncio.create_task(pipe(cap, listener, path))
    client = socket.create_connection(("127.0.0.1", port))
    client.setblocking(False)
    sent, chunk = 0, b"x" * 65_536
    try:
        await until(lambda: bool(held), 5)
        stalled = 0
        while sent < ATTEMPT and stalled < 20:  # 1 s without progress: held back
            try:
                sent += client.send(chunk)
                stalled = 0
            except BlockingIOError:
                stalled += 1
                await asyncio.sleep(0.05)
        # A second client is past the cap: closed as it is accepted.
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        assert await asyncio.wait_for(reader.read(1), 5) == b""
        writer.close()
        assert cap.refused_connections == 1
    finally:
        client.close()
        piping.cancel()
        await asyncio.gather(piping, return_exceptions=True)
        for writer in held:
            writer.close()
        server.close()
    # What the kernel's socket buffers take (a few MB on loopback), the pipe's 64 KiB and
    # one read: the rest waits in the client (5.0 MB of the 64 MB got through here).
    assert sent < ATTEMPT // 4
    await until(lambda: cap.open_connections == 0, 5)
