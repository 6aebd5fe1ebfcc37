"""``gazed detect``'s ``anchors`` line: the calibration check, as the daemon's corrects page 1."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import pytest

from gazed.config import load_config
from gazed.detect import anchors as anchors_module
from gazed.detect.sidecar import Sidecar
from gazed.record.reader import Recording, read_recording
from gazed.record.schema import Kind
from gazed.service.daemon import Daemon
from gazed.study.participant import Participant, Profile, Scene
from gazed.study.replay import replay_recording
from gazed.study.scripted import ParticipantEstimator
from robot_adapters.call_log import CallLog
from robot_adapters.mock_robot import MockRobot
from tests.detect.test_sidecar import FACE, TABLET, S, ask, frame, page, reading, run
from tests.service.test_calibration import CHECK, calibrate
from tests.support.live import FPS, live_config, running, start_session
from tests.support.models import FACE_GREY, grey_frames
from tests.support.streams import until
from tests.support.traces import config

ADAPTIVE = 'detector.kind="adaptive"'
BIAS = (0.0, 12.0)
"""A participant whose model reads 12 degrees up: their reading lands on the face AOI."""
CHECK_S = ((0, 1), (2, 3))
"""The check's windows, seconds: at the face, then at the tablet."""


def anchors(target: str, t_us: int, end_us: int) -> dict[str, Any]:
    return {"kind": "anchors", "target": target, "t_us": t_us, "end_us": end_us}


def biased(messages: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The frames as the biased participant's model reads them."""
    return [
        m
        if m["kind"] != "frame" or m["yaw"] is None
        else {**m, "yaw": m["yaw"] + BIAS[0], "pitch": m["pitch"] + BIAS[1]}
        for m in messages
    ]


def check_frames() -> list[dict[str, Any]]:
    (f0, f1), (t0, t1) = CHECK_S
    return [frame(t, FACE) for t in range(f0 * S, f1 * S, 100_000)] + [
        frame(t, TABLET) for t in range(t0 * S, t1 * S, 100_000)
    ]


def check_lines() -> list[dict[str, Any]]:
    (f0, f1), (t0, t1) = CHECK_S
    return [anchors("face", f0 * S, f1 * S), anchors("tablet", t0 * S, t1 * S)]


def page_one() -> list[dict[str, Any]]:
    """The greeting, page 1 at 5 s, read for 3 s, then a look at the robot."""
    return [{"kind": "say", "t_us": 3 * S, "end_us": 5 * S}, page(1, 5 * S)]


def frame_replies(replies: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [r for r in replies if "t_us" in r]


# --- the line -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        (anchors("eyes", 0, S), 'needs "target": "face" (the robot\'s eyes) or "tablet"'),
        ({**anchors("face", 0, S), "target": ["face"]}, 'or "tablet" (the tablet\'s dot), got an'),
        (anchors("face", S, 0), "anchors end_us = 0 is before its t_us = 1000000"),
        ({**anchors("face", 0, S), "t_us": 0.5}, "anchors t_us = 0.5: must be an integer number"),
        ({**anchors("face", 0, S), "page": 1}, 'unknown field "page"; allowed: end_us, kind,'),
        ({"kind": "anchors", "target": "face", "t_us": 0}, "an anchors line needs 'end_us'"),
    ],
)
def test_a_malformed_anchors_line_gets_one_error(line: dict[str, Any], expected: str) -> None:
    reply = ask(Sidecar(config(ADAPTIVE)), line)
    assert list(reply) == ["error"]
    assert expected in reply["error"]


@pytest.mark.parametrize("kind", ["paper", "adaptive"])
def test_overlapping_or_stale_intervals_are_refused_by_either_kind(kind: str) -> None:
    sidecar = Sidecar(config(f'detector.kind="{kind}"'))
    assert ask(sidecar, anchors("face", 0, S)) == {"ok": True}
    assert ask(sidecar, anchors("tablet", S, 2 * S)) == {"ok": True}  # touching: no frame in both
    assert ask(sidecar, anchors("tablet", 2 * S, 2 * S)) == {"ok": True}  # empty: no frame
    overlap = ask(sidecar, anchors("tablet", S // 2, 3 * S))["error"]
    assert overlap == (
        "anchors [500000, 3000000) overlaps the face anchors [0, 1000000) sent since the "
        "last page: a frame is an anchor of one target at most"
    )
    assert ask(sidecar, page(1, 4 * S)) == {"ok": True}
    assert ask(sidecar, anchors("face", 3 * S, 5 * S))["error"] == (
        "anchors t_us = 3000000 is before the last page's show (4000000): an anchors line "
        "comes before the page line after its frames"
    )
    # A page line forgets the intervals: a check after it may cover any time from its show.
    assert ask(sidecar, anchors("face", 4 * S, 5 * S)) == {"ok": True}


def test_the_paper_detector_accepts_anchors_and_ignores_them() -> None:
    stream = biased(check_frames() + page_one() + reading(5 * S + S // 2, 3, 2))
    plain = run(Sidecar(config()), stream)
    told = run(Sidecar(config()), check_lines() + stream)
    assert told[:2] == [{"ok": True}, {"ok": True}]
    assert told[2:] == plain
    assert not any(r.get("advance") for r in plain)  # the bias costs the paper page 1


# --- page 1, corrected ----------------------------------------------------------------------


def test_with_a_check_first_page_1_is_corrected() -> None:
    without, seeded = Sidecar(config(ADAPTIVE)), Sidecar(config(ADAPTIVE))
    stream = biased(check_frames() + page_one() + reading(5 * S + S // 2, 3, 2))
    first = 2 + len(check_frames()) + 1  # the first frame of page 1 in ``stream``
    run(without, stream[:first])
    run(seeded, check_lines() + stream[:first])
    assert without.calibrator is not None
    assert seeded.calibrator is not None
    assert without.calibrator.offset_deg == (0.0, 0.0)
    yaw, pitch = seeded.calibrator.offset_deg
    assert yaw == 0.0  # no yaw bias: within min_offset_deg, left alone
    assert 8.0 < pitch < BIAS[1]  # most of it: the estimate less min_offset_deg
    rest = stream[first:]
    unseeded = [r["advance"] for r in run(without, rest) if r["advance"]]
    corrected = [r["advance"] for r in run(seeded, rest) if r["advance"]]
    assert unseeded == []  # the reading looks like the face: it never engages
    assert corrected == [{"reason": "gaze", "t_us": 9_100_000}]


def test_during_the_check_frames_are_on_no_page_and_labelled_as_before_it() -> None:
    stream = biased(check_frames())
    plain = run(Sidecar(config(ADAPTIVE)), stream)
    told = frame_replies(run(Sidecar(config(ADAPTIVE)), check_lines() + stream))
    assert told == plain
    assert {(r["page"], r["state"], r["advance"]) for r in told} == {(None, "idle", None)}


def test_an_anchors_line_before_or_after_its_frames_decides_alike() -> None:
    (f0, f1), (t0, t1) = CHECK_S
    face, tablet = check_lines()
    # A frame of each window before its line, the rest after; frames outside both windows.
    lines = biased(
        [frame(f0 * S, FACE), face]
        + [frame(t, FACE) for t in range(f0 * S + 100_000, f1 * S, 100_000)]
        + [frame(int(1.5 * S), FACE)]
        + [frame(t, TABLET) for t in range(t0 * S, t1 * S, 100_000)]
        + [tablet, frame(int(3.5 * S), FACE)]
    )
    before = [m for m in lines if m["kind"] == "anchors"] + [
        m for m in lines if m["kind"] == "frame"
    ]
    after = [m for m in lines if m["kind"] == "frame"] + [face, tablet]
    tail = page_one() + biased(reading(5 * S + S // 2, 3, 2))
    results = []
    for order in (lines, before, after):
        sidecar = Sidecar(config(ADAPTIVE))
        replies = frame_replies(run(sidecar, order + tail))
        assert sidecar.calibrator is not None
        results.append((replies, sidecar.calibrator.offset_deg))
    assert results[1] == results[0]
    assert results[2] == results[0]
    assert results[0][1] != (0.0, 0.0)


def test_frames_held_for_a_late_line_are_the_most_recent(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(anchors_module, "MAX_HELD_FRAMES", 5)
    (t0, t1) = CHECK_S[1]
    tablet = biased([frame(t, TABLET) for t in range(t0 * S, t1 * S, 100_000)])
    results = []
    for lines in ([anchors("tablet", t0 * S, t1 * S), *tablet], [*tablet, check_lines()[1]]):
        sidecar = Sidecar(config(ADAPTIVE))
        run(sidecar, lines + page_one() + biased([frame(5 * S + S // 2, TABLET)]))
        assert sidecar.calibrator is not None
        results.append(sidecar.calibrator.estimate_deg)
    # Ten frames sent first are all anchors; sent before the line, the last five only: both
    # reach the tablet pool's minimum of five, but from different anchors.
    assert results[0] != (0.0, 0.0)
    assert results[1] != (0.0, 0.0)
    assert results[0] != results[1]


# --- the daemon's calibration check, told to ``gazed detect`` -------------------------------


def _frame_line(record: dict[str, Any]) -> dict[str, Any]:
    return {
        "kind": "frame",
        "t_us": record["t_us"],
        "yaw": record["yaw_raw"],
        "pitch": record["pitch_raw"],
        "spread_yaw": record.get("yaw_spread"),
        "spread_pitch": record.get("pitch_spread"),
        "eye": record["eye"],
    }


def _as_lines(check: Recording | None, session: Recording) -> list[dict[str, Any]]:
    """The check's frames and windows (if any), then the session's speech, pages and
    frames, as a client that ran them would send them: in time order, a page before its
    frames."""
    lines: list[dict[str, Any]] = []
    if check is not None:
        (result,) = check.of(Kind.CALIBRATION)
        lines = [_frame_line(r) for r in check.of(Kind.FRAME)]
        lines += [anchors(target, *result[f"{target}_us"]) for target in ("face", "tablet")]
    timed: list[tuple[int, int, dict[str, Any]]] = []
    for start_us, end_us in session.says_us():
        timed.append((end_us, 0, {"kind": "say", "t_us": start_us, "end_us": end_us}))
    for r in session.of(Kind.PAGE):
        timed.append((int(r["t_us"]), 0, page(int(r["page"]), int(r["t_us"]))))
    timed += [(int(r["t_us"]), 1, _frame_line(r)) for r in session.of(Kind.FRAME)]
    timed.sort(key=lambda entry: entry[:2])
    return lines + [line for _, _, line in timed]


def _transitions(lines: list[dict[str, Any]], replies: list[dict[str, Any]]) -> list[Any]:
    """The state changes the replies tell, as the recording's state records have them."""
    found, state = [], "idle"
    for line, reply in zip(lines, replies, strict=True):
        if line["kind"] == "page":
            state = "idle"
        elif line["kind"] == "frame" and reply["state"] != state:
            found.append((reply["t_us"], reply["page"], state, reply["state"]))
            state = reply["state"]
    return found


async def _live_session(
    tmp_path: Path,
    estimator: ParticipantEstimator,
    pages: int,
    *extra: str,
    check: bool = False,
    seconds_per_word: float = 0.0,
) -> Recording:
    """An adaptive session on a daemon against the mock robot, its participant the
    scripted ``estimator``, after the daemon's calibration check with ``check``: the
    session's recording."""
    mock = MockRobot(
        grey_frames(FACE_GREY),
        fps=FPS,
        seconds_per_word=seconds_per_word,
        log=CallLog(listener=estimator.robot_did),
    )
    url = mock.start("tcp://127.0.0.1:0")
    try:
        daemon = Daemon(
            live_config(tmp_path, url, pages, *extra, kind="adaptive"), estimator=estimator
        )
        async with running(daemon):
            if check:
                reply = await calibrate(daemon.control.endpoint)
                assert reply["ok"], reply
            await start_session(daemon.control.endpoint, participant="p1")
            await until(lambda: bool(daemon.finished_sessions), 60)
    finally:
        mock.close()
    (live,) = daemon.finished_sessions
    assert live.recorder is not None
    return read_recording(live.recorder.folder)


@pytest.mark.needs_qi
async def test_a_daemon_check_and_session_told_to_gazed_detect_decide_alike(
    tmp_path: Path,
) -> None:
    scene = load_config(overrides=list(CHECK))
    profile = Profile(noise_deg=3.0, bias_yaw_deg=4.0, bias_pitch_deg=10.0, reading_s=2.0)
    estimator = ParticipantEstimator(
        Participant(profile, Scene.from_config(scene), seed=5),
        face_say=scene.calibration.face_say,
        tablet_say=scene.calibration.tablet_say,
    )
    # One timeout for every page, as gazed detect has it (scenario.timeout_s). No
    # smoothing: live, the session's starts afresh after the check, where gazed detect's
    # one stream smooths the check's last frames into the next (docs/detect.md).
    settings = (*CHECK, "scenario.timeout_s=8.0", "smoothing.window=1")
    session = await _live_session(tmp_path, estimator, 3, *settings, check=True)
    (folder,) = (tmp_path / "recordings" / "calibrations").iterdir()
    lines = _as_lines(read_recording(folder), session)
    sidecar = Sidecar(session.config())
    replies = run(sidecar, lines)
    assert all("error" not in r for r in replies), [r for r in replies if "error" in r][:1]
    frames = session.of(Kind.FRAME)
    assert not any(r["late"] for r in frames)  # live, every frame reached the core in time
    told = [reply for line, reply in zip(lines, replies, strict=True) if line["kind"] == "frame"]
    told = told[-len(frames) :]  # the session's, after the check's
    assert [(r["t_us"], r["page"], r["label"]) for r in told] == [
        (r["t_us"], r["page"], r["aoi"]) for r in frames
    ]
    assert _transitions(lines, replies) == [
        (r["t_us"], r["page"], r["from"], r["to"]) for r in session.of(Kind.STATE)
    ]
    advances = [r["advance"] for r in replies if r.get("advance")]
    assert advances == [
        {"reason": r["reason"], "t_us": r["t_us"]} for r in session.of(Kind.ADVANCE)
    ]
    # Page 1 was corrected, live and in gazed detect alike, and read to its end by gaze.
    assert sidecar.calibrator is not None
    assert sidecar.calibrator.offset_deg != (0.0, 0.0)
    assert advances[0]["reason"] == "gaze"


@pytest.mark.needs_qi
async def test_page_1_corrected_from_the_greeting_live_in_a_replay_and_in_gazed_detect(
    tmp_path: Path,
) -> None:
    """No check: the early estimate (algorithm.md 11.4) corrects page 1 part-way through,
    live, in the replay of its recording and in gazed detect alike, frame by frame."""
    scene = load_config()
    profile = Profile(noise_deg=3.0, bias_yaw_deg=2.0, bias_pitch_deg=11.0, reading_s=5.0)
    estimator = ParticipantEstimator(Participant(profile, Scene.from_config(scene), seed=2))
    # "This is 1.": a greeting of about two seconds.
    session = await _live_session(
        tmp_path, estimator, 2, "scenario.timeout_s=9.0", seconds_per_word=0.7
    )
    frames = session.of(Kind.FRAME)
    assert not any(r["late"] for r in frames)
    lines = _as_lines(None, session)
    sidecar = Sidecar(session.config())
    replies = run(sidecar, lines)
    told = [reply for line, reply in zip(lines, replies, strict=True) if line["kind"] == "frame"]
    recorded = [(r["t_us"], r["page"], r["aoi"]) for r in frames]
    assert [(r["t_us"], r["page"], r["label"]) for r in told] == recorded
    replayed = replay_recording(session, session.config())
    assert [(s.t_us, page_of, s.aoi.value) for s, page_of in replayed.samples] == recorded
    # Page 1 started as the paper's and was corrected part-way through, then read by gaze.
    shown = next(r["t_us"] for r in session.of(Kind.PAGE) if r["page"] == 1)
    first = [r for r in frames if r["page"] == 1 and r["pitch"] is not None]
    early = shown + session.config().adaptive.params().tablet_from_us + 2_500_000
    # Before the early estimate, exactly what the paper's detector made of the same frames
    # (the recorded pitch is smoothed, so it is compared with the paper's smoothed pitch).
    config = session.config()
    paper = dataclasses.replace(config, detector=dataclasses.replace(config.detector, kind="paper"))
    uncorrected = {s.t_us: s.pitch_deg for s, _ in replay_recording(session, paper).samples}
    before = [r for r in first if r["t_us"] < early]
    assert before
    assert [r["pitch"] for r in before] == pytest.approx([uncorrected[r["t_us"]] for r in before])
    after = [r for r in first if r["t_us"] >= early + S]  # the smoothing window corrected
    assert after
    assert all(uncorrected[r["t_us"]] - r["pitch"] > 4.0 for r in after)
    assert next(r["reason"] for r in session.of(Kind.ADVANCE)) == "gaze"
