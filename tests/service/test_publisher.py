"""The events socket's publisher (gazed/service/bus/publisher.py) on loopback: a bind
beyond loopback warns once, and neither a failing listener nor an event msgpack cannot
pack ends ``publish()``, which runs per frame inside the pipeline."""

from __future__ import annotations

from typing import Any

import pytest

from gazed.service.bus import payloads
from gazed.service.bus.events import Event
from gazed.service.bus.publisher import EventPublisher
from tests.support import events


def test_a_non_loopback_bind_warns_of_the_risk(capsys: pytest.CaptureFixture[str]) -> None:
    publisher = EventPublisher("tcp://0.0.0.0:0")
    publisher.close()
    quiet = EventPublisher("tcp://127.0.0.1:0")
    quiet.close()
    err = capsys.readouterr()
    text = err.out + err.err
    assert text.count("without authentication") == 1


def test_a_listener_that_fails_neither_stops_the_event_nor_the_listeners_after_it() -> None:
    # publish() runs per frame inside the pipeline: the console's view or the LSL outlets
    # failing must not end it.
    heard: list[str] = []

    def failing(event: Event[Any]) -> None:
        raise RuntimeError("a listener's bug")

    publisher = EventPublisher("tcp://127.0.0.1:0")
    try:
        publisher.listen(failing)
        publisher.listen(lambda event: heard.append(event.topic.value))
        for _ in range(3):
            assert publisher.publish(events.health(), 1.0).seq >= 0
    finally:
        publisher.close()
    assert heard == ["health"] * 3
    assert publisher.listener_failures == 3


def test_an_event_msgpack_cannot_pack_is_counted_and_the_next_one_is_sent() -> None:
    # A value that got past the checks of what comes in (a lone surrogate, an integer
    # beyond 64 bits) must not end the daemon in publish().
    heard: list[int] = []
    publisher = EventPublisher("tcp://127.0.0.1:0")
    try:
        publisher.listen(lambda event: heard.append(event.seq))
        publisher.publish(payloads.session_ended("\ud800"), 1.0)
        publisher.publish(payloads.mark(2**64, after_advance=False), 1.0)
        publisher.publish(payloads.session_ended("fine"), 1.0)
    finally:
        publisher.close()
    assert publisher.unpublishable == 2
    assert heard == [2]  # the seq of the unpublishable ones stays taken: a visible gap
