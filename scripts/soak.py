"""Soak: short sessions back to back on one daemon, a faulty robot, a hostile client.

One :class:`gazed.service.daemon.Daemon` serves ``--sessions`` (200) two-page sessions, each
started by a control ``start`` and awaited until its ``session`` event ends it. Before each,
the mock Pepper (a real ``qi`` server on loopback, watched by the simulated participant of
:mod:`gazed.study.scripted`) is started afresh at the same address, a reboot the daemon
reconnects to, with the next of :data:`FAULTS`. Page 1 can be read to its end (a gaze
advance), page 2 times out first (the watchdog); every :data:`BUTTON_EVERY`-th session is in
button mode, the soak pressing with the page's key. Meanwhile a hostile client, in a process
of its own (its memory is not the daemon's), floods the events socket with subscriptions,
the control socket with marks, oversized messages and garbage, and the page server with
reads and presses made without the key.

Reported: RSS and descriptors of this process (the daemon runs in it) and the events
relay's RSS every :data:`SAMPLE_EVERY` sessions, with their growth from session
:data:`WARM_UP`; how sessions ended and advanced; what the hostile client tried and got;
each recording replayed against its live run. Exit code 1, one ``FAIL:`` line each, when a
target fails: a press the soak did not make in a recording, a replay that differs, growth
over :data:`GROWTH_LIMIT_PCT` %, the daemon gone...

    .venv/bin/python scripts/soak.py [--sessions 200] [--json]

About 3.2 s a session on a 2-core machine: 200 took 11 minutes here.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import http.client
import json
import multiprocessing
import os
import queue
import secrets
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgpack
import zmq

from gazed.cli.demo import synthetic_frames
from gazed.config import load_config
from gazed.logs import configure_logging
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.service.control import PACES, request
from gazed.service.daemon import Daemon
from gazed.study.participant import Participant, Profile, Scene
from gazed.study.replay import live_events, replay_recording
from gazed.study.scripted import ParticipantEstimator, page_of
from robot_adapters.mock_robot import CallLog, Faults, MockRobot

FAULTS: tuple[tuple[str, Faults], ...] = (
    ("none", Faults()),
    ("stall", Faults(stall_after_s=1.0)),  # during page 1: from then on only repeats
    ("wrong_size", Faults(wrong_size=True)),  # every frame refused: both pages time out
    ("clock_step", Faults(clock_step_after_s=1.0, clock_step_s=5.0)),  # over 2 s: a step
    ("close", Faults(close_after_s=1.0)),
)
RETURN_S = 0.5  # how long a robot that closed stays away
BUTTON_EVERY, PRESS_AFTER_S = 7, 0.8  # 7, not a multiple of len(FAULTS): meets every fault
SAMPLE_EVERY, WARM_UP, GROWTH_LIMIT_PCT = 10, 20, 5.0  # growth: from session WARM_UP on
SESSION_LIMIT_S, FPS, SUBSCRIPTIONS_PER_CONNECT, MARKS_PER_BURST = 60.0, 20, 20_000, 20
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


def _replies(socket: zmq.Socket[Any], counts: Counter[str], wait_ms: int) -> None:
    """Replies, told apart by what they say: a mark's are its own, the rest refusals."""
    while socket.poll(wait_ms):
        reply = msgpack.unpackb(socket.recv_multipart()[-1])
        mark = str(reply.get("error", "")).startswith(("mark:", "no page is on screen"))
        kind = "marks_ok" if reply.get("ok") else "marks_refused" if mark else "garbage_refused"
        counts[kind] += 1


def _control_flood(endpoint: str, stop: Any, counts: Counter[str]) -> None:
    """Bursts of ``mark`` and garbage on a DEALER (no lockstep: the daemon's queue fills),
    and each oversized message on a DEALER of its own, which the daemon must drop."""
    context: zmq.Context[Any] = zmq.Context()
    context.setsockopt(zmq.LINGER, 0)
    dealer = context.socket(zmq.DEALER)
    dealer.connect(endpoint)
    burst = [([msgpack.packb({"cmd": "mark"})], "marks")] * MARKS_PER_BURST
    burst += [(parts, "garbage") for parts in GARBAGE]
    while not stop.is_set():
        for parts, kind in burst:
            with contextlib.suppress(zmq.Again):  # the queue is full: the daemon holds back
                dealer.send_multipart(parts, zmq.NOBLOCK)
                counts[f"{kind}_sent"] += 1
        big = context.socket(zmq.DEALER)
        big.connect(endpoint)
        big.send(msgpack.packb({"cmd": "mark", "pad": b"x" * 70_000}))
        counts["oversized_sent"] += 1
        counts["oversized_answered" if big.poll(100) else "oversized_dropped"] += 1
        big.close()
        _replies(dealer, counts, 0)
    _replies(dealer, counts, 1000)  # the last replies
    dealer.close()
    context.term()


def http_status(base_url: str, method: str, path: str, headers: dict[str, str], body: str) -> int:
    """One request on a connection of its own; the status of its answer."""
    host, port = base_url.removeprefix("http://").rsplit(":", 1)
    connection = http.client.HTTPConnection(host, int(port), timeout=5)
    try:
        connection.request(method, path, body=body or None, headers=headers)
        response = connection.getresponse()
        response.read()
        return response.status
    finally:
        connection.close()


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


def hostile(endpoints: Mapping[str, str], stop: Any, out: Any) -> None:
    """The hostile client's process: its floods, each in a thread, until ``stop``; their
    counts go to ``out``."""
    counts = Counter[str]()  # shared: the floods count under keys of their own
    floods = ((_subscription_flood, "pub"), (_control_flood, "control"), (_forger, "pages"))
    threads = [threading.Thread(target=f, args=(endpoints[k], stop, counts)) for f, k in floods]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    out.put(dict(counts))


def rss_mb(pid: int | str) -> float | None:
    """``VmRSS`` of ``/proc/PID/status`` in MB, None when the process is gone."""
    with contextlib.suppress(OSError), open(f"/proc/{pid}/status", encoding="ascii") as status:
        rss = (int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:"))
        return next(rss, None)  # a zombie has none
    return None


def growth_pct(series: list[Any]) -> float | None:
    values = [float(v) for v in series if v is not None]
    return None if len(values) < 2 or not values[0] else 100 * (values[-1] / values[0] - 1)


class Soak:
    """The daemon, the robot of the moment, and what the sessions did."""

    def __init__(self, folder: Path, sessions: int) -> None:
        self.sessions = sessions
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
        self.samples: list[dict[str, Any]] = []
        self.outcomes = Counter[str]()
        self.failures: list[str] = []
        self.loop = asyncio.get_running_loop()

    def on_event(self, topic: str, payload: Mapping[str, Any]) -> None:
        # In-process: the events socket is flooded (and reset) on purpose.
        if topic == "session" and payload.get("event") == "ended":
            self.ended[str(payload["session"])] = str(payload.get("reason"))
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
        while len(robot.log.named("getImageRemote")) < 3 or not daemon.health()["robot_connected"]:
            if time.monotonic() > deadline:
                raise RuntimeError("the daemon did not reconnect to the robot within 20 s")
            await asyncio.sleep(0.05)

    async def press(self, base_url: str, session: str, condition: str) -> None:
        """Button mode: press each page's button, with its key, as the participant."""
        while condition == "button":
            url = await self.shown.get()
            if (page := page_of(url)) is None:
                continue
            await asyncio.sleep(PRESS_AFTER_S)
            path = f"/{url.removeprefix(base_url).split('/')[1]}/button"
            self.presses[session] += 1
            # Counted in the thread: the last press ends the session, and cancels this task.
            await asyncio.to_thread(self.press_once, base_url, path, page, session)

    def press_once(self, base_url: str, path: str, page: int, session: str) -> None:
        headers = {**FORM, "Origin": base_url}  # the tablet's page: same origin
        if http_status(base_url, "POST", path, headers, f"page={page}") == 200:
            self.counted[session] += 1

    def sample(self, done: int, daemon: Daemon) -> None:
        relay = daemon.publisher.relay_pid
        fds, floods = len(os.listdir("/proc/self/fd")), daemon.publisher.floods
        self.samples.append({"sessions": done, "rss_mb": rss_mb("self"), "fds": fds})
        self.samples[-1].update(threads=threading.active_count(), relay_pid=relay)
        self.samples[-1].update(relay_rss_mb=relay and rss_mb(relay), floods=floods)

    async def run(self) -> dict[str, Any]:
        self.boot(Faults())
        config = load_config(overrides=[*self.settings, f"robot.url={json.dumps(self.url)}"])
        daemon = Daemon(config, estimator=self.participant, listeners=[self.on_event])
        serving = asyncio.create_task(daemon.run())
        while not (daemon.ready.is_set() or serving.done()):
            await asyncio.sleep(0.05)
        if serving.done():
            serving.result()  # what stopped it from starting
        endpoints = {"pub": daemon.publisher.endpoint, "control": daemon.control.endpoint}
        endpoints["pages"] = daemon.pages.base_url
        spawn = multiprocessing.get_context("spawn")  # never fork a process with qi's threads
        stop, out = spawn.Event(), spawn.Queue()
        enemy = spawn.Process(target=hostile, args=(endpoints, stop, out), daemon=True)
        enemy.start()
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
                if (i + 1) % SAMPLE_EVERY == 0 or i + 1 == self.sessions:
                    self.sample(i + 1, daemon)
        finally:
            stop.set()
            try:
                hostile_counts: dict[str, int] = await asyncio.to_thread(out.get, True, 30)
            except queue.Empty:
                hostile_counts = {}
                self.failures.append("the hostile client ended without its counts")
            enemy.join(10)
            alive, pages = not serving.done(), daemon.pages
            at_end = {k: v for k, v in daemon.health().items() if alive and k.startswith("fr")}
            at_end.update(refused_requests=pages.refused_requests, presses=pages.refused_presses)
            daemon.request_stop()
            await asyncio.wait_for(serving, 15)
            if self.robot is not None:
                self.robot.close()
        if not alive:
            self.failures.append(f"the daemon ended during the soak: {serving!r}")
        self.elapsed_s, self.at_end = time.monotonic() - started_s, at_end
        return self.report(ids, hostile_counts)

    async def one(self, daemon: Daemon, i: int, faults: Faults, condition: str) -> str | None:
        """One session, from its start to its end (and the robot's return after a close)."""
        while not self.shown.empty():
            self.shown.get_nowait()
        start = {"cmd": "start", "participant": f"soak{i:03d}", "condition": condition}
        try:
            reply = await request(daemon.control.endpoint, start)
        except TimeoutError:  # the hostile client's requests fill the daemon's queue
            reply = {"error": "no reply within 5 s"}
        if not reply.get("ok"):
            self.failures.append(f"session {i}: start refused: {reply.get('error')}")
            return None
        session = str(reply["session"])
        presser = asyncio.create_task(self.press(daemon.pages.base_url, session, condition))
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
            with contextlib.suppress(TimeoutError):
                await request(daemon.control.endpoint, {"cmd": "stop"})
        finally:
            presser.cancel()
            await asyncio.gather(presser, return_exceptions=True)
        self.outcomes[self.ended.get(session, "did not end")] += 1
        return session

    def report(self, ids: list[tuple[str, str, str]], hostile: dict[str, int]) -> dict[str, Any]:
        """Every recording checked: its presses (only the soak's count), its replay."""
        failures, replays, advances = self.failures, Counter[str](), Counter[str]()
        forged_counted = marks = 0
        for session, fault, condition in ids:
            recording = read_recording(self.recordings / session)
            reasons = [a["reason"] for a in recording.of(Kind.ADVANCE)]
            advances.update(f"{fault}:{reason}" for reason in reasons)
            marks += len(recording.of(Kind.MARK))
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
        after = [s for s in self.samples if s["sessions"] >= WARM_UP] or self.samples
        growth = {k: growth_pct([s[k] for s in after]) for k in ("rss_mb", "fds", "relay_rss_mb")}
        for key in ("rss_mb", "fds"):
            if (value := growth[key]) is not None and value > GROWTH_LIMIT_PCT:
                failures.append(f"the daemon's {key} grew {value:.1f} % after warm-up")
        t, started, pace = Counter(hostile), len(ids), self.elapsed_s / PACES["mark"][1] + 1
        checks = {
            f"{t['forged_answered_2xx']} forged requests answered 2xx": t["forged_answered_2xx"],
            f"{t['oversized_answered']} oversized requests answered": t["oversized_answered"],
            f"{marks} marks recorded, {t['marks_ok']} accepted": hostile and marks != t["marks_ok"],
            "marks accepted faster than their pace": t["marks_ok"] > pace,
            f"only {started} of {self.sessions} sessions started": started < self.sessions,
        }
        failures += [why for why, bad in checks.items() if bad]
        report: dict[str, Any] = {"sessions": self.sessions, "started": started}
        report.update(seconds=round(self.elapsed_s), ended=dict(self.outcomes))
        report.update(advances=dict(sorted(advances.items())), forged_presses=forged_counted)
        report.update(presses=sum(self.presses.values()), presses_200=sum(self.counted.values()))
        report.update(marks_recorded=marks, replays=dict(replays), samples=self.samples)
        report.update(growth_pct={k: v and round(v, 2) for k, v in growth.items()})
        report.update(hostile=dict(sorted(hostile.items())), daemon_at_end=self.at_end)
        return {**report, "failures": failures}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=200, help="sessions to run (200)")
    parser.add_argument("--json", action="store_true", help="the report as one JSON object")
    args = parser.parse_args(argv)
    import qi

    qi.logging.setLevel(qi.logging.ERROR)
    configure_logging("error")  # every flood reset and refusal is a warning: thousands

    async def soak() -> dict[str, Any]:
        with tempfile.TemporaryDirectory(prefix="gazed-soak-") as folder:
            return await Soak(Path(folder), args.sessions).run()

    report = asyncio.run(soak())
    if args.json:
        print(json.dumps(report, indent=2))
    for key, value in () if args.json else report.items():  # text: a line each
        rows = value if key == "samples" else [value]
        print(f"{key}:", *map(json.dumps, rows), sep="\n  " if key == "samples" else " ")
    for failure in report["failures"]:
        print(f"FAIL: {failure}", file=sys.stderr)
    return 1 if report["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
