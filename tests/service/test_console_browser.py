"""The console in a real browser (Debian's chromium through Selenium) against a running
daemon: on the mock robot (opened mid-session, the robot dropping and coming back, the key
``m``) and on the file adapter (start, mark, stop and the calibration check by clicks,
across sessions)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from gazed.config import Config
from gazed.service.daemon import Daemon
from robot_adapters.mock_robot import MockRobot
from tests.support.browser import LoopThread, element, js_errors, wait_for, wait_text
from tests.support.live import FPS, live_config, participant, start_session
from tests.support.models import FACE_GREY, grey_frames
from tests.support.streams import free_port, until

NONE = "\u2013"
"""What the console shows for a value it does not have (an en dash)."""
CALIBRATION = ("calibration.settle_s=0.2", "calibration.collect_s=1.0")


@contextlib.contextmanager
def serving_daemon(config: Config) -> Iterator[tuple[Daemon, LoopThread]]:
    """The daemon serving on a loop of its own (Selenium blocks the test's thread); stopped,
    within 10 s, on the way out."""
    with LoopThread() as loop:
        daemon = Daemon(config)
        running = loop.submit(daemon.run())
        loop.run(until(lambda: daemon.ready.is_set() or running.done(), 20))
        if running.done():
            running.result()
        try:
            yield daemon, loop
        finally:

            async def stop() -> None:
                daemon.request_stop()

            loop.run(stop())
            running.result(10)


def number(text: str) -> float:
    return float(text.split(maxsplit=1)[0])


@pytest.mark.needs_qi
def test_the_console_opened_mid_session_follows_it_through_a_robot_drop(
    tmp_path: Path, browser: Any
) -> None:
    from selenium.webdriver.common.by import By

    url = f"tcp://127.0.0.1:{free_port()}"
    first = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    first.start(url)
    second = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    # Page 2 waits long enough to be looked at, the robot to drop and come back.
    config = live_config(tmp_path, url, 3, timeouts={2: 12.0})
    try:
        with serving_daemon(config) as (daemon, loop):
            reader = loop.submit(participant(first, {1: "gaze", 2: "timeout"}))
            session = loop.run(start_session(daemon.control.endpoint, participant="p07"))
            wait_for(browser, lambda: daemon.session and daemon.session.sequence.page == 2,
                     20, what="page 2 on screen")  # fmt: skip
            assert daemon.console is not None
            browser.get(daemon.console.url)
            # Opened mid-session: it starts from the current state.
            wait_text(browser, "session", session)
            wait_text(browser, "participant", "p07")
            wait_text(browser, "condition", "gaze")
            wait_text(browser, "page", "2 of 3")
            wait_text(browser, "state", "idle")
            wait_text(browser, "aoi", "elsewhere")
            segments = browser.find_elements(By.CSS_SELECTOR, "#timeline .seg")
            assert [s.get_attribute("data-reason") for s in segments] == ["gaze", ""]
            thumb = element(browser, "#page-thumb")
            assert thumb.get_attribute("data-page") == "2"
            assert str(thumb.get_attribute("src")).endswith(
                f"/console/scenario/{daemon.console.view.scenario_key}/p2.html"
            )
            browser.switch_to.frame(thumb)
            assert browser.find_element(By.TAG_NAME, "body").text == "page 2"
            browser.switch_to.default_content()
            # The values live: the watchdog counts down, the health is the daemon's.
            before = number(wait_text(browser, "watchdog-s", lambda t: t != NONE))
            wait_text(browser, "watchdog-s", lambda t: t != NONE and number(t) < before - 0.5)
            fps = wait_text(browser, "fps", lambda t: bool(re.match(r"\d+\.\d in, \d+\.\d", t)))
            assert number(fps) > 0
            wait_text(browser, "inference-ms", lambda t: t != NONE and number(t) >= 0)
            wait_text(browser, "recording", "ok")
            wait_text(browser, "robot", "connected")
            wait_text(browser, "subscribers", lambda t: t.startswith("1 console"))
            # The key m marks the page on screen.
            element(browser, "body").send_keys("m")
            wait_text(browser, "reply", lambda t: t.startswith("mark: ok"))
            wait_for(browser, lambda: browser.find_elements(By.CSS_SELECTOR, "#timeline .mark"),
                     what="the mark on the timeline")  # fmt: skip
            # The robot drops: the console says so, and says it is back.
            reader.cancel()
            first.close()
            wait_text(browser, "robot", "away")
            second.start(url)
            loop.submit(participant(second, {3: "gaze"}))
            wait_text(browser, "robot", "connected", 20)
            wait_text(browser, "page", "3 of 3", 20)
            assert element(browser, "#page-thumb").get_attribute("data-page") == "3"
            wait_text(browser, "session", f"{session} (ended: finished)", 30)
            segments = browser.find_elements(By.CSS_SELECTOR, "#timeline .seg")
            assert [s.get_attribute("data-reason") for s in segments] == [
                "gaze",
                "timeout",
                "gaze",
            ]
            assert js_errors(browser) == []
    finally:
        first.close()
        second.close()


def file_config(tmp_path: Path) -> Config:
    """The file adapter on a looped folder of frames the brightness model reads as a look
    at the robot's face: gaze pages time out, button pages wait."""
    folder = tmp_path / "frames"
    folder.mkdir()
    frame = grey_frames(FACE_GREY)[0]
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), np.ascontiguousarray(frame))
    return live_config(
        tmp_path,
        "tcp://127.0.0.1:1",
        2,
        "robot.adapter=file",
        f"robot.video={json.dumps(str(folder))}",
        "robot.pace=fixed",
        "robot.rate_hz=10",
        "robot.loop=true",
        *CALIBRATION,
    )


def test_start_mark_stop_and_the_calibration_check_by_clicks_across_sessions(
    tmp_path: Path, browser: Any
) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    def click(button: str, says: str, timeout_s: float = 10.0) -> str:
        element(browser, f"#{button}").click()
        return wait_text(browser, "reply", lambda t: t.startswith(says), timeout_s)

    with serving_daemon(file_config(tmp_path)) as (daemon, _):
        assert daemon.console is not None
        browser.get(daemon.console.url)
        wait_text(browser, "session", "no session yet")
        wait_text(browser, "robot", "connected")
        wait_text(browser, "fps", lambda t: t.startswith("10.0 in") or t[:1].isdigit())
        field = element(browser, "#start-participant")
        field.clear()
        field.send_keys("p07")
        Select(element(browser, "#start-condition")).select_by_value("button")
        click("start-button", "start: ok")
        wait_text(browser, "session", lambda t: t.endswith("-p07-button"))
        wait_text(browser, "condition", "button")
        wait_text(browser, "page", "1 of 2")
        # In button mode the detector runs in shadow, and the state panel says so.
        wait_text(browser, "state-label", "shadow detector")
        wait_text(browser, "why-text", lambda t: t.startswith("shadow detector idle: "))
        browser.save_screenshot(str(tmp_path / "console-button.png"))
        wait_for(browser, lambda: element(browser, "#page-thumb").get_attribute("data-page") == "1",
                 what="the thumbnail of page 1")  # fmt: skip
        click("mark-button", "mark: ok")
        click("stop-button", "stop: ok")
        wait_text(browser, "session", lambda t: t.endswith("(ended: stopped)"))
        # Stopped: the state says the session ended and why, the detector's line no state.
        wait_text(browser, "state", "ended (stopped)")
        wait_text(browser, "why-text", "no state (the session ended: stopped)")
        browser.save_screenshot(str(tmp_path / "console-stopped.png"))
        click("stop-button", "stop: refused: no session is running")
        # A second session: the console follows it from its start.
        Select(element(browser, "#start-condition")).select_by_value("gaze")
        click("start-button", "start: ok")
        wait_text(browser, "session", lambda t: t.endswith("-p07-gaze"))
        wait_text(browser, "session", lambda t: t.endswith("(ended: finished)"), 20)
        segments = browser.find_elements(By.CSS_SELECTOR, "#timeline .seg")
        assert [s.get_attribute("data-reason") for s in segments] == ["timeout", "timeout"]
        # The calibration check, between sessions; its reply and its result both shown.
        click("calibrate-button", "calibrate: ok", 20)
        wait_text(browser, "calibration", lambda t: t.startswith("p07: finished"))
        assert [s.end_reason for s in daemon.finished_sessions] == ["stopped", "finished"]
        assert js_errors(browser) == []


@pytest.mark.needs_qi  # the daemon's robot is Pepper, whose adapter imports qi to connect
async def test_console_off_serves_nothing(tmp_path: Path) -> None:
    port = free_port()
    settings = ("console.enabled=false", f'console.listen="127.0.0.1:{port}"')
    daemon = Daemon(live_config(tmp_path, "tcp://127.0.0.1:1", 1, *settings))
    task = asyncio.create_task(daemon.run())
    try:
        await until(lambda: daemon.ready.is_set() or task.done(), 20)
        assert daemon.console is None
        with pytest.raises(ConnectionRefusedError):
            await asyncio.open_connection("127.0.0.1", port)
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)


@pytest.mark.needs_qi
def test_a_console_beyond_loopback_takes_its_token_and_its_thumbnail_shows_images(
    tmp_path: Path, browser: Any
) -> None:
    robot = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    robot.start("tcp://127.0.0.1:0")
    token = "a-token-of-the-test-0123456789"
    (tmp_path / "token").write_text(token + "\n")
    (tmp_path / "token").chmod(0o600)
    guarded = [
        'console.listen="0.0.0.0:0"',
        f"console.token_file={json.dumps(str(tmp_path / 'token'))}",
    ]
    config = live_config(tmp_path, robot.url, 2, *guarded, timeouts={1: 30.0})
    # Page 1 with an image: the thumbnail's sandboxed frame sends no cookie for it.
    scenario = tmp_path / "scenario"
    (scenario / "dot.svg").write_text(
        '<svg xmlns="http://www.w3.org/2000/svg" width="40" height="30"><rect width="40" '
        'height="30"/></svg>'
    )
    (scenario / "p1.html").write_text('<html><body><p>page 1</p><img id="dot" src="dot.svg">')
    try:
        with serving_daemon(config) as (daemon, loop):
            loop.run(start_session(daemon.control.endpoint, participant="p07"))
            assert daemon.console is not None
            browser.get(daemon.console.url)
            assert "needs its token" in element(browser, "body").text
            browser.get(f"{daemon.console.url}?token={token}")
            wait_text(browser, "page", "1 of 2")
            assert "token" not in browser.current_url  # kept as a cookie instead
            browser.switch_to.frame(element(browser, "#page-thumb"))
            width = wait_for(
                browser,
                lambda: browser.execute_script(
                    "var i = document.getElementById('dot');"
                    "return i && i.complete ? i.naturalWidth : null"
                ),
                what="the page's image loaded in the thumbnail",
            )
            assert width == 40
            browser.switch_to.default_content()
            assert js_errors(browser) == []
    finally:
        robot.close()


def test_a_lost_daemon_leaves_no_live_value_on_the_console(tmp_path: Path, browser: Any) -> None:
    from selenium.webdriver.common.by import By

    with LoopThread() as loop:
        daemon = Daemon(file_config(tmp_path))
        running = loop.submit(daemon.run())
        loop.run(until(lambda: daemon.ready.is_set() or running.done(), 20))
        assert daemon.console is not None
        browser.get(daemon.console.url)
        wait_text(browser, "link", "live")
        wait_text(browser, "robot", "connected")
        assert element(browser, "#robot").get_attribute("class") == "ok"
        wait_text(browser, "session", "no session yet")

        async def stop() -> None:
            daemon.request_stop()

        loop.run(stop())
        running.result(10)
    # Gone: the link says so, and the values it last sent are unknown, none of them green.
    wait_text(browser, "link", "no connection to gazed: retrying")
    for shown in ("robot", "recording", "fps", "session", "state", "page", "subscribers"):
        assert element(browser, f"#{shown}").text == NONE, shown
    assert browser.find_elements(By.CSS_SELECTOR, "td.ok, #state.engaged") == []
    assert "lost" in str(element(browser, "body").get_attribute("class"))
    assert not element(browser, "#preview").is_displayed()  # its last frame is not now's
    assert element(browser, "#preview-none").text == "no connection to gazed"
    browser.save_screenshot(str(tmp_path / "console-lost.png"))


@pytest.mark.needs_qi  # the robot that is away is a Pepper
def test_a_session_started_with_the_robot_away_says_it_waits_for_it(
    tmp_path: Path, browser: Any
) -> None:
    nobody = f"tcp://127.0.0.1:{free_port()}"
    with serving_daemon(live_config(tmp_path, nobody, 2)) as (daemon, _):
        assert daemon.console is not None
        browser.get(daemon.console.url)
        wait_text(browser, "robot", "away")
        # No frame yet: a placeholder, not a broken image.
        assert element(browser, "#preview-none").text == "no camera frame yet"
        assert not element(browser, "#preview").is_displayed()
        field = element(browser, "#start-participant")
        field.clear()
        field.send_keys("p01")
        element(browser, "#start-button").click()
        wait_text(browser, "reply", lambda t: t.startswith("start: ok"))
        assert 'robot "not connected: no camera frame yet"' in element(browser, "#reply").text
        wait_text(browser, "page", "waiting for the robot")
        # The time since the start counts without the robot's clock.
        wait_text(browser, "elapsed", lambda t: t.endswith(" s") and number(t) > 0)
        browser.save_screenshot(str(tmp_path / "console-robot-away.png"))
        assert js_errors(browser) == []
