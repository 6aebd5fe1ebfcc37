"""The daemon when things go wrong, on the file adapter (no robot) with a scripted estimator:
a model that answers NaN, a frame stuck in inference past the watchdog's grace, a stalled
stage, a stop before or right at the start of a session, a command there is not."""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

import gazed.service.pipeline
import gazed.service.session.manager
from gazed.config import Config
from gazed.service.bus.control import request
from gazed.service.bus.requests import Refusal, Start, Stop, parse_request
from gazed.service.daemon import Daemon
from gazed.vision.estimator import GazeEstimate
from tests.support.live import KINDS, live_config, of_type, records, replays_like_live
from tests.support.streams import until

RATE_HZ = 20
ELSEWHERE = (0.0, 40.0)  # raw yaw, pitch: above the robot's face


def file_config(tmp_path: Path, pages: int = 1, *extra: str) -> Config:
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(4):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((48, 64, 3), 60 * i, dtype=np.uint8))
    return live_config(
        tmp_path,
        "tcp://127.0.0.1:1",
        pages,
        "robot.adapter=file",
        f"robot.video={json.dumps(str(folder))}",
        "robot.pace=fixed",
        f"robot.rate_hz={RATE_HZ}",
        "robot.loop=true",
        *extra,
    )


class Scripted:
    """Answers ``looks(t)``; ``stall(t)`` says how long to block on a frame."""

    provider = "scripted"

    def __init__(self, looks: Any = None, stall: Any = None) -> None:
        self._looks = looks or (lambda t: ELSEWHERE)
        self._stall = stall or (lambda t: 0.0)
        self.calls = 0

    def estimate(self, image: Any, t_capture_s: float) -> GazeEstimate:
        self.calls += 1
        time.sleep(self._stall(t_capture_s))
        yaw, pitch = self._looks(t_capture_s)
        return GazeEstimate(yaw, pitch, timings_ms={"model": 0.1})


async def _session(daemon: Daemon) -> Any:
    task = asyncio.create_task(daemon.run())
    await until(lambda: bool(daemon.finished_sessions) or task.done(), 30)
    daemon.request_stop()
    await asyncio.wait_for(task, 10)
    return daemon.finished_sessions[0]


async def test_a_model_that_answers_nan_is_a_frame_without_gaze(tmp_path: Path) -> None:
    nan = float("nan")
    daemon = Daemon(file_config(tmp_path), once=True, estimator=Scripted(lambda t: (nan, nan)))
    live = await _session(daemon)
    assert [a.reason.value for a in live.advances] == ["timeout"]
    assert daemon.exit_code == 0
    frames = of_type(records(live.recorder.folder), "frame")
    assert frames
    assert all(f["yaw_raw"] is None and f["aoi"] == "none" for f in frames)


@pytest.mark.parametrize("kind", KINDS)
async def test_a_frame_stuck_past_the_grace_does_not_count_and_says_so(
    tmp_path: Path, kind: str
) -> None:
    stalled = threading.Event()
    holder: dict[str, Daemon] = {}

    def stall(t: float) -> float:
        # Block on the first frame captured in the 0.15 s before page 1's deadline, for
        # longer than the 0.2 s grace: the watchdog fires while it is in inference.
        session = holder["daemon"].session
        watchdog = None if session is None else session.sequence.watchdog
        if stalled.is_set() or watchdog is None or watchdog.deadline_us is None:
            return 0.0
        if watchdog.deadline_us - 150_000 <= round(t * 1e6) < watchdog.deadline_us:
            stalled.set()
            return 0.8
        return 0.0

    kind_set = f"detector.kind={json.dumps(kind)}"
    daemon = Daemon(file_config(tmp_path, 2, kind_set), once=True, estimator=Scripted(stall=stall))
    holder["daemon"] = daemon
    live = await _session(daemon)
    assert stalled.is_set()
    recording = records(live.recorder.folder)
    (watchdog, *_) = of_type(recording, "watchdog")
    late = [f for f in of_type(recording, "frame") if f["late"]]
    assert len(late) == 1
    assert late[0]["page"] is None
    assert late[0]["t_us"] < watchdog["deadline_us"]
    assert watchdog["newest_frame_us"] < late[0]["t_us"]
    # The late frame comes after the advance in the stream: the order things happened.
    order = [r["type"] for r in recording]
    assert order.index("advance") < recording.index(late[0])
    replays_like_live(live.recorder.folder)


async def test_a_stalled_inference_stage_stops_answering_then_answers_again(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(gazed.service.pipeline, "STALL_S", 0.3)
    blocking = threading.Event()

    def stall(t: float) -> float:
        if t >= 0.5 and not blocking.is_set():
            blocking.set()
            return 1.5
        return 0.0

    daemon = Daemon(file_config(tmp_path), estimator=Scripted(stall=stall))
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        assert daemon.stages_answer()
        await until(blocking.is_set, 10)
        await until(lambda: not daemon.stages_answer(), 5)
        await until(daemon.stages_answer, 5)  # back once the frame is done
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)


async def test_a_stop_before_the_session_starts_is_not_a_success(tmp_path: Path) -> None:
    daemon = Daemon(file_config(tmp_path), once=True, estimator=Scripted())
    daemon.request_stop()
    assert await asyncio.wait_for(daemon.run(), 20) == 1
    assert daemon.finished_sessions == ()
    assert not (tmp_path / "recordings").exists()


async def test_start_then_stop_at_once_closes_the_recording(tmp_path: Path) -> None:
    daemon = Daemon(file_config(tmp_path), estimator=Scripted())
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        endpoint = daemon.control.endpoint
        for _ in range(2):  # over the socket: the session task has just begun
            started = await request(endpoint, {"cmd": "start"})
            stopped = await request(endpoint, {"cmd": "stop"})
            assert started["ok"], started
            assert stopped == {"ok": True, "session": started["session"]}
        # In one go on the loop: the stop cancels a session task that never ran.
        started = await daemon._on_request(Start())
        stopped = await daemon._on_request(Stop())
        assert stopped == {"ok": True, "session": started["session"]}
        status = await request(endpoint, {"cmd": "status"})
        assert status["session"] is None
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    assert len(daemon.finished_sessions) == 3
    for live in daemon.finished_sessions:
        assert live.recorder is not None
        recording = records(live.recorder.folder)
        assert [recording[0]["type"], recording[-1]["type"]] == ["start", "end"]
        assert recording[-1]["reason"] == "stopped"


async def test_an_unknown_command_is_refused_not_taken_for_a_start(tmp_path: Path) -> None:
    daemon = Daemon(file_config(tmp_path), estimator=Scripted())
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        endpoint = daemon.control.endpoint
        commands = "must be one of status, start, stop, mark, calibrate"
        for message, cmd in (({"cmd": "dance"}, "'dance'"), ({}, "None"), ({"cmd": 1}, "1")):
            reply = await request(endpoint, message)
            assert reply == {"ok": False, "error": f"cmd = {cmd}: {commands}"}
        # Refused by the parser: no handler of the daemon sees it.
        begin = parse_request({"cmd": "begin", "participant": "p1"})
        assert begin == Refusal(f"cmd = 'begin': {commands}")
        status = await request(endpoint, {"cmd": "status"})
        assert status["ok"]
        assert status["session"] is None
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    assert daemon.finished_sessions == ()
    assert not (tmp_path / "recordings").exists()


async def test_only_the_latest_finished_sessions_are_kept(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(gazed.service.session.manager, "FINISHED_KEPT", 2)
    daemon = Daemon(file_config(tmp_path), estimator=Scripted())
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        ended = []
        for _ in range(3):
            await daemon._on_request(Start())
            ended.append((await daemon._on_request(Stop()))["session"])
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    assert [live.session_id for live in daemon.finished_sessions] == ended[1:]
    assert len(list((tmp_path / "recordings").iterdir())) == 3  # the recordings all stay


async def test_a_recording_folder_that_cannot_be_made_refuses_the_start(tmp_path: Path) -> None:
    """A GazedError in a command is its reply, and the service goes on serving."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("a file where the recordings should go\n")
    config = file_config(tmp_path, 1, f"recording.dir={json.dumps(str(blocker))}")
    daemon = Daemon(config, estimator=Scripted())
    task = asyncio.create_task(daemon.run())
    try:
        await until(daemon.ready.is_set, 20)
        reply = await request(daemon.control.endpoint, {"cmd": "start", "participant": "p1"})
        assert reply["ok"] is False
        assert "cannot write the recording" in reply["error"]
        assert "internal error" not in reply["error"]
        status = await request(daemon.control.endpoint, {"cmd": "status"})
        assert status["ok"]
        assert status["session"] is None
    finally:
        daemon.request_stop()
        await asyncio.wait_for(task, 10)
    assert daemon.finished_sessions == ()
