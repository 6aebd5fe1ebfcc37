"""``gazed detect``'s engine: the protocol, malformed lines, and the core's own decisions."""

from __future__ import annotations

import json
import random
from collections.abc import Iterable, Sequence
from typing import Any

import pytest

from gazed.config import Config
from gazed.core.aoi import Aoi
from gazed.core.detector import State
from gazed.core.pages import Event, PageAdvanced, PageShown, Reason, StateChanged
from gazed.core.timebase import to_us
from gazed.detect import sidecar as sidecar_module
from gazed.detect.sidecar import MAX_LINE_BYTES, Sidecar
from gazed.record.trace import AngleRow, Trace
from gazed.study.replay import replay_trace
from tests.support.traces import config

# Raw model degrees that land, with the built-in geometry, in the middle of each AOI.
TABLET = (0.0, -23.0)
FACE = (0.0, -7.7)
AWAY = (35.0, 25.0)
S = 1_000_000


def frame(t_us: int, gaze: tuple[float, float] | None, **extra: Any) -> dict[str, Any]:
    yaw, pitch = (None, None) if gaze is None else gaze
    return {"kind": "frame", "t_us": t_us, "yaw": yaw, "pitch": pitch, **extra}


def page(number: int, t_us: int) -> dict[str, Any]:
    return {"kind": "page", "page": number, "t_us": t_us}


def ask(sidecar: Sidecar, message: Any) -> dict[str, Any]:
    reply: dict[str, Any] = json.loads(sidecar.answer(json.dumps(message)))
    return reply


def run(sidecar: Sidecar, messages: Iterable[Any]) -> list[dict[str, Any]]:
    return [ask(sidecar, m) for m in messages]


def reading(start_us: int, tablet_s: float, face_s: float, step_us: int = 100_000) -> list[Any]:
    """A page read on the tablet for ``tablet_s``, then a look at the robot for ``face_s``."""
    frames = []
    t = start_us
    while t < start_us + to_us(tablet_s + face_s):
        frames.append(frame(t, TABLET if t < start_us + to_us(tablet_s) else FACE))
        t += step_us
    return frames


# --- the protocol -------------------------------------------------------------------------


def test_every_kind_of_line_gets_its_reply() -> None:
    sidecar = Sidecar(config())
    assert ask(sidecar, {"kind": "session", "participant": "p01"}) == {"ok": True}
    assert ask(sidecar, {"kind": "say", "t_us": 0, "end_us": 2 * S}) == {"ok": True}
    assert ask(sidecar, page(1, 2 * S)) == {"ok": True}
    line = sidecar.answer(json.dumps(frame(2 * S + 100_000, TABLET)))
    assert line == (
        '{"t_us": 2100000, "page": 1, "state": "idle", "label": "tablet", "advance": null}'
    )
    assert ask(sidecar, frame(2 * S + 200_000, None)) == {
        "t_us": 2_200_000,
        "page": None,  # no gaze: not a sample of the page (detector.count_missing = false)
        "state": "idle",
        "label": "none",
        "advance": None,
    }
    assert ask(sidecar, frame(2 * S + 300_000, AWAY))["label"] == "elsewhere"
    # Smoothed with the look away before it, a look at the face lands elsewhere.
    spread = {"spread_yaw": 3.0, "spread_pitch": None}
    assert ask(sidecar, frame(2 * S + 400_000, FACE, **spread))["label"] == "elsewhere"


def test_frames_before_any_page_belong_to_none() -> None:
    replies = run(Sidecar(config()), [frame(0, TABLET), frame(100_000, FACE)])
    assert [(r["page"], r["state"], r["advance"]) for r in replies] == [(None, "idle", None)] * 2
    assert replies[0]["label"] == "tablet"


def test_a_page_read_and_looked_up_from_advances_by_gaze() -> None:
    sidecar = Sidecar(config())
    ask(sidecar, page(3, 0))
    replies = run(sidecar, reading(0, 4.0, 3.0))
    states = [r["state"] for r in replies]
    engaged = states.index("engaged")
    assert replies[engaged]["t_us"] == S  # a full W_e after the show, the tablet share 1
    done = [r for r in replies if r["advance"] is not None]
    assert len(done) == 1
    t_adv = done[0]["t_us"]
    assert done[0] == {
        "t_us": t_adv,
        "page": 3,
        "state": "disengaged",
        "label": "face",
        "advance": {"reason": "gaze", "t_us": t_adv},
    }
    assert 4 * S < t_adv < 6 * S
    after = [r for r in replies if r["t_us"] > t_adv]
    assert after
    assert all(r["page"] is None and r["advance"] is None for r in after)
    assert all(r["state"] == "disengaged" for r in after)


def test_a_timeout_is_told_on_the_frame_at_its_deadline_which_does_not_count() -> None:
    sidecar = Sidecar(config())
    ask(sidecar, page(1, 0))
    replies = run(sidecar, [frame(t, AWAY) for t in range(0, 10 * S + 1, 100_000)])
    assert replies[-2]["t_us"] == 10 * S - 100_000
    assert replies[-2]["page"] == 1
    assert [r["advance"] for r in replies[:-1]] == [None] * (len(replies) - 1)
    assert replies[-1] == {
        "t_us": 10 * S,
        "page": None,
        "state": "idle",
        "label": "elsewhere",
        "advance": {"reason": "timeout", "t_us": 10 * S},
    }
    assert ask(sidecar, frame(10 * S + 100_000, AWAY))["advance"] is None


def test_a_timeout_is_told_on_the_first_frame_after_its_deadline_at_the_deadline() -> None:
    sidecar = Sidecar(config("scenario.timeout_s=5.0"))
    ask(sidecar, page(1, S))
    assert ask(sidecar, frame(6 * S - 1, AWAY))["page"] == 1
    late = ask(sidecar, frame(9 * S, TABLET))
    assert late["advance"] == {"reason": "timeout", "t_us": 6 * S}
    assert late["page"] is None


def test_the_watchdog_goes_first_when_a_completion_falls_on_the_deadline() -> None:
    frames = reading(0, 3.0, 4.0)
    completed = [r for r in run(_shown(config()), frames) if r["advance"] is not None]
    t_gaze = completed[0]["advance"]["t_us"]
    # The same frames with the deadline exactly on the completing frame: it no longer counts.
    replies = run(_shown(config(f"scenario.timeout_s={t_gaze / S}")), frames)
    assert [r["advance"] for r in replies if r["advance"]] == [
        {"reason": "timeout", "t_us": t_gaze}
    ]
    at = next(r for r in replies if r["t_us"] == t_gaze)
    assert at["page"] is None
    assert at["state"] == "engaged"


def _shown(cfg: Config) -> Sidecar:
    sidecar = Sidecar(cfg)
    ask(sidecar, page(1, 0))
    return sidecar


@pytest.mark.parametrize("kind", ["paper", "adaptive"])
def test_a_page_before_the_last_advanced_ends_it_and_starts_afresh(kind: str) -> None:
    sidecar = _shown(config(f'detector.kind="{kind}"'))
    replies = run(sidecar, reading(0, 3.0, 0.0))
    assert replies[-1]["state"] == "engaged"
    assert ask(sidecar, page(2, 3 * S)) == {"ok": True}
    reply = ask(sidecar, frame(3 * S + 100_000, TABLET))
    assert (reply["page"], reply["state"]) == (2, "idle")
    # Page 1's deadline would have been at 10 s: no timeout for it is ever told.
    replies = run(sidecar, [frame(t, AWAY) for t in range(4 * S, 14 * S, 100_000)])
    assert [r["advance"] for r in replies if r["advance"]] == [
        {"reason": "timeout", "t_us": 13 * S}
    ]


@pytest.mark.parametrize("kind", ["paper", "adaptive"])
def test_a_page_after_a_deadline_no_frame_reached_ends_the_old_page_untold(kind: str) -> None:
    sidecar = _shown(config(f'detector.kind="{kind}"'))
    ask(sidecar, frame(S, TABLET))
    assert ask(sidecar, page(2, 15 * S)) == {"ok": True}
    reply = ask(sidecar, frame(15 * S, TABLET))
    assert (reply["page"], reply["advance"]) == (2, None)


def test_the_spread_gate_takes_the_larger_spread() -> None:
    sidecar = _shown(config("gaze.max_spread_deg=10.0"))
    assert ask(sidecar, frame(0, TABLET, spread_yaw=4.0, spread_pitch=9.5))["label"] == "tablet"
    gated = ask(sidecar, frame(100_000, TABLET, spread_yaw=12.0))
    assert (gated["label"], gated["page"]) == ("none", None)
    assert ask(sidecar, frame(200_000, TABLET, spread_pitch=None))["label"] == "tablet"


def test_an_estimated_eye_position_comes_with_every_frame_with_gaze() -> None:
    sidecar = _shown(config('geometry.eye="face"'))
    missing = ask(sidecar, frame(0, TABLET))
    assert "eye" in missing["error"]
    assert "face" in missing["error"]
    assert ask(sidecar, frame(0, None))["label"] == "none"  # no gaze, no eye needed
    assert ask(sidecar, frame(100_000, TABLET, eye=[0.0, -0.15, 1.0]))["label"] == "tablet"
    # Further away and higher up, the same angles land above the face.
    assert ask(sidecar, frame(200_000, TABLET, eye=[0.0, -1.5, 3.0]))["label"] == "elsewhere"


def test_a_new_session_forgets_everything() -> None:
    cfg = config('detector.kind="adaptive"')
    first = _biased_session(random.Random(1), pages=4)
    second = _biased_session(random.Random(2), pages=3)
    used = Sidecar(cfg)
    run(used, first)
    calibrator = used.calibrator
    assert calibrator is not None
    assert calibrator.offset_deg != (0.0, 0.0)
    assert ask(used, {"kind": "session", "participant": "p02"}) == {"ok": True}
    assert used.calibrator is not None
    assert used.calibrator.offset_deg == (0.0, 0.0)
    assert used.participant == "p02"
    assert used.sessions == 1
    # The second session's clock starts again: earlier than the first one's frames.
    assert next(m for m in second if m["kind"] == "frame")["t_us"] < first[-1]["t_us"]
    fresh = Sidecar(cfg)
    assert run(used, second) == run(fresh, second)
    assert fresh.calibrator is not None
    assert fresh.calibrator.updates > 0


def test_the_paper_detector_learns_nothing_from_speech() -> None:
    stream = _biased_session(random.Random(3), pages=4)
    sidecar = Sidecar(config())
    assert sidecar.calibrator is None
    without = [m for m in stream if m["kind"] != "say"]
    with_says = [r for r in run(sidecar, stream) if "t_us" in r]
    assert with_says == [r for r in run(Sidecar(config()), without) if "t_us" in r]


# --- malformed lines ----------------------------------------------------------------------

BAD_LINES = [
    ("", "not JSON"),
    ("{", "not JSON"),
    ("[1, 2]", "JSON object"),
    ('"frame"', "JSON object"),
    ("null", "JSON object"),
    ('{"t_us": 1}', 'needs a "kind"'),
    ('{"kind": "gaze"}', '"gaze" is not one of session, say, anchors, page, frame'),
    ('{"kind": 3}', "3 is not one of"),
    ('{"kind": "frame", "yaw": 1, "pitch": 1}', "needs 't_us'"),
    ('{"kind": "frame", "t_us": 1.0, "yaw": 1, "pitch": 1}', "integer number of microseconds"),
    ('{"kind": "frame", "t_us": "1", "yaw": 1, "pitch": 1}', "integer number of microseconds"),
    ('{"kind": "frame", "t_us": true, "yaw": 1, "pitch": 1}', "not a string or a boolean"),
    ('{"kind": "frame", "t_us": 9223372036854775808, "yaw": 1, "pitch": 1}', "64-bit"),
    ('{"kind": "frame", "t_us": 1, "pitch": 1}', "needs 'yaw'"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": null}', "both null"),
    ('{"kind": "frame", "t_us": 1, "yaw": true, "pitch": 1}', "within [-180, 180]"),
    ('{"kind": "frame", "t_us": 1, "yaw": "1", "pitch": 1}', "within [-180, 180]"),
    ('{"kind": "frame", "t_us": 1, "yaw": 180.5, "pitch": 1}', "within [-180, 180]"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": -1e999}', "within [-180, 180]"),
    ('{"kind": "frame", "t_us": 1, "yaw": NaN, "pitch": 1}', "NaN"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": Infinity}', "Infinity"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "spread_yaw": -1}', ">= 0"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "spread_pitch": 1e999}', "finite"),
    # An integer no float holds (JSON's are unbounded) is refused, never converted.
    (f'{{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "spread_yaw": 1{"0" * 400}}}', "finite"),
    (f'{{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "eye": [0, 0, 1{"0" * 400}]}}', "x, y"),
    (f'{{"kind": "frame", "t_us": 1, "yaw": -1{"0" * 400}, "pitch": 1}}', "within [-180, 180]"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "eye": [0, 0]}', "[x, y, z]"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "eye": [0, 0, "1"]}', "[x, y, z]"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "eye": {"x": 0}}', "an object"),
    ('{"kind": "frame", "t_us": 1, "yaw": 1, "pitch": 1, "spread": 3}', "unknown field"),
    ('{"kind": "frame", "t_us": 50, "yaw": 1, "pitch": 1}', "goes backwards"),
    ('{"kind": "page", "t_us": 200}', 'needs "page"'),
    ('{"kind": "page", "page": 0, "t_us": 200}', "integer from 1"),
    ('{"kind": "page", "page": true, "t_us": 200}', "integer from 1"),
    ('{"kind": "page", "page": 2.0, "t_us": 200}', "integer from 1"),
    ('{"kind": "page", "page": 9223372036854775808, "t_us": 200}', "2^63 - 1"),
    ('{"kind": "page", "page": 2}', "needs 't_us'"),
    ('{"kind": "page", "page": 2, "t_us": 50}', "before the last frame's"),
    ('{"kind": "say", "t_us": 10}', "needs 'end_us'"),
    ('{"kind": "say", "t_us": 10, "end_us": 5}', "end_us >= t_us"),
    ('{"kind": "say", "t_us": 10, "end_us": 20, "text": "hi"}', "allowed: end_us, kind, t_us"),
    ('{"kind": "session"}', 'needs "participant"'),
    ('{"kind": "session", "participant": 7}', "got 7"),
]


@pytest.mark.parametrize(("line", "expected"), BAD_LINES)
def test_a_malformed_line_is_answered_with_what_is_wrong(line: str, expected: str) -> None:
    sidecar = _shown(config())
    ask(sidecar, frame(100, TABLET))
    reply = json.loads(sidecar.answer(line))
    assert list(reply) == ["error"]
    assert expected in reply["error"]


def test_malformed_lines_change_nothing_and_the_stream_goes_on() -> None:
    good = [page(1, 0), *reading(0, 4.0, 3.0)]
    # Lines wrong in any stream (not those wrong only after a later frame).
    bad = [line for line, why in BAD_LINES if "backwards" not in why and "last" not in why]
    mixed: list[Any] = []
    for i, message in enumerate(good):
        mixed.append(message)
        if i % 5 == 0:
            mixed.append(bad[i % len(bad)])
            # A frame whose only fault comes last (its eye) must not have moved the clock.
            mixed.append({**frame(message.get("t_us", 0) + 10**9, TABLET), "eye": [1, 2]})
    sidecar = Sidecar(config())
    replies = [
        json.loads(sidecar.answer(m if isinstance(m, str) else json.dumps(m))) for m in mixed
    ]
    assert [r for r in replies if "error" not in r] == run(Sidecar(config()), good)
    assert sum("error" in r for r in replies) == 2 * len(range(0, len(good), 5))


def test_a_session_takes_a_bounded_number_of_say_and_page_lines(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(sidecar_module, "MAX_PER_SESSION", 3)
    sidecar = Sidecar(config('detector.kind="adaptive"'))
    for kind, line in (("say", {"kind": "say", "t_us": 0, "end_us": 1}), ("page", page(1, 5))):
        assert run(sidecar, [line] * 3) == [{"ok": True}] * 3
        assert f"at most 3 {kind} lines" in ask(sidecar, line)["error"]
    ask(sidecar, {"kind": "session", "participant": "p02"})
    assert ask(sidecar, page(1, 5)) == {"ok": True}


def test_a_line_too_long_is_refused_unread() -> None:
    sidecar = Sidecar(config())
    padded = json.dumps({**frame(0, TABLET), "pad": "x" * MAX_LINE_BYTES})
    assert "longer than 65536 bytes" in json.loads(sidecar.answer(padded))["error"]
    deep = "[" * (MAX_LINE_BYTES - 1)
    assert "not JSON" in json.loads(sidecar.answer(deep))["error"]
    assert "UTF-8" in json.loads(sidecar.answer(b'{"kind": "\xff"}'))["error"]
    assert json.loads(sidecar.answer(json.dumps(frame(0, TABLET)).encode() + b"\n"))["t_us"] == 0


# --- the core's decisions -----------------------------------------------------------------


def _random_trace(rng: random.Random, bias: tuple[float, float]) -> list[AngleRow]:
    """A participant wandering between tablet, face and elsewhere, with noise, faces lost,
    frames at equal times and long holes in the stream."""
    rows: list[AngleRow] = []
    t = rng.randrange(-5 * S, 5 * S)
    target, until = TABLET, t
    for _ in range(rng.randrange(300, 900)):
        roll = rng.random()
        if roll < 0.01:  # a hole: the stream stopped for seconds
            t += rng.randrange(3 * S, 14 * S)
        elif roll > 0.03:  # else a frame at the same time as the one before
            t += rng.choice((33_333, 100_000, 100_000, 200_000)) + rng.randrange(-5_000, 5_000)
        if t >= until:
            target = rng.choices((TABLET, FACE, AWAY), (0.45, 0.45, 0.1))[0]
            until = t + rng.randrange(300_000, 6 * S)
        if rng.random() < 0.08:
            rows.append(AngleRow(t, None, None))
            continue
        yaw = target[0] + bias[0] + rng.gauss(0.0, 2.5)
        pitch = target[1] + bias[1] + rng.gauss(0.0, 2.5)
        rows.append(AngleRow(t, max(-180.0, min(180.0, yaw)), max(-180.0, min(180.0, pitch))))
    return rows


def _sidecar_events(
    sidecar: Sidecar, rows: Sequence[AngleRow], shows: Sequence[PageShown], timeout_us: int
) -> tuple[list[Event], list[tuple[int | None, str]]]:
    """Drive the sidecar as a client would with the replay's page times: a page line once
    its time has come and the page before has advanced (told, or past its deadline), then
    the frame. Returns the core events its replies amount to, and each frame's page and
    label."""
    events: list[Event] = []
    labels: list[tuple[int | None, str]] = []
    pending = list(shows)
    open_page: PageShown | None = None  # shown, its advance not yet told
    state = State.IDLE
    previous_us = -(2**63)
    for row in rows:
        while pending and pending[0].t_us <= row.t_us:
            show = pending[0]
            if open_page is not None:
                if open_page.t_us + timeout_us > show.t_us:
                    break  # the page on screen has not advanced yet
                # Its deadline passed before any frame: it timed out at it, untold.
                events.append(
                    PageAdvanced(open_page.t_us + timeout_us, open_page.page, Reason.TIMEOUT)
                )
            assert ask(sidecar, page(show.page, show.t_us)) == {"ok": True}
            events.append(show)
            open_page, state = pending.pop(0), State.IDLE
        gaze = None
        if row.yaw_deg is not None and row.pitch_deg is not None:
            gaze = (row.yaw_deg, row.pitch_deg)
        reply = ask(sidecar, frame(row.t_us, gaze))
        assert "error" not in reply, reply
        labels.append((reply["page"], reply["label"]))
        advance = reply["advance"]
        if advance is not None and advance["reason"] == "timeout":
            assert open_page is not None
            # Told on the first frame at or after the deadline, not later.
            assert previous_us < advance["t_us"] <= row.t_us
            events.append(PageAdvanced(advance["t_us"], open_page.page, Reason.TIMEOUT))
            open_page = None
        if reply["state"] != state:
            assert open_page is not None
            assert reply["page"] == open_page.page
            events.append(StateChanged(row.t_us, open_page.page, state, State(reply["state"])))
            state = State(reply["state"])
        if advance is not None and advance["reason"] == "gaze":
            assert open_page is not None
            assert advance["t_us"] == row.t_us
            events.append(PageAdvanced(row.t_us, open_page.page, Reason.GAZE))
            open_page = None
        previous_us = row.t_us
    assert not pending, "the replay showed pages the stream never reached"
    return events, labels


@pytest.mark.parametrize("kind", ["paper", "adaptive"])
@pytest.mark.parametrize("seed", range(12))
def test_a_stream_decides_what_a_replay_of_its_frames_decides(kind: str, seed: int) -> None:
    rng = random.Random(seed)
    timeout_s = rng.choice((10.0, 10.0, 4.0, 6.5))
    transition_s = rng.choice((0.0, 0.0, 0.5, 2.0, 12.0))
    cfg = config(
        f'detector.kind="{kind}"',
        f"scenario.timeout_s={timeout_s}",
        f"smoothing.window={rng.choice((1, 3, 5))}",
        f"detector.min_samples={rng.choice((1, 2, 3))}",
    )
    bias = (rng.uniform(-4, 4), rng.uniform(-6, 3))
    rows = _random_trace(rng, bias)
    pages = rng.randrange(3, 30)
    result = replay_trace(
        Trace("angles", rows), cfg, pages=pages, transitions_us=to_us(transition_s)
    )
    shows = [e for e in result.events if isinstance(e, PageShown)]
    sidecar = Sidecar(cfg)
    events, labels = _sidecar_events(sidecar, rows, shows, to_us(timeout_s))
    assert events == result.events
    assert labels == [(page_of, sample.aoi.value) for sample, page_of in result.samples]
    reasons = {e.reason for e in events if isinstance(e, PageAdvanced)}
    assert reasons  # the stream reached a decision at least
    if kind == "adaptive" and len(shows) > 1:
        assert sidecar.calibrator is not None
        assert sidecar.calibrator.updates > 0


def test_the_random_streams_reach_every_kind_of_decision() -> None:
    """The streams above are not all alike: gaze and timeout advances, and both ways a page
    line meets the page before it, all occur."""
    seen: set[str] = set()
    for seed in range(12):
        rng = random.Random(seed)
        rows = _random_trace(rng, (0.0, 0.0))
        result = replay_trace(Trace("angles", rows), config(), pages=20, transitions_us=0)
        seen |= {e.reason.value for e in result.events if isinstance(e, PageAdvanced)}
        seen |= {s.aoi.value for s, _ in result.samples}
    assert seen >= {"gaze", "timeout", *(a.value for a in Aoi)}


# --- speech: before its frames or after them ----------------------------------------------


def _biased_session(rng: random.Random, *, pages: int) -> list[dict[str, Any]]:
    """A client's stream with a participant whose gaze is off by a fixed bias: the robot
    speaks between pages (the participant mostly looks at it), then shows the page (they
    read, then look up). Each ``say`` line comes when the speech starts, before its frames;
    the page is shown when the reply to a frame says the last one advanced."""
    cfg = config('detector.kind="adaptive"')
    sidecar = Sidecar(cfg)
    bias = (rng.uniform(-8, 8), rng.uniform(-12, -4))
    stream: list[dict[str, Any]] = []
    t = 0

    def look(target: tuple[float, float], until_us: int, stop_on_advance: bool) -> bool:
        nonlocal t
        while t < until_us:
            t += rng.choice((100_000, 100_000, 200_000))
            lost = rng.random() < 0.05
            gaze = (
                None
                if lost
                else (
                    target[0] + bias[0] + rng.gauss(0, 2.0),
                    target[1] + bias[1] + rng.gauss(0, 2.0),
                )
            )
            message = frame(t, gaze, spread_yaw=rng.uniform(2, 6), spread_pitch=rng.uniform(2, 6))
            stream.append(message)
            if ask(sidecar, message)["advance"] is not None and stop_on_advance:
                return True
        return False

    for number in range(1, pages + 1):
        speech_us = rng.randrange(S, 4 * S)
        say = {"kind": "say", "t_us": t + 1, "end_us": t + 1 + speech_us}
        stream.append(say)
        ask(sidecar, say)
        contaminated = rng.random() < 0.2  # reads on while the robot speaks
        look(TABLET if contaminated else FACE, t + 1 + speech_us, False)
        shown = {"kind": "page", "page": number, "t_us": t}
        stream.append(shown)
        ask(sidecar, shown)
        if not look(TABLET, t + rng.randrange(2 * S, 7 * S), True):
            look(FACE, t + 12 * S, True)
    return stream


def _say_late(stream: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The same stream with each ``say`` line moved after its frames, just before the next
    page line (when the robot has finished speaking)."""
    late: list[dict[str, Any]] = []
    held: list[dict[str, Any]] = []
    for message in stream:
        if message["kind"] == "say":
            held.append(message)
            continue
        if message["kind"] == "page":
            late += held
            held = []
        late.append(message)
    return late + held


@pytest.mark.parametrize("seed", range(8))
def test_a_say_before_its_frames_or_after_them_decides_alike(seed: int) -> None:
    cfg = config('detector.kind="adaptive"')
    early = _biased_session(random.Random(seed), pages=6)
    late = _say_late(early)
    assert late != early
    first, second, deaf = Sidecar(cfg), Sidecar(cfg), Sidecar(cfg)
    frames_early = [
        r for m, r in zip(early, run(first, early), strict=True) if m["kind"] == "frame"
    ]
    frames_late = [r for m, r in zip(late, run(second, late), strict=True) if m["kind"] == "frame"]
    assert frames_early == frames_late
    assert first.calibrator is not None
    assert second.calibrator is not None
    assert first.calibrator.offset_deg == second.calibrator.offset_deg
    # The speech counted: without it the participant's offset comes out otherwise.
    run(deaf, [m for m in early if m["kind"] != "say"])
    assert deaf.calibrator is not None
    assert deaf.calibrator.offset_deg != first.calibrator.offset_deg
