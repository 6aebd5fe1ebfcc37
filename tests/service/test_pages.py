"""The tablet's pages over real HTTP: the scenario's files only, /tablet, the button."""

from __future__ import annotations

import asyncio
import re
from pathlib import Path

import pytest

from gazed.errors import ConfigError
from gazed.service.scenario_folder import load_scenario, shipped_scenario
from gazed.service.web.tablet import PageServer, TabletState
from tests.support.live import write_scenario
from tests.support.page_server import fetch


async def _serve(tmp_path: Path, state: TabletState, pressed: list[int]) -> PageServer:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 2))
    (tmp_path / "secret.txt").write_text("outside the scenario")
    (scenario.root / "style.css").write_text("body { margin: 0 }")

    def press(page: int) -> bool:
        pressed.append(page)
        return True

    server = PageServer(scenario, state=lambda: state, press=press)
    await server.start("127.0.0.1:0")
    return server


async def test_only_the_scenarios_files_are_served(tmp_path: Path) -> None:
    server = await _serve(tmp_path, TabletState("s", 1, button=False), [])
    try:
        url = server.page_url(server.scenario.pages[0], button=False)
        base = url.removesuffix("/p1.html?page=1")
        status, body = await asyncio.to_thread(fetch, url)
        assert status == 200
        assert "page 1" in body
        assert "gazed-button" not in body  # gaze mode: no button
        status, _ = await asyncio.to_thread(fetch, f"{base}/style.css")
        assert status == 200  # an asset of the pages
        for escape in (
            "/../secret.txt",
            "/%2e%2e/secret.txt",
            "/..%2fsecret.txt",
            "/missing.html",
            "/scenario.toml",
        ):
            status, body = await asyncio.to_thread(fetch, base + escape)
            assert status == 404, escape
            assert "outside" not in body
    finally:
        await server.close()


async def test_button_mode_pages_post_back(tmp_path: Path) -> None:
    pressed: list[int] = []
    server = await _serve(tmp_path, TabletState("s", 2, button=True), pressed)
    try:
        url = server.page_url(server.scenario.pages[1], button=True)
        keyed = url.removesuffix("/scenario/p2.html?page=2")
        key = keyed.removeprefix(server.base_url + "/")
        assert len(key) >= 22  # at least 128 bits
        assert "/" not in key
        status, body = await asyncio.to_thread(fetch, url)
        assert status == 200
        assert body.index('id="gazed-button"') < body.index("</body>")
        assert 'r.send("page=2")' in body
        assert f'"/{key}/button"' in body
        button_script = body[body.index("<script>") :]
        assert not re.search(r"=>|\blet\b|\bconst\b|\bfetch\(|`", button_script)
        status, _ = await asyncio.to_thread(fetch, f"{keyed}/button", b"page=two")
        assert status == 400
        status, reply = await asyncio.to_thread(fetch, f"{keyed}/button", b"page=2")
        assert (status, reply) == (200, '{"ok": true}')
        assert pressed == [2]
        status, state = await asyncio.to_thread(fetch, f"{keyed}/state")
        assert '"page": 2' in state
        assert f'"url": "/{key}/scenario/p2.html?page=2"' in state
    finally:
        await server.close()


async def test_the_tablet_page_is_plain_es5(tmp_path: Path) -> None:
    server = await _serve(tmp_path, TabletState("", 0, button=False), [])
    try:
        status, body = await asyncio.to_thread(fetch, server.tablet_url())
    finally:
        await server.close()
    assert status == 200
    script = body[body.index("<script>") :]
    assert "XMLHttpRequest" in script
    # Pepper 1.8's WebView: no arrow functions, let/const, fetch, template strings.
    assert not re.search(r"=>|\blet\b|\bconst\b|\bfetch\(|`", script)


def test_the_shipped_scenario_keeps_text_off_the_top_band() -> None:
    scenario = load_scenario("")
    assert scenario.root == shipped_scenario().resolve()
    assert len(scenario.pages) == 7
    assert all(page.say and page.file for page in scenario.pages)
    for page in scenario.pages:
        assert page.file is not None
        html = (scenario.root / page.file).read_text()
        assert "</body>" in html
        assert "<script" not in html  # the button's script is added when served
        assert "http://" not in html
        assert "https://" not in html
    css = (scenario.root / "style.css").read_text()
    assert "240px" in css  # the empty band under the robot's face


@pytest.mark.parametrize(
    ("toml", "message"),
    [
        ("", "needs [[pages]]"),
        ('[[pages]]\nsay = "x"\n', "exactly one of file"),
        ('[[pages]]\nfile = "../x.html"\n', "must lie inside"),
        ('[[pages]]\nfile = "nope.html"\n', "no such file"),
        ('[[pages]]\nurl = "ftp://x"\n', "http:// or https://"),
        ('[[pages]]\nurl = "http://x"\ntimeout_s = -1\n', "timeout_s = -1"),
        ('[[pages]]\nurl = "http://x"\ntimeout_s = nan\n', "timeout_s = nan"),
        ('[[pages]]\nurl = "http://x"\nwait = 1\n', "unknown key wait"),
        ("[[pages]\n", "not valid TOML"),
        ('title = "' + "x" * 1_100_000 + '"\n', "larger than 1024 KiB"),
        ("a = " + "[" * 50 + "]" * 50 + "\n", "nested deeper than"),
    ],
)
def test_a_bad_scenario_is_one_clear_line(tmp_path: Path, toml: str, message: str) -> None:
    (tmp_path / "scenario.toml").write_text(toml)
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_scenario(tmp_path)


def test_a_missing_scenario_says_what_a_scenario_is(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"a folder with scenario\.toml"):
        load_scenario(tmp_path / "nowhere")
