"""Sessions and calibration checks on the stepped rig (tests/support/stepped.py): the
daemon's host clock moves only with the frames, so what these tests check holds however
busy the machine is."""

from __future__ import annotations

import asyncio
import itertools
import time
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gazed.config import Config, to_toml
from gazed.service.bus.control import request
from gazed.service.daemon import Daemon
from gazed.vision.estimator import GazeEstimate, estimator_from_config
from robot_adapters.base import Image
from tests.support.cli import run_cli
from tests.support.live import (
    FPS,
    KINDS,
    live_config,
    of_type,
    records,
    replays_like_live,
    start_session,
)
from tests.support.stepped import LOOK_FRAMES, stepped
from tests.support.streams import free_port, until

PLAN = {1: "gaze", 2: "timeout", 3: "gaze"}


async def _session(daemon: Daemon, **fields: Any) -> str:
    """Start a session and return its id once it has ended."""
    session = await start_session(daemon.control.endpoint, **fields)
    await until(lambda: bool(daemon.finished_sessions), 60)
    return session


class _Slow:
    """The configured model, ``seconds`` slower a frame: a loaded machine."""

    def __init__(self, config: Config, seconds: float) -> None:
        self._model = estimator_from_config(config)
        self.provider = self._model.provider
        self._seconds = seconds

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        time.sleep(self._seconds)
        return self._model.estimate(image_bgr, t_capture_s)


def _from_the_first_page(folder: Path) -> list[tuple[int, str, Any]]:
    """A recording's pages, frames and advances from the first page shown on, each at
    the index of its frame period counted from that page.

    A page shown while the frame before it is in inference starts at that frame's capture
    time, and one shown just after it a microsecond later: which comes first is the one
    thing load can change here (a real robot has the same race), so times are compared
    by frame period, and records of one period by kind."""
    recording = records(folder)
    period_us = round(1e6 / FPS)
    first = of_type(recording, "page")[0]["t_us"] // period_us
    keep = {"page": "page", "frame": "aoi", "advance": "reason"}
    return sorted(
        (r["t_us"] // period_us - first, r["type"], r[keep[r["type"]]])
        for r in recording
        if r["type"] in keep and r["t_us"] // period_us >= first
    )


@pytest.mark.parametrize("kind", KINDS)
async def test_pages_advance_by_gaze_or_at_their_deadline(tmp_path: Path, kind: str) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 3, kind=kind)
    async with stepped(config, PLAN) as (daemon, robot, subscriber):
        session = await _session(daemon, participant="p01")
        await until(lambda: any(p["event"] == "ended" for p in subscriber.of("session", session)))
    live = daemon.finished_sessions[0]
    assert [(a.page, a.reason.value) for a in live.advances] == [
        (1, "gaze"),
        (2, "timeout"),
        (3, "gaze"),
    ]
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    shown = of_type(recording, "page")
    advances = of_type(recording, "advance")
    assert advances[1]["t_us"] == shown[1]["deadline_us"]
    # In frames after the show: the same for both pages read by gaze, after the look at the
    # tablet and within one disengagement window of it; the timeout at 1.5 s exactly.
    delays = [
        round((a["t_us"] - p["t_us"]) * FPS / 1e6) for a, p in zip(advances, shown, strict=True)
    ]
    assert delays[0] == delays[2]
    assert LOOK_FRAMES < delays[0] <= LOOK_FRAMES + 0.3 * FPS
    assert delays[1] == 1.5 * FPS
    # The robot was asked for each page once, in order. Each counts from when the robot
    # had it: the capture time of the newest frame then (or a microsecond after it, once
    # the core has seen that frame, so that it does not count for the page).
    assert [url.rsplit("page=", 1)[1] for _, url in robot.shown] == ["1", "2", "3"]
    period_us = round(1e6 / FPS)
    for record, (index, _) in zip(shown, robot.shown, strict=True):
        assert record["t_us"] - (index - 1) * period_us in {0, 1}
    replays_like_live(live.recorder.folder)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("step_s", [-30.0, 30.0])
async def test_a_step_in_the_robots_clock_is_taken_out(
    tmp_path: Path, step_s: float, kind: str
) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 3, kind=kind)
    async with stepped(config, PLAN, own_clock=True, step_s=step_s, step_after=10) as (
        daemon,
        _,
        _,
    ):
        await _session(daemon)
    live = daemon.finished_sessions[0]
    assert [(a.page, a.reason.value) for a in live.advances] == [
        (1, "gaze"),
        (2, "timeout"),
        (3, "gaze"),
    ]
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    (step,) = of_type(recording, "clock_step")
    assert abs(step["correction_us"] / 1e6 + step_s) < 0.2
    times = [f["t_us"] for f in of_type(recording, "frame")]
    assert times == sorted(times)
    assert max(b - a for a, b in itertools.pairwise(times)) < 1.5e6
    shown = of_type(recording, "page")
    assert of_type(recording, "advance")[1]["t_us"] == shown[1]["deadline_us"]
    replays_like_live(live.recorder.folder)


async def test_a_slower_machine_records_the_same_session(tmp_path: Path) -> None:
    sessions = []
    # 20 ms more a frame: the brightness model alone takes well under one.
    for name, slow_s in (("fast", 0.0), ("slow", 0.02)):
        config = live_config(tmp_path / name, "tcp://127.0.0.1:9", 3)
        async with stepped(config, PLAN, estimator=_Slow(config, slow_s)) as (daemon, _, _):
            await _session(daemon)
        recorder = daemon.finished_sessions[0].recorder
        assert recorder is not None
        sessions.append(_from_the_first_page(recorder.folder))
    fast, slow = sessions
    assert [r[2] for r in fast if r[1] == "advance"] == ["gaze", "timeout", "gaze"]
    assert slow == fast


@pytest.mark.parametrize("kind", KINDS)
async def test_button_mode_advances_by_the_tablet_button_only(tmp_path: Path, kind: str) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2, kind=kind)
    async with stepped(config) as (daemon, robot, _):
        await start_session(daemon.control.endpoint, condition="button")
        live = daemon.session
        assert live is not None

        def fetch(request: str | urllib.request.Request) -> bytes:
            with urllib.request.urlopen(request, timeout=5) as reply:
                return bytes(reply.read())

        for page in (1, 2):
            await until(lambda: len(robot.shown) == page, 20)  # noqa: B023 (awaited at once)
            url = robot.shown[-1][1]
            assert url.endswith(f"?page={page}")
            html = await asyncio.to_thread(fetch, url)
            assert b'id="gazed-button"' in html
            # The reader looks back; the shadow detector sees it, and the page stays past
            # its 1.5 s timeout too (there is none in button mode): 2 s of frames.
            shown_us = robot.clock.now_us()
            await until(lambda: robot.clock.now_us() - shown_us >= 2_000_000, 20)  # noqa: B023
            assert len(live.advances) == page - 1
            press = urllib.request.Request(
                url.rsplit("/scenario/", 1)[0] + "/button", data=b"page=%d" % page
            )
            assert await asyncio.to_thread(fetch, press) == b'{"ok": true}'
        await until(lambda: bool(daemon.finished_sessions), 10)
    assert [a.reason.value for a in live.advances] == ["button", "button"]
    assert live.recorder is not None
    recording = records(live.recorder.folder)
    completions = of_type(recording, "completion")
    presses = of_type(recording, "button")
    assert [c["page"] for c in completions] == [1, 2]
    assert [p["page"] for p in presses] == [1, 2]
    assert all(c["t_us"] < p["t_us"] for c, p in zip(completions, presses, strict=True))
    assert of_type(recording, "watchdog") == []
    replays_like_live(live.recorder.folder)


CHECK = ("calibration.settle_s=0.2", "calibration.collect_s=1.0")
"""A short check: a second of frames at each target."""


async def test_the_check_measures_every_frame_of_its_windows(tmp_path: Path) -> None:
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2, *CHECK)
    async with stepped(config) as (daemon, robot, _):
        reply = await request(daemon.control.endpoint, {"cmd": "calibrate"}, 60)
    assert reply["ok"], reply
    # The brightness model: a dark frame looks at the face (pitch -8), a bright one at the
    # tablet (-24), yaw 0; the default AOIs' centres are at -7.7 and -23.0 degrees. Each
    # window holds a second of frames at 20 fps, every one at its target.
    for target, pitch in (("face", -0.3), ("tablet", -1.0)):
        numbers = reply[target]
        assert numbers["frames"] == numbers["gaze_frames"] == FPS
        assert numbers["hit_rate"] == numbers["corrected_hit_rate"] == 1.0
        assert numbers["offset_deg"] == pytest.approx([0.0, pitch], abs=0.2)
    assert (reply["improves"], reply["gain"]) == (False, 0.0)
    sentences = config.calibration
    assert robot.said == [sentences.face_say, sentences.tablet_say, sentences.done_say]
    assert [url for _, url in robot.shown] == [daemon.pages.target_url()]
    written = records(Path(reply["recording"]))
    (result,) = of_type(written, "calibration")
    frames = of_type(written, "frame")
    for target in ("face", "tablet"):
        start_us, end_us = result[f"{target}_us"]
        taken = [f for f in frames if start_us <= f["t_us"] < end_us]
        assert len(taken) == FPS
        assert {f["aoi"] for f in taken} == {target}


async def test_gazed_calibrate_prints_the_summary_or_one_line(tmp_path: Path) -> None:
    port = free_port()
    control = f'events.control="tcp://127.0.0.1:{port}"'
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 1, *CHECK, control)
    path = tmp_path / "gazed.toml"
    path.write_text(to_toml(config))
    async with stepped(config) as (daemon, _, _):
        shown = await asyncio.to_thread(
            run_cli, "calibrate", "--config", path, "--participant", "p9"
        )
        as_json = await asyncio.to_thread(run_cli, "calibrate", "--config", path, "--json")
        # A session running (in button mode it waits for a press): the daemon refuses.
        await start_session(daemon.control.endpoint, condition="button")
        refused = await asyncio.to_thread(run_cli, "calibrate", "--config", path)
    assert shown.code == 0, shown.err
    lines = shown.out.splitlines()
    assert lines[0].startswith("calibration check ")
    assert lines[0].endswith("of participant 'p9'")
    assert lines[1].startswith("  face ")
    assert "hit rate 100 % (paper's AOIs)" in lines[1]
    assert lines[2].startswith("  tablet ")
    assert "the adaptive detector's correction" in lines[3]
    assert lines[-1].startswith("  recording: ")
    assert as_json.code == 0
    (reply,) = as_json.json_lines()
    assert reply["ok"]
    assert reply["participant"] == ""
    assert refused.code == 1
    assert refused.err.startswith("gazed calibrate: session ")
    assert refused.err.count("\n") == 1
    away = f'events.control="tcp://127.0.0.1:{free_port()}"'
    nobody = await asyncio.to_thread(run_cli, "calibrate", "--set", away)
    assert nobody.code == 1
    assert nobody.err.startswith("gazed calibrate: tcp://127.0.0.1:")
    assert "nothing accepted the connection within 3 s: is gazed run running" in nobody.err
    assert nobody.err.count("\n") == 1
