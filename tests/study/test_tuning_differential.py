"""The search's evaluator against the core on randomized and hand-made recordings: ties,
frames at show times, deadlines and presses, late frames, recordings cut short, pages never
shown, ``min_samples`` and ``count_missing``, button sessions, the paper's grid extremes."""

from __future__ import annotations

import itertools
import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from gazed.config import load_config
from gazed.core.metrics import page_outcomes
from gazed.core.pages import Mode
from gazed.errors import RecordingError
from gazed.record.offline import write_recording
from gazed.record.reader import Recording, read_recording
from gazed.study.participant import Profile
from gazed.study.replay import live_events, replay_recording
from gazed.study.simulate import Camera, simulate_session
from gazed.study.tuning import Params, evaluate, labels, session_of
from tests.support.live import hand_made
from tests.support.recordings import as_overrides

S = 1_000_000
TAUS = (0.0, 0.25, 1 / 3, 0.4, 0.5, 2 / 3, 0.75, 1.0)
TABLET, FACE = (0.0, -24.0), (0.0, -8.0)  # raw angles on the tablet and the face

Record = dict[str, Any]


def _agree(recording: Recording, points: list[Params]) -> None:
    session = session_of(recording)
    by_n: dict[int, Any] = {}
    for params in points:
        codes = by_n.setdefault(params.n, labels(session, params.n))
        core = page_outcomes(
            replay_recording(recording, recording.config(as_overrides(params))).events
        )
        assert evaluate(session, codes, params) == core, (recording.folder.name, params)


def _rewrite(folder: Path, change: Callable[[list[Record]], list[Record]]) -> None:
    path = folder / "session.jsonl"
    records = [json.loads(line) for line in path.read_text().splitlines()]
    path.write_text("".join(json.dumps(r) + "\n" for r in change(records)))


def _mutate(rng: random.Random, records: list[Record]) -> list[Record]:
    frames = [r for r in records if r["type"] == "frame"]
    others = [r for r in records if r["type"] != "frame"]
    for previous, frame in itertools.pairwise(frames):
        if rng.random() < 0.15:
            frame["t_us"] = previous["t_us"]  # a tie
        if rng.random() < 0.1:
            frame["late"] = True
    # Frames exactly at the live show times, deadlines and presses (and just around them).
    moments = []
    for r in others:
        if r["type"] == "page":
            moments += [r["t_us"]] + (
                [r["deadline_us"], r["deadline_us"] - 1] if r["deadline_us"] else []
            )
        elif r["type"] == "advance":
            moments += [r["t_us"], r["t_us"] + 1]
    for t in moments:
        yaw, pitch = rng.choice([TABLET, FACE, (30.0, 0.0), (None, None)])
        frames.append({"type": "frame", "t_us": t, "yaw_raw": yaw, "pitch_raw": pitch})
    frames.sort(key=lambda r: r["t_us"])  # stable: ties keep their order
    result = [others[0], *frames, *others[1:]]
    if rng.random() < 0.35:  # cut short mid-session (but after page 1)
        first_page = next(i for i, r in enumerate(result) if r["type"] == "page")
        result = result[: max(first_page + 1, int(len(result) * rng.uniform(0.2, 0.95)))]
    return result


@pytest.mark.parametrize("seed", range(24))
def test_random_recordings(tmp_path: Path, seed: int) -> None:
    rng = random.Random(seed)
    rate = rng.choice([4.0, 7.0, 10.0, 20.0, 30.0])
    camera = Camera(
        rate_hz=rate,
        jitter_ms=rng.choice([0.0, 20.0, 200.0]),
        drop=rng.choice([0.0, 0.2, 0.5]),
        face_loss=rng.choice([0.0, 0.1, 0.3]),
    )
    profile = Profile(
        reading_s=rng.uniform(1.0, 6.0),
        noise_deg=rng.choice([0.0, 7.5, 15.0]),
        glance_rate_hz=rng.choice([0.0, 0.5]),
        never_looks_back=rng.random() < 0.15,
        lookback_s=rng.choice([0.5, 2.0]),
    )
    condition = Mode.BUTTON if rng.random() < 0.3 else Mode.GAZE
    config = load_config(
        overrides=[
            f"scenario.transition_s={rng.choice([0.0, 0.1, 0.7])!r}",
            f"scenario.timeout_s={rng.choice([2.0, 3.3, 10.0])!r}",
            f"detector.min_samples={rng.choice([1, 2, 3, 5])}",
            f"detector.count_missing={rng.choice(['true', 'false'])}",
            f"smoothing.max_gap_s={rng.choice([0.15, 0.5])!r}",
        ]
    )
    pages = rng.choice([1, 3, 7])
    simulated = simulate_session(
        config,
        profile=profile,
        camera=camera,
        seed=seed,
        pages=pages,
        condition=condition,
        press_delay_s=rng.choice([0.0, 1.5]),
    )
    folder = write_recording(
        tmp_path, "r", config, simulated, participant="p", pages=pages, condition=condition
    )
    recording = read_recording(folder)
    assert replay_recording(recording, recording.config()).events == live_events(recording)
    _rewrite(folder, lambda records: _mutate(rng, records))
    period = 1 / rate
    windows = (0.5, 1.0, 3.0, period, 2 * period, 0.2)
    points = [
        Params(
            rng.choice((1, 3, 5, 10, 15)),
            round(rng.choice(windows), 6),
            round(rng.choice(windows), 6),
            rng.choice(TAUS),
            rng.choice(TAUS),
        )
        for _ in range(12)
    ]
    _agree(read_recording(folder), points)


def _frame(t_us: int, angles: tuple[float, float] | None) -> tuple[str, Record]:
    yaw, pitch = angles if angles else (None, None)
    return ("frame", {"t_us": t_us, "yaw_raw": yaw, "pitch_raw": pitch})


def _page(page: int, t_us: int, transition_us: int | None = None) -> tuple[str, Record]:
    return (
        "page",
        {
            "event": "shown",
            "page": page,
            "t_us": t_us,
            "transition_us": transition_us,
            "deadline_us": None,
        },
    )


POINT = Params(1, 0.5, 0.5, 0.4, 0.5)


def test_hand_made_edge_cases(tmp_path: Path) -> None:
    tablet_then_face = [_frame(i * S // 10, TABLET) for i in range(8)]
    ties = tablet_then_face + [_frame(800_000 + 100_000 * (i // 2), FACE) for i in range(10)]
    _agree(hand_made(tmp_path, "ties", [_page(1, 0), *ties]), [POINT])
    button = [_frame(i * S // 10, TABLET if i < 10 else FACE) for i in range(30)]
    pressed = [
        _page(1, 0),
        *button[:20],
        ("advance", {"page": 1, "t_us": 2 * S, "reason": "button"}),
        _page(2, 2 * S + 1, 1),
        *button[20:],
    ]
    _agree(hand_made(tmp_path, "button", pressed, condition="button"), [POINT])
    _agree(hand_made(tmp_path, "unpressed", pressed[:22], condition="button"), [POINT])
    at_deadline = [_frame(i * S // 10, TABLET) for i in range(11)] + [
        _frame(S, FACE),
        _frame(S, FACE),
    ]
    records = [
        _page(1, 0),
        *at_deadline,
        ("advance", {"page": 1, "t_us": S, "reason": "timeout"}),
        _page(2, S, 0),
    ]
    short = ("scenario.timeout_s=1.0",)
    _agree(hand_made(tmp_path, "deadline", records, overrides=short, timeout_us=S), [POINT])
    blind = [_frame(i * S // 10, None) for i in range(30)]
    counting = ("detector.count_missing=true", "detector.min_samples=1")
    _agree(
        hand_made(tmp_path, "blind", [_page(1, 0), *blind], overrides=counting),
        [Params(1, 0.5, 0.5, 0.0, 0.0), POINT],
    )


def test_a_session_without_frames_or_with_a_page_after_them_replays_as_live(
    tmp_path: Path,
) -> None:
    empty = hand_made(tmp_path, "empty", [_page(1, 0)])
    assert replay_recording(empty, empty.config()).events == live_events(empty)
    _agree(empty, [POINT])
    # The robot went away: page 1 timed out without frames, page 2 was shown, then a stop.
    frames = [_frame(i * S // 10, TABLET) for i in range(50)]
    lost = hand_made(
        tmp_path,
        "lost",
        [
            _page(1, 0),
            *frames,
            ("state", {"page": 1, "from": "idle", "to": "engaged", "t_us": S}),
            ("advance", {"page": 1, "t_us": 10 * S, "reason": "timeout"}),
            _page(2, 10_600_000, 600_000),
        ],
        pages=3,
    )
    assert replay_recording(lost, lost.config()).events == live_events(lost)
    _agree(lost, [POINT])


def test_capture_times_that_go_backwards_are_refused(tmp_path: Path) -> None:
    frames = [_frame(i * S // 10, TABLET) for i in range(12)]
    frames += [_frame(300_000 + i * S // 10, FACE) for i in range(12)]
    stepped = hand_made(tmp_path, "stepped", [_page(1, 0), *frames])
    with pytest.raises(RecordingError, match="go backwards"):
        session_of(stepped)


def test_the_spread_gate_is_in_the_core_so_a_replay_can_move_it(tmp_path: Path) -> None:
    unsure = [
        (
            "frame",
            {
                "t_us": i * S // 10,
                "yaw_raw": 0.0,
                "pitch_raw": TABLET[1],
                "yaw_spread": 5.0,
                "pitch_spread": 60.0 if i % 2 else 5.0,
            },
        )
        for i in range(40)
    ]
    recording = hand_made(tmp_path, "unsure", [_page(1, 0), *unsure])
    loose = replay_recording(recording, recording.config())
    strict = replay_recording(recording, recording.config(["gaze.max_spread_deg=50"]))
    labels_of = [[e["aoi"] for e in r.timeline if e["event"] == "sample"] for r in (loose, strict)]
    assert set(labels_of[0]) == {"tablet"}
    assert labels_of[1] == ["tablet", "none"] * 20
    gated = hand_made(
        tmp_path / "g", "s", [_page(1, 0), *unsure], pages=1, overrides=("gaze.max_spread_deg=50",)
    )
    _agree(gated, [POINT, Params(3, 1.0, 1.0, 0.4, 0.5)])
