"""The console's server over real HTTP and WebSockets on loopback: who may use it, the
requests, the pictures, the preview, and consoles that stop reading."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import json
import os
import socket
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import cv2
import numpy as np
import pytest

from gazed.config import load_config
from gazed.core.pages import Mode
from gazed.errors import ConfigError, RequestError
from gazed.service.bus import payloads
from gazed.service.bus.control import Answerer
from gazed.service.bus.payloads import read
from gazed.service.bus.requests import Command, Mark, Request, Start, Status, Stop
from gazed.service.pipeline import FrameResult
from gazed.service.scenario_folder import load_scenario
from gazed.service.web.console import MAX_CONSOLES, ConsoleServer, read_token
from gazed.service.web.console_view import ConsoleView
from gazed.vision.estimator import GazeEstimate
from gazed.vision.faces import Face
from tests.support import events
from tests.support.live import write_scenario
from tests.support.paths import file_mode
from tests.support.streams import closed_by_the_server, until


class Handler:
    """The daemon's side of the requests: keeps them, answers ok (stop: no session)."""

    def __init__(self) -> None:
        self.requests: list[Request] = []

    async def __call__(self, request: Request) -> dict[str, Any]:
        self.requests.append(request)
        if request.command == Command.STOP:
            raise RequestError("no session is running")
        return {"ok": True, "cmd": request.command.value}


class Clock:
    """A frame clock the test moves."""

    def __init__(self) -> None:
        self.now: float | None = 10.0

    def __call__(self) -> float | None:
        return self.now


@contextlib.asynccontextmanager
async def console(tmp_path: Path, *settings: str, **options: Any) -> AsyncIterator[Any]:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 3))
    config = load_config(overrides=list(settings))
    view = ConsoleView(config, scenario, now_s=Clock(), host_s=asyncio.get_running_loop().time)
    handler = Handler()
    server = (
        ConsoleServer(view, Answerer(handler), scenario, **options)
        if options
        else ConsoleServer.from_config(config, view, Answerer(handler), scenario)
    )
    url = await server.start("127.0.0.1:0")
    serving = asyncio.create_task(server.serve())
    try:
        yield server, url.removesuffix("/console"), handler
    finally:
        serving.cancel()
        await asyncio.gather(serving, return_exceptions=True)
        await server.close()


AIM = {"yaw": 1.0, "pitch": 2.0}
LATE = {"spread": None, "latency_ms": 30.0}


def session_events(view: ConsoleView) -> None:
    """A session two pages in: page 1 read by gaze, page 2 on screen, a mark on it."""
    sent: list[tuple[str, dict[str, Any]]] = [
        ("session", {"t": 1.0, "event": "started", "session": "s1", "participant": "p07",
                     "condition": "gaze", "pages": 3}),
        ("page", {"t": 1.0, "page": 1, "event": "shown", "deadline": 11.0}),
        ("gaze", {"t": 1.1, **AIM, "x": 0.0, "y": 0.3, "aoi": "tablet", **LATE,
                  "window": {"aoi": "tablet", "share": 1.0, "threshold": 0.4}}),
        ("state", {"t": 2.0, "page": 1, "from": "idle", "to": "engaged"}),
        ("state", {"t": 4.0, "page": 1, "from": "engaged", "to": "disengaged"}),
        ("page", {"t": 4.0, "page": 1, "event": "advanced", "reason": "gaze"}),
        ("page", {"t": 5.0, "page": 2, "event": "shown", "deadline": 15.0}),
        ("mark", {"t": 8.0, "page": 2}),
        ("gaze", {"t": 9.5, **AIM, "x": 0.01, "y": -0.02, "aoi": "face", **LATE,
                  "window": {"aoi": "tablet", "share": 0.25, "threshold": 0.4}}),
        ("gaze", {"t": 9.9, **AIM, "x": float("nan"), "y": None, "aoi": "none", **LATE,
                  "window": None}),
    ]  # fmt: skip
    for topic, payload in sent:
        view.on_event(read(topic, {"v": 1, "seq": 0, "session": "s1", **payload}))


async def test_the_picture_is_the_state_now_for_a_console_opened_mid_session(
    tmp_path: Path,
) -> None:
    async with console(tmp_path) as (server, base, _):
        session_events(server.view)
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{base}/console/ws") as ws:
            hello = json.loads((await ws.receive(5)).data)
            picture = json.loads((await ws.receive(5)).data)
    assert hello["kind"] == "hello"
    assert hello["geometry"]["tablet"] == [-0.15, 0.15, 0.15, 0.40]
    assert picture["kind"] == "view"
    session = picture["session"]
    assert (session["session"], session["participant"], session["running"]) == ("s1", "p07", True)
    assert session["elapsed_s"] == pytest.approx(9.0)
    assert [(p["page"], p["reason"]) for p in session["timeline"]] == [(1, "gaze"), (2, None)]
    assert session["timeline"][0]["states"] == [[2.0, "engaged"], [4.0, "disengaged"]]
    assert session["timeline"][1]["marks"] == [8.0]
    keyed = f"/console/scenario/{server.view.scenario_key}/"
    assert len(server.view.scenario_key) >= 24
    assert picture["page"] == {
        "page": 2, "of": 3, "source": keyed + "p2.html", "watchdog_s": 5.0
    }  # fmt: skip
    assert picture["state"] == "idle"
    assert picture["aoi"] == "none"
    # The last 3 s of gaze (the frame clock's now is 10 s), a NaN sent as nothing.
    assert picture["gaze"] == [[9.5, 0.01, -0.02, "face"], [9.9, None, None, "none"]]
    # The evidence of the page on screen only: page 1's went with its advance.
    assert picture["evidence"] == [[9.5, 0.25, 0.4, "tablet"]]
    assert picture["health"]["consoles"] == 1


async def test_a_session_that_ends_keeps_its_timeline_until_the_next_starts(
    tmp_path: Path,
) -> None:
    async with console(tmp_path) as (server, _, _):
        view = server.view
        session_events(view)
        view.on_event(events.event(payloads.session_ended("stopped"), 12.0, session="s1"))
        ended = view.view(0)
        started = payloads.session_started("p08", Mode.GAZE, 3)
        view.on_event(events.event(started, 20.0, session="s2"))
        started = view.view(0)
    assert ended["session"]["running"] is False
    assert ended["session"]["reason"] == "stopped"
    assert ended["session"]["elapsed_s"] == pytest.approx(11.0)
    assert ended["page"]["watchdog_s"] is None  # no page waits once the session ended
    assert started["session"]["session"] == "s2"
    assert started["session"]["timeline"] == []
    assert started["page"] is None


async def test_requests_go_to_the_answerer_and_every_reply_comes_back(tmp_path: Path) -> None:
    async with console(tmp_path) as (_, base, handler), aiohttp.ClientSession() as http:

        async def post(body: Any, **kwargs: Any) -> tuple[int, Any]:
            async with http.post(f"{base}/console/api", json=body, **kwargs) as response:
                kind = response.content_type
                return response.status, await (
                    response.json() if "json" in kind else response.text()
                )

        assert await post({"cmd": "start", "participant": "p07", "condition": "button"}) == (
            200, {"ok": True, "cmd": "start"},
        )  # fmt: skip
        assert await post({"cmd": "stop"}) == (200, {"ok": False, "error": "no session is running"})
        assert (await post({"cmd": "mark"}))[1]["ok"] is True
        # The control socket's pace: a second mark within 0.5 s is refused before the daemon.
        status, reply = await post({"cmd": "mark"})
        assert (status, reply["ok"]) == (200, False)
        assert "too soon" in reply["error"]
        status, reply = await post({"cmd": "shutdown"})
        assert (status, reply["ok"]) == (400, False)
        assert "must be one of status, start, stop, mark, calibrate" in reply["error"]
        assert (await post(["start"]))[0] == 400
        async with http.post(f"{base}/console/api", data=b"{") as response:
            assert response.status == 415  # not application/json: no form can post here
        headers = {"Content-Type": "application/json"}
        async with http.post(f"{base}/console/api", data=b"{", headers=headers) as response:
            assert response.status == 400
        # Nested past the parser's depth, yet within the body's size: bad input too.
        async with http.post(f"{base}/console/api", data=b"[" * 4000, headers=headers) as r:
            assert r.status == 400
        async with http.post(f"{base}/console/api", data=b"x" * 10_000, headers=headers) as r:
            assert r.status == 413
    assert handler.requests == [Start("p07", Mode.BUTTON), Stop(), Mark()]


@pytest.mark.parametrize("charset", ["0", "rot13", "no-such-encoding"])
async def test_a_charset_that_is_no_encoding_is_refused_in_one_line(
    tmp_path: Path, charset: str
) -> None:
    # aiohttp decodes the body by the charset it names: one it does not know was a
    # LookupError, answered 500 with a traceback in the log (the fuzz found it).
    async with console(tmp_path) as (_, base, handler), aiohttp.ClientSession() as http:
        headers = {"Content-Type": f"application/json; charset={charset}"}
        body = b'{"cmd": "status"}'
        async with http.post(f"{base}/console/api", data=body, headers=headers) as response:
            assert response.status == 415
            text = await response.text()
        headers = {"Content-Type": "application/json; charset=utf-8"}
        async with http.post(f"{base}/console/api", data=body, headers=headers) as response:
            assert response.status == 200
    assert text == (
        f"charset = {charset!r} is not an encoding: a request is JSON in UTF-8 "
        "(application/json, or application/json; charset=utf-8)\n"
    )
    assert handler.requests == [Status()]


async def test_only_this_machine_and_this_page_may_use_a_loopback_console(tmp_path: Path) -> None:
    async with console(tmp_path) as (server, base, handler), aiohttp.ClientSession() as http:
        async with http.get(f"{base}/console") as response:
            assert response.status == 200
            assert 'id="watchdog-s"' in await response.text()
        keyed = f"/console/scenario/{server.view.scenario_key}/"
        for name in ("console.js", "console.css"):
            async with http.get(f"{base}/console/static/{name}") as response:
                assert response.status == 200
        async with http.get(f"{base}{keyed}p1.html") as response:
            assert "page 1" in await response.text()
        for path in (
            f"{keyed}scenario.toml",
            f"{keyed}../x.html",
            "/console/scenario/p1.html",  # no key
            "/console/scenario/not-the-key/p1.html",
        ):
            async with http.get(base + path) as response:
                assert response.status == 404, path
        # DNS rebinding: a name that resolves here but is not this listener's.
        async with http.get(f"{base}/console", headers={"Host": "evil.example:80"}) as response:
            assert response.status == 403
        # Another site open in the experimenter's browser.
        foreign = {"Origin": "http://evil.example"}
        async with http.post(f"{base}/console/api", json={"cmd": "mark"}, headers=foreign) as r:
            assert r.status == 403
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await http.ws_connect(f"{base}/console/ws", headers=foreign)
        assert refused.value.status == 403
    assert handler.requests == []


async def test_a_token_guards_a_console_on_another_address(tmp_path: Path) -> None:
    token = base64.urlsafe_b64encode(os.urandom(18)).decode()
    file = tmp_path / "token"
    file.write_text(token + "\n")
    file.chmod(0o600)
    settings = ['console.listen="0.0.0.0:8081"', f"console.token_file={json.dumps(str(file))}"]
    async with console(tmp_path, *settings) as (server, base, handler):
        async with aiohttp.ClientSession() as http:
            for path in (
                "/console",
                "/console/ws",
                "/console/static/console.js",
                "/console/scenario/not-the-key/p1.html",
            ):
                async with http.get(base + path) as response:
                    assert response.status == 403, path
            # The thumbnail's sandboxed frame sends no cookie: the scenario's key lets its
            # page and the page's files in, and reads nothing else.
            keyed = f"{base}/console/scenario/{server.view.scenario_key}/"
            async with http.get(keyed + "p1.html") as response:
                assert response.status == 200
                assert "page 1" in await response.text()
            async with http.get(keyed + "scenario.toml") as response:
                assert response.status == 404
            async with http.get(f"{base}/console", params={"token": "x" * len(token)}) as r:
                assert r.status == 403
            async with http.post(f"{base}/console/api", json={"cmd": "mark"}) as response:
                assert response.status == 403
            headers = {"X-Gazed-Token": token}
            async with http.post(f"{base}/console/api", json={"cmd": "mark"}, headers=headers) as r:
                assert (await r.json())["ok"] is True
        # The browser's way: ?token= once, then a cookie, and the address bar without it
        # (aiohttp's client keeps a cookie of an IP address only when told to; browsers do).
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as http:
            async with http.get(f"{base}/console", params={"token": token}) as response:
                assert response.status == 200
                assert response.url.query == {}
                assert len(response.history) == 1
            async with http.ws_connect(f"{base}/console/ws") as ws:
                assert json.loads((await ws.receive(5)).data)["kind"] == "hello"
    assert len(handler.requests) == 1


@pytest.mark.parametrize(
    ("settings", "says"),
    [
        (['console.listen="0.0.0.0:8081"'], "other than loopback needs console.token_file"),
        (['console.token_file="/nonexistent/token"'], "cannot be read"),
    ],
)  # fmt: skip
async def test_an_unguarded_or_unreadable_token_setting_is_one_line(
    tmp_path: Path, settings: list[str], says: str
) -> None:
    with pytest.raises(ConfigError, match=says):
        async with console(tmp_path, *settings):
            pass


async def test_a_short_token_is_refused_with_how_to_make_one(tmp_path: Path) -> None:
    (tmp_path / "token").write_text("short\n")
    (tmp_path / "token").chmod(0o600)
    with pytest.raises(ConfigError, match=r"at least 16 characters.*secrets\.token_urlsafe"):
        async with console(tmp_path, f"console.token_file={json.dumps(str(tmp_path / 'token'))}"):
            pass


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o606], ids=lambda mode: f"{mode:04o}")
async def test_a_token_file_others_may_read_is_refused_with_its_mode(
    tmp_path: Path, mode: int
) -> None:
    file = tmp_path / "token"
    file.write_text("a-token-of-the-test-0123456789\n")
    file.chmod(mode)
    setting = f"console.token_file={json.dumps(str(file))}"
    with pytest.raises(ConfigError) as refused:
        async with console(tmp_path, setting):
            pass
    assert str(refused.value).startswith(f"console.token_file = '{file}': mode {mode:04o} lets ")
    assert str(refused.value).endswith(f"; allowed: 0600 or 0400 (chmod 600 {file})")
    file.chmod(0o400)
    async with console(tmp_path, setting):
        pass


def test_the_demos_token_file_is_its_users_alone_whatever_the_umask(tmp_path: Path) -> None:
    from gazed.cli.demo import console_token

    config = load_config(overrides=['console.listen="0.0.0.0:8081"'])
    old_umask = os.umask(0)
    try:
        keys, token = console_token(config, tmp_path)
    finally:
        os.umask(old_umask)
    path = tmp_path / "console-token"
    assert keys == [f"console.token_file={json.dumps(str(path))}"]
    assert file_mode(path) == 0o600
    assert read_token(str(path)) == token


async def test_the_preview_is_a_jpeg_of_the_newest_frame_only_while_a_console_is_open(
    tmp_path: Path,
) -> None:
    image = np.full((480, 640, 3), 128, dtype=np.uint8)
    face = Face(box=(200.0, 100.0, 360.0, 300.0), score=0.9)
    estimate = GazeEstimate(10.0, -5.0, face=face)
    result = FrameResult(1_000_000, 1, estimate, 0)
    async with console(tmp_path) as (server, base, _):
        server.on_frame(result, image)  # none open: not even kept
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{base}/console/ws") as ws:
            await until(lambda: server.consoles == 1, 5)
            server.on_frame(result, image)
            jpeg = None
            while jpeg is None:
                message = await ws.receive(5)
                if message.type is aiohttp.WSMsgType.BINARY:
                    jpeg = message.data
    assert jpeg[:2] == b"\xff\xd8"
    decoded = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert decoded is not None
    assert decoded.shape == (240, 320, 3)
    # The face box is drawn (green), where the face is, at half size.
    assert decoded[50:150, 100, 1].mean() > 150 > decoded[50:150, 100, 2].mean()


async def test_no_preview_is_sent_with_the_preview_off(tmp_path: Path) -> None:
    image = np.zeros((480, 640, 3), dtype=np.uint8)
    result = FrameResult(1_000_000, 1, GazeEstimate(None, None), 0)
    async with (
        console(tmp_path, "console.preview=false") as (server, base, _),
        aiohttp.ClientSession() as http,
        http.ws_connect(f"{base}/console/ws") as ws,
    ):
        hello = json.loads((await ws.receive(5)).data)
        kinds = set()
        for _ in range(5):
            server.on_frame(result, image)
            kinds.add((await ws.receive(5)).type)
    assert hello["preview"] is False
    assert kinds == {aiohttp.WSMsgType.TEXT}


def frozen_console(port: int) -> socket.socket:
    """A WebSocket client that shakes hands and then never reads, with a tiny buffer."""
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    raw.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    raw.sendall(
        (
            f"GET /console/ws HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    assert raw.recv(1024).startswith(b"HTTP/1.1 101")
    return raw


async def test_a_console_that_stops_reading_is_cut_off_and_holds_up_no_other(
    tmp_path: Path,
) -> None:
    big = np.random.default_rng(1).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    result = FrameResult(1_000_000, 1, GazeEstimate(1.0, 1.0), 0)
    async with console(tmp_path) as (server, base, _):
        session_events(server.view)
        port = int(base.rsplit(":", 1)[1])
        frozen = await asyncio.to_thread(frozen_console, port)  # blocking: not on the loop
        try:
            async with aiohttp.ClientSession() as http, http.ws_connect(f"{base}/console/ws") as ws:
                await until(lambda: server.consoles == 2, 5)
                loop = asyncio.get_running_loop()
                start = loop.time()
                pictures = 0
                # Noise previews fill the frozen console's buffers within a second or two,
                # then its sends wait until it is cut off.
                while server.consoles == 2 and loop.time() - start < 30:
                    server.on_frame(result, big)
                    message = await ws.receive(5)
                    pictures += message.type is aiohttp.WSMsgType.TEXT
                assert server.consoles == 1  # the frozen one was cut off
                # The other goes on getting its pictures.
                message = await ws.receive(5)
                while message.type is aiohttp.WSMsgType.BINARY:  # a preview
                    message = await ws.receive(5)
                assert json.loads(message.data)["kind"] == "view"
        finally:
            frozen.close()
    # It was cut off by its unanswered heartbeat or its send timeout (5 s each): the other
    # had its ten pictures a second all along (about 50 in 5 s; held up, a handful).
    assert pictures >= 10


async def test_a_picture_that_cannot_be_made_does_not_end_the_service(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    async with console(tmp_path) as (server, base, _):
        calls = 0

        def broken(consoles: int) -> dict[str, Any]:
            nonlocal calls
            calls += 1
            raise KeyError("a bug in the picture")

        monkeypatch.setattr(server.view, "view", broken)
        async with aiohttp.ClientSession() as http, http.ws_connect(f"{base}/console/ws") as ws:
            assert json.loads((await ws.receive(5)).data)["kind"] == "hello"
            await until(lambda: calls >= 3, 5)  # tick after tick: serve() went on
            monkeypatch.undo()
            assert json.loads((await ws.receive(5)).data)["kind"] == "view"


def test_frames_in_stays_known_between_health_events_far_apart(tmp_path: Path) -> None:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 1))
    host = [0.0]
    config = load_config(overrides=["events.health_s=5"])
    view = ConsoleView(config, scenario, now_s=lambda: None, host_s=lambda: host[0])
    for at, frames in ((0.0, 0), (5.0, 50)):
        host[0] = at
        view.on_event(events.event(events.health(frames_in=frames)))
    host[0] = 9.5  # 4.5 s after the last: the next is due, not lost
    assert view.view(1)["health"]["fps_in"] == 10.0
    host[0] = 16.0  # two health periods without one
    assert view.view(1)["health"]["fps_in"] is None


def test_a_session_without_frames_counts_its_elapsed_time_on_the_host(tmp_path: Path) -> None:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 1))
    host = [100.0]
    view = ConsoleView(load_config(), scenario, now_s=lambda: None, host_s=lambda: host[0])
    # The robot is away: no frame, so the session's events carry no frame time.
    view.on_event(events.event(payloads.session_started("p01", Mode.GAZE, 1), None))
    host[0] = 104.5
    assert view.view(1)["session"]["elapsed_s"] == pytest.approx(4.5)
    view.on_event(events.event(payloads.session_ended("stopped"), None))
    host[0] = 110.0
    assert view.view(1)["session"]["elapsed_s"] == pytest.approx(4.5)  # ended: it stops


async def test_console_connections_are_capped_and_idle_ones_closed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # aiohttp alone kept an idle connection 3630 s and took any number of them: 1100 held
    # the daemon's descriptors. The console passes the page server's gate now.
    monkeypatch.setattr("gazed.service.web.console.MAX_CONNECTIONS", 4)
    monkeypatch.setattr("gazed.service.web.console.IDLE_TIMEOUT_S", 0.5)
    async with console(tmp_path) as (server, base, _):
        port = int(base.rsplit(":", 1)[1])

        def idle(count: int) -> list[socket.socket]:
            return [socket.create_connection(("127.0.0.1", port), timeout=10) for _ in range(count)]

        held = await asyncio.to_thread(idle, 4)
        await until(lambda: server.gate.open_connections == 4)
        async with aiohttp.ClientSession() as http, http.get(base + "/console") as response:
            assert response.status == 503
        assert server.gate.refused_connections == 1
        held[0].sendall(b"GET /console HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # headers never end

        for sock in held:
            assert await asyncio.to_thread(closed_by_the_server, sock)
        await until(lambda: server.gate.open_connections == 0)
        async with aiohttp.ClientSession() as http, http.get(base + "/console") as response:
            assert response.status == 200


async def test_a_token_on_loopback_keeps_other_local_processes_out_of_the_consoles(
    tmp_path: Path,
) -> None:
    # Without a token any local process may open the consoles (loopback is trusted); with
    # console.token_file, on loopback too, none can take the experimenter's places.
    token = base64.urlsafe_b64encode(os.urandom(18)).decode()
    file = tmp_path / "token"
    file.write_text(token + "\n")
    file.chmod(0o600)
    settings = [f"console.token_file={json.dumps(str(file))}"]
    async with console(tmp_path, *settings) as (server, base, _):
        async with aiohttp.ClientSession() as http:
            for _ in range(MAX_CONSOLES + 1):
                with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                    await http.ws_connect(f"{base}/console/ws")
                assert refused.value.status == 403
            headers = {"X-Gazed-Token": token}
            async with http.ws_connect(f"{base}/console/ws", headers=headers) as ws:
                assert json.loads((await ws.receive(5)).data)["kind"] == "hello"
        assert server.consoles == 0


async def test_no_other_page_may_frame_the_console(tmp_path: Path) -> None:
    # A page on another local origin framed the live console, and a click on its Stop
    # ended a session.
    async with console(tmp_path) as (server, base, _), aiohttp.ClientSession() as http:
        for path in ("/console", "/console/static/console.js", "/console/nothing"):
            async with http.get(base + path) as response:
                assert "frame-ancestors 'none'" in response.headers["Content-Security-Policy"]
                assert "script-src" not in response.headers["Content-Security-Policy"]
                assert response.headers["X-Frame-Options"] == "DENY"
        # The thumbnail's page is framed by the console itself.
        keyed = f"{base}/console/scenario/{server.view.scenario_key}/p1.html"
        async with http.get(keyed) as response:
            assert response.status == 200
            assert response.headers["Content-Security-Policy"] == "frame-ancestors 'self'"
