"""The control requests' parser (gazed.service.bus.requests) and the answerer over it: a
map becomes one typed request or one refusal, each client's request survives the trip, and
a paced command is paced before its fields are refused, as the wire always had it."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from gazed.core.pages import Mode
from gazed.errors import RequestError
from gazed.service.bus.control import PACES, Answerer
from gazed.service.bus.requests import (
    MAX_PARTICIPANT,
    REQUESTS,
    Calibrate,
    Command,
    Mark,
    Refusal,
    Request,
    Start,
    Status,
    Stop,
    parse_request,
)


def test_every_command_has_its_request() -> None:
    assert set(REQUESTS) == set(Command)
    for command, kind in REQUESTS.items():
        assert kind.command is command
        assert parse_request({"cmd": command.value}) == kind()


@pytest.mark.parametrize(
    ("message", "parsed"),
    [
        ({"cmd": "status", "extra": [1, 2]}, Status()),
        ({"cmd": "stop", "session": "any"}, Stop()),
        ({"cmd": "mark"}, Mark()),
        ({"cmd": "start"}, Start()),
        (
            {"cmd": "start", "participant": "p07", "condition": "button", "calibration": False},
            Start("p07", Mode.BUTTON, calibration=False),
        ),
        ({"cmd": "start", "participant": "x" * MAX_PARTICIPANT}, Start("x" * MAX_PARTICIPANT)),
        ({"cmd": "calibrate", "participant": "p07", "condition": 5}, Calibrate("p07")),
    ],
)
def test_a_right_request_is_its_typed_request(message: dict[str, Any], parsed: Request) -> None:
    assert parse_request(message) == parsed


@pytest.mark.parametrize(
    ("message", "refused"),
    [
        ({"cmd": "dance"}, Refusal("cmd = 'dance': must be one of " + ", ".join(Command))),
        ({"participant": "\ud800", "cmd": "dance"}, Refusal(
            "participant: not UTF-8 text (a lone surrogate such as \\ud800, or bytes that are "
            "not UTF-8); every string must be valid UTF-8"
        )),
        (
            {"cmd": "start", "participant": 7, "condition": "maybe"},
            Refusal("participant = 7: must be a string of at most 64 characters", Command.START),
        ),
        (
            {"cmd": "start", "condition": None},
            Refusal("condition = None: must be gaze or button", Command.START),
        ),
        (
            {"cmd": "start", "calibration": 0},
            Refusal("calibration = 0: must be true or false", Command.START),
        ),
        (
            {"cmd": "calibrate", "participant": "y" * 100},
            Refusal(
                "participant = '" + "y" * 36 + "...: must be a string of at most 64 characters",
                Command.CALIBRATE,
            ),
        ),
    ],
)  # fmt: skip
def test_a_wrong_request_is_one_refusal_naming_the_first_wrong_thing(
    message: dict[str, Any], refused: Refusal
) -> None:
    assert parse_request(message) == refused


participants = st.text(max_size=MAX_PARTICIPANT)
sent = st.one_of(
    st.builds(Status),
    st.builds(Stop),
    st.builds(Mark),
    st.builds(Calibrate, participants),
    st.builds(Start, participants, st.one_of(st.none(), st.sampled_from(Mode)), st.booleans()),
)


@given(sent)
def test_what_a_client_sends_is_parsed_back_to_the_same_request(request: Request) -> None:
    assert parse_request(request.message()) == request


class Recorder:
    """The daemon's side: keeps what reaches it; a start with ``refuse`` is refused."""

    def __init__(self) -> None:
        self.seen: list[Request] = []

    async def __call__(self, request: Request) -> dict[str, Any]:
        self.seen.append(request)
        if isinstance(request, Start) and request.participant == "refuse":
            raise RequestError("session s is running; stop it first")
        return {"ok": True}


async def test_a_start_past_its_pace_is_too_soon_whatever_its_fields() -> None:
    handler = Recorder()
    answerer = Answerer(handler, clock=lambda: 100.0)
    burst, every_s = PACES["start"]
    # Refused starts, for a field or by the daemon, take no token.
    bad_field = {"cmd": "start", "participant": 7}
    for _ in range(burst + 1):
        assert (await answerer.answer(bad_field))["error"].startswith("participant = 7")
        assert (await answerer.answer({"cmd": "start", "participant": "refuse"}))["ok"] is False
    for _ in range(burst):
        assert await answerer.answer({"cmd": "start"}) == {"ok": True}
    too_soon = (
        f"start: too soon after the previous one; at most {burst} in a row, then one every "
        f"{every_s:g} s"
    )
    assert await answerer.answer(bad_field) == {"ok": False, "error": too_soon}
    assert await answerer.answer({"cmd": "start"}) == {"ok": False, "error": too_soon}
    # A command the parser does not know is not paced as the one it resembles.
    assert (await answerer.answer({"cmd": "Start"}))["error"].startswith("cmd = 'Start'")
    assert handler.seen == [Start("refuse")] * (burst + 1) + [Start()] * burst


async def test_a_refusal_reaches_no_handler_and_a_handler_bug_is_one_reply() -> None:
    class Buggy:
        async def __call__(self, request: Request) -> dict[str, Any]:
            raise KeyError("page")

    answerer = Answerer(Buggy())
    assert await answerer.reply(Refusal("no such thing")) == {
        "ok": False,
        "error": "no such thing",
    }
    assert await answerer.reply(Status()) == {"ok": False, "error": "internal error: 'page'"}
