"""The fixtures every test may use, and the ``needs_qi`` marker; the helpers are in
tests/support/."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import structlog

NEEDS_QI = "needs the pepper extra (qi)"
"""Why a test that needs ``qi`` skipped: the mock robot serves with it, the Pepper adapter
talks through it, and the README's test command installs it (the dev extra holds pepper)."""


def skip_without_qi() -> None:
    """Skip the test where ``qi`` cannot be imported: not installed (no wheel for this
    platform or Python), or installed and failing to load, which raises ImportError, not the
    ModuleNotFoundError that ``pytest.importorskip`` alone skips for."""
    pytest.importorskip("qi", reason=NEEDS_QI, exc_type=ImportError)


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"needs_qi: the test {NEEDS_QI}; it skips, saying so, without it"
    )


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    # Before the test's fixtures are set up: a fixture that starts the mock robot would
    # fail without qi rather than skip.
    if item.get_closest_marker("needs_qi") is not None:
        skip_without_qi()


@pytest.fixture
def robot() -> Iterator[Any]:
    """The mock robot on a free loopback port, showing dark frames (a look at its face);
    the test skips without qi."""
    from robot_adapters.mock_robot import MockRobot
    from tests.support.live import FPS
    from tests.support.models import FACE_GREY, grey_frames

    skip_without_qi()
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
