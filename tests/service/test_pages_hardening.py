"""The page server against a hostile lab network (issue 13): keys, presses, origins,
clients, connections and descriptor exhaustion, all over real HTTP and real sockets."""

from __future__ import annotations

import asyncio
import errno
import json
import os
import socket
import subprocess
import sys
import textwrap
import urllib.error
import urllib.request
from collections.abc import AsyncIterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gazed.config import load_config
from gazed.core.clock import FrameClock
from gazed.errors import ConfigError
from gazed.record.writer import Recorder
from gazed.service.host_clock import MONOTONIC
from gazed.service.pipeline import FrameResult, Pipeline
from gazed.service.scenario_folder import load_scenario
from gazed.service.web.tablet import PageServer, TabletState
from gazed.service.web.tablet_clients import LOOPBACK, allowed_clients
from gazed.vision.estimator import GazeEstimate
from robot_adapters.base import Frame, Health, Image
from tests.support.live import write_scenario
from tests.support.streams import closed_by_the_server, until

ROOT = Path(__file__).resolve().parents[2]


def _http(
    url: str, data: bytes | None = None, headers: dict[str, str] | None = None
) -> tuple[int, str]:
    request = urllib.request.Request(url, data=data, headers=headers or {})
    try:
        with urllib.request.urlopen(request, timeout=10) as reply:
            return reply.status, reply.read().decode()
    except urllib.error.HTTPError as error:
        return error.code, error.read().decode()


class _Tablet:
    """What is on screen, changed by the test; the presses handed on."""

    def __init__(self, state: TabletState) -> None:
        self.state = state
        self.pressed: list[int] = []

    def press(self, page: int) -> bool:
        self.pressed.append(page)
        self.state = TabletState(self.state.session, page + 1, self.state.button)
        return True


async def _serve(tmp_path: Path, tablet: _Tablet, **options: Any) -> PageServer:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 3))
    server = PageServer(scenario, state=lambda: tablet.state, press=tablet.press, **options)
    await server.start("127.0.0.1:0")
    return server


def _keyed(server: PageServer) -> str:
    """The base URL with the session's key, as the pages' URLs carry it."""
    return server.target_url().removesuffix("/calibration/target")


async def test_without_the_key_nothing_is_served_and_nothing_pressed(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet)
    try:
        base = server.base_url
        for path, data in [
            ("/state", None),
            ("/button", b"page=1"),
            ("/tablet", None),
            ("/scenario/p1.html?page=1", None),
            ("/scenario/scenario.toml", None),
            ("/calibration/target", None),
            ("/wrongkey/state", None),
            ("/wrongkey/button", b"page=1"),
            ("/wrongkey/scenario/p1.html?page=1", None),
            ("/", None),
        ]:
            status, body = await asyncio.to_thread(_http, base + path, data)
            assert status == 403, path
            assert "page 1" not in body
        assert tablet.pressed == []
        assert server.refused_requests == 10
        # A new session's key: the URLs given before stop working.
        old = _keyed(server)
        assert (await asyncio.to_thread(_http, f"{old}/state"))[0] == 200
        server.new_token()
        assert (await asyncio.to_thread(_http, f"{old}/state"))[0] == 403
        assert (await asyncio.to_thread(_http, f"{old}/button", b"page=1"))[0] == 403
        assert tablet.pressed == []
        assert (await asyncio.to_thread(_http, f"{_keyed(server)}/state"))[0] == 200
    finally:
        await server.close()


@pytest.mark.parametrize("presses", [False, True])
async def test_the_screens_key_never_reveals_the_sessions_key(
    tmp_path: Path, presses: bool
) -> None:
    # The screen's key is in the log; /state gave it the session's key, and with it the
    # button. Now /state answers with paths under the key it was asked with, and the
    # screen presses only where it is the participant's screen (not with Pepper).
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet, screen_presses=presses)
    try:
        base = server.base_url
        screen = server.tablet_url().removesuffix("/tablet")
        session_key = _keyed(server).rsplit("/", 1)[1]
        assert (await asyncio.to_thread(_http, server.tablet_url()))[0] == 200
        status, text = await asyncio.to_thread(_http, f"{screen}/state")
        assert status == 200
        state = json.loads(text)
        assert "session" not in state  # the session's id stays off the network
        assert session_key not in text
        assert state["url"] == f"{screen.removeprefix(base)}/scenario/p1.html?page=1"
        status, page = await asyncio.to_thread(_http, base + state["url"])
        assert status == 200
        assert "page 1" in page
        assert session_key not in page
        assert ("gazed-button" in page) == presses
        status, _ = await asyncio.to_thread(_http, f"{screen}/button", b"page=1")
        assert status == (200 if presses else 403)
        assert tablet.pressed == ([1] if presses else [])
        server.new_token()  # a new session: the screen's key goes on working
        assert (await asyncio.to_thread(_http, f"{screen}/state"))[0] == 200
    finally:
        await server.close()


async def test_a_press_counts_once_in_button_mode_for_the_page_on_screen(
    tmp_path: Path,
) -> None:
    tablet = _Tablet(TabletState("s", 1, button=False))
    server = await _serve(tmp_path, tablet)
    try:
        button = f"{_keyed(server)}/button"
        # Gaze mode: no press counts, none is handed on.
        status, body = await asyncio.to_thread(_http, button, b"page=1")
        assert (status, json.loads(body)["ok"]) == (409, False)
        assert "not in button mode" in body
        tablet.state = TabletState("s", 1, button=True)
        # A page not on screen (the forger's next pages).
        for page in (2, 3, 0):
            status, _ = await asyncio.to_thread(_http, button, b"page=%d" % page)
            assert status == 409
        assert tablet.pressed == []
        assert (await asyncio.to_thread(_http, button, b"page=1")) == (200, '{"ok": true}')
        assert tablet.pressed == [1]
        # Page 1 again, though the screen shows it still (a transition), does not count.
        tablet.state = TabletState("s", 1, button=True)
        status, body = await asyncio.to_thread(_http, button, b"page=1")
        assert status == 409
        assert "pressed already" in body
        assert tablet.pressed == [1]
        assert server.refused_presses == 5
        # The next session's page 1 counts again.
        tablet.state = TabletState("s2", 1, button=True)
        assert (await asyncio.to_thread(_http, button, b"page=1"))[0] == 200
        assert tablet.pressed == [1, 1]
    finally:
        await server.close()


async def test_a_foreign_origin_is_refused(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet)
    try:
        keyed = _keyed(server)
        for headers in (
            {"Origin": "http://evil.example"},
            {"Origin": "null"},
            {"Sec-Fetch-Site": "cross-site"},
            {"Sec-Fetch-Site": "same-site"},
        ):
            status, _ = await asyncio.to_thread(_http, f"{keyed}/button", b"page=1", headers)
            assert status == 403, headers
            status, _ = await asyncio.to_thread(_http, f"{keyed}/state", None, headers)
            assert status == 403, headers
        assert tablet.pressed == []
        # The tablet's own page posts from the server's origin.
        own = {"Origin": server.base_url, "Sec-Fetch-Site": "same-origin"}
        assert (await asyncio.to_thread(_http, f"{keyed}/button", b"page=1", own))[0] == 200
        assert tablet.pressed == [1]
    finally:
        await server.close()


async def test_only_allowed_clients_are_served(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet, allow=["192.0.2.7"])
    try:
        status, body = await asyncio.to_thread(_http, f"{_keyed(server)}/button", b"page=1")
        assert (status, body) == (403, "not an allowed client\n")
        status, _ = await asyncio.to_thread(_http, server.tablet_url())
        assert status == 403
        assert tablet.pressed == []
        assert server.refused_requests == 2
    finally:
        await server.close()


def test_the_allowed_clients_default_to_the_robot_for_pepper(tmp_path: Path) -> None:
    def config(text: str) -> Any:
        path = tmp_path / "gazed.toml"
        path.write_text(text)
        return load_config(path)

    assert allowed_clients(config("")) == LOOPBACK
    pepper = config('[robot]\nadapter = "pepper"\nurl = "tcp://192.168.1.42:9559"\n')
    assert allowed_clients(pepper) == ("192.168.1.42",)
    named = config('[robot]\nadapter = "pepper"\nurl = "tcps://pepper.local:9503"\n')
    assert allowed_clients(named) == ("pepper.local",)
    chosen = config('[pages]\nallow = ["10.0.0.0/24", "192.168.1.5"]\n')
    assert allowed_clients(chosen) == ("10.0.0.0/24", "192.168.1.5/32")


def test_a_bad_allow_list_is_one_clear_line(tmp_path: Path) -> None:
    path = tmp_path / "gazed.toml"
    path.write_text('[pages]\nallow = ["pepper.local"]\n')
    with pytest.raises(ConfigError, match=r"pages\.allow.*IP addresses or networks") as raised:
        load_config(path)
    assert "\n" not in str(raised.value)


async def test_a_name_that_resolves_later_is_looked_up_again(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet, allow=["localhost"])
    try:
        status, _ = await asyncio.to_thread(_http, f"{_keyed(server)}/state")
        assert status == 200  # localhost resolved at start
        assert server.allowed == ["localhost"]
    finally:
        await server.close()


async def _open(port: int, count: int) -> list[socket.socket]:
    opened = []
    for _ in range(count):
        sock = socket.create_connection(("127.0.0.1", port), timeout=10)
        opened.append(sock)
    return opened


async def test_connections_are_capped_and_idle_ones_closed(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet, max_connections=4, idle_timeout_s=0.5)
    port = int(server.base_url.rsplit(":", 1)[1])
    try:
        idle = await asyncio.to_thread(asyncio.run, _open(port, 4))
        await until(lambda: server.open_connections == 4)
        # Beyond the cap: answered 503 at once and closed, holding no slot.
        status, _ = await asyncio.to_thread(_http, f"{_keyed(server)}/state")
        assert status == 503
        assert server.refused_connections == 1
        # Idle connections, and one still sending its request's headers, are closed.
        idle[0].sendall(b"GET /x/state HTTP/1.1\r\nHost: a\r\n")

        for sock in idle:
            assert await asyncio.to_thread(closed_by_the_server, sock)
        await until(lambda: server.open_connections == 0)
        status, _ = await asyncio.to_thread(_http, f"{_keyed(server)}/state")
        assert status == 200
    finally:
        await server.close()


async def test_a_slow_body_is_cut(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet, idle_timeout_s=0.5)
    port = int(server.base_url.rsplit(":", 1)[1])
    key = _keyed(server).rsplit("/", 1)[1]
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
            _http, f"{_keyed(server)}/button", b"page=1&x=" + b"a" * 4096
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
            cwd=ROOT,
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
        assert (await asyncio.to_thread(_http, flooded.url))[0] == 200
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
                return _http(flooded.url)[0] == 200
            except OSError:  # a connection accepted late, reset
                return False

        await until(served, 30)
    finally:
        assert flooded.close() == 0


class _StarvedRobot:
    """A video source whose frame read runs out of descriptors once, then goes on."""

    comes_back = False
    own_clock = False

    def __init__(self, frames: int) -> None:
        self._frames = frames
        self.reads = 0

    async def connect(self) -> None:
        """Nothing to open."""

    async def close(self) -> None:
        """Nothing to close."""

    async def frames(self) -> AsyncIterator[Frame]:
        """Two frames, EMFILE, then the rest (a new read starts where the last stopped)."""
        image = np.zeros((4, 4, 3), np.uint8)
        while self.reads < self._frames:
            if self.reads == 2 and not hasattr(self, "_starved"):
                self._starved = True
                raise OSError(errno.EMFILE, os.strerror(errno.EMFILE))
            seq = self.reads
            self.reads += 1
            yield Frame(image, 1.0 + seq / 10, seq)
            await asyncio.sleep(0)

    async def show_page(self, url: str) -> None:
        """No tablet."""

    async def say(self, text: str) -> None:
        """No voice."""

    def health(self) -> Health:
        return Health(connected=True, frames_received=self.reads, frames_rejected=0)


class _Sink:
    recorder: Recorder | None = None

    def __init__(self) -> None:
        self.seqs: list[int] = []

    def on_frame(self, result: FrameResult, image: Image) -> None:
        self.seqs.append(result.seq)


class _Estimator:
    provider = "test"

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        return GazeEstimate(0.0, 0.0, timings_ms={})


async def test_a_frame_read_out_of_descriptors_is_retried() -> None:
    robot = _StarvedRobot(6)
    sink = _Sink()
    with ThreadPoolExecutor(1) as executor:
        pipeline = Pipeline(
            robot, _Estimator(), executor, FrameClock(10_000_000), sink, host=MONOTONIC
        )
        inference = asyncio.create_task(pipeline.inference())
        try:
            await asyncio.wait_for(pipeline.capture(), 30)  # ends with the stream, not EMFILE
            await until(lambda: bool(sink.seqs) and sink.seqs[-1] == 5)
        finally:
            inference.cancel()
            await asyncio.gather(inference, return_exceptions=True)
    assert robot.reads == 6


async def test_a_page_on_another_origin_cannot_frame_the_tablets_pages(tmp_path: Path) -> None:
    tablet = _Tablet(TabletState("s", 1, button=True))
    server = await _serve(tmp_path, tablet)
    try:

        def framing(url: str) -> tuple[str, str]:
            try:
                reply = urllib.request.urlopen(url, timeout=10)
            except urllib.error.HTTPError as refused:  # refusals say it too
                reply = refused
            with reply:
                return reply.headers["Content-Security-Policy"], reply.headers["X-Frame-Options"]

        for url in (
            server.tablet_url(),
            f"{_keyed(server)}/scenario/p1.html?page=1",
            f"{server.base_url}/wrongkey/state",
        ):
            assert await asyncio.to_thread(framing, url) == ("frame-ancestors 'self'", "SAMEORIGIN")
    finally:
        await server.close()
