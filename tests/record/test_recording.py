"""Recordings read back and replayed from the command line: torn records, versions,
overrides, button sessions, annotations. The recordings come from a real live session."""

from __future__ import annotations

import asyncio
import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from gazed.core.pages import Mode
from gazed.errors import MissingFileError, RecordingError
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.service.daemon import Daemon
from tests.support.cli import run_cli
from tests.support.live import (
    KINDS,
    hand_made,
    participant,
    record_session,
    replays_like_live,
    start_session,
)
from tests.support.paths import REPO
from tests.support.streams import until

pytestmark = pytest.mark.needs_qi


async def _record(
    tmp_path: Path, plan: dict[int, str], condition: str = "gaze", *extra: str
) -> Path:
    async def drive(daemon: Daemon, robot: Any) -> None:
        reader = asyncio.create_task(participant(robot, plan))
        await start_session(daemon.control.endpoint, participant="p3", condition=condition)
        if condition == "button":
            for page in (1, 2, 3):
                await until(lambda k=page: len(robot.log.named("showWebview")) == k, 20)  # type: ignore[misc]
                await asyncio.sleep(1.5)
                assert daemon.session is not None
                daemon.session.press(page)
        await until(lambda: bool(daemon.finished_sessions), 30)
        reader.cancel()

    return await record_session(tmp_path, 3, drive, *extra)


@pytest.fixture(scope="module", params=KINDS)
def recorded(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    folder = tmp_path_factory.mktemp("live")
    kind = f"detector.kind={json.dumps(request.param)}"
    return asyncio.run(_record(folder, {1: "gaze", 2: "timeout", 3: "gaze"}, "gaze", kind))


def test_replay_of_a_recording_says_it_matches_the_live_run(recorded: Path) -> None:
    replays_like_live(recorded)
    result = run_cli("replay", recorded)
    assert result.code == 0, result.err
    assert "the same decisions as the live run" in result.out
    assert "turns: 2, by gaze: 1 (50.0 %); page 3 ended by gaze" in result.out
    lines = run_cli("replay", recorded, "--json").json_lines()
    advances = [(e["page"], e["reason"]) for e in lines if e["event"] == "advance"]
    assert advances == [(1, "gaze"), (2, "timeout"), (3, "gaze")]


def test_overridden_parameters_change_the_decisions(recorded: Path) -> None:
    # A face share can never exceed 1: pages time out, with their recorded timeouts; the
    # last one, shown later than live, is unfinished when the recording ends.
    result = run_cli("replay", recorded, "--json", "--set", "detector.tau_d=1.0")
    assert result.code == 0, result.err
    reasons = [e["reason"] for e in result.json_lines() if e["event"] == "advance"]
    assert reasons == ["timeout"] * 2
    shorter = run_cli("replay", recorded, "--json", "--set", "scenario.timeout_s=0.5")
    pages = [e for e in shorter.json_lines() if e["event"] in {"page", "advance"}]
    for shown, advanced in zip(pages[::2], pages[1::2], strict=True):
        assert advanced["t"] - shown["t"] <= 0.5 + 1e-6


def test_a_torn_last_record_is_skipped_with_a_warning(recorded: Path, tmp_path: Path) -> None:
    copy = tmp_path / "torn"
    shutil.copytree(recorded, copy)
    with (copy / "session.jsonl").open("a") as stream:
        stream.write('{"type": "frame", "t_us": 12')  # kill -9 mid-write
    recording = read_recording(copy)
    assert recording.torn
    result = run_cli("replay", copy)
    assert result.code == 0
    assert "torn last record skipped" in result.out + result.err


def test_a_bad_record_or_a_newer_format_is_one_line(recorded: Path, tmp_path: Path) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(recorded, broken)
    lines = (broken / "session.jsonl").read_text().splitlines()
    lines[3] = "not json"
    (broken / "session.jsonl").write_text("\n".join(lines) + "\n")
    result = run_cli("replay", broken)
    assert result.code == 2
    assert result.err.strip().endswith("session.jsonl:4: not a JSON record")
    newer = tmp_path / "newer"
    shutil.copytree(recorded, newer)
    meta = json.loads((newer / "meta.json").read_text())
    (newer / "meta.json").write_text(json.dumps({**meta, "format": 99}))
    with pytest.raises(RecordingError, match="newer than this gazed reads"):
        read_recording(newer)
    assert run_cli("replay", recorded, "--config", recorded / "config.toml").code == 2


def test_every_record_has_the_documented_fields_in_order(recorded: Path) -> None:
    recording = read_recording(recorded)
    assert recording.condition is Mode.GAZE
    documented = {
        Kind.START: "format session participant condition detector adaptive smoothing scenario "
        "gaze geometry aoi timeouts_us host_us",
        Kind.FRAME: "t_us seq received_us yaw_raw pitch_raw yaw_spread pitch_spread face eye "
        "yaw pitch x y aoi page late timings_ms latency_ms",
        Kind.PAGE: "event page t_us url transition_us deadline_us",
        Kind.STATE: "page t_us from to",
        Kind.ADVANCE: "page t_us reason acted_us",
        Kind.WATCHDOG: "page deadline_us fired_us newest_frame_us",
        Kind.END: "reason host_us",
    }
    for kind, fields in documented.items():
        records = recording.of(kind)
        assert records, kind
        assert {tuple(r) for r in records} == {("type", "n", *fields.split())}, kind
    assert [r["n"] for r in recording.records] == list(range(len(recording.records)))


def test_what_a_reader_cannot_use_is_one_error_naming_its_line(tmp_path: Path) -> None:
    with pytest.raises(MissingFileError, match="absent: not a gazed recording"):
        read_recording(tmp_path / "absent")
    shown = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}
    good: list[tuple[str, dict[str, Any]]] = [
        ("page", shown),
        ("frame", {"t_us": 5, "yaw_raw": None, "pitch_raw": None}),
    ]
    folder = hand_made(tmp_path, "good", good).folder
    for record, expected in [
        ('{"type": "frame", "yaw_raw": 1.0}', "the frame record has no integer t_us"),
        ('{"type": "mark", "t_us": 1.5, "page": 1}', "the mark record has no integer t_us"),
        ('{"type": "advance", "t_us": 1, "page": 1}', "the advance record's reason must be"),
    ]:
        broken = tmp_path / "broken"
        shutil.rmtree(broken, ignore_errors=True)
        shutil.copytree(folder, broken)
        lines = (broken / "session.jsonl").read_text().splitlines()
        lines.insert(2, record)
        (broken / "session.jsonl").write_text("\n".join(lines) + "\n")
        with pytest.raises(RecordingError, match=re.escape(f"session.jsonl:3: {expected}")):
            read_recording(broken)
    start = (
        (folder / "session.jsonl").read_text().replace('"condition": "gaze"', '"condition": "x"')
    )
    (folder / "session.jsonl").write_text(start)
    with pytest.raises(
        RecordingError, match=r"session\.jsonl:1: condition 'x' is not gaze or button"
    ):
        read_recording(folder)


def test_annotations_score_the_replay(recorded: Path, tmp_path: Path) -> None:
    recording = read_recording(recorded)
    advances = {r["page"]: r["t_us"] / 1e6 for r in recording.of(Kind.ADVANCE)}
    truth = tmp_path / "truth.csv"
    # Page 1 finished 0.5 s before its gaze completion (on time); page 2 never completed.
    truth.write_text(f"page,t\n1,{advances[1] - 0.5}\n2,{advances[2] - 3}\n")
    result = run_cli("replay", recorded, "--annotations", truth)
    assert result.code == 0, result.err
    assert "timing-aware accuracy [-1 s, +2 s]: 50.0 % of 2 turns" in result.out
    assert "mean latency +0.500 s" in result.out
    truth.write_text("page,t\n1,x\n")
    bad = run_cli("replay", recorded, "--annotations", truth)
    assert bad.code == 2
    assert "truth.csv:2" in bad.err


def test_a_button_recording_reports_the_would_be_completions(tmp_path: Path) -> None:
    folder = asyncio.run(_record(tmp_path, {}, condition="button"))
    result = run_cli("replay", folder)
    assert result.code == 0, result.err
    assert "the same decisions as the live run" in result.out
    assert "button condition" in result.out
    for page in (1, 2, 3):
        line = next(x for x in result.out.splitlines() if x.startswith(f"  page {page}:"))
        assert "s from the press" in line
        assert float(line.split()[2]) < 0  # the reader looked back before the press


def test_analyze_reruns_the_vision_path_on_recorded_frames_and_on_a_video(
    tmp_path: Path,
) -> None:
    import cv2

    from gazed.core.pages import PageAdvanced
    from gazed.record.annotations import write_annotations
    from gazed.study.replay import live_events

    live = asyncio.run(
        _record(tmp_path, {1: "gaze", 2: "timeout", 3: "gaze"}, "gaze", "recording.frames=true")
    )
    images = sorted((live / "frames").glob("*.jpg"))
    assert len(images) == len(read_recording(live).of(Kind.FRAME))
    # Annotated after the session: the analysed recording keeps the annotations.
    annotated = {1: 2_500_000, 2: 7_250_000}
    write_annotations(live / "annotations.csv", annotated)
    result = run_cli("analyze", live, "--out", tmp_path / "analysed")
    assert result.code == 0, result.err
    (again,) = (tmp_path / "analysed").iterdir()
    replays_like_live(again)
    assert read_recording(again).ground_truth() == annotated
    model = read_recording(again).meta["model"]
    assert model["sha256"] == read_recording(live).meta["model"]["sha256"]

    # The same model on the same frames (through JPEG): the same decisions as live.
    def advances(folder: Path) -> list[tuple[int, str]]:
        events = live_events(read_recording(folder))
        return [(e.page, e.reason) for e in events if isinstance(e, PageAdvanced)]

    assert advances(again) == advances(live)
    # A video of the session (20 fps from the session's first frame).
    video = tmp_path / "session.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter.fourcc(*"MJPG"), 20.0, (640, 480))
    for path in images:
        image = cv2.imread(str(path))
        assert image is not None
        writer.write(image)
    writer.release()
    from_video = run_cli("analyze", video, "--pages-from", live, "--out", tmp_path / "video")
    assert from_video.code == 0, from_video.err
    (made,) = (tmp_path / "video").iterdir()
    replays_like_live(made)
    # Capture times: the session's first frame, then one per 1/20 s of video.
    times = [r["t_us"] for r in read_recording(made).of(Kind.FRAME)]
    first = read_recording(live).of(Kind.FRAME)[0]["t_us"]
    assert times == [first + round(i * 1e6 / 20) for i in range(len(images))]
    assert run_cli("analyze", video, "--out", tmp_path / "x").code == 2  # no pages


def test_the_documented_record_types_are_the_schema_kinds() -> None:
    doc = (REPO / "docs" / "recording.md").read_text()
    table = doc.split("## session.jsonl")[1].split("\n## ")[0]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    documented = [row.split("`")[1] for row in rows[1:]]  # rows[0] is the header
    assert sorted(documented) == sorted(Kind)
