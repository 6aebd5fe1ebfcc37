"""The daemon end to end, with real parts on loopback: the mock robot over qi, the Pepper
adapter, an ONNX model whose gaze follows the frames' brightness, ZeroMQ, HTTP."""

from __future__ import annotations

import asyncio
import contextlib
import json
from pathlib import Path
from typing import Any

import pytest

from gazed.service.daemon import Daemon
from robot_adapters.mock_robot import MockRobot
from tests.support.live import (
    FPS,
    KINDS,
    live_config,
    of_type,
    participant,
    records,
    replays_like_live,
    running,
    start_session,
    whole_session,
)
from tests.support.models import FACE_GREY, grey_frames
from tests.support.streams import free_port, until

pytestmark = pytest.mark.needs_qi


@pytest.mark.parametrize("kind", KINDS)
async def test_pages_advance_in_order_by_gaze_or_timeout(
    tmp_path: Path, robot: Any, kind: str
) -> None:
    # The pages read by gaze get time enough on a loaded machine; page 2 times out.
    config = live_config(tmp_path, robot.url, 3, kind=kind, timeouts={1: 10.0, 3: 10.0})
    daemon = Daemon(config)
    plan = {1: "gaze", 2: "timeout", 3: "gaze"}
    async with running(daemon) as subscriber:
        session = await whole_session(daemon, robot, plan, participant="p01")
        await until(
            lambda: [p["event"] for p in subscriber.of("session", session)][-1:] == ["ended"]
        )
    live = daemon.finished_sessions[0]
    assert [(a.page, a.reason.value) for a in live.advances] == [
        (1, "gaze"),
        (2, "timeout"),
        (3, "gaze"),
    ]
    # The robot was asked for each page once, in order, each after its sentence.
    calls = [c for c in robot.log.calls if c["method"] in {"say", "showWebview"}]
    assert [c["method"] for c in calls] == ["say", "showWebview"] * 3
    assert [c["args"][0].rsplit("page=", 1)[1] for c in calls[1::2]] == ["1", "2", "3"]
    # Events: each page shown and advanced exactly once, seq without gaps.
    events = [p for _, p in subscriber.events if p["session"] == session]
    assert [p["seq"] for p in events] == list(range(len(events)))
    pages = subscriber.of("page", session)
    assert [(p["page"], p["event"], p.get("reason")) for p in pages] == [
        (1, "shown", None),
        (1, "advanced", "gaze"),
        (2, "shown", None),
        (2, "advanced", "timeout"),
        (3, "shown", None),
        (3, "advanced", "gaze"),
    ]
    assert all(p["v"] == 1 for p in events)
    # The recording says the same, at the same times, and the timeout is at the deadline.
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    assert recording[0]["type"] == "start"
    assert recording[0]["format"] == 1
    assert recording[-1] == {**recording[-1], "type": "end", "reason": "finished"}
    advances = of_type(recording, "advance")
    assert [(r["page"], r["reason"], r["t_us"] / 1e6) for r in advances] == [
        (p["page"], p["reason"], p["t"]) for p in pages if p["event"] == "advanced"
    ]
    shown = of_type(recording, "page")
    assert advances[1]["t_us"] == shown[1]["deadline_us"]
    assert [r["transition_us"] is None for r in shown] == [True, False, False]
    for record, call in zip(shown, calls[1::2], strict=True):
        # The recording keeps the URL without the session's key (dead, and no one's business).
        parts = call["args"][0].split("/")  # http:, "", host:port, the key, scenario, ...
        assert record["url"] == "/".join([*parts[:3], "{key}", *parts[4:]])
        assert parts[3] not in record["url"]
        # When the page counts from: test_stepped_sessions.py, where no load can move it.
    # A gaze advance is decided by a frame, and that frame is recorded as the page's.
    frames = {r["t_us"]: r for r in of_type(recording, "frame")}
    assert frames[advances[0]["t_us"]]["page"] == 1
    assert frames[advances[0]["t_us"]]["aoi"] == "face"
    assert len(subscriber.of("gaze", session)) == len(frames)
    replays_like_live(live.recorder.folder)
    states = of_type(recording, "state")
    assert [(s["page"], s["to"]) for s in states] == [
        (1, "engaged"),
        (1, "disengaged"),
        (3, "engaged"),
        (3, "disengaged"),
    ]


@pytest.mark.parametrize("kind", KINDS)
async def test_the_robot_lost_and_back_mid_session(tmp_path: Path, kind: str) -> None:
    url = f"tcp://127.0.0.1:{free_port()}"
    first = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    first.start(url)
    second = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    # The pages read by gaze get time enough on a loaded machine (the wall clock runs
    # here: the robot's going away is what is tested); page 2 times out.
    daemon = Daemon(live_config(tmp_path, url, 3, kind=kind, timeouts={1: 10.0, 3: 10.0}))
    try:
        async with running(daemon):
            reader = asyncio.create_task(participant(first, {1: "gaze"}))
            await start_session(daemon.control.endpoint)
            live = daemon.session
            assert live is not None
            await until(lambda: live.sequence.page == 2 and live.sequence.active, 20)
            reader.cancel()
            first.close()  # WiFi gone while page 2 is on screen; its 1.5 s pass meanwhile
            await until(lambda: len(live.advances) == 2, 10)
            assert not daemon.health().robot_connected
            second.start(url)
            reader = asyncio.create_task(participant(second, {3: "gaze"}))
            await until(lambda: bool(daemon.finished_sessions), 30)
            reader.cancel()
    finally:
        first.close()
        second.close()
    assert [(a.page, a.reason.value) for a in live.advances] == [
        (1, "gaze"),
        (2, "timeout"),
        (3, "gaze"),
    ]
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    shown = of_type(recording, "page")
    # The watchdog kept time without frames: the timeout is at the deadline exactly.
    assert of_type(recording, "advance")[1]["t_us"] == shown[1]["deadline_us"]
    assert [c["args"][0].rsplit("page=", 1)[1] for c in second.log.named("showWebview")] == ["3"]
    replays_like_live(live.recorder.folder)


async def test_health_counts_the_connections_on_the_events_socket(
    tmp_path: Path, robot: Any
) -> None:
    import zmq

    daemon = Daemon(live_config(tmp_path, robot.url, 1))
    context = zmq.Context()
    try:
        async with running(daemon):  # its subscriber is one
            await until(lambda: daemon.health().subscribers == 1, 10)
            others = [context.socket(zmq.SUB) for _ in range(2)]
            for other in others:
                other.setsockopt(zmq.LINGER, 0)
                other.connect(daemon.publisher.endpoint)
            await until(lambda: daemon.health().subscribers == 3, 10)
            others[0].close()
            await until(lambda: daemon.health().subscribers == 2, 10)
            others[1].close()
            await until(lambda: daemon.health().subscribers == 1, 10)
    finally:
        context.destroy(linger=0)


async def test_a_subscriber_that_never_reads_does_not_slow_the_pipeline(
    tmp_path: Path, robot: Any
) -> None:
    import zmq

    daemon = Daemon(live_config(tmp_path, robot.url, 2, "events.hwm=2"))
    context = zmq.Context()
    stuck = context.socket(zmq.SUB)
    stuck.setsockopt(zmq.RCVHWM, 1)
    stuck.setsockopt(zmq.RCVBUF, 1024)
    stuck.setsockopt(zmq.SUBSCRIBE, b"")
    try:
        async with running(daemon) as subscriber:
            stuck.connect(daemon.publisher.endpoint)  # and never reads
            await whole_session(daemon, robot, {})
        skipped = daemon.health().frames_skipped
        held = 0
        with contextlib.suppress(zmq.Again):
            while True:
                stuck.recv_multipart(zmq.NOBLOCK)
                held += 1
    finally:
        stuck.close(linger=0)
        context.term()
    live = daemon.finished_sessions[0]
    assert [a.reason.value for a in live.advances] == ["gaze", "gaze"]
    assert live.recorder is not None
    frames = of_type(records(live.recorder.folder), "frame")
    # Every frame was taken on time (none went stale while events were being sent), while
    # the stuck subscriber held its messages and the reading one got everything.
    assert skipped == 0
    assert held >= 1  # it was connected (kernel buffers hold what its queue cannot)
    assert len(subscriber.of("gaze", live.session_id)) == len(frames)


async def test_systemd_hears_ready_and_watchdog_while_the_robot_is_away(tmp_path: Path) -> None:
    import socket

    path = tmp_path / "notify.sock"
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    listener.bind(str(path))
    listener.setblocking(False)
    environ = {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "200000"}
    nobody = f"tcp://127.0.0.1:{free_port()}"  # the robot is off
    daemon = Daemon(live_config(tmp_path, nobody, 1), environ=environ)
    heard: list[str] = []

    def drain() -> list[str]:
        with contextlib.suppress(BlockingIOError):
            while True:
                heard.extend(listener.recv(4096).decode().splitlines())
        return heard

    try:
        async with running(daemon):
            await until(lambda: drain().count("WATCHDOG=1") >= 3, 10)
            assert not daemon.health().robot_connected
        drain()
    finally:
        listener.close()
    assert heard.index("READY=1") < heard.index("WATCHDOG=1")
    assert "STOPPING=1" in heard


async def test_the_control_socket_answers_everything(tmp_path: Path, robot: Any) -> None:
    import msgpack
    import zmq
    import zmq.asyncio

    from gazed.service.bus.control import request

    daemon = Daemon(live_config(tmp_path, robot.url, 2))
    async with running(daemon):
        endpoint = daemon.control.endpoint
        status = await request(endpoint, {"cmd": "status"})
        assert status["ok"]
        assert status["session"] is None
        assert status["provider"] == "CPUExecutionProvider"
        assert status["subscription_floods"] == 0
        socket = zmq.asyncio.Context.instance().socket(zmq.DEALER)
        socket.setsockopt(zmq.LINGER, 0)
        socket.connect(endpoint)
        try:
            for body in (
                [b"\xc1"],  # not msgpack
                [msgpack.packb([1, 2])],
                [msgpack.packb({"cmd": "dance"})],
                [msgpack.packb({"cmd": "status"}), b"extra"],
                [msgpack.packb({"cmd": "start", "condition": "maybe"})],
                [msgpack.packb({"cmd": "stop"})],  # nothing to stop
                [msgpack.packb({"cmd": "mark"})],  # no page on screen
            ):
                await socket.send_multipart([b"", *body])
                reply = msgpack.unpackb((await asyncio.wait_for(socket.recv_multipart(), 5))[-1])
                assert reply["ok"] is False
                assert reply["error"]
        finally:
            socket.close()
        started = await request(
            endpoint, {"cmd": "start", "participant": "p7", "condition": "button"}
        )
        assert started["ok"]
        session = daemon.session
        assert session is not None
        await until(lambda: session.sequence.active, 20)
        marked = await request(endpoint, {"cmd": "mark"})
        assert marked == {"ok": True, "session": started["session"], "page": 1}
        again = await request(endpoint, {"cmd": "start"})
        assert not again["ok"]
        assert "running" in again["error"]
        status = await request(endpoint, {"cmd": "status"})
        assert (status["session"], status["participant"], status["condition"]) == (
            started["session"],
            "p7",
            "button",
        )
        stopped = await request(endpoint, {"cmd": "stop"})
        assert stopped == {"ok": True, "session": started["session"]}
    live = daemon.finished_sessions[0]
    assert live.recorder is not None
    assert records(live.recorder.folder)[-1]["reason"] == "stopped"
    from gazed.record.reader import read_recording

    recording = read_recording(live.recorder.folder)
    assert list(recording.marks()) == [1]


@pytest.mark.parametrize("step_s", [-30.0, 30.0])
async def test_a_step_in_the_robots_clock_is_taken_out_over_qi(
    tmp_path: Path, step_s: float
) -> None:
    # The stepped rig checks the gaze outcome around a step (test_stepped_sessions.py);
    # here the step comes through qi and the Pepper adapter, and every page times out, so
    # that nothing depends on how many frames a loaded machine processes.
    from robot_adapters.mock_robot import Faults

    robot = MockRobot(
        grey_frames(FACE_GREY), fps=FPS, faults=Faults(clock_step_after_s=2.0, clock_step_s=step_s)
    )
    robot.start("tcp://127.0.0.1:0")
    daemon = Daemon(live_config(tmp_path, robot.url, 3))
    try:
        async with running(daemon):
            await whole_session(daemon, robot, dict.fromkeys((1, 2, 3), "timeout"))
    finally:
        robot.close()
    live = daemon.finished_sessions[0]
    assert [(a.page, a.reason.value) for a in live.advances] == [
        (1, "timeout"),
        (2, "timeout"),
        (3, "timeout"),
    ]
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    (step,) = of_type(recording, "clock_step")
    assert abs(step["correction_us"] / 1e6 + step_s) < 0.2
    times = [f["t_us"] for f in of_type(recording, "frame")]
    assert times == sorted(times)  # continuous: no jump either way
    shown = of_type(recording, "page")
    advances = of_type(recording, "advance")
    assert [a["t_us"] for a in advances] == [p["deadline_us"] for p in shown]
    replays_like_live(live.recorder.folder)


async def test_a_start_with_the_robot_away_says_so_and_goes_ahead(tmp_path: Path) -> None:
    from tests.support.cli import run_cli

    nobody = f"tcp://127.0.0.1:{free_port()}"  # the robot is off
    daemon = Daemon(live_config(tmp_path, nobody, 1))
    async with running(daemon):
        endpoint = daemon.control.endpoint
        started = await asyncio.to_thread(
            run_cli, "control", "start", "--participant", "p01", "--endpoint", endpoint
        )
    assert started.code == 0, started.err
    reply = json.loads(started.out)
    assert reply["ok"] is True
    assert reply["robot"] == "not connected: no camera frame yet"
