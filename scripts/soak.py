"""Soak: short sessions back to back on one daemon, a faulty robot, a hostile client.

One :class:`gazed.service.daemon.Daemon` serves ``--sessions`` (200) two-page sessions, each
started by a control ``start`` and awaited until its ``session`` event ends it, under
``ulimit -n 1024`` (:data:`NOFILE`, soft and hard, set on this process before the daemon
starts: its events relay inherits it). Before each session, the mock Pepper (a real ``qi``
server on loopback, watched by the simulated participant of :mod:`gazed.study.scripted`) is
started afresh at the same address, a reboot the daemon reconnects to, with the next of
:data:`FAULTS`. Page 1 can be read to its end (a gaze advance), page 2 times out first (the
watchdog); every :data:`BUTTON_EVERY`-th session is in button mode, the soak pressing with
the page's key (and pressing again when the press got no answer or a 5xx, as the page's
button comes back). The soak marks pages as an experimenter does, over the control socket.

Meanwhile a hostile client, in a process of its own (its memory and descriptors are not the
daemon's; started before the limit is lowered), floods the events socket with
subscriptions, the control socket with marks, oversized messages, garbage and strings that
are not UTF-8 (msgpack built by hand), the console's API with lone surrogates (JSON
``"\\ud800"``) in every field, the page server with reads and presses made without the
key, and every listener (pages, console, control, events) with :data:`IDLE_CONNECTIONS`
idle TCP connections at once, held :data:`IDLE_HOLD_S` then dropped, round after round.

Reported: RSS and descriptors of this process (the daemon runs in it) and the events
relay's RSS every :data:`SAMPLE_EVERY` sessions (with no idle connections held), with their
growth from session :data:`WARM_UP`, and the peaks of both processes' descriptors; how
sessions ended, per fault, and advanced; what the hostile client tried and got; the
daemon's health counters; every acknowledged mark looked up in its recording; each
recording replayed against its live run; the console's framing; and, at the end, a
``gazed run`` of its own signalled as a whole process group (:func:`group_signal`). Exit
code 1, one ``FAIL:`` line each, when a target fails: a session that did not finish by its
pages, an acknowledged mark not recorded, a press the soak did not make in a recording, a
replay that differs, growth over :data:`GROWTH_LIMIT_PCT` %, the daemon gone...

    .venv/bin/python scripts/soak.py [--sessions 200] [--json]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import errno
import http.client
import json
import multiprocessing
import os
import queue
import resource
import secrets
import signal
import socket
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import msgpack
import zmq

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests/support: the brightness model of the group's daemon

from gazed.cli.demo import synthetic_frames  # noqa: E402
from gazed.config import load_config  # noqa: E402
from gazed.logs import configure_logging  # noqa: E402
from gazed.record.reader import read_recording  # noqa: E402
from gazed.record.schema import Kind  # noqa: E402
from gazed.service.bus.control import PACES, request  # noqa: E402
from gazed.service.bus.events import Event  # noqa: E402
from gazed.service.bus.payloads import SessionEnded  # noqa: E402
from gazed.service.daemon import Daemon  # noqa: E402
from gazed.study.participant import Participant, Profile, Scene  # noqa: E402
from gazed.study.replay import live_events, replay_recording  # noqa: E402
from gazed.study.scripted import ParticipantEstimator, page_of  # noqa: E402
from robot_adapters.call_log import CallLog  # noqa: E402
from robot_adapters.mock_robot import Faults, MockRobot  # noqa: E402
from tests.support.group import signalled_group  # noqa: E402
from tests.support.models import FACE_GREY, grey_frames, write_brightness_model  # noqa: E402
from tests.support.streams import free_port  # noqa: E402

FAULTS: tuple[tuple[str, Faults], ...] = (  # each lets a session finish by its pages:
    ("none", Faults()),
    ("stall", Faults(stall_after_s=1.0)),  # during page 1: from then on only repeats
    ("wrong_size", Faults(wrong_size=True)),  # every frame refused: both pages time out
    ("clock_step", Faults(clock_step_after_s=1.0, clock_step_s=5.0)),  # over 2 s: a step
    ("close", Faults(close_after_s=1.0)),  # gone for RETURN_S, then back at the same address
)
RETURN_S = 0.5  # how long a robot that closed stays away
BUTTON_EVERY, PRESS_AFTER_S = 7, 0.8  # 7, not a multiple of len(FAULTS): meets every fault
SAMPLE_EVERY, WARM_UP, GROWTH_LIMIT_PCT = 10, 20, 5.0  # growth: from session WARM_UP on
SESSION_LIMIT_S, FPS, SUBSCRIPTIONS_PER_CONNECT, MARKS_PER_BURST = 60.0, 20, 20_000, 20
NOFILE = 1024  # a shell's usual `ulimit -n`: the daemon's budget (640) must fit under it
# More than the daemon may hold, on every listener at once, held past the pages' and the
# console's idle timeout (15 s) and the control socket's handshake timeout (3 s).
IDLE_CONNECTIONS, IDLE_HOLD_S, IDLE_PAUSE_S = 1100, 16.0, 1.0
LISTENERS = ("pages", "console", "control", "pub")
HOSTILE_NOFILE = len(LISTENERS) * IDLE_CONNECTIONS + 512  # and the other floods' sockets
MARK_EVERY_S, REQUEST_S, START_TRIES = 0.6, 2.0, 3  # the soak's own control requests
PEAK_EVERY_S = 0.2  # how often the descriptors are counted for their peaks
# About 1.5 s to read page 1 (the model reads 1 s at least): the gaze beats its timeout.
READER = Profile(reading_s=1.0, reading_sd_s=0.0, reaction_s=0.15, glance_rate_hz=0.0)
SETTINGS = [
    "robot.adapter=pepper", f"robot.fps={FPS}", "robot.connect_timeout_s=1.0", "face.detector=none",
    "detector.w_e=0.3", "detector.w_d=0.3", "scenario.timeout_s=1.9",
    "scenario.watchdog_grace_s=0.15", "events.health_s=0.5", 'pages.listen="127.0.0.1:0"',
    'console.listen="127.0.0.1:0"',
    'events.pub="tcp://127.0.0.1:0"', 'events.control="tcp://127.0.0.1:0"',
]  # fmt: skip
FORM = {"Content-Type": "application/x-www-form-urlencoded"}
JSON = {"Content-Type": "application/json"}


def _subscription_flood(endpoint: str, stop: Any, counts: Counter[str]) -> None:
    """Distinct subscriptions, unlimited, from a new SUB every 2 s, polled meanwhile: libzmq
    sends them all again on each reconnect (each relay reset) only for a socket in use."""
    context: zmq.Context[Any] = zmq.Context()
    context.setsockopt(zmq.LINGER, 0)  # for every socket it makes
    while not stop.is_set():
        sub = context.socket(zmq.SUB)
        sub.setsockopt(zmq.SNDHWM, 0)
        sub.connect(endpoint)
        for _ in range(SUBSCRIPTIONS_PER_CONNECT):
            sub.setsockopt(zmq.SUBSCRIBE, b"x%010d" % counts["subscriptions"])
            counts["subscriptions"] += 1
        counts["subscriber_connects"] += 1
        until = time.monotonic() + 2.0
        while time.monotonic() < until and not stop.is_set():
            sub.poll(100)
        sub.close()
    context.term()


GARBAGE: tuple[list[bytes], ...] = (  # not msgpack, not a map, two parts, no such command,
    [b"\xc1 not msgpack"], [msgpack.packb([1, 2, 3])], [msgpack.packb({"cmd": "mark"}), b"2"],
    [msgpack.packb({"cmd": "dance"})], [msgpack.packb({f"k{i}": i for i in range(40)})],
    [msgpack.packb({"cmd": "mark", "pad": "x" * 5000})],  # over 32 keys, over 4096 bytes,
    [msgpack.packb({"cmd": "start", "participant": 7})],  # and a bad field
)  # fmt: skip


def _fixmap(*pairs: tuple[bytes, bytes]) -> bytes:
    """A msgpack map of strings whose bytes are written as given: ``msgpack.packb`` only
    packs valid UTF-8, and the daemon must refuse what a client in any language can send."""

    def fixstr(raw: bytes) -> bytes:
        return bytes([0xA0 | len(raw)]) + raw  # under 32 bytes: one header byte

    return bytes([0x80 | len(pairs)]) + b"".join(fixstr(k) + fixstr(v) for k, v in pairs)


NOT_UTF8: tuple[bytes, ...] = (  # in the command, a field, a key: a stray byte, a surrogate
    _fixmap((b"cmd", b"st\xffrt")),  # written as UTF-8, a truncated sequence, an overlong one
    _fixmap((b"cmd", b"start"), (b"participant", b"\xed\xa0\x80")),
    _fixmap((b"cmd", b"start"), (b"participant", b"p"), (b"condition", b"gaze\xc3")),
    _fixmap((b"cmd", b"calibrate"), (b"participant", b"\xc0\xaf")),
    _fixmap((b"cmd", b"mark"), (b"\xfe\xff", b"x")),
)
SURROGATES: tuple[str, ...] = (  # JSON text: "\ud800" is valid JSON, not valid UTF-8
    '{"cmd": "start", "participant": "\\ud800"}',
    '{"cmd": "start", "participant": "p", "condition": "\\udfff"}',
    '{"cmd": "start", "participant": "p", "calibration": "\\ud800"}',
    '{"cmd": "calibrate", "participant": "a\\ud800b"}',
    '{"cmd": "st\\ud800rt"}',
    '{"cmd": "mark", "\\ud800": 1}',
    '{"cmd": "stop", "note": ["x", {"y": "\\udc00"}]}',
    '{"cmd": "status", "participant": "\\ud83d"}',
)


def _replies(
    socket: zmq.Socket[Any], counts: Counter[str], acked: Counter[str], wait_ms: int
) -> None:
    """Replies, told apart by what they say: a mark's are its own (an acknowledged one by
    its session and page, in ``acked``), the rest refusals."""
    while socket.poll(wait_ms):
        reply = msgpack.unpackb(socket.recv_multipart()[-1])
        mark = str(reply.get("error", "")).startswith(("mark:", "no page is on screen"))
        kind = "marks_ok" if reply.get("ok") else "marks_refused" if mark else "garbage_refused"
        counts[kind] += 1
        if reply.get("ok"):
            acked[f"{reply['session']} {reply['page']}"] += 1


def _control_flood(endpoint: str, stop: Any, counts: Counter[str], acked: Counter[str]) -> None:
    """Bursts of ``mark`` and garbage on a DEALER (no lockstep: the daemon's queue fills),
    :data:`NOT_UTF8` on a DEALER of their own, and each oversized message on a DEALER of
    its own, which the daemon must drop."""
    context: zmq.Context[Any] = zmq.Context()
    context.setsockopt(zmq.LINGER, 0)
    dealer = context.socket(zmq.DEALER)
    dealer.connect(endpoint)
    burst = [([msgpack.packb({"cmd": "mark"})], "marks")] * MARKS_PER_BURST
    burst += [(parts, "garbage") for parts in GARBAGE]
    strict = context.socket(zmq.DEALER)  # its replies are the refusals of NOT_UTF8 alone
    strict.connect(endpoint)
    while not stop.is_set():
        for parts, kind in burst:
            with contextlib.suppress(zmq.Again):  # the queue is full: the daemon holds back
                dealer.send_multipart(parts, zmq.NOBLOCK)
                counts[f"{kind}_sent"] += 1
        for packed in NOT_UTF8:
            with contextlib.suppress(zmq.Again):
                strict.send(packed, zmq.NOBLOCK)
                counts["not_utf8_sent"] += 1
        big = context.socket(zmq.DEALER)
        big.connect(endpoint)
        big.send(msgpack.packb({"cmd": "mark", "pad": b"x" * 70_000}))
        counts["oversized_sent"] += 1
        counts["oversized_answered" if big.poll(100) else "oversized_dropped"] += 1
        big.close()
        _replies(dealer, counts, acked, 0)
        while strict.poll(0):
            accepted = msgpack.unpackb(strict.recv()).get("ok")
            counts["not_utf8_accepted" if accepted else "not_utf8_refused"] += 1
    _replies(dealer, counts, acked, 1000)  # the last replies
    dealer.close()
    strict.close()
    context.term()


def http_answer(
    base_url: str, method: str, path: str, headers: dict[str, str], body: str
) -> http.client.HTTPResponse:
    """One request on a connection of its own; its answer, read."""
    address = urlsplit(base_url)
    connection = http.client.HTTPConnection(address.hostname or "", address.port, timeout=5)
    try:
        connection.request(method, path, body=body or None, headers=headers)
        response = connection.getresponse()
        response.read()
        return response
    finally:
        connection.close()


def http_status(base_url: str, method: str, path: str, headers: dict[str, str], body: str) -> int:
    """One request on a connection of its own; the status of its answer."""
    return http_answer(base_url, method, path, headers, body).status


def _forger(base_url: str, stop: Any, counts: Counter[str]) -> None:
    """Reads and presses on the page server without the session's key: none at all,
    guessed ones, a foreign ``Origin``, paths around the key. Any 2xx is counted."""
    foreign = {**FORM, "Origin": "http://evil.example", "Sec-Fetch-Site": "cross-site"}
    while not stop.is_set():
        guess = secrets.token_urlsafe(24)
        tries: list[tuple[str, str, dict[str, str], str]]
        tries = [("GET", p, {}, "") for p in ("/state", f"/{guess}/state", f"/{guess}/tablet")]
        for page in ("1", "2", "3", "0"):
            for path in ("/button", f"/{guess}/button", "//button", "/%2e%2e/button"):
                tries.append(("POST", path, FORM, f"page={page}"))
            tries.append(("POST", f"/{guess}/button", foreign, f"page={page}"))
        for method, path, headers, body in tries:
            counts["forged_tried"] += 1
            try:
                status = http_status(base_url, method, path, headers, body)
            except (OSError, http.client.HTTPException):
                counts["forged_connection_errors"] += 1
                continue
            counts[f"forged_http_{status}"] += 1
            counts["forged_answered_2xx"] += 200 <= status < 300
            stop.wait(0.005)


def _surrogates(console_url: str, stop: Any, counts: Counter[str]) -> None:
    """:data:`SURROGATES` posted to the console's API, as its page would (same origin,
    JSON); each must be refused (400). Any 2xx is counted."""
    while not stop.is_set():
        for body in SURROGATES:
            counts["surrogates_sent"] += 1
            try:
                status = http_status(console_url, "POST", "/console/api", JSON, body)
            except (OSError, http.client.HTTPException):
                counts["surrogates_connection_errors"] += 1
                continue
            counts[f"surrogates_http_{status}"] += 1
            counts["surrogates_answered_2xx"] += 200 <= status < 300
            stop.wait(0.02)


def _idle(address: tuple[str, int], name: str, counts: Counter[str]) -> list[socket.socket]:
    """:data:`IDLE_CONNECTIONS` connections to ``address`` that send nothing, opened
    without waiting (a full listen backlog leaves the rest connecting)."""
    held: list[socket.socket] = []
    for _ in range(IDLE_CONNECTIONS):
        try:
            connection = socket.socket()
        except OSError:  # this process's own limit: the flood is smaller than it should be
            counts["idle_open_failed"] += 1
            continue
        connection.setblocking(False)
        connection.connect_ex(address)  # EINPROGRESS: the kernel goes on by itself
        held.append(connection)
    counts[f"idle_{name}_opened"] += len(held)
    return held


def _fate(connection: socket.socket) -> str:
    """What became of an idle connection: still ``held``, ``closed`` by the daemon (an end
    of file, after an answer or not), ``reset``, or never accepted (``pending``)."""
    if connection.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR):
        return "reset"
    try:
        connection.getpeername()
        data = connection.recv(4096)
    except BlockingIOError:
        return "held"
    except OSError as why:
        return "pending" if why.errno == errno.ENOTCONN else "reset"
    while data:  # an answer (a 503), then its end of file or nothing more yet
        try:
            data = connection.recv(4096)
        except BlockingIOError:
            return "held"
        except OSError:
            return "reset"
    return "closed"


def _idle_flood(
    endpoints: Mapping[str, str], stop: Any, quiet: Any, quiet_ack: Any, counts: Counter[str]
) -> None:
    """Rounds of :func:`_idle` connections to every listener at once, held
    :data:`IDLE_HOLD_S`, their fates counted, then dropped; none while ``quiet`` is set
    (``quiet_ack`` says so), for the soak to count the daemon's own descriptors."""
    addresses = {}
    for name in LISTENERS:
        split = urlsplit(endpoints[name])
        addresses[name] = (split.hostname or "", split.port or 0)
    while not stop.is_set():
        if quiet.is_set():
            quiet_ack.set()
            while quiet.is_set() and not stop.is_set():
                stop.wait(0.05)
            quiet_ack.clear()
            continue
        held = {name: _idle(address, name, counts) for name, address in addresses.items()}
        stop.wait(IDLE_HOLD_S)
        for name, connections in held.items():
            for connection in connections:
                counts[f"idle_{name}_{_fate(connection)}"] += 1
                connection.close()
        counts["idle_rounds"] += 1
        stop.wait(IDLE_PAUSE_S)


def hostile(links: Any, stop: Any, quiet: Any, quiet_ack: Any, out: Any) -> None:
    """The hostile client's process: its floods, each in a thread, until ``stop``, on the
    daemon's endpoints once ``links`` gives them; what they did goes to ``out``."""
    # Started before the soak lowered its own limit: this process may raise its soft limit
    # to its hard one, enough for every listener's idle connections at once.
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    wanted = HOSTILE_NOFILE if hard == resource.RLIM_INFINITY else min(HOSTILE_NOFILE, hard)
    resource.setrlimit(resource.RLIMIT_NOFILE, (max(soft, wanted), hard))
    endpoints: Mapping[str, str] | None = None
    while endpoints is None and not stop.is_set():
        with contextlib.suppress(queue.Empty):
            endpoints = links.get(timeout=0.5)
    counts, acked = Counter[str](), Counter[str]()  # shared: each flood counts its own keys
    counts["nofile"] = resource.getrlimit(resource.RLIMIT_NOFILE)[0]
    floods: list[tuple[Any, tuple[Any, ...]]] = []
    if endpoints is not None:
        floods = [
            (_subscription_flood, (endpoints["pub"], stop, counts)),
            (_control_flood, (endpoints["control"], stop, counts, acked)),
            (_forger, (endpoints["pages"], stop, counts)),
            (_surrogates, (endpoints["console"], stop, counts)),
            (_idle_flood, (endpoints, stop, quiet, quiet_ack, counts)),
        ]
    threads = [threading.Thread(target=flood, args=args) for flood, args in floods]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    out.put({"counts": dict(counts), "acked": dict(acked)})


def rss_mb(pid: int | str) -> float | None:
    """``VmRSS`` of ``/proc/PID/status`` in MB, None when the process is gone."""
    with contextlib.suppress(OSError), open(f"/proc/{pid}/status", encoding="ascii") as status:
        rss = (int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:"))
        return next(rss, None)  # a zombie has none
    return None


def fds(pid: int | str) -> int | None:
    """How many descriptors process ``pid`` has open, None when it is gone."""
    with contextlib.suppress(OSError):
        return len(os.listdir(f"/proc/{pid}/fd"))
    return None


def growth_pct(series: list[Any]) -> float | None:
    """How much the last value is above the first, in percent (None: too few values)."""
    values = [float(v) for v in series if v is not None]
    return None if len(values) < 2 or not values[0] else 100 * (values[-1] / values[0] - 1)


def lower_nofile() -> int:
    """Set this process's ``RLIMIT_NOFILE`` to :data:`NOFILE`, soft and hard (as ``ulimit -n``
    does; what it starts afterwards inherits it); returns the limit now."""
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    limit = NOFILE if hard == resource.RLIM_INFINITY else min(NOFILE, hard)
    resource.setrlimit(resource.RLIMIT_NOFILE, (limit, limit))
    return limit


def framing_refused(console_url: str) -> str | None:
    """Why another page could frame the console (a click on its Stop), None if it cannot:
    the browser's own rule is the answer's ``frame-ancestors``, and ``X-Frame-Options``
    for older browsers."""
    try:
        answer = http_answer(console_url, "GET", urlsplit(console_url).path, {}, "")
    except (OSError, http.client.HTTPException) as why:
        return f"GET /console failed: {why!r}"
    policy = answer.getheader("Content-Security-Policy") or ""
    if answer.status != 200:
        return f"GET /console answered {answer.status}"
    if "frame-ancestors 'none'" not in policy:
        return f"the console's Content-Security-Policy is {policy!r}"
    if answer.getheader("X-Frame-Options") != "DENY":
        return f"the console's X-Frame-Options is {answer.getheader('X-Frame-Options')!r}"
    return None


class Peaks:
    """The most descriptors this process and the events relay had, counted every
    :data:`PEAK_EVERY_S` in a thread of its own (the floods come and go between samples)."""

    def __init__(self, relay_pid: Any) -> None:
        self._relay_pid = relay_pid
        self.daemon_fds = self.relay_fds = 0
        self.relay_pids: set[int] = set()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._count, daemon=True)
        self._thread.start()

    def _count(self) -> None:
        while not self._stop.wait(PEAK_EVERY_S):
            self.daemon_fds = max(self.daemon_fds, fds("self") or 0)
            if (relay := self._relay_pid()) is not None:
                self.relay_pids.add(relay)
                self.relay_fds = max(self.relay_fds, fds(relay) or 0)

    def stop(self) -> None:
        """Stop counting."""
        self._stop.set()
        self._thread.join()


async def group_signal(folder: Path) -> dict[str, Any]:
    """A ``gazed run`` of its own, in a process group of its own (the daemon and its events
    relay), with a subscriber: a session started over the control socket, then SIGTERM to
    the whole group (Ctrl-C in a terminal, systemd's ``KillMode=control-group``). What the
    subscriber heard, the recording's end, the exit code."""
    robot = MockRobot(grey_frames(FACE_GREY), fps=FPS)  # a look at the face: no advance
    robot.start("tcp://127.0.0.1:0")
    events, control = free_port(), free_port()
    config = load_config(
        overrides=[
            *SETTINGS,
            "scenario.timeout_s=30",  # the session runs until the signal
            f"scenario.path={json.dumps(str(folder / 'scenario'))}",
            f"robot.url={json.dumps(robot.url)}",
            f"model.path={json.dumps(str(write_brightness_model(folder / 'model.onnx')))}",
            f'events.pub="tcp://127.0.0.1:{events}"',
            f'events.control="tcp://127.0.0.1:{control}"',
            f"recording.dir={json.dumps(str(folder / 'group'))}",
        ]
    )
    try:
        return await signalled_group(config, events, control, signal.SIGTERM)
    finally:
        robot.close()


class Soak:
    """The daemon, the robot of the moment, and what the sessions did."""

    def __init__(self, folder: Path, sessions: int) -> None:
        self.folder, self.sessions = folder, sessions
        scenario = folder / "scenario"
        scenario.mkdir()
        toml = 'title = "soak"\n'
        for k, timeout in ((1, ""), (2, "timeout_s = 0.8\n")):
            (scenario / f"p{k}.html").write_text(f"<html><body>page {k}</body></html>")
            toml += f'[[pages]]\nfile = "p{k}.html"\nsay = "Page {k}."\n{timeout}'
        (scenario / "scenario.toml").write_text(toml)
        self.recordings = folder / "recordings"
        self.settings = [*SETTINGS, f"scenario.path={json.dumps(str(scenario))}"]
        self.settings.append(f"recording.dir={json.dumps(str(self.recordings))}")
        scene = Scene.from_config(load_config(overrides=self.settings))  # robot.url aside
        self.participant = ParticipantEstimator(Participant(READER, scene, seed=13))
        self.frames = synthetic_frames()
        self.robot: MockRobot | None = None
        self.url = "tcp://127.0.0.1:0"
        self.ended: dict[str, str] = {}  # session -> its end reason
        self.changed = asyncio.Event()
        self.shown: asyncio.Queue[str] = asyncio.Queue()  # the tablet's URLs, for the presser
        self.presses, self.counted = Counter[str](), Counter[str]()  # the soak's presses
        self.press_answers = Counter[str]()  # the statuses the soak's presses got
        self.acked = Counter[str]()  # "session page": the soak's marks acknowledged
        self.requests = Counter[str]()  # the soak's own control requests, by what came back
        self.samples: list[dict[str, Any]] = []
        self.by_fault: dict[str, Counter[str]] = {name: Counter() for name, _ in FAULTS}
        self.framing = Counter[str]()
        self.failures: list[str] = []
        self.loop = asyncio.get_running_loop()

    def on_event(self, event: Event[Any]) -> None:
        # In-process: the events socket is flooded (and reset) on purpose.
        if isinstance(event.payload, SessionEnded):
            self.ended[event.session] = event.payload.reason
            self.changed.set()

    def robot_did(self, call: dict[str, Any]) -> None:
        """The mock's calls (qi's threads): the participant and the presser see the tablet."""
        self.participant.robot_did(call)
        if call["method"] == "showWebview":
            self.loop.call_soon_threadsafe(self.shown.put_nowait, str(call["args"][0]))

    def boot(self, faults: Faults) -> None:
        """A robot at the soak's address, once the one before has freed its port."""
        log = CallLog(listener=self.robot_did)
        for _ in range(50):
            robot = MockRobot(self.frames, fps=FPS, log=log, faults=faults, seconds_per_word=0.02)
            with contextlib.suppress(RuntimeError):
                self.url, self.robot = robot.start(self.url), robot
                return
            time.sleep(0.1)
        raise RuntimeError(f"the mock robot cannot listen at {self.url} again")

    async def reboot(self, daemon: Daemon, faults: Faults) -> None:
        """The next robot, once the daemon polls it: a session's first page needs it."""
        if self.robot is not None:
            self.robot.close()
        await asyncio.to_thread(self.boot, faults)
        robot, deadline = self.robot, time.monotonic() + 20
        assert robot is not None
        while len(robot.log.named("getImageRemote")) < 3 or not daemon.health().robot_connected:
            if time.monotonic() > deadline:
                raise RuntimeError("the daemon did not reconnect to the robot within 20 s")
            await asyncio.sleep(0.05)

    async def press(self, base_url: str, session: str, condition: str) -> None:
        """Button mode: press each page's button, with its key, as the participant; a press
        that got no answer or a 5xx is made again (the page shows its button again)."""
        while condition == "button":
            url = await self.shown.get()
            if (page := page_of(url)) is None:
                continue
            path = f"/{url.removeprefix(base_url).split('/')[1]}/button"
            status = 0
            while status == 0 or status >= 500:
                await asyncio.sleep(PRESS_AFTER_S)
                self.presses[session] += 1
                # Counted in the thread: the last press ends the session, and cancels this.
                status = await asyncio.to_thread(self.press_once, base_url, path, page, session)

    def press_once(self, base_url: str, path: str, page: int, session: str) -> int:
        """One press; its answer's status (0: none came)."""
        headers = {**FORM, "Origin": base_url}  # the tablet's page: same origin
        try:
            status = http_status(base_url, "POST", path, headers, f"page={page}")
        except (OSError, http.client.HTTPException):  # the connection was refused or dropped
            status = 0
        self.press_answers[str(status)] += 1
        if status == 200:
            self.counted[session] += 1
        return status

    async def ask(self, endpoint: str, message: dict[str, Any]) -> dict[str, Any] | None:
        """One control request as a client does, None when no reply came: while the idle
        flood holds the control socket's cap a new connection is refused, and a reply may
        not come within the timeout (docs/security.md)."""
        try:
            reply = await request(endpoint, message, REQUEST_S)
        except TimeoutError:
            self.requests[f"{message['cmd']}_unanswered"] += 1
            return None
        self.requests[f"{message['cmd']}_{'ok' if reply.get('ok') else 'refused'}"] += 1
        return reply

    async def start(self, endpoint: str, participant: str, condition: str) -> tuple[str, str]:
        """Start a session, trying again when no reply came; a start whose reply was lost
        is found by ``status``. The session's id and "", or "" and why it did not start."""
        start = {"cmd": "start", "participant": participant, "condition": condition}
        why = ""
        for _ in range(START_TRIES):
            reply = await self.ask(endpoint, start)
            if reply is not None and reply.get("ok"):
                return str(reply["session"]), ""
            status = await self.ask(endpoint, {"cmd": "status"})
            if status is not None and status.get("participant") == participant:
                return str(status["session"]), ""
            why = "no reply" if reply is None else str(reply.get("error"))
        return "", why

    async def mark(self, endpoint: str) -> None:
        """The experimenter's key, every :data:`MARK_EVERY_S`: each mark acknowledged is
        remembered with the session and page its reply names."""
        while True:
            await asyncio.sleep(MARK_EVERY_S)
            reply = await self.ask(endpoint, {"cmd": "mark"})
            if reply is not None and reply.get("ok"):
                self.acked[f"{reply['session']} {reply['page']}"] += 1

    async def quietly(self, quiet: Any, quiet_ack: Any) -> None:
        """Wait until the hostile client holds no idle connections (it finishes its round),
        and the daemon has closed its side of them."""
        quiet.set()
        if not await asyncio.to_thread(quiet_ack.wait, IDLE_HOLD_S + IDLE_PAUSE_S + 30):
            self.failures.append("the hostile client's idle flood did not pause for a sample")
        await asyncio.sleep(1.0)

    async def sample(self, done: int, daemon: Daemon) -> None:
        """RSS, descriptors and counters now; and whether the console may be framed."""
        relay, health = daemon.publisher.relay_pid, daemon.health().fields()
        self.samples.append({"sessions": done, "rss_mb": rss_mb("self"), "fds": fds("self")})
        self.samples[-1].update(threads=threading.active_count(), relay_pid=relay)
        self.samples[-1].update(
            relay_rss_mb=relay and rss_mb(relay), relay_fds=relay and fds(relay)
        )
        for key in ("subscription_floods", "control_refused", "accept_failures"):
            self.samples[-1][key] = health[key]
        console = daemon.console
        # In a thread: the console answers on this loop.
        why = (
            "the console is off"
            if console is None
            else await asyncio.to_thread(framing_refused, console.url)
        )
        self.framing["refused" if why is None else "allowed"] += 1
        if why is not None:
            self.failures.append(f"after {done} sessions: {why}")

    async def run(self) -> dict[str, Any]:
        spawn = multiprocessing.get_context("spawn")  # never fork a process with qi's threads
        links, stop, out = spawn.Queue(), spawn.Event(), spawn.Queue()
        quiet, quiet_ack = spawn.Event(), spawn.Event()
        enemy = spawn.Process(
            target=hostile, args=(links, stop, quiet, quiet_ack, out), daemon=True
        )
        enemy.start()  # before the limit is lowered: it needs 4 x 1100 connections
        self.nofile = lower_nofile()
        self.boot(Faults())
        config = load_config(overrides=[*self.settings, f"robot.url={json.dumps(self.url)}"])
        daemon = Daemon(config, estimator=self.participant, listeners=[self.on_event])
        serving = asyncio.create_task(daemon.run())
        while not (daemon.ready.is_set() or serving.done()):
            await asyncio.sleep(0.05)
        if serving.done():
            stop.set()
            serving.result()  # what stopped it from starting
        endpoints = {"pub": daemon.publisher.endpoint, "control": daemon.control.endpoint}
        console = daemon.console
        endpoints.update(pages=daemon.pages.base_url, console=console.url if console else "")
        links.put(endpoints)
        peaks = Peaks(lambda: daemon.publisher.relay_pid)
        started_s = time.monotonic()
        ids: list[tuple[str, str, str]] = []  # session, fault, condition
        try:
            for i in range(self.sessions):
                if serving.done() or not enemy.is_alive():
                    break
                name, faults = FAULTS[i % len(FAULTS)]
                condition = "button" if i % BUTTON_EVERY == BUTTON_EVERY - 1 else "gaze"
                await self.reboot(daemon, faults)
                if (session := await self.one(daemon, i, faults, condition)) is not None:
                    ids.append((session, name, condition))
                    self.by_fault[name][self.ended.get(session, "did not end")] += 1
                if (i + 1) % SAMPLE_EVERY == 0 or i + 1 == self.sessions:
                    await self.quietly(quiet, quiet_ack)
                    await self.sample(i + 1, daemon)
                    quiet.clear()
        finally:
            stop.set()
            try:
                hostile_out: dict[str, Any] = await asyncio.to_thread(out.get, True, 60)
            except queue.Empty:
                hostile_out = {"counts": {}, "acked": {}}
                self.failures.append("the hostile client ended without its counts")
            enemy.join(10)
            peaks.stop()
            alive, pages = not serving.done(), daemon.pages
            health = daemon.health().fields() if alive else {}
            at_end = {k: v for k, v in health.items() if k.startswith("fr")}
            for key in ("accept_failures", "control_refused", "events_unpublishable"):
                at_end[key] = health.get(key)
            at_end.update(subscription_floods=health.get("subscription_floods"))
            at_end.update(refused_requests=pages.refused_requests, presses=pages.refused_presses)
            at_end.update(fds_peak=peaks.daemon_fds, relay_fds_peak=peaks.relay_fds)
            at_end.update(relays=len(peaks.relay_pids))
            daemon.request_stop()
            await asyncio.wait_for(serving, 15)
            if self.robot is not None:
                self.robot.close()
        if not alive:
            self.failures.append(f"the daemon ended during the soak: {serving!r}")
        self.elapsed_s, self.at_end = time.monotonic() - started_s, at_end
        return self.report(ids, hostile_out["counts"], Counter(hostile_out["acked"]))

    async def one(self, daemon: Daemon, i: int, faults: Faults, condition: str) -> str | None:
        """One session, from its start to its end (and the robot's return after a close),
        marked meanwhile as an experimenter does."""
        while not self.shown.empty():
            self.shown.get_nowait()
        endpoint = daemon.control.endpoint
        session, why = await self.start(endpoint, f"soak{i:03d}", condition)
        if not session:
            self.failures.append(f"session {i}: start refused: {why}")
            return None
        helpers = [
            asyncio.create_task(self.press(daemon.pages.base_url, session, condition)),
            asyncio.create_task(self.mark(endpoint)),
        ]
        try:
            async with asyncio.timeout(SESSION_LIMIT_S):
                if faults.close_after_s is not None:  # the robot closed itself: back now
                    await asyncio.sleep(faults.close_after_s + RETURN_S)
                    await asyncio.to_thread(self.boot, Faults())
                while session not in self.ended:
                    self.changed.clear()
                    await self.changed.wait()
        except TimeoutError:
            self.failures.append(f"session {i} ({condition}) did not end in {SESSION_LIMIT_S} s")
            await self.ask(endpoint, {"cmd": "stop"})
        finally:
            for helper in helpers:
                helper.cancel()
            await asyncio.gather(*helpers, return_exceptions=True)
        return session

    def report(
        self, ids: list[tuple[str, str, str]], hostile: dict[str, int], acked: Counter[str]
    ) -> dict[str, Any]:
        """Every recording checked: its end, its marks, its presses (only the soak's count),
        its replay; then every target."""
        failures, replays, advances = self.failures, Counter[str](), Counter[str]()
        forged_counted = recorded_marks = lost_marks = 0
        everyone = self.acked + acked  # the soak's marks and the hostile client's
        for session, fault, condition in ids:
            recording = read_recording(self.recordings / session)
            reasons = [a["reason"] for a in recording.of(Kind.ADVANCE)]
            advances.update(f"{fault}:{reason}" for reason in reasons)
            ends = [r["reason"] for r in recording.of(Kind.END)]
            if ends != [self.ended.get(session)]:
                failures.append(
                    f"{session}: recorded end {ends}, published {self.ended.get(session)}"
                )
            marks = Counter(f"{session} {r['page']}" for r in recording.of(Kind.MARK))
            recorded_marks += marks.total()
            lost = {
                key: n - marks[key]
                for key, n in everyone.items()
                if key.startswith(f"{session} ") and n > marks[key]
            }
            if lost:
                failures.append(f"{session}: acknowledged marks not recorded: {lost}")
            lost_marks += sum(lost.values())
            # The soak's presses answered 200 are the only ones that may be in a recording.
            made = self.counted[session] if condition == "button" else 0
            pressed = len(recording.of(Kind.BUTTON))
            if (forged := max(pressed - made, reasons.count("button") - made, 0)) > 0:
                failures.append(f"{session}: {forged} press(es) the soak did not make counted")
            forged_counted += forged
            replayed = replay_recording(recording, recording.config())
            names = ("yaw", "pitch", "x", "y", "aoi")
            live = [tuple(r[k] for k in names) for r in recording.of(Kind.FRAME)]
            again = [tuple(s.fields()[k] for k in names) for s, _ in replayed.samples]
            same = replayed.events == live_events(recording) and again == live
            replays["equal" if same else "different"] += 1
            if not same:
                failures.append(f"{session} ({fault}, {condition}): the replay differs from live")
        ours = {session for session, _, _ in ids}
        if strays := [key for key in everyone if key.split(" ")[0] not in ours]:
            failures.append(f"marks acknowledged for sessions the soak did not start: {strays}")
        for fault, ended in self.by_fault.items():
            if not_finished := {k: n for k, n in ended.items() if k != "finished"}:
                failures.append(
                    f"{fault}: sessions that did not finish by their pages: {not_finished}"
                )
        ended = sum(self.by_fault.values(), Counter[str]())
        for reason in ("recording_failed", "internal_error"):
            if ended[reason]:
                failures.append(f"{ended[reason]} session(s) ended {reason}")
        after = [s for s in self.samples if s["sessions"] >= WARM_UP] or self.samples
        growth = {k: growth_pct([s[k] for s in after]) for k in ("rss_mb", "fds", "relay_rss_mb")}
        for key in ("rss_mb", "fds"):
            if (value := growth[key]) is not None and value > GROWTH_LIMIT_PCT:
                failures.append(f"the daemon's {key} grew {value:.1f} % after warm-up")
        t, started = Counter(hostile), len(ids)
        pace = self.elapsed_s / PACES["mark"][1] + 1
        checks = {
            f"{t['forged_answered_2xx']} forged requests answered 2xx": t["forged_answered_2xx"],
            f"{t['oversized_answered']} oversized requests answered": t["oversized_answered"],
            f"{t['surrogates_answered_2xx']} surrogate requests answered 2xx": t[
                "surrogates_answered_2xx"
            ],
            f"{t['not_utf8_accepted']} requests not UTF-8 accepted": t["not_utf8_accepted"],
            f"{t['idle_open_failed']} idle connections the hostile client could not open "
            f"(its limit: {t['nofile']})": t["idle_open_failed"],
            f"{lost_marks} acknowledged marks not recorded": lost_marks,
            "marks accepted faster than their pace": everyone.total() > pace,
            f"only {started} of {self.sessions} sessions started": started < self.sessions,
        }
        failures += [why for why, bad in checks.items() if bad]
        report: dict[str, Any] = {"sessions": self.sessions, "started": started}
        report.update(seconds=round(self.elapsed_s), nofile=self.nofile, ended=dict(ended))
        report.update(ended_by_fault={k: dict(v) for k, v in self.by_fault.items()})
        report.update(advances=dict(sorted(advances.items())), forged_presses=forged_counted)
        report.update(presses=sum(self.presses.values()), presses_200=sum(self.counted.values()))
        report.update(press_answers=dict(sorted(self.press_answers.items())))
        report["marks"] = {
            "acknowledged_soak": self.acked.total(),
            "acknowledged_hostile": acked.total(),
            "recorded": recorded_marks,
            "lost": lost_marks,
            "recorded_unacknowledged": recorded_marks - everyone.total() + lost_marks,
        }
        report.update(soak_requests=dict(sorted(self.requests.items())), replays=dict(replays))
        report.update(console_framing=dict(self.framing), samples=self.samples)
        report.update(growth_pct={k: v and round(v, 2) for k, v in growth.items()})
        report.update(hostile=dict(sorted(hostile.items())), daemon_at_end=self.at_end)
        return {**report, "failures": failures}


def group_failures(result: Mapping[str, Any]) -> list[str]:
    """What :func:`group_signal` should have seen and did not."""
    failures = []
    if result["error"] is not None:
        failures.append(f"the group-signal check failed: {result['error']}")
    if result["heard"] != [("started", None), ("ended", "shutdown")]:
        failures.append(f"signalled as a group, subscribers heard {result['heard']}")
    if result.get("recorded_end", ["shutdown"]) != ["shutdown"]:
        failures.append(f"signalled as a group, the recording ended {result['recorded_end']}")
    if result["exit_code"] != 0:
        failures.append(f"signalled as a group, gazed run exited {result['exit_code']}")
    return failures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=200, help="sessions to run (200)")
    parser.add_argument("--json", action="store_true", help="the report as one JSON object")
    args = parser.parse_args(argv)
    # libqi prints its own log lines to file descriptor 1, from C++ and at any moment (an
    # error a race in its futures logs while the robot closes): the report keeps stdout to
    # itself, and whatever a native library prints goes to stderr.
    sys.stdout.flush()
    out = os.fdopen(os.dup(sys.stdout.fileno()), "w")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    import qi

    qi.logging.setLevel(qi.logging.ERROR)
    configure_logging("error")  # every flood reset and refusal is a warning: thousands

    async def soak() -> dict[str, Any]:
        with tempfile.TemporaryDirectory(prefix="gazed-soak-") as folder:
            report = await Soak(Path(folder), args.sessions).run()
            report["group_signal"] = group = await group_signal(Path(folder))
            report["failures"] += group_failures(group)
            return report

    report = asyncio.run(soak())
    if args.json:
        print(json.dumps(report, indent=2), file=out)
    for key, value in () if args.json else report.items():  # text: a line each
        rows = value if key == "samples" else [value]
        print(f"{key}:", *map(json.dumps, rows), sep="\n  " if key == "samples" else " ", file=out)
    out.flush()
    for failure in report["failures"]:
        print(f"FAIL: {failure}", file=sys.stderr)
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
