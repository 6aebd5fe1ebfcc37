"""What one open console adds to the daemon's CPU at 10 Hz, and what a frozen tab does.

``gazed run`` runs as a process on the file adapter: 640x480 PNG frames, 10 Hz, looped,
through the brightness ONNX model of ``tests/support/models.py``. That model is tiny, so the
daemon's own CPU is mostly the pipeline, events, recording and console, and the console's
*share* is an upper bound; its points of one core do not depend on the model. A session
runs the whole time (``scenario.autostart``, hour-long pages); the sockets are on port 0,
the console on a free port picked here.

The daemon process's CPU (utime + stime in ``/proc/PID/stat``) and, apart, its events relay
child's, over windows of ``--window-s`` seconds; each round interleaves three kinds, so that
a noisy shared machine hits them alike:

- ``none``: no console open (one headless Chromium stays open throughout, on about:blank,
  so that the browser's own load is the same in every window);
- ``console``: that Chromium on ``/console``, live and rendering;
- ``frozen``: no browser, but a client of ``/console/ws`` with a small receive buffer (the
  handshake by hand, on a raw socket) that never reads: the processed frame rate (``gaze``
  events on the events socket) against ``none``; whether the daemon closed it (its side in
  ``/proc/net/tcp``), and whether by its own cut-off (its send timeout or its heartbeat:
  "a console stopped reading" or "... answering").

The added CPU is each round's ``console`` minus the same round's ``none``: the median and
the spread (min to max) over the rounds, in points of one core and as a share of the
daemon's own CPU without a console.

    .venv/bin/python scripts/bench_console.py [--window-s 20] [--rounds 3] [--json]

Without chromium, chromedriver or Selenium the ``console`` windows are left out, and the
report says why.
"""

from __future__ import annotations

import argparse
import base64
import contextlib
import json
import os
import secrets
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import pytest
import zmq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests/support: the brightness model, the browser

from gazed.config import load_config, to_toml  # noqa: E402
from gazed.service.bus.events import decode  # noqa: E402
from tests.support.browser import chromium, wait_text  # noqa: E402
from tests.support.models import write_brightness_model  # noqa: E402
from tests.support.streams import free_port  # noqa: E402

if TYPE_CHECKING:
    from selenium.webdriver.chrome.webdriver import WebDriver

RATE_HZ = 10
KINDS = ("none", "console", "frozen")
CUT_OFF = ("a console stopped reading", "a console stopped answering")
"""The daemon's log lines when it cuts a console off: its send timeout, its heartbeat."""
START_S = 60.0  # the daemon's start: the model, the relay, the sockets
FROZEN_RCVBUF = 4096
TCP_ESTABLISHED = "01"  # the state column of /proc/net/tcp
POLL_S = 0.25


def write_frames(folder: Path, count: int = 8) -> Path:
    """``count`` 640x480 frames of dark noise: the brightness model sees the robot's face
    (an idle detector, no advance), and the preview's JPEG has texture to encode."""
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(count):
        frame = np.clip(rng.normal(30, 8, (480, 640, 3)), 0, 255).astype(np.uint8)
        cv2.circle(frame, (320 + 10 * i, 220), 90, (45, 45, 45), -1)
        cv2.imwrite(str(folder / f"{i:02d}.png"), frame)
    return folder


def cpu_s(pid: int) -> float:
    """The process's user + system CPU seconds so far (its threads, not its children)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2 :].split()  # the name may hold spaces
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class GazedRun:
    """``gazed run`` as a process; its JSON log lines are read as they come."""

    def __init__(self, folder: Path, console_port: int) -> None:
        model = write_brightness_model(folder / "brightness.onnx")
        frames = write_frames(folder / "frames")
        settings = [
            "robot.adapter=file",
            f"robot.video={json.dumps(str(frames))}",
            "robot.pace=fixed",
            f"robot.rate_hz={RATE_HZ}",
            "robot.loop=true",
            f"model.path={json.dumps(str(model))}",
            "face.detector=none",
            "scenario.autostart=true",
            'scenario.participant="bench"',
            "scenario.timeout_s=3600",
            'events.pub="tcp://127.0.0.1:0"',
            'events.control="tcp://127.0.0.1:0"',
            'pages.listen="127.0.0.1:0"',
            f"recording.dir={json.dumps(str(folder / 'recordings'))}",
            'logging.format="json"',
        ]
        config = folder / "gazed.toml"
        config.write_text(to_toml(load_config(overrides=settings)))
        listen = f'console.listen="127.0.0.1:{console_port}"'
        command = [sys.executable, "-m", "gazed", "run", "--config", str(config), "--set", listen]
        self.process = subprocess.Popen(  # nosec B603
            command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        self.ready: dict[str, Any] = {}
        self.cut_offs: list[float] = []  # time.monotonic() of each cut-off line
        self.tail: list[str] = []
        self._up = threading.Event()
        self._reader = threading.Thread(target=self._read, name="gazed-log", daemon=True)
        self._reader.start()
        if not self._up.wait(START_S) or not self.ready:
            self.stop()
            raise RuntimeError("gazed run did not get ready:\n" + "\n".join(self.tail[-20:]))

    def _read(self) -> None:
        assert self.process.stderr is not None
        for line in self.process.stderr:
            self.tail = [*self.tail[-50:], line.rstrip()]
            try:
                entry = json.loads(line)
            except json.JSONDecodeError:
                continue
            if entry.get("event") == "ready":
                self.ready = entry
                self._up.set()
            elif str(entry.get("event", "")).startswith(CUT_OFF):
                self.cut_offs.append(time.monotonic())
        self._up.set()  # it ended

    def relay(self) -> int | None:
        """The events relay's process id (the daemon's one child), None between two."""
        found: list[int] = []
        for task in Path(f"/proc/{self.process.pid}/task").iterdir():
            with contextlib.suppress(OSError):  # a thread that ended meanwhile
                found += [int(c) for c in (task / "children").read_text().split()]
        return found[0] if found else None

    def stop(self) -> None:
        """SIGTERM, and kill -9 when it has not ended within 10 s."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(10)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._reader.join(5)  # the log read to its end
        if self.process.stderr is not None:
            self.process.stderr.close()


class Events:
    """A subscriber in a thread: counts the ``gaze`` events, keeps the ``health`` ones."""

    def __init__(self, endpoint: str) -> None:
        self.gaze = 0
        self.health: list[tuple[float, dict[str, Any]]] = []  # (received, payload)
        self._stop = threading.Event()
        self._context = zmq.Context()
        self._socket = self._context.socket(zmq.SUB)
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.setsockopt(zmq.SUBSCRIBE, b"")
        self._socket.connect(endpoint)
        self._thread = threading.Thread(target=self._run, name="events", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if not self._socket.poll(100):
                continue
            topic, payload = decode(self._socket.recv_multipart())
            if topic == "gaze":
                self.gaze += 1
            elif topic == "health":
                self.health.append((time.monotonic(), payload))

    def close(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(5)
        self._socket.close()
        self._context.term()


class Frozen:
    """A WebSocket client of ``/console/ws`` that reads the handshake's answer and then
    nothing, with a small receive buffer (set before connecting): the daemon's sends back
    up at once. :meth:`poll` watches the daemon's side of it in ``/proc/net/tcp``."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.client = socket.socket()
        self.client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, FROZEN_RCVBUF)
        self.client.connect(("127.0.0.1", port))
        self.connected = time.monotonic()
        self.closed_after_s: float | None = None  # the daemon's side left ESTABLISHED
        self.queued_max = 0  # bytes the daemon's side had sent and not seen taken

    def handshake(self) -> None:
        """The upgrade request, and its answer read byte by byte: no frame is taken."""
        key = base64.b64encode(secrets.token_bytes(16)).decode()
        self.client.sendall(
            (
                f"GET /console/ws HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\n"
                f"Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\n\r\n"
            ).encode()
        )
        answer = b""
        while b"\r\n\r\n" not in answer:
            byte = self.client.recv(1)
            if not byte:
                raise RuntimeError("the console closed the frozen client's handshake")
            answer += byte
        if not answer.startswith(b"HTTP/1.1 101"):
            raise RuntimeError(f"the console refused a WebSocket: {answer.splitlines()[0]!r}")

    def poll(self) -> None:
        """The daemon's side of the connection: its state and its send queue."""
        ours = f"0100007F:{self.client.getsockname()[1]:04X}"
        theirs = f"0100007F:{self.port:04X}"
        for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
            fields = line.split()
            if fields[1] == theirs and fields[2] == ours:
                self.queued_max = max(self.queued_max, int(fields[4].split(":")[0], 16))
                if fields[3] == TCP_ESTABLISHED:
                    return
                break
        if self.closed_after_s is None:  # closing, or gone
            self.closed_after_s = round(time.monotonic() - self.connected, 1)


def open_console(driver: WebDriver, url: str) -> None:
    """Navigate to the console and wait until it is live and showing frame rates."""
    driver.get(url)
    wait_text(driver, "link", "live", 20)
    wait_text(driver, "fps", lambda text: "processed" in text, 20)


def window(
    run: GazedRun, events: Events, kind: str, seconds: float, poll: Callable[[], None] | None
) -> dict[str, Any]:
    """One window's CPU and frame rates; ``poll`` is called every :data:`POLL_S`."""
    relay = run.relay()
    started = time.monotonic()
    cpu0, gaze0 = cpu_s(run.process.pid), events.gaze
    relay0 = None if relay is None else cpu_s(relay)
    while (left := started + seconds - time.monotonic()) > 0:
        time.sleep(min(POLL_S, left))
        if poll is not None:
            poll()
    ended = time.monotonic()
    cpu1, gaze1 = cpu_s(run.process.pid), events.gaze
    relay_pct = None  # also when the relay was started again meanwhile: another process
    if relay is not None and relay0 is not None and relay == run.relay():
        relay_pct = 100 * (cpu_s(relay) - relay0) / (ended - started)
    health = [(t, p) for t, p in events.health if started <= t <= ended]
    fps_in = None
    if len(health) >= 2:
        (_, first), (_, last) = health[0], health[-1]
        if last["t"] > first["t"]:
            fps_in = (last["frames_in"] - first["frames_in"]) / (last["t"] - first["t"])
    return {
        "kind": kind,
        "seconds": round(ended - started, 2),
        "daemon_cpu_pct": 100 * (cpu1 - cpu0) / (ended - started),
        "relay_cpu_pct": relay_pct,
        "fps_processed": (gaze1 - gaze0) / (ended - started),
        "fps_in": fps_in,
        "skipped": health[-1][1]["frames_skipped"] if health else None,
    }


def bench(window_s: float, rounds: int, browser: bool = True) -> dict[str, Any]:
    """Run the daemon and the windows; the report as a dict."""
    settle_s = min(2.0, max(0.5, window_s / 5))  # a page opened or closed: let it pass
    report: dict[str, Any] = {"window_s": window_s, "rounds": rounds, "windows": []}
    with tempfile.TemporaryDirectory(prefix="gazed-bench-console-") as folder:
        port = free_port()
        url = f"http://127.0.0.1:{port}/console"
        run = GazedRun(Path(folder), port)
        events = Events(run.ready["events"])
        try:
            with contextlib.ExitStack() as stack:
                driver = None
                if browser:
                    try:
                        driver = stack.enter_context(chromium(Path(folder) / "profile"))
                    except pytest.skip.Exception as why:
                        report["browser"] = f"left out: {why}"
                else:
                    report["browser"] = "left out: --no-browser"
                time.sleep(max(settle_s, 2.0))  # the session under way, the subscriber joined
                for _ in range(rounds):
                    if driver is not None:
                        driver.get("about:blank")
                    time.sleep(settle_s)
                    report["windows"].append(window(run, events, "none", window_s, None))
                    if driver is not None:
                        open_console(driver, url)
                        time.sleep(settle_s)
                        report["windows"].append(window(run, events, "console", window_s, None))
                        driver.get("about:blank")
                    time.sleep(settle_s)
                    cuts = len(run.cut_offs)
                    frozen = Frozen(port)
                    with contextlib.closing(frozen.client):
                        frozen.handshake()
                        measured = window(run, events, "frozen", window_s, frozen.poll)
                    after = [round(t - frozen.connected, 1) for t in run.cut_offs[cuts:]]
                    measured["cut_off_after_s"] = after[0] if after else None
                    measured["closed_after_s"] = frozen.closed_after_s
                    measured["queued_max_bytes"] = frozen.queued_max
                    report["windows"].append(measured)
        finally:
            events.close()
            run.stop()
        report["daemon_exit_code"] = run.process.returncode
    report["summary"] = summary(report["windows"])
    return report


def _spread(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    return {"median": statistics.median(values), "min": min(values), "max": max(values)}


def summary(windows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per kind the median and spread of each measure; the added CPU of each round's
    console over the same round's none (points of one core, and % of that none)."""
    out: dict[str, Any] = {}
    for kind in KINDS:
        of_kind = [w for w in windows if w["kind"] == kind]
        out[kind] = {
            key: _spread([w[key] for w in of_kind if w.get(key) is not None])
            for key in ("daemon_cpu_pct", "relay_cpu_pct", "fps_processed", "fps_in")
        }
    frozen = [w for w in windows if w["kind"] == "frozen"]
    out["frozen"]["closed"] = sum(w["closed_after_s"] is not None for w in frozen)
    out["frozen"]["cut_off"] = sum(w["cut_off_after_s"] is not None for w in frozen)
    out["frozen"]["windows"] = len(frozen)
    pairs = zip(  # the rounds, in order
        [w for w in windows if w["kind"] == "none"],
        [w for w in windows if w["kind"] == "console"],
        strict=False,
    )
    added = [(c["daemon_cpu_pct"] - n["daemon_cpu_pct"], n["daemon_cpu_pct"]) for n, c in pairs]
    out["added_points"] = _spread([points for points, _ in added])
    out["added_share_pct"] = _spread([100 * points / base for points, base in added if base])
    return out


def table(report: dict[str, Any]) -> str:
    """The windows in order, each kind's median (min to max), and the verdict, as text."""

    def f(value: float | None, digits: int = 2) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [f"{'window':<8} {'daemon %':>9} {'relay %':>8} {'fps in':>7} {'processed':>9}"]
    for w in report["windows"]:
        line = (
            f"{w['kind']:<8} {f(w['daemon_cpu_pct']):>9} {f(w['relay_cpu_pct']):>8} "
            f"{f(w['fps_in'], 1):>7} {f(w['fps_processed'], 1):>9}"
        )
        if w["kind"] == "frozen":
            closed, cut = w["closed_after_s"], w["cut_off_after_s"]
            line += f"  {w['queued_max_bytes']} bytes queued at most, " + (
                "still open" if closed is None else f"closed by the daemon after {closed} s"
            )
            line += "" if cut is None else f" (its cut-off line after {cut} s)"
        lines.append(line)
    lines.append(f"median (min to max) of {report['window_s']} s windows, % of one core:")
    for kind in KINDS:
        cpu, fps = (
            report["summary"][kind]["daemon_cpu_pct"],
            report["summary"][kind]["fps_processed"],
        )
        if cpu is not None:
            lines.append(
                f"  {kind:<8} daemon {cpu['median']:.2f} ({cpu['min']:.2f} to {cpu['max']:.2f})"
                f", processed {fps['median']:.1f} fps ({fps['min']:.1f} to {fps['max']:.1f})"
            )
    if "browser" in report:
        lines.append(f"console windows {report['browser']}")
    return "\n".join([*lines, verdict(report["summary"])])


def verdict(s: dict[str, Any]) -> str:
    """One line: the added CPU, and what the frozen tab did to the pipeline."""
    frozen, none = s["frozen"], s["none"]["fps_processed"]
    frozen_part = (
        f"a frozen tab: {frozen['fps_processed']['median']:.1f} fps processed against "
        f"{none['median']:.1f} without, closed by the daemon in {frozen['closed']} of "
        f"{frozen['windows']} windows, by its own cut-off in {frozen['cut_off']}"
    )
    if s["added_points"] is None:
        return f"verdict: no console measured; {frozen_part}"
    added, share = s["added_points"], s["added_share_pct"]
    return (
        f"verdict: one console adds {added['median']:.2f} points of one core "
        f"({added['min']:.2f} to {added['max']:.2f}), {share['median']:.0f} % of the "
        f"daemon's own CPU ({share['min']:.0f} to {share['max']:.0f} %); {frozen_part}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--window-s", type=float, default=20.0, help="seconds a window (20)")
    parser.add_argument("--rounds", type=int, default=3, help="rounds of none/console/frozen (3)")
    parser.add_argument("--no-browser", action="store_true", help="leave the console out")
    parser.add_argument("--json", action="store_true", help="the report as one JSON object")
    args = parser.parse_args(argv)
    if args.window_s <= 0 or args.rounds < 1:
        parser.error("--window-s must be above 0 and --rounds at least 1")
    report = bench(args.window_s, args.rounds, browser=not args.no_browser)
    print(json.dumps(report, indent=2) if args.json else table(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
