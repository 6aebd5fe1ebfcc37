"""How much the page server (gazed/service/web/tablet.py) takes from a hostile lab network,
over real sockets on loopback: its connections capped and idle ones closed, a slow body cut,
and a flood of connections that never takes the descriptors the rest of the service needs
nor, when it takes them all, ends the server."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

from gazed.service.web.tablet import TabletState
from tests.support.live import write_scenario
from tests.support.page_server import Tablet, fetch, keyed_url, serve_pages
from tests.support.paths import REPO
from tests.support.streams import closed_by_the_server, until


async def _open(port: int, count: int) -> list[socket.socket]:
    opened = []
    for _ in range(count):
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        opened.append(sock)
    return opened


async def test_connections_are_capped_and_idle_ones_closed(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet, max_connections=4, idle_timeout_s=0.5)
    port = int(server.base_url.rsplit(":", 1)[1])
    try:
        idle = await asyncio.to_thread(asyncio.run, _open(port, 4))
        await until(lambda: server.open_connections == 4)
        # Beyond the cap: answered 503 at once and closed, holding no slot.
        status, _ = await asyncio.to_thread(fetch, f"{keyed_url(server)}/state")
        assert status == 503
        assert server.refused_connections == 1
        # Idle connections, and one still sending its request's headers, are closed.
        idle[0].sendall(b"GET /x/state HTTP/1.1\r\nHost: a\r\n")

        for sock in idle:
            assert await asyncio.to_thread(closed_by_the_server, sock)
        await until(lambda: server.open_connections == 0)
        status, _ = await asyncio.to_thread(fetch, f"{keyed_url(server)}/state")
        assert status == 200
    finally:
        await server.close()


async def test_a_slow_body_is_cut(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet, idle_timeout_s=0.5)
    port = int(server.base_url.rsplit(":", 1)[1])
    key = keyed_url(server).rsplit("/", 1)[1]
    try:

        def trickle() -> bytes:
            with socket.create_connection(("127.0.0.1", port), timeout=30) as sock:
                sock.sendall(
                    f"POST /{key}/button HTTP/1.1\r\nHost: a\r\n"
                    "Content-Type: application/x-www-form-urlencoded\r\n"
                    "Content-Length: 6\r\n\r\npa".encode()
                )
                return sock.recv(1024)

        reply = await asyncio.to_thread(trickle)
        assert reply.startswith(b"HTTP/1.1 408")
        # A body larger than any press is refused unread.
        status, _ = await asyncio.to_thread(
            fetch, f"{keyed_url(server)}/button", b"page=1&x=" + b"a" * 4096
        )
        assert status == 413
        assert tablet.pressed == []
    finally:
        await server.close()


# The page server in a process whose descriptor table is small: the parent floods it with
# connections, then asks (on stdin) whether it can still open a file, and serves.
_SERVER = textwrap.dedent(
    """
    import asyncio, json, os, resource, sys
    from gazed.service.web.tablet import PageServer, TabletState
    from gazed.service.scenario_folder import load_scenario

    async def main() -> None:
        cap, folder = int(sys.argv[1]), sys.argv[2]
        server = PageServer(
            load_scenario(folder),
            state=lambda: TabletState("s", 1, button=True),
            press=lambda page: True,
            max_connections=cap,
        )
        await server.start("127.0.0.1:0")
        used = len(os.listdir("/proc/self/fd"))
        resource.setrlimit(resource.RLIMIT_NOFILE, (used + 40, used + 40))
        print(json.dumps({"url": server.target_url()}), flush=True)
        loop = asyncio.get_running_loop()
        reader = asyncio.StreamReader()
        await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)
        while await reader.readline():
            try:
                os.close(os.open("/dev/null", os.O_RDONLY))
                opens = True
            except OSError:
                opens = False
            report = {
                "opens": opens,
                "open": server.open_connections,
                "refused": server.refused_connections,
            }
            print(json.dumps(report), flush=True)
        await server.close()

    asyncio.run(main())
    """
)


class _Flooded:
    """The page server's process (see :data:`_SERVER`)."""

    def __init__(self, tmp_path: Path, cap: int) -> None:
        folder = write_scenario(tmp_path / "scenario", 1)
        self.process = subprocess.Popen(
            [sys.executable, "-c", _SERVER, str(cap), str(folder)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        assert self.process.stdout is not None
        self.url = self._line()["url"]
        self.port = int(self.url.split("/")[2].rsplit(":", 1)[1])

    def report(self) -> dict[str, Any]:
        assert self.process.stdin is not None
        assert self.process.stdout is not None
        self.process.stdin.write("report\n")
        self.process.stdin.flush()
        return self._line()

    def _line(self) -> dict[str, Any]:
        """The process's next JSON line (its log lines go to stdout too)."""
        assert self.process.stdout is not None
        while True:
            line = self.process.stdout.readline()
            assert line, "the page server's process died"
            if line.startswith("{"):
                found: dict[str, Any] = json.loads(line)
                return found

    def close(self) -> int:
        assert self.process.stdin is not None
        assert self.process.stdout is not None
        self.process.stdin.close()
        code = self.process.wait(timeout=30)
        self.process.stdout.close()
        return code


async def test_the_cap_keeps_descriptors_for_the_rest_of_the_service(tmp_path: Path) -> None:
    flooded = _Flooded(tmp_path, cap=16)
    try:
        flood = await asyncio.to_thread(asyncio.run, _open(flooded.port, 80))
        # Every connection seen (held or refused at once), and a file still opens.
        await until(lambda: flooded.report()["refused"] >= 80 - 16, 30)
        report = flooded.report()
        assert report["opens"], report
        assert report["open"] <= 16
        for sock in flood:
            sock.close()
        await until(lambda: flooded.report()["open"] == 0, 30)
        assert (await asyncio.to_thread(fetch, flooded.url))[0] == 200
    finally:
        assert flooded.close() == 0


async def test_an_exhausted_descriptor_table_never_ends_the_page_server(tmp_path: Path) -> None:
    # No cap to speak of: the flood takes every descriptor; asyncio's accept backs off.
    flooded = _Flooded(tmp_path, cap=10_000)
    try:
        # More than its 40 free descriptors, within what they and the backlog (32) take in:
        # beyond, a connection waits in the kernel's queue and times out.
        flood = await asyncio.to_thread(asyncio.run, _open(flooded.port, 60))
        await until(lambda: not flooded.report()["opens"], 30)
        for sock in flood:
            sock.close()
        await until(lambda: flooded.report()["opens"], 30)

        def served() -> bool:
            try:
                return fetch(flooded.url)[0] == 200
            except OSError:  # a connection accepted late, reset
                return False

        await until(served, 30)
    finally:
        assert flooded.close() == 0
