"""A live rig for the daemon tests: the mock robot over qi, a scenario, the brightness model,
a participant who changes what the camera sees, and a real ZeroMQ subscriber."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zmq
import zmq.asyncio

from gazed.config import Config, load_config
from gazed.service.bus.control import request
from gazed.service.bus.events import decode
from tests.support.models import (
    ELSEWHERE_GREY,
    FACE_GREY,
    TABLET_GREY,
    grey_frames,
    write_brightness_model,
)

if TYPE_CHECKING:
    from gazed.record.reader import Recording
    from gazed.service.daemon import Daemon

FPS = 20


LOOK_AT_TABLET_S = 0.6
KINDS = ("paper", "adaptive")
"""The detector kinds every live test of gaze sessions runs with."""


def write_scenario(folder: Path, pages: int, *, timeouts: dict[int, float] | None = None) -> Path:
    """A scenario of ``pages`` tiny HTML pages, each said with a three-word sentence."""
    folder.mkdir(parents=True, exist_ok=True)
    lines = ['title = "test"']
    for k in range(1, pages + 1):
        (folder / f"p{k}.html").write_text(f"<html><body><p>page {k}</p></body></html>")
        lines += ["[[pages]]", f'file = "p{k}.html"', f'say = "This is {k}."']
        if timeouts and k in timeouts:
            lines.append(f"timeout_s = {timeouts[k]}")
    (folder / "scenario.toml").write_text("\n".join(lines) + "\n")
    return folder


def live_config(
    tmp_path: Path,
    robot_url: str,
    pages: int = 3,
    *extra: str,
    kind: str = "paper",
    timeouts: dict[int, float] | None = None,
) -> Config:
    """Short windows and timeouts, every socket on a free loopback port; ``kind`` is
    ``detector.kind``; ``timeouts`` (page -> seconds) replace the short one for those
    pages (a page to be read by gaze on a loaded machine)."""
    scenario = write_scenario(tmp_path / "scenario", pages, timeouts=timeouts)
    model = write_brightness_model(tmp_path / "brightness.onnx")
    return load_config(
        overrides=[
            "robot.adapter=pepper",
            f"robot.url={json.dumps(robot_url)}",
            f"robot.fps={FPS}",
            "robot.connect_timeout_s=1.0",
            f"model.path={json.dumps(str(model))}",
            "face.detector=none",
            "detector.w_e=0.3",
            "detector.w_d=0.3",
            "scenario.timeout_s=1.5",
            "scenario.watchdog_grace_s=0.2",
            f"scenario.path={json.dumps(str(scenario))}",
            'events.pub="tcp://127.0.0.1:0"',
            'events.control="tcp://127.0.0.1:0"',
            "events.health_s=0.2",
            'pages.listen="127.0.0.1:0"',
            'console.listen="127.0.0.1:0"',
            f"recording.dir={json.dumps(str(tmp_path / 'recordings'))}",
            f"detector.kind={json.dumps(kind)}",
            # The rig's participant is off by about a degree: below the dead zone, which
            # would leave nothing for a replay of the correction to redo.
            "adaptive.min_offset_deg=0",
            # The rig's time is compressed (0.3 s windows, 0.6 s of reading), so its tablet
            # anchors start 0.1 s after a show rather than 0.5 s. With 0.5 s a page read by
            # gaze gave about 2 of them against some 20 of a timeout page's steady look
            # elsewhere, and the estimate sat on the edge of explaining that look as the
            # face seen through a 25 deg offset (algorithm.md, 11.5).
            "adaptive.tablet_from_s=0.1",
            *extra,
        ]
    )


async def participant(robot: Any, plan: dict[int, str], look_s: float = LOOK_AT_TABLET_S) -> None:
    """Reads each page as ``plan`` says: ``gaze`` looks at the tablet for ``look_s`` and
    then back at the robot's face; ``timeout`` looks elsewhere until the page goes."""
    seen = 0
    robot.set_frames(grey_frames(FACE_GREY))
    while True:
        shown = robot.log.named("showWebview")
        if len(shown) > seen:
            seen = len(shown)
            page = int(shown[-1]["args"][0].rsplit("page=", 1)[1])
            if plan.get(page, "gaze") == "gaze":
                robot.set_frames(grey_frames(TABLET_GREY))
                await asyncio.sleep(look_s)
                robot.set_frames(grey_frames(FACE_GREY))
            else:
                robot.set_frames(grey_frames(ELSEWHERE_GREY))
        await asyncio.sleep(0.01)


@dataclass
class Subscriber:
    """A real SUB socket that keeps every event it receives."""

    endpoint: str
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)

    async def run(self) -> None:
        context = zmq.asyncio.Context.instance()
        socket = context.socket(zmq.SUB)
        socket.setsockopt(zmq.LINGER, 0)
        socket.setsockopt(zmq.SUBSCRIBE, b"")
        socket.connect(self.endpoint)
        try:
            while True:
                self.events.append(decode(await socket.recv_multipart()))
        finally:
            socket.close()

    def of(self, topic: str, session: str | None = None) -> list[dict[str, Any]]:
        return [
            p
            for t, p in self.events
            if t == topic and (session is None or p.get("session") == session)
        ]


@contextlib.asynccontextmanager
async def running(daemon: Daemon) -> AsyncIterator[Subscriber]:
    """The daemon serving, a subscriber connected (and past ZeroMQ's slow join); on the
    way out the daemon is stopped and must have ended within 10 s."""
    from tests.support.streams import until

    task = asyncio.create_task(daemon.run())
    try:
        await until(lambda: daemon.ready.is_set() or task.done(), 20)
        if task.done():
            task.result()
        subscriber = Subscriber(daemon.publisher.endpoint)
        listening = asyncio.create_task(subscriber.run())
        await until(lambda: bool(subscriber.of("health")), 20)
        try:
            yield subscriber
        finally:
            listening.cancel()
            await asyncio.gather(listening, return_exceptions=True)
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)


async def start_session(endpoint: str, **fields: Any) -> str:
    reply = await request(endpoint, {"cmd": "start", **fields})
    assert reply["ok"], reply
    return str(reply["session"])


async def whole_session(daemon: Any, robot: Any, plan: dict[int, str], **fields: Any) -> str:
    """Start a session with a participant who reads as ``plan`` says; return its id once
    it has ended."""
    from tests.support.streams import until

    reader = asyncio.create_task(participant(robot, plan))
    try:
        session = await start_session(daemon.control.endpoint, **fields)
        await until(lambda: bool(daemon.finished_sessions), 30)
    finally:
        reader.cancel()
    return session


async def record_session(
    root: Path, pages: int, drive: Callable[[Daemon, Any], Awaitable[None]], *extra: str
) -> Path:
    """A session on a daemon against the mock robot (``pages`` pages, ``extra`` settings),
    run by ``drive(daemon, robot)`` until it has ended; the folder of its recording."""
    from gazed.service.daemon import Daemon
    from robot_adapters.mock_robot import MockRobot
    from tests.support.streams import until

    robot = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    robot.start("tcp://127.0.0.1:0")
    daemon = Daemon(live_config(root, robot.url, pages, *extra))
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        await drive(daemon, robot)
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
        robot.close()
    recorder = daemon.finished_sessions[0].recorder
    assert recorder is not None
    return recorder.folder


def flushed_frames(root: Path) -> int:
    """The frame records flushed so far to the one recording under ``root`` (0 before it
    exists; a line being written is not counted)."""
    folders = [p for p in root.iterdir() if p.is_dir()] if root.is_dir() else []
    if len(folders) != 1 or not (folders[0] / "session.jsonl").exists():
        return 0
    lines = (folders[0] / "session.jsonl").read_text().splitlines()[:-1]
    return sum('"type": "frame"' in line for line in lines)


def records(folder: Path) -> list[dict[str, Any]]:
    """A recording's records, read back as gazed reads them."""
    from gazed.record.reader import read_recording

    return read_recording(folder).records


def of_type(items: Iterable[dict[str, Any]], kind: str) -> list[dict[str, Any]]:
    return [r for r in items if r["type"] == kind]


def replays_like_live(folder: Path) -> None:
    """The recording, replayed with its own parameters, decides what the live run did, and
    labels every frame exactly as it was labelled live (the adaptive detector's corrected
    gaze included: with two pages shown or more, its correction must have moved the gaze)."""
    from gazed.record.reader import read_recording
    from gazed.record.schema import Kind
    from gazed.study.replay import live_events, replay_recording

    recording = read_recording(folder)
    replayed = replay_recording(recording, recording.config())
    assert replayed.events == live_events(recording)
    names = ("yaw", "pitch", "x", "y", "aoi")
    live = [tuple(r[k] for k in names) for r in recording.of(Kind.FRAME)]
    again = [tuple(s.fields()[k] for k in names) for s, _ in replayed.samples]
    assert again == live
    if recording.config().detector.kind == "adaptive" and len(recording.of(Kind.PAGE)) >= 2:
        paper = replay_recording(recording, recording.config(['detector.kind="paper"']))
        assert [s.pitch_deg for s, _ in paper.samples] != [s.pitch_deg for s, _ in replayed.samples]


def hand_made(
    root: Path,
    name: str,
    records: list[tuple[str, dict[str, Any]]],
    *,
    participant: str = "p",
    condition: str = "gaze",
    pages: int = 2,
    overrides: tuple[str, ...] = (),
    timeout_us: int = 10_000_000,
) -> Recording:
    """A recording written record by record, after its start record."""
    from gazed.config import to_toml
    from gazed.core.pages import Mode
    from gazed.record import schema
    from gazed.record.reader import read_recording
    from gazed.record.writer import Recorder

    config = load_config(overrides=list(overrides))
    meta = {"session": name, "participant": participant, "condition": condition}
    recorder = Recorder.create(root, name, config_toml=to_toml(config), meta=meta)
    recorder.write(
        schema.start(
            config,
            session=name,
            participant=participant,
            condition=Mode(condition),
            timeouts_us=[timeout_us] * pages,
        )
    )
    for kind, fields in records:
        recorder.write(schema.Record(schema.Kind(kind), fields))
    recorder.finish()
    return read_recording(recorder.folder)
