"""A live session survives what a client sends: the real daemon on the stepped rig
(tests/support/stepped.py), its console over real HTTP, its control socket over ZeroMQ.
Nothing a client sends ends the daemon; a failure inside one session ends that session
(``internal_error``), never the process, and the next session runs."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from gazed.config import load_config
from gazed.detect.sidecar import Sidecar
from gazed.record.reader import read_recording
from gazed.service.bus.control import request
from gazed.service.bus.events import Event
from gazed.service.bus.payloads import PageAdvanced, SessionEnded
from gazed.service.session.live import LiveSession
from gazed.service.session.manager import INTERNAL_ERROR, RECORDING_FAILED_SAY
from tests.support.live import live_config, of_type, records, start_session
from tests.support.stepped import stepped
from tests.support.streams import until

SURROGATE = "\ud800"
"""What JSON's ``"\\ud800"`` decodes to: a ``str`` that no encoder takes."""


async def _ended(daemon: Any, count: int) -> list[LiveSession]:
    await until(lambda: len(daemon.finished_sessions) >= count, 60)
    return list(daemon.finished_sessions)


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"cmd": "start", "participant": SURROGATE}, "participant"),
        ({"cmd": "start", "condition": f"gaze{SURROGATE}"}, "condition"),
        ({"cmd": SURROGATE}, "cmd"),
        ({"cmd": "start", SURROGATE: 1}, "a key"),
        ({"cmd": "mark", "note": [["ok", SURROGATE]]}, "note[0][1]"),
    ],
)
async def test_text_that_is_not_utf8_is_refused_and_the_daemon_goes_on(
    tmp_path: Path, body: dict[str, Any], field: str
) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 1)
    async with stepped(config) as (daemon, _, subscriber), aiohttp.ClientSession() as http:
        assert daemon.console is not None
        api = daemon.console.url.rsplit("/console", 1)[0] + "/console/api"
        # json.dumps writes the surrogate as the escape "\ud800", as a hostile client would.
        sent = json.dumps(body).encode()
        headers = {"Content-Type": "application/json"}
        async with http.post(api, data=sent, headers=headers) as response:
            assert response.status == 400
            refused = await response.json()
        # The control socket refuses it too, before the daemon acts on it: its messages
        # cannot carry a surrogate in msgpack, so its answerer is asked directly.
        answered = await daemon.control.answerer.answer(body)
        # The service goes on: the next start runs its session to the end.
        session = await start_session(daemon.control.endpoint, participant="p01")
        (ended,) = await _ended(daemon, 1)
        await until(lambda: any(p["event"] == "ended" for p in subscriber.of("session", session)))
    assert refused["ok"] is False
    assert refused["error"].startswith(f"{field}: not UTF-8 text")
    assert answered == refused
    assert ended.session_id == session
    assert ended.end_reason == "finished"
    assert daemon.health().events_unpublishable == 0


async def test_the_client_refuses_text_that_is_not_utf8_before_sending() -> None:
    # A command line's $'\xff' arrives in argv as the surrogate "\udcff".
    with pytest.raises(Exception, match=r"^participant: not UTF-8 text") as raised:
        await request("tcp://127.0.0.1:9", {"cmd": "start", "participant": "\udcff"}, 0.1)
    assert type(raised.value).__name__ == "RequestError"


def test_gazed_detect_refuses_text_that_is_not_utf8_in_a_line() -> None:
    sidecar = Sidecar(load_config())
    line = json.dumps({"kind": "session", "participant": SURROGATE})
    reply = json.loads(sidecar.answer(line))
    assert reply["error"].startswith("participant: not UTF-8 text")
    assert sidecar.sessions == 0
    assert json.loads(sidecar.answer('{"kind": "session", "participant": "p1"}')) == {"ok": True}


async def test_a_session_that_fails_inside_ends_as_internal_error_and_the_next_runs(
    tmp_path: Path,
) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2)
    async with stepped(config, broken_url="?page=2") as (daemon, robot, subscriber):
        first = await start_session(daemon.control.endpoint, participant="p01")
        await _ended(daemon, 1)
        second = await start_session(daemon.control.endpoint, participant="p02")
        failed, finished = await _ended(daemon, 2)
        await until(lambda: any(p["event"] == "ended" for p in subscriber.of("session", second)))
    assert (failed.session_id, failed.end_reason) == (first, INTERNAL_ERROR)
    assert (finished.session_id, finished.end_reason) == (second, "finished")
    reasons = [p["reason"] for p in subscriber.of("session") if p["event"] == "ended"]
    assert reasons == [INTERNAL_ERROR, "finished"]
    assert failed.recorder is not None
    (end,) = of_type(records(failed.recorder.folder), "end")
    assert end["reason"] == INTERNAL_ERROR
    # The participant is told, and the tablet goes blank, as for a recording that fails.
    assert RECORDING_FAILED_SAY in robot.said
    assert robot.shown[-3][1] == "about:blank"


async def test_a_frame_a_session_fails_on_ends_that_session_not_the_pipeline(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen = 0
    on_frame = LiveSession.on_frame

    def failing(self: LiveSession, frame: Any) -> Any:
        nonlocal seen
        seen += 1
        if seen == 10:
            raise ValueError("a bug on the tenth frame")
        return on_frame(self, frame)

    monkeypatch.setattr(LiveSession, "on_frame", failing)
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2)
    async with stepped(config) as (daemon, _, _):
        first = await start_session(daemon.control.endpoint, participant="p01")
        await _ended(daemon, 1)
        second = await start_session(daemon.control.endpoint, participant="p02")
        failed, finished = await _ended(daemon, 2)
    assert (failed.session_id, failed.end_reason) == (first, INTERNAL_ERROR)
    assert (finished.session_id, finished.end_reason) == (second, "finished")
    assert failed.recorder is not None
    recording = records(failed.recorder.folder)
    assert len(of_type(recording, "frame")) == 9  # the frames before the one it failed on
    assert of_type(recording, "end")[0]["reason"] == INTERNAL_ERROR


async def test_a_mark_after_an_advance_counts_for_the_page_still_on_the_tablet(
    tmp_path: Path,
) -> None:
    # Right after a gaze advance, while the robot speaks the transition and the page is
    # still on the tablet, the experimenter's late mark (the advance came too soon) was
    # refused: "no page is on screen to mark".
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2)
    replies: list[asyncio.Task[dict[str, Any]]] = []
    async with stepped(config, {1: "gaze", 2: "gaze"}) as (daemon, _, subscriber):

        def mark_on_advance(event: Event[Any]) -> None:
            if isinstance(event.payload, PageAdvanced) and event.payload.page == 1:
                mark = daemon.control.answerer.answer({"cmd": "mark"})
                replies.append(asyncio.get_running_loop().create_task(mark))

        daemon.publisher.listen(mark_on_advance)
        session = await start_session(daemon.control.endpoint, participant="p01")
        (ended,) = await _ended(daemon, 1)
        await until(lambda: any(p["event"] == "ended" for p in subscriber.of("session", session)))
    (reply,) = [task.result() for task in replies]
    assert reply == {"ok": True, "session": session, "page": 1}
    assert ended.recorder is not None
    recording = records(ended.recorder.folder)
    (mark,) = of_type(recording, "mark")
    (advance, _) = of_type(recording, "advance")
    shown = of_type(recording, "page")
    assert (mark["page"], mark["after_advance"]) == (1, True)
    assert advance["t_us"] <= mark["t_us"] < shown[1]["t_us"]  # before page 2 was shown
    assert read_recording(ended.recorder.folder).marks() == {1: mark["t_us"]}
    (event,) = subscriber.of("mark", session)
    assert (event["page"], event["after_advance"]) == (1, True)


async def test_a_listener_told_a_session_ended_finds_its_recording_whole(tmp_path: Path) -> None:
    # `session ended` was published before the end record was written and the file closed:
    # a listener that opened the recording then found it incomplete.
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2)
    seen: list[list[dict[str, Any]]] = []
    async with stepped(config) as (daemon, _, _):

        def read_on_ended(event: Event[Any]) -> None:
            if isinstance(event.payload, SessionEnded):
                (folder,) = (tmp_path / "recordings").iterdir()
                seen.append(records(folder))  # read at once, as the event comes

        daemon.publisher.listen(read_on_ended)
        await start_session(daemon.control.endpoint, participant="p01")
        (ended,) = await _ended(daemon, 1)
    (recording,) = seen
    assert recording[-1]["type"] == "end"
    assert recording[-1]["reason"] == ended.end_reason == "finished"
