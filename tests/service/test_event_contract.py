"""The events' contract (gazed/service/bus/events.py, payloads.py, wire.py): docs/events.md's
tables say every payload's fields, the builders send the bytes gazed sent before they
existed, and a reader gets typed events or one line naming the topic and the field."""

from __future__ import annotations

import re
import types
import typing
from pathlib import Path
from typing import Any

import msgpack
import pytest

from gazed.core.adaptive import AnchorKind
from gazed.core.aoi import Aoi
from gazed.core.calibration import CalibrationSummary, TargetResult
from gazed.core.detector import Evidence, State
from gazed.core.labels import LabelledSample
from gazed.core.pages import Mode, PageAdvanced, Reason, StateChanged
from gazed.service.bus import payloads
from gazed.service.bus.events import ENVELOPE, Event, Topic
from gazed.service.bus.payloads import read
from gazed.service.bus.wire import Part, describe, specs
from tests.support import events
from tests.support.paths import REPO

Row = tuple[str, str, str, str]
"""(topic, event, field, type) of one row of docs/events.md's topic table."""


def _table(after: str) -> list[list[str]]:
    """The cells of the first table after the line ``after`` in docs/events.md, header and
    rule left out, backticks taken off."""
    text = (REPO / "docs" / "events.md").read_text()
    lines = text[text.index(after) :].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    table = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        table.append([cell.strip().strip("`") for cell in line.strip("|").split("|")])
    return table


def _rows(cls: type[Part], topic: str, kind: str, prefix: str = "") -> list[Row]:
    """A payload class's rows as the table should have them, a map's fields after it."""
    rows = []
    for spec in specs(cls):
        rows.append((topic, kind, prefix + spec.wire, describe(spec.hint)))
        inner = spec.hint
        if isinstance(inner, types.UnionType):
            (inner,) = (arm for arm in typing.get_args(inner) if arm is not type(None))
        if isinstance(inner, type) and issubclass(inner, Part):
            rows += _rows(inner, topic, kind, f"{prefix}{spec.wire}.")
    return rows


def test_the_docs_topic_table_is_the_payloads_field_for_field() -> None:
    documented = [(t, e, f, ty) for t, e, f, ty, _ in _table("Topics and their own fields")]
    expected = [
        row
        for cls in payloads.PAYLOADS
        for row in _rows(cls, cls.topic.value, payloads.kind_of(cls) or "")
    ]
    assert documented == expected
    assert {topic for topic, *_ in documented} == {t.value for t in Topic}


def test_the_docs_envelope_table_is_the_envelope() -> None:
    documented = [(field, kind) for field, kind, _ in _table("Every payload has:")]
    assert documented == [(spec.wire, describe(spec.hint)) for spec in ENVELOPE]


# What gazed sent before the builders, packed from the hand-built maps of that code (the
# live session's gaze and page, the check's finished event, a late mark) for the inputs of
# :func:`_built`.
PINNED = {
    "gaze": "8ca17601a373657107a174cb3ff8000000000000a773657373696f6ea153a3796177cb400a000000"
    "000000a57069746368cbc004000000000000a178cb3fc0000000000000a179cbbfb0000000000000a3616f"
    "69a67461626c6574a6737072656164cb4012000000000000aa6c6174656e63795f6d73cb402880000000"
    "0000a677696e646f7783a3616f69a67461626c6574a57368617265cb3fe8000000000000a97468726573"
    "686f6c64cb3fe3333333333333",
    "shown": "87a17601a373657103a174cb4000000000000000a773657373696f6ea153a47061676501a5657665"
    "6e74a573686f776ea8646561646c696e65cb4028000000000000",
    "finished": "8ea17601a373657100a174c0a773657373696f6ea0a56576656e74a866696e6973686564ab"
    "63616c6962726174696f6ea143ab7061727469636970616e74a3703037a46661636585a66672616d6573"
    "14ab67617a655f6672616d657312a86869745f72617465cb3fe0000000000000aa6f66667365745f6465"
    "6792cb3ff0000000000000cbc000000000000000b2636f727265637465645f6869745f72617465cb3fec"
    "cccccccccccda67461626c657485a66672616d657314ab67617a655f6672616d657300a86869745f7261"
    "7465c0aa6f66667365745f646567c0b2636f727265637465645f6869745f72617465c0ae636f72726563"
    "74696f6e5f64656792cb3ff8000000000000cbbfe0000000000000a9657374696d61746564c3a4676169"
    "6ec0a8696d70726f766573c2a97265636f7264696e67c0",
    "late mark": "86a17601a373657109a174cb4008000000000000a773657373696f6ea153a47061676502ad"
    "61667465725f616476616e6365c3",
}


def _summary() -> CalibrationSummary:
    face = TargetResult(AnchorKind.FACE, 20, 18, 0.5, (1.0, -2.0), 0.9)
    tablet = TargetResult(AnchorKind.TABLET, 20, 0, None, None, None)
    return CalibrationSummary(face, tablet, (1.5, -0.5), None, True)


def _built() -> dict[str, Event[Any]]:
    sample = LabelledSample(1_500_000, 3.25, -2.5, 0.125, -0.0625, Aoi.TABLET)
    gaze = payloads.gaze(
        sample, spread_deg=4.5, latency_ms=12.25, evidence=Evidence(Aoi.TABLET, 0.75, 0.6)
    )
    finished = payloads.calibration_finished("C", "p07", _summary(), None)
    return {
        "gaze": events.event(gaze, 1.5, seq=7, session="S"),
        "shown": events.event(payloads.page_shown(1, 12_000_000), 2.0, seq=3, session="S"),
        "finished": events.event(finished),
        "late mark": events.event(payloads.mark(2, after_advance=True), 3.0, seq=9, session="S"),
    }


def test_the_builders_send_the_bytes_of_before() -> None:
    built = _built()
    assert set(built) == set(PINNED)
    for name, event in built.items():
        assert msgpack.packb(event.fields(), use_bin_type=True).hex() == PINNED[name], name


def _envelope(seq: int = 0, t: float | None = 1.0, session: str = "S") -> dict[str, Any]:
    return {"v": 1, "seq": seq, "t": t, "session": session}


def _hand_built() -> list[tuple[payloads.TopicPayload, dict[str, Any]]]:
    """Each kind the builders make beside the pinned ones, with the map the code before
    them built by hand, keys in its order."""
    changed = StateChanged(1, 2, State.IDLE, State.ENGAGED)
    finished = _summary()
    return [
        (
            payloads.session_started("p07", Mode.BUTTON, 7),
            {"event": "started", "participant": "p07", "condition": "button", "pages": 7},
        ),
        (payloads.session_ended("stopped"), {"event": "ended", "reason": "stopped"}),
        (payloads.page_shown(3, None), {"page": 3, "event": "shown", "deadline": None}),
        (
            payloads.page_advanced(PageAdvanced(1, 3, Reason.TIMEOUT)),
            {"page": 3, "event": "advanced", "reason": "timeout"},
        ),
        (payloads.state_changed(changed), {"page": 2, "from": "idle", "to": "engaged"}),
        (payloads.mark(4, after_advance=False), {"page": 4}),
        (
            payloads.calibration_started("C", "p07"),
            {"event": "started", "participant": "p07", "calibration": "C"},
        ),
        (
            payloads.calibration_failed("C", "p07", "no frames"),
            {"event": "failed", "participant": "p07", "error": "no frames", "calibration": "C"},
        ),
        (
            payloads.calibration_finished("C", "p07", finished, Path("/r/c")),
            {
                "event": "finished",
                "calibration": "C",
                "participant": "p07",
                **finished.fields(),
                "recording": "/r/c",
            },
        ),
        (
            payloads.gaze(
                LabelledSample(1, None, None, None, None, Aoi.NONE),
                spread_deg=None,
                latency_ms=3.0,
                evidence=None,
            ),
            {
                "yaw": None,
                "pitch": None,
                "x": None,
                "y": None,
                "aoi": "none",
                "spread": None,
                "latency_ms": 3.0,
                "window": None,
            },
        ),
        (
            payloads.health(
                {
                    "frames_in": 9,
                    "frames_rejected": 1,
                    "frames_skipped": 2,
                    "inference_ms": None,
                    "fps_processed": 0.5,
                    "provider": "CPUExecutionProvider",
                    "robot_connected": True,
                },
                {"recording_ok": False, "recording_error": "disk full", "images_dropped": 3},
                subscription_floods=4,
                subscribers=5,
                events_unpublishable=6,
                accept_failures=7,
                control_refused=8,
            ),
            {
                "frames_in": 9,
                "frames_rejected": 1,
                "frames_skipped": 2,
                "inference_ms": None,
                "fps_processed": 0.5,
                "provider": "CPUExecutionProvider",
                "robot_connected": True,
                "recording_ok": False,
                "recording_error": "disk full",
                "images_dropped": 3,
                "subscription_floods": 4,
                "subscribers": 5,
                "events_unpublishable": 6,
                "accept_failures": 7,
                "control_refused": 8,
            },
        ),
    ]


def test_every_kind_is_the_map_of_before_key_for_key_in_order() -> None:
    made = _hand_built()
    assert {type(p) for p, _ in made} | {type(e.payload) for e in _built().values()} == set(
        payloads.PAYLOADS
    )
    for payload, before in made:
        event = events.event(payload, 1.0, session="S")
        wire = msgpack.packb(event.fields(), use_bin_type=True)
        assert wire == msgpack.packb({**_envelope(), **before}, use_bin_type=True), before


def test_a_message_reads_back_as_the_event_sent() -> None:
    sent = [events.event(p, 1.0, session="S") for p, _ in _hand_built()] + list(_built().values())
    for event in sent:
        received = read(event.topic.value, msgpack.unpackb(msgpack.packb(event.fields())))
        assert received == event
        assert received.topic is event.topic


def test_fields_a_reader_does_not_know_are_kept_in_order() -> None:
    wire = {**events.event(payloads.mark(1, after_advance=False)).fields(), "b": 2, "a": [1]}
    event = read("mark", wire)
    assert event.extra == {"b": 2, "a": [1]}
    assert list(event.fields()) == list(wire)
    assert read("mark", {**wire, "after_advance": True}).payload.after_advance is True


def test_an_int_where_a_float_is_due_reads_as_a_float() -> None:
    shown = read("page", {**_envelope(t=2), "page": 1, "event": "shown", "deadline": 12})
    assert shown.t == 2.0
    assert isinstance(shown.t, float)
    assert shown.payload.deadline == 12.0
    assert isinstance(shown.payload.deadline, float)


SHOWN = {**_envelope(), "page": 1, "event": "shown", "deadline": None}
FINISHED = payloads.calibration_finished("C", "p", _summary(), None)


@pytest.mark.parametrize(
    ("topic", "payload", "error"),
    [
        ("page", {**SHOWN, "page": "1"}, "a 'page' event: field 'page' is '1', expected int"),
        ("page", {**SHOWN, "page": True}, "a 'page' event: field 'page' is True, expected int"),
        (
            "page",
            {k: v for k, v in SHOWN.items() if k != "deadline"},
            "a 'page' event: field 'deadline' is missing",
        ),
        (
            "page",
            {**SHOWN, "event": "hidden"},
            "a 'page' event: field 'event' is 'hidden', expected 'shown' or 'advanced'",
        ),
        (
            "page",
            {k: v for k, v in SHOWN.items() if k != "event"},
            "a 'page' event: field 'event' is missing, expected 'shown' or 'advanced'",
        ),
        (
            "page",
            {**SHOWN, "t": "now"},
            "a 'page' event: field 't' is 'now', expected float or null",
        ),
        ("page", {**SHOWN, "v": 2}, "a 'page' event of schema version 2; this reader reads 1"),
        ("page", {"page": 1}, "a 'page' event: field 'v' is missing"),
        ("pages", SHOWN, "an event of unknown topic 'pages'; known: session, page, state, "),
        (
            "gaze",
            {**events.event(events.gaze()).fields(), "window": {"aoi": "face", "share": 0.5}},
            "a 'gaze' event: field 'window.threshold' is missing",
        ),
        (
            "calibration",
            {
                **events.event(payloads.calibration_finished("C", "p", _summary(), None)).fields(),
                "correction_deg": [1.0, "x"],
            },
            "a 'calibration' event: field 'correction_deg' is [1.0, 'x'], expected [float, float]",
        ),
        (
            "health",
            {**events.event(events.health()).fields(), "recording_error": ["x" * 100]},
            "a 'health' event: field 'recording_error' is ['"
            + "x" * 35
            + "..., expected str or null",
        ),
    ],
)
def test_a_message_of_other_fields_is_one_line_naming_the_topic_and_field(
    topic: str, payload: dict[str, Any], error: str
) -> None:
    with pytest.raises(ValueError, match="^" + re.escape(error)) as raised:
        read(topic, payload)
    assert "\n" not in str(raised.value)
