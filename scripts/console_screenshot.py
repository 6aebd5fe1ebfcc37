"""A screenshot of the real console mid-session, for docs/console.md and the README.

Runs ``gazed demo`` (a process of its own, on its default ports: 8081 for the console),
waits for the console's URL among the lines it prints first, opens the console in headless
Chromium with a 1400x1000 page (Selenium, through Debian's chromedriver: tests/support/browser.py),
waits until page ``--page`` is on the tablet and then ``--settle-s`` more (the gaze plot and
the strip chart fill up), saves the screenshot and stops the demo.

    .venv/bin/python scripts/console_screenshot.py [--out docs/console.png] [--page 3]
"""

from __future__ import annotations

import argparse
import queue
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # the browser of tests/support

from tests.support.browser import WINDOW, chromium, js_errors, wait_text  # noqa: E402

CONSOLE_LINE = re.compile(r"the console, in a browser: (http://\S+/console)")
URL_WAIT_S = 60.0
DEMO_STOP_S = 10.0


def console_url(lines: queue.Queue[str | None], demo: subprocess.Popen[str]) -> str:
    """The console's URL, from the demo's "where to look" lines."""
    deadline = time.monotonic() + URL_WAIT_S
    seen: list[str] = []
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=0.5)
        except queue.Empty:
            continue
        if line is None:
            break
        seen.append(line)
        found = CONSOLE_LINE.search(line)
        if found:
            return found.group(1)
    demo.kill()
    raise SystemExit(
        "console_screenshot: gazed demo printed no console URL:\n" + "\n".join(seen[-20:])
    )


def stop(demo: subprocess.Popen[str]) -> None:
    """SIGTERM (a clean stop), kill -9 when it is not over in time."""
    if demo.poll() is None:
        demo.send_signal(signal.SIGTERM)
        try:
            demo.wait(DEMO_STOP_S)
        except subprocess.TimeoutExpired:
            demo.kill()
            demo.wait()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "console.png")
    parser.add_argument("--page", type=int, default=3, help="the page on screen (3)")
    parser.add_argument("--settle-s", type=float, default=2.5, help="then wait (2.5 s)")
    parser.add_argument("--reading-s", type=float, default=6.0, help="the demo's (6)")
    args = parser.parse_args(argv)
    if args.page < 1 or args.settle_s < 0 or args.reading_s <= 0:
        parser.error("--page must be at least 1, --settle-s at least 0, --reading-s above 0")
    command = [sys.executable, "-u", "-m", "gazed", "demo", "--reading-s", str(args.reading_s)]
    demo = subprocess.Popen(  # nosec B603
        command,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def read() -> None:
        assert demo.stdout is not None
        for line in demo.stdout:
            lines.put(line.rstrip())
        lines.put(None)

    threading.Thread(target=read, name="demo-out", daemon=True).start()
    try:
        url = console_url(lines, demo)
        with tempfile.TemporaryDirectory(prefix="gazed-screenshot-") as profile:
            try:
                with chromium(Path(profile)) as driver:
                    # The page itself at 1400x1000: the window's size would include the
                    # browser's own bars.
                    width, height = WINDOW
                    metrics = {"width": width, "height": height, "deviceScaleFactor": 1}
                    driver.execute_cdp_cmd(
                        "Emulation.setDeviceMetricsOverride", {**metrics, "mobile": False}
                    )
                    driver.get(url)
                    wait_text(driver, "link", "live", 20)
                    wait_text(driver, "page", lambda t: t.startswith(f"{args.page} of"), 120)
                    time.sleep(args.settle_s)
                    args.out.parent.mkdir(parents=True, exist_ok=True)
                    if not driver.save_screenshot(str(args.out)):
                        raise SystemExit(f"console_screenshot: could not write {args.out}")
                    errors = js_errors(driver)
            except pytest.skip.Exception as why:
                raise SystemExit(f"console_screenshot: {why}") from None
    finally:
        stop(demo)
    print(f"wrote {args.out} ({url}, page {args.page})")
    for error in errors:
        print(f"the console logged a JavaScript error: {error}")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
