"""The calibration check live: the mock robot over qi, the Pepper adapter, ZeroMQ, HTTP; the
check's reply, event and recording, its refusals, and the session that starts from it."""

from __future__ import annotations

import asyncio
import json
import math
import re
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gazed.cli.event_lines import format_event
from gazed.config import Config, load_config
from gazed.service.bus.control import request
from gazed.service.bus.payloads import read
from gazed.service.daemon import Daemon
from gazed.study.participant import Participant, Profile, Scene
from gazed.study.scripted import ParticipantEstimator
from robot_adapters.call_log import CallLog
from robot_adapters.mock_robot import MockRobot
from tests.support.live import (
    FPS,
    LOOK_AT_TABLET_S,
    flushed_frames,
    live_config,
    of_type,
    records,
    replays_like_live,
    running,
    start_session,
)
from tests.support.models import FACE_GREY, TABLET_GREY, grey_frames
from tests.support.scripts import run_result
from tests.support.streams import free_port, until

pytestmark = pytest.mark.needs_qi

CHECK = ("calibration.settle_s=0.2", "calibration.collect_s=1.0")
"""A short check: a second of frames at each target."""
TARGET = "/calibration/target"


async def looks_as_asked(robot: MockRobot, config: Config) -> None:
    """A participant (for the brightness model) who looks at the robot's face when it asks,
    and at the tablet once it shows the check's dot."""
    seen = 0
    while True:
        calls, seen = robot.log.since(seen)
        for call in calls:
            if call["method"] == "say" and call["args"][0] == config.calibration.face_say:
                robot.set_frames(grey_frames(FACE_GREY))
            elif call["method"] == "showWebview" and call["args"][0].endswith(TARGET):
                robot.set_frames(grey_frames(TABLET_GREY))
        await asyncio.sleep(0.01)


async def reads_pages(robot: MockRobot) -> None:
    """Reads each page shown from now on, then looks back at the robot's face."""
    seen = len(robot.log.named("showWebview"))
    robot.set_frames(grey_frames(FACE_GREY))
    while True:
        shown = robot.log.named("showWebview")
        if len(shown) > seen:
            seen = len(shown)
            if "page=" in shown[-1]["args"][0]:
                robot.set_frames(grey_frames(TABLET_GREY))
                await asyncio.sleep(LOOK_AT_TABLET_S)
                robot.set_frames(grey_frames(FACE_GREY))
        await asyncio.sleep(0.01)


async def whole_session(daemon: Daemon, robot: MockRobot, **fields: Any) -> None:
    """A session started with ``fields`` and read to its end."""
    done = len(daemon.finished_sessions)
    reader = asyncio.create_task(reads_pages(robot))
    try:
        await start_session(daemon.control.endpoint, **fields)
        await until(lambda: len(daemon.finished_sessions) > done, 30)
    finally:
        reader.cancel()


async def calibrate(endpoint: str, participant: str = "p1") -> dict[str, Any]:
    return await request(endpoint, {"cmd": "calibrate", "participant": participant}, 30)


async def http_get(url: str) -> str:
    """A GET in a thread: the page server answers on this event loop."""

    def get() -> str:
        with urllib.request.urlopen(url, timeout=5) as answer:
            text: str = answer.read().decode()
            return text

    return await asyncio.to_thread(get)


async def tablet_url(screen_url: str) -> str:
    """What the tablet's ``/state`` says to show (``screen_url``: the /tablet URL)."""
    state = screen_url.removesuffix("/tablet") + "/state"
    url: str = json.loads(await http_get(state))["url"]
    return url


async def test_the_check_asks_measures_replies_publishes_and_records(
    tmp_path: Path, robot: Any
) -> None:
    config = live_config(tmp_path, robot.url, 2, *CHECK)
    daemon = Daemon(config)
    async with running(daemon) as subscriber:
        endpoint = daemon.control.endpoint
        looker = asyncio.create_task(looks_as_asked(robot, config))
        try:
            check = asyncio.create_task(calibrate(endpoint))
            await until(lambda: daemon.status()["calibration"] is not None, 10)
            # One check at a time, and no session while it runs; the socket still answers.
            again = await calibrate(endpoint, "p2")
            assert not again["ok"]
            assert "is running already" in again["error"]
            start = await request(endpoint, {"cmd": "start", "participant": "p1"})
            assert not start["ok"]
            assert "calibration check" in start["error"]
            screen = daemon.pages.tablet_url()
            said: set[str] = set()  # what /tablet shows before the dot: the instruction
            while not (shown := await tablet_url(screen)).endswith(TARGET):  # the dot, once
                assert not check.done()  # the robot shows it
                assert shown.endswith("/calibration/look"), shown
                said.add(await http_get(daemon.pages.base_url + shown))
                await asyncio.sleep(0.05)
            assert any(config.calibration.face_say in page for page in said), said
            target = await http_get(daemon.pages.target_url())
            assert 'id="dot"' in target
            assert config.calibration.tablet_say in target
            reply = await check
        finally:
            looker.cancel()
        assert await tablet_url(daemon.pages.tablet_url()) == ""  # the check is over
        assert daemon.status()["calibration"] is None
        await until(lambda: len(subscriber.of("calibration")) == 2)
    assert reply["ok"], reply
    # What each window measured, frame by frame: test_stepped_sessions.py, where no load
    # can change which frames arrive in it.
    for target in ("face", "tablet"):
        assert reply[target]["frames"] > 0
    # The robot was asked in order: the eyes, the dot shown, the dot, thanks.
    calls = [c for c in robot.log.calls if c["method"] in {"say", "showWebview"}]
    sentences = config.calibration
    assert [c["args"][0] for c in calls] == [
        sentences.face_say,
        daemon.pages.target_url(),
        sentences.tablet_say,
        sentences.done_say,
    ]
    # The event carries what the reply does.
    started, finished = subscriber.of("calibration")
    assert (started["event"], started["calibration"]) == ("started", reply["calibration"])
    assert finished["event"] == "finished"
    assert {k: finished[k] for k in reply if k != "ok"} == {
        k: v for k, v in reply.items() if k != "ok"
    }
    assert started["session"] == finished["session"] == ""
    line = format_event(read("calibration", finished))
    assert re.search(r"finished: face \d+ % -> \d+ %, tablet \d+ % -> \d+ %, improves=False$", line)
    # The recording, apart from the sessions', holds the frames, the sentences, the result.
    folder = Path(reply["recording"])
    assert folder.parent == tmp_path / "recordings" / "calibrations"
    meta = json.loads((folder / "meta.json").read_text())
    assert (meta["kind"], meta["participant"]) == ("calibration", "p1")
    written = records(folder)
    assert [r["type"] for r in written[:1] + written[-2:]] == ["start", "calibration", "end"]
    assert written[-1]["reason"] == "finished"
    says = of_type(written, "say")
    assert [s["text"] for s in says] == [
        sentences.face_say,
        sentences.tablet_say,
        sentences.done_say,
    ]
    result = written[-2]
    assert result["error"] is None
    assert {k: result[k] for k in ("face", "tablet", "correction_deg", "gain", "improves")} == {
        k: reply[k] for k in ("face", "tablet", "correction_deg", "gain", "improves")
    }
    frames = of_type(written, "frame")
    for target in ("face", "tablet"):
        start_us, end_us = result[f"{target}_us"]
        assert start_us >= says[0]["end_us"]
        taken = [f for f in frames if start_us <= f["t_us"] < end_us]
        assert len(taken) == reply[target]["frames"]
    assert result["face_us"][1] < result["tablet_us"][0]
    assert result["tablet_us"][0] >= says[1]["end_us"]


async def test_a_known_bias_is_recovered_live(tmp_path: Path) -> None:
    # The scripted participant of the demo, whose model reads 5 degrees left and 12 up.
    scene = load_config(overrides=list(CHECK))
    bias = (5.0, 12.0)
    profile = Profile(noise_deg=3.0, bias_yaw_deg=bias[0], bias_pitch_deg=bias[1])
    estimator = ParticipantEstimator(
        Participant(profile, Scene.from_config(scene), seed=3),
        face_say=scene.calibration.face_say,
        tablet_say=scene.calibration.tablet_say,
    )
    mock = MockRobot(grey_frames(FACE_GREY), fps=FPS, log=CallLog(listener=estimator.robot_did))
    url = mock.start("tcp://127.0.0.1:0")
    try:
        config = live_config(tmp_path, url, 2, *CHECK, "calibration.collect_s=2.0")
        daemon = Daemon(config, estimator=estimator)
        async with running(daemon):
            reply = await calibrate(daemon.control.endpoint)
    finally:
        mock.close()
    assert reply["ok"], reply
    for target in ("face", "tablet"):
        numbers = reply[target]
        assert numbers["gaze_frames"] >= FPS
        assert numbers["offset_deg"] == pytest.approx(list(bias), abs=2.0)
        assert numbers["corrected_hit_rate"] > numbers["hit_rate"]
    # What a session subtracts: the estimate, less the AOIs' margin that absorbs a bias.
    dead = config.adaptive.min_offset_deg
    shrunk = [math.copysign(max(0.0, abs(b) - dead), b) for b in bias]
    assert reply["correction_deg"] == pytest.approx(shrunk, abs=2.5)
    assert reply["estimated"] is True
    assert reply["improves"] is True


async def test_no_check_during_a_session(tmp_path: Path, robot: Any) -> None:
    daemon = Daemon(live_config(tmp_path, robot.url, 2, *CHECK, "scenario.timeout_s=30"))
    async with running(daemon):
        endpoint = daemon.control.endpoint
        started = await request(endpoint, {"cmd": "start", "participant": "p1"})
        assert started["ok"]
        assert started["calibration"] is None  # none was made
        refused = await calibrate(endpoint)
        assert not refused["ok"]
        assert refused["error"] == (
            f"session {started['session']} is running; the calibration check runs between sessions"
        )
        assert (await request(endpoint, {"cmd": "stop"}))["ok"]
        assert not (tmp_path / "recordings" / "calibrations").exists()
        said = [c["args"][0] for c in robot.log.named("say")]
        assert daemon.config.calibration.face_say not in said


async def test_the_robot_going_away_ends_the_check_with_one_error(tmp_path: Path) -> None:
    url = f"tcp://127.0.0.1:{free_port()}"
    mock = MockRobot(grey_frames(FACE_GREY), fps=FPS)
    mock.start(url)
    config = live_config(tmp_path, url, 2, "calibration.collect_s=3.0")
    daemon = Daemon(config)
    try:
        async with running(daemon) as subscriber:
            check = asyncio.create_task(calibrate(daemon.control.endpoint))
            await until(lambda: bool(mock.log.named("say")), 10)
            mock.close()  # during the look at the eyes
            reply = await check
            status = await request(daemon.control.endpoint, {"cmd": "status"})
            await until(lambda: len(subscriber.of("calibration")) == 2)
    finally:
        mock.close()
    assert not reply["ok"]
    assert reply["error"].startswith("calibration check ")
    assert "failed: the robot did not answer: " in reply["error"]
    assert "\n" not in reply["error"]
    assert status["ok"]
    assert status["calibration"] is None
    failed = subscriber.of("calibration")[-1]
    assert (failed["event"], failed["error"]) == ("failed", reply["error"])
    (folder,) = (tmp_path / "recordings" / "calibrations").iterdir()
    written = records(folder)
    assert written[-1]["reason"] == "failed"
    assert written[-2]["type"] == "calibration"
    assert written[-2]["error"] == reply["error"]
    assert written[-2]["tablet_us"] is None
    assert "improves" not in written[-2]


async def test_a_stop_during_the_check_closes_its_recording(tmp_path: Path, robot: Any) -> None:
    daemon = Daemon(live_config(tmp_path, robot.url, 1, "calibration.collect_s=30"))
    async with running(daemon):
        check = asyncio.create_task(calibrate(daemon.control.endpoint))
        await until(lambda: bool(robot.log.named("say")), 10)
        # Mid-check, with frames in its recording (however busy the machine).
        await until(lambda: flushed_frames(tmp_path / "recordings" / "calibrations") > 0, 20)
        daemon.request_stop()  # running() then waits for the daemon to end
    check.cancel()
    (folder,) = (tmp_path / "recordings" / "calibrations").iterdir()
    written = records(folder)
    assert written[-1] == {**written[-1], "type": "end", "reason": "shutdown"}
    assert of_type(written, "frame")


async def test_a_later_session_of_the_participant_starts_from_the_check(
    tmp_path: Path, robot: Any
) -> None:
    from gazed.record.reader import recording_folders

    config = live_config(tmp_path, robot.url, 2, *CHECK, kind="adaptive")
    daemon = Daemon(config)
    async with running(daemon):
        looker = asyncio.create_task(looks_as_asked(robot, config))
        try:
            reply = await calibrate(daemon.control.endpoint, "p1")
        finally:
            looker.cancel()
        assert reply["ok"], reply
        await whole_session(daemon, robot, participant="p1")
        await whole_session(daemon, robot, participant="p1", calibration=False)
        await whole_session(daemon, robot, participant="p2")
    seeded, unseeded, other = daemon.finished_sessions
    assert seeded.anchors is not None
    assert seeded.anchors.check_id == reply["calibration"]
    assert unseeded.anchors is None
    assert other.anchors is None
    assert seeded.recorder is not None
    written = records(seeded.recorder.folder)
    anchors = written[1]  # before any frame or page
    assert anchors["type"] == "anchors"
    assert anchors["source"] == reply["calibration"]
    assert len(anchors["face"]) == reply["face"]["gaze_frames"]
    assert len(anchors["tablet"]) == reply["tablet"]["gaze_frames"]
    assert all(len(row) == 3 for row in anchors["face"] + anchors["tablet"])
    replays_like_live(seeded.recorder.folder)
    for session in (unseeded, other):
        assert session.recorder is not None
        assert not of_type(records(session.recorder.folder), "anchors")
    # The check's folder is none of the sessions: report, tune and the rest skip it.
    assert recording_folders([tmp_path / "recordings"]) == sorted(
        s.recorder.folder for s in daemon.finished_sessions if s.recorder is not None
    )


async def test_a_paper_session_does_not_use_the_check(tmp_path: Path, robot: Any) -> None:
    config = live_config(tmp_path, robot.url, 1, *CHECK)
    daemon = Daemon(config)
    async with running(daemon):
        looker = asyncio.create_task(looks_as_asked(robot, config))
        try:
            assert (await calibrate(daemon.control.endpoint, "p1"))["ok"]
        finally:
            looker.cancel()
        await whole_session(daemon, robot, participant="p1")
    (session,) = daemon.finished_sessions
    assert session.anchors is None
    assert session.recorder is not None
    assert not of_type(records(session.recorder.folder), "anchors")


_FULL_CHECK = """
import asyncio, contextlib, json, resource, sys
from pathlib import Path
from gazed.service.bus.control import request
from gazed.service.daemon import Daemon
from robot_adapters.mock_robot import MockRobot
from tests.service.test_calibration import CHECK, calibrate, looks_as_asked
from tests.support.live import FPS, live_config, running
from tests.support.models import FACE_GREY, grey_frames
from tests.support.streams import until

tmp = Path(sys.argv[1])
robot = MockRobot(grey_frames(FACE_GREY), fps=FPS, seconds_per_word=0.05)
url = robot.start("tcp://127.0.0.1:0")
config = live_config(tmp, url, 2, "recording.min_free_mb=0", *CHECK)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[2]), int(sys.argv[2])))

async def main():
    daemon = Daemon(config)
    async with running(daemon) as events:
        asker = asyncio.create_task(looks_as_asked(robot, config))
        reply = await calibrate(daemon.control.endpoint)
        status = await request(daemon.control.endpoint, {"cmd": "status"})
        asker.cancel()
        kept = daemon._parts.sessions.calibration("p1")
        # The check's last event is published before its reply, but reaches the subscriber
        # over its own socket: wait for it, or for the 10 s that say it never came.
        with contextlib.suppress(AssertionError):
            await until(lambda: len(events.of("calibration")) >= 2, 10)
    out = {"reply": reply, "status": status, "kept": kept is not None,
           "events": [e["event"] for e in events.of("calibration")]}
    print("RESULT", json.dumps(out), flush=True)

asyncio.run(main())
robot.close()
sys.stdout.flush()
import os; os._exit(0)
"""


def test_a_check_whose_recording_fails_ends_failed_and_is_not_kept(tmp_path: Path) -> None:
    # A file limit above the start record (it holds the whole configuration) and below what
    # the check's frames add to it: the recording fails during the check, not at its start.
    out = run_result(_FULL_CHECK, str(tmp_path), "12000")
    assert not out["reply"]["ok"]
    assert "its recording could not be written" in out["reply"]["error"]
    assert "File too large" in out["reply"]["error"]
    assert out["events"] == ["started", "failed"]
    assert out["status"]["recording_ok"] is False
    assert not out["kept"]
