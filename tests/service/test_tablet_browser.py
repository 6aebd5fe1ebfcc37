"""Pepper's tablet pages in a real browser: the button in button mode, /tablet following the
session, the calibration target; chromium runs the pages' ES5 as the tablet would."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from gazed.service.scenario_folder import load_scenario
from gazed.service.web.tablet import PageServer, TabletState
from tests.support.browser import LoopThread, element, js_errors, wait_for, wait_text
from tests.support.live import write_scenario

if TYPE_CHECKING:
    from selenium.webdriver.chrome.webdriver import WebDriver


@dataclass
class Tablet:
    """A page server on loopback, on a loop of its own; ``state`` is what it says is on
    screen (the test changes it), ``pressed`` the presses it handed on."""

    state: TabletState = field(default_factory=lambda: TabletState("s", 0, button=False))
    pressed: list[int] = field(default_factory=list)
    failing: bool = False
    """Whether a press fails in the server (answered 500)."""
    server: PageServer = field(init=False)

    def press(self, page: int) -> bool:
        if self.failing:
            raise RuntimeError("the test's press fails")
        self.pressed.append(page)
        return True


@pytest.fixture
def tablet(tmp_path: Path) -> Iterator[Tablet]:
    scenario = load_scenario(write_scenario(tmp_path / "scenario", 3))
    rig = Tablet()

    async def start() -> None:
        rig.server = PageServer(scenario, state=lambda: rig.state, press=rig.press)
        await rig.server.start("127.0.0.1:0")

    with LoopThread() as loop:
        loop.run(start())
        try:
            yield rig
        finally:
            loop.run(rig.server.close())


def _body(driver: WebDriver) -> str:
    return element(driver, "body").text


def test_the_button_posts_the_press_once(browser: WebDriver, tablet: Tablet) -> None:
    tablet.state = TabletState("s", 2, button=True)
    browser.get(tablet.server.page_url(tablet.server.scenario.pages[1], button=True))
    wait_text(browser, "gazed-button", "Done")
    button = element(browser, "#gazed-button button")
    assert button.is_displayed()
    button.click()
    wait_for(browser, lambda: tablet.pressed, what="the press to reach the page server")
    assert tablet.pressed == [2]
    assert not button.is_displayed()  # pressed: the button goes
    assert _body(browser) == "page 2"

    # The same page again (the tablet reloaded it): its press is refused, once, never
    # handed on, and the page goes on showing its text.
    browser.refresh()
    element(browser, "#gazed-button button").click()
    wait_for(browser, lambda: tablet.server.refused_presses == 1, what="the second press refused")
    assert tablet.pressed == [2]
    assert _body(browser) == "page 2"
    assert js_errors(browser) == []


def test_gaze_mode_pages_have_no_button(browser: WebDriver, tablet: Tablet) -> None:
    tablet.state = TabletState("s", 1, button=False)
    browser.get(tablet.server.page_url(tablet.server.scenario.pages[0], button=False))
    assert _body(browser) == "page 1"
    assert "gazed-button" not in browser.page_source
    assert js_errors(browser) == []


def test_the_tablet_follows_the_session(browser: WebDriver, tablet: Tablet, tmp_path: Path) -> None:
    tablet_shots = tmp_path
    browser.get(tablet.server.tablet_url())
    frame = element(browser, "#page")

    def shows(suffix: str, text: str | None) -> None:
        wait_for(
            browser,
            lambda: str(frame.get_attribute("src")).endswith(suffix),
            what=f"/tablet showing {suffix}",
        )
        if text is not None:
            browser.switch_to.frame(frame)
            wait_for(browser, lambda: _body(browser) == text, what=f"the frame showing {text!r}")
            browser.switch_to.default_content()

    tablet.state = TabletState("s", 1, button=False)
    shows("/scenario/p1.html?page=1", "page 1")
    tablet.state = TabletState("s", 3, button=False)
    shows("/scenario/p3.html?page=3", "page 3")
    # The calibration check: its instruction, then its dot with what the robot asks.
    eyes, dot = "Please look at my eyes.", "Now please look at the dot."
    tablet.state = TabletState("", 0, button=False, check=eyes)
    shows("/calibration/look", eyes)
    browser.save_screenshot(str(tablet_shots / "tablet-check-eyes.png"))
    tablet.state = TabletState("", 0, button=False, target=True, check=dot)
    shows("/calibration/target", dot)
    browser.switch_to.frame(frame)
    assert element(browser, "#dot").is_displayed()
    browser.switch_to.default_content()
    browser.save_screenshot(str(tablet_shots / "tablet-check-dot.png"))
    tablet.state = TabletState("", 0, button=False)
    shows("about:blank", None)

    # Button mode in the follower (webcam mode): the button inside the frame posts the
    # session's press, with the session's key, not the screen's.
    tablet.server.new_token()
    tablet.state = TabletState("t", 2, button=True)
    shows("/scenario/p2.html?page=2", "page 2\nDone")
    browser.switch_to.frame(frame)
    element(browser, "#gazed-button button").click()
    wait_for(browser, lambda: tablet.pressed, what="the press from inside /tablet")
    browser.switch_to.default_content()
    assert tablet.pressed == [2]
    assert js_errors(browser) == []


def test_the_calibration_target_is_a_dot_in_the_middle(browser: WebDriver, tablet: Tablet) -> None:
    browser.get(tablet.server.target_url())
    dot = element(browser, "#dot")
    assert dot.is_displayed()
    assert dot.value_of_css_property("background-color") == "rgba(209, 36, 47, 1)"
    width, height = browser.execute_script("return [window.innerWidth, window.innerHeight]")
    for box in (dot, element(browser, "#dot div")):
        rect = box.rect
        assert abs(rect["x"] + rect["width"] / 2 - width / 2) <= 1
        assert abs(rect["y"] + rect["height"] / 2 - height / 2) <= 1
    assert (dot.rect["width"], dot.rect["height"]) == (64, 64)
    assert js_errors(browser) == []


def test_a_press_that_fails_in_the_server_brings_the_button_back(
    browser: WebDriver, tablet: Tablet
) -> None:
    tablet.state = TabletState("s", 1, button=True)
    tablet.failing = True
    browser.get(tablet.server.page_url(tablet.server.scenario.pages[0], button=True))
    button = element(browser, "#gazed-button button")
    button.click()
    wait_for(browser, button.is_displayed, what="the button back after a 500")
    tablet.failing = False
    button.click()
    wait_for(browser, lambda: tablet.pressed, what="the second press to reach the page server")
    assert tablet.pressed == [1]
    assert not button.is_displayed()


@pytest.mark.parametrize("size", [(1280, 800), (1280, 600), (800, 500)])
def test_the_button_never_covers_the_pages_text(
    browser: WebDriver, tablet: Tablet, tmp_path: Path, size: tuple[int, int]
) -> None:
    # A page longer than the window: a webcam setup's browser is shorter than Pepper's 800 px.
    lines = "".join(f"<p class=line>line {k} of the page's text</p>" for k in range(1, 31))
    (tmp_path / "scenario" / "p2.html").write_text(f"<html><body>{lines}</body></html>")
    tablet.state = TabletState("s", 2, button=True)
    browser.set_window_size(*size)
    browser.get(tablet.server.page_url(tablet.server.scenario.pages[1], button=True))
    wait_text(browser, "gazed-button", "Done")
    # Scrolled to its end, every line is above the button, none under it.
    browser.execute_script("window.scrollTo(0, document.documentElement.scrollHeight)")
    button = browser.execute_script(
        "return document.querySelector('#gazed-button button').getBoundingClientRect().top"
    )
    last = browser.execute_script(
        "var all = document.querySelectorAll('p.line');"
        "return all[all.length - 1].getBoundingClientRect().bottom"
    )
    height = browser.execute_script("return window.innerHeight")
    assert last <= button < height, (last, button, height)
    browser.save_screenshot(str(tmp_path / f"button-{size[0]}x{size[1]}.png"))
    assert js_errors(browser) == []
