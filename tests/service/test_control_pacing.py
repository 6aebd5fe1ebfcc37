"""The control socket's paces, over real ZeroMQ on loopback on a clock the test moves: a
mark within half a second of the one that counted is refused, floods included; starts and
stops past their burst wait for their pace; status is never paced."""

from __future__ import annotations

import asyncio

from gazed.service.bus.control import PACES, request
from gazed.service.bus.requests import Command, Mark
from tests.support.control_server import RecordingHandler, serving
from tests.support.hand_clock import HandClock


async def test_a_mark_within_half_a_second_of_the_previous_one_is_refused() -> None:
    handler, clock = RecordingHandler(), HandClock(100.0)
    async with serving(handler, clock=clock) as endpoint:
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]
        clock.now += 0.4
        refused = await request(endpoint, {"cmd": "mark"})
        assert refused["ok"] is False
        assert "too soon" in refused["error"]
        clock.now += 0.1  # 0.5 s after the mark that counted
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]
        # Flooding from several clients at once: only the paced ones reach the handler.
        replies = await asyncio.gather(*(request(endpoint, {"cmd": "mark"}) for _ in range(40)))
        assert not any(r["ok"] for r in replies)
        assert handler.seen == [Mark(), Mark()]


async def test_a_mark_the_handler_refuses_does_not_count() -> None:
    handler, clock = RecordingHandler(), HandClock(100.0)
    async with serving(handler, clock=clock) as endpoint:
        handler.refuse = True  # no page on screen, say
        assert not (await request(endpoint, {"cmd": "mark"}))["ok"]
        handler.refuse = False
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]


async def test_starts_and_stops_past_their_burst_wait_for_their_pace() -> None:
    handler, clock = RecordingHandler(), HandClock(100.0)
    burst, every_s = PACES["start"]
    async with serving(handler, clock=clock) as endpoint:
        for cmd in ("start", "stop"):
            for _ in range(burst):
                assert (await request(endpoint, {"cmd": cmd}))["ok"]
            assert not (await request(endpoint, {"cmd": cmd}))["ok"]
        clock.now += every_s
        assert (await request(endpoint, {"cmd": "start"}))["ok"]
        assert not (await request(endpoint, {"cmd": "start"}))["ok"]
        # status is never paced.
        for _ in range(10):
            assert (await request(endpoint, {"cmd": "status"}))["ok"]
    assert [m.command for m in handler.seen].count(Command.START) == burst + 1
