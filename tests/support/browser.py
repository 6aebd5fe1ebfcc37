"""Real-browser tests: Debian's chromium driven by Selenium through Debian's chromedriver.

The ``browser`` fixture (tests/conftest.py) yields a :func:`chromium` driver; a test that
serves pages from asyncio runs its server on a :class:`LoopThread`, since every Selenium
call blocks the thread it is made on. ``.ci/run`` installs chromium and chromedriver when
they are missing; without them, or without Selenium, the browser tests skip and say why.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import threading
from collections.abc import Callable, Coroutine, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import pytest

if TYPE_CHECKING:
    from selenium.webdriver.chrome.webdriver import WebDriver
    from selenium.webdriver.remote.webelement import WebElement

CHROMIUM = Path("/usr/bin/chromium")
CHROMEDRIVER = Path("/usr/bin/chromedriver")
WINDOW = (1400, 1000)
NO_BROWSER = "no browser: apt-get install chromium chromium-driver"

# The machines that run the tests have no way out: without these, chromium keeps calling
# home (updates, sync, QUIC probes) and floods the log with refused connections.
FLAGS = (
    "--headless=new",
    "--no-sandbox",  # CI runs as root, where chromium's sandbox refuses to start
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    f"--window-size={WINDOW[0]},{WINDOW[1]}",
)

T = TypeVar("T")


@contextlib.contextmanager
def chromium(profile: Path) -> Iterator[WebDriver]:
    """A headless chromium with a fresh profile in ``profile``, its browser log kept (see
    :func:`js_errors`); the test skips, saying what to install, when chromium, chromedriver
    or Selenium is missing."""
    missing = [str(p) for p in (CHROMIUM, CHROMEDRIVER) if not p.is_file()]
    if missing:
        pytest.skip(f"{NO_BROWSER} ({', '.join(missing)} missing)")
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("no browser: selenium is not installed (pip install -e '.[dev]')")
    # With the driver's path given, Selenium skips Selenium Manager: nothing is downloaded.
    options = webdriver.ChromeOptions()
    options.binary_location = str(CHROMIUM)
    for flag in FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    # A chromium that is installed but does not start is a failure, not a skip: CI would
    # otherwise pass without ever having run a browser test.
    driver = webdriver.Chrome(service=Service(executable_path=str(CHROMEDRIVER)), options=options)
    try:
        driver.set_window_size(*WINDOW)
        yield driver
    finally:
        driver.quit()


def wait_for(
    driver: WebDriver, condition: Callable[[], T], timeout_s: float = 10.0, *, what: str
) -> T:
    """``condition()``'s first truthy value, polled; an AssertionError naming ``what`` when
    none comes within ``timeout_s``."""
    from selenium.common.exceptions import TimeoutException
    from selenium.webdriver.support.ui import WebDriverWait

    try:
        value: T = WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(
            lambda _: condition()
        )
    except TimeoutException:
        raise AssertionError(f"not within {timeout_s} s: {what}") from None
    return value


def wait_text(
    driver: WebDriver,
    element_id: str,
    expected: str | Callable[[str], bool],
    timeout_s: float = 10.0,
) -> str:
    """The text of the element ``element_id`` once it is ``expected`` (or ``expected(text)``
    is true); an AssertionError with the last text seen when that does not happen within
    ``timeout_s``."""
    from selenium.common.exceptions import (
        NoSuchElementException,
        StaleElementReferenceException,
        TimeoutException,
    )
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    seen: list[str] = []

    def matches(_: object) -> bool:
        try:
            text = driver.find_element(By.ID, element_id).text
        except (NoSuchElementException, StaleElementReferenceException):
            return False  # not (or no longer) on the page: a live page redraws
        seen[:] = [text]
        return text == expected if isinstance(expected, str) else expected(text)

    try:
        WebDriverWait(driver, timeout_s, poll_frequency=0.05).until(matches)
    except TimeoutException:
        last = repr(seen[0]) if seen else "no such element"
        raise AssertionError(
            f"#{element_id} not {expected!r} within {timeout_s} s; last seen: {last}"
        ) from None
    return seen[0]


def element(driver: WebDriver, css: str) -> WebElement:
    """The first element that matches the CSS selector ``css`` (NoSuchElementException
    without one)."""
    from selenium.webdriver.common.by import By

    return driver.find_element(By.CSS_SELECTOR, css)


def js_errors(driver: WebDriver) -> list[str]:
    """The JavaScript errors logged since the last call: uncaught exceptions and
    ``console.error``. Failed requests (a 409 the page expects, say) are left out."""
    # Selenium leaves get_log unannotated.
    entries: list[dict[str, Any]] = driver.get_log("browser")  # type: ignore[no-untyped-call]
    return [
        str(entry["message"])
        for entry in entries
        if entry.get("level") == "SEVERE" and entry.get("source") in {"javascript", "console-api"}
    ]


class LoopThread:
    """An asyncio event loop in a thread of its own, for the servers a browser test talks
    to: the test's thread blocks in Selenium while they serve."""

    def __init__(self) -> None:
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(
            target=self._loop.run_forever, name="browser-test-loop", daemon=True
        )
        self._thread.start()

    def run(self, coroutine: Coroutine[Any, Any, T], timeout_s: float = 30.0) -> T:
        """Run ``coroutine`` on the loop; its result, or its exception, here."""
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result(timeout_s)

    def submit(self, coroutine: Coroutine[Any, Any, T]) -> concurrent.futures.Future[T]:
        """Start ``coroutine`` on the loop and return at once (a daemon that serves while
        the test drives the browser)."""
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop)

    def close(self) -> None:
        """Stop the loop and its thread (after the servers on it are closed)."""
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=10)
        self._loop.close()

    def __enter__(self) -> LoopThread:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
