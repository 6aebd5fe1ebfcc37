"""Who the page server serves (gazed/service/web/tablet.py, tablet_clients.py), over real
HTTP on loopback: nothing without the session's key, the screen's key never revealing it, a
press counted once for the page on screen, foreign origins refused, only allowed clients
served (and who they are by default), and no framing by another origin. How many
connections it holds, and for how long: test_page_connections.py."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gazed.config import load_config
from gazed.errors import ConfigError
from gazed.service.web.tablet import TabletState
from gazed.service.web.tablet_clients import LOOPBACK, allowed_clients
from tests.support.page_server import Tablet, fetch, keyed_url, serve_pages


async def test_without_the_key_nothing_is_served_and_nothing_pressed(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet)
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
            status, body = await asyncio.to_thread(fetch, base + path, data)
            assert status == 403, path
            assert "page 1" not in body
        assert tablet.pressed == []
        assert server.refused_requests == 10
        # A new session's key: the URLs given before stop working.
        old = keyed_url(server)
        assert (await asyncio.to_thread(fetch, f"{old}/state"))[0] == 200
        server.new_token()
        assert (await asyncio.to_thread(fetch, f"{old}/state"))[0] == 403
        assert (await asyncio.to_thread(fetch, f"{old}/button", b"page=1"))[0] == 403
        assert tablet.pressed == []
        assert (await asyncio.to_thread(fetch, f"{keyed_url(server)}/state"))[0] == 200
    finally:
        await server.close()


@pytest.mark.parametrize("presses", [False, True])
async def test_the_screens_key_never_reveals_the_sessions_key(
    tmp_path: Path, presses: bool
) -> None:
    # The screen's key is in the log; /state gave it the session's key, and with it the
    # button. Now /state answers with paths under the key it was asked with, and the
    # screen presses only where it is the participant's screen (not with Pepper).
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet, screen_presses=presses)
    try:
        base = server.base_url
        screen = server.tablet_url().removesuffix("/tablet")
        session_key = keyed_url(server).rsplit("/", 1)[1]
        assert (await asyncio.to_thread(fetch, server.tablet_url()))[0] == 200
        status, text = await asyncio.to_thread(fetch, f"{screen}/state")
        assert status == 200
        state = json.loads(text)
        assert "session" not in state  # the session's id stays off the network
        assert session_key not in text
        assert state["url"] == f"{screen.removeprefix(base)}/scenario/p1.html?page=1"
        status, page = await asyncio.to_thread(fetch, base + state["url"])
        assert status == 200
        assert "page 1" in page
        assert session_key not in page
        assert ("gazed-button" in page) == presses
        status, _ = await asyncio.to_thread(fetch, f"{screen}/button", b"page=1")
        assert status == (200 if presses else 403)
        assert tablet.pressed == ([1] if presses else [])
        server.new_token()  # a new session: the screen's key goes on working
        assert (await asyncio.to_thread(fetch, f"{screen}/state"))[0] == 200
    finally:
        await server.close()


async def test_a_press_counts_once_in_button_mode_for_the_page_on_screen(
    tmp_path: Path,
) -> None:
    tablet = Tablet(TabletState("s", 1, button=False))
    server = await serve_pages(tmp_path, tablet)
    try:
        button = f"{keyed_url(server)}/button"
        # Gaze mode: no press counts, none is handed on.
        status, body = await asyncio.to_thread(fetch, button, b"page=1")
        assert (status, json.loads(body)["ok"]) == (409, False)
        assert "not in button mode" in body
        tablet.state = TabletState("s", 1, button=True)
        # A page not on screen (the forger's next pages).
        for page in (2, 3, 0):
            status, _ = await asyncio.to_thread(fetch, button, b"page=%d" % page)
            assert status == 409
        assert tablet.pressed == []
        assert (await asyncio.to_thread(fetch, button, b"page=1")) == (200, '{"ok": true}')
        assert tablet.pressed == [1]
        # Page 1 again, though the screen shows it still (a transition), does not count.
        tablet.state = TabletState("s", 1, button=True)
        status, body = await asyncio.to_thread(fetch, button, b"page=1")
        assert status == 409
        assert "pressed already" in body
        assert tablet.pressed == [1]
        assert server.refused_presses == 5
        # The next session's page 1 counts again.
        tablet.state = TabletState("s2", 1, button=True)
        assert (await asyncio.to_thread(fetch, button, b"page=1"))[0] == 200
        assert tablet.pressed == [1, 1]
    finally:
        await server.close()


async def test_a_foreign_origin_is_refused(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet)
    try:
        keyed = keyed_url(server)
        for headers in (
            {"Origin": "http://evil.example"},
            {"Origin": "null"},
            {"Sec-Fetch-Site": "cross-site"},
            {"Sec-Fetch-Site": "same-site"},
        ):
            status, _ = await asyncio.to_thread(fetch, f"{keyed}/button", b"page=1", headers)
            assert status == 403, headers
            status, _ = await asyncio.to_thread(fetch, f"{keyed}/state", None, headers)
            assert status == 403, headers
        assert tablet.pressed == []
        # The tablet's own page posts from the server's origin.
        own = {"Origin": server.base_url, "Sec-Fetch-Site": "same-origin"}
        assert (await asyncio.to_thread(fetch, f"{keyed}/button", b"page=1", own))[0] == 200
        assert tablet.pressed == [1]
    finally:
        await server.close()


async def test_only_allowed_clients_are_served(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet, allow=["192.0.2.7"])
    try:
        status, body = await asyncio.to_thread(fetch, f"{keyed_url(server)}/button", b"page=1")
        assert (status, body) == (403, "not an allowed client\n")
        status, _ = await asyncio.to_thread(fetch, server.tablet_url())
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
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet, allow=["localhost"])
    try:
        status, _ = await asyncio.to_thread(fetch, f"{keyed_url(server)}/state")
        assert status == 200  # localhost resolved at start
        assert server.allowed == ["localhost"]
    finally:
        await server.close()


async def test_a_page_on_another_origin_cannot_frame_the_tablets_pages(tmp_path: Path) -> None:
    tablet = Tablet(TabletState("s", 1, button=True))
    server = await serve_pages(tmp_path, tablet)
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
            f"{keyed_url(server)}/scenario/p1.html?page=1",
            f"{server.base_url}/wrongkey/state",
        ):
            assert await asyncio.to_thread(framing, url) == ("frame-ancestors 'self'", "SAMEORIGIN")
    finally:
        await server.close()
