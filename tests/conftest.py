"""The fixtures every test may use; the helpers are in tests/support/."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import structlog


@pytest.fixture
def robot() -> Iterator[Any]:
    """The mock robot on a free loopback port, showing dark frames (a look at its face)."""
    from robot_adapters.mock_robot import MockRobot
    from tests.support.live import FPS, need_qi
    from tests.support.models import FACE_GREY, grey_frames

    need_qi()
    mock = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    mock.start("tcp://127.0.0.1:0")
    yield mock
    mock.close()


@pytest.fixture
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A headless chromium (a Selenium WebDriver, window 1400x1000) with a fresh profile;
    skips, saying what to install, without chromium, chromedriver or Selenium
    (tests/support/browser.py has the helpers)."""
    from tests.support.browser import chromium

    with chromium(tmp_path_factory.mktemp("chromium-profile")) as driver:
        yield driver


@pytest.fixture(autouse=True)
def _reset_structlog() -> Iterator[None]:
    yield
    structlog.reset_defaults()
