"""``gazed events`` against a real publisher on loopback (the daemon's own, relay and all),
and against nothing: what it says while it waits, its table, its topics, its JSON."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator

import msgpack
import pytest
import zmq

from gazed.cli.client import HEALTH_EVERY, HealthRows, SessionTimes
from gazed.cli.event_lines import TABLE_HEADER, format_event
from gazed.core.detector import State
from gazed.core.pages import Mode, PageAdvanced, Reason, StateChanged
from gazed.service.bus import payloads
from gazed.service.bus.payloads import read
from gazed.service.bus.publisher import EventPublisher
from tests.support import events
from tests.support.cli import run_cli
from tests.support.paths import REPO
from tests.support.streams import free_port

SESSION = "20261214T101500.123456Z-p07-gaze"


def one_session(publisher: EventPublisher, k: int) -> None:
    """A health event between sessions, then a short session, as gazed run sends them:
    ``started`` before the session has a frame (no ``t``), then frames from t = 100.5."""
    publisher.begin("")
    publisher.publish(events.health(frames_in=k), 99.0)
    publisher.begin(f"{SESSION}{k}")
    publisher.publish(payloads.session_started("p07", Mode.GAZE, 1), None)
    publisher.publish(events.gaze(1.0, 2.0, aoi="tablet", latency_ms=30.0), 100.5)
    publisher.publish(payloads.page_shown(1, None), 101.25)
    publisher.publish(events.gaze(latency_ms=31.0), 102.0)
    changed = StateChanged(102_500_000, 1, State.IDLE, State.ENGAGED)
    publisher.publish(payloads.state_changed(changed), 102.5)
    advanced = PageAdvanced(104_000_000, 1, Reason.GAZE)
    publisher.publish(payloads.page_advanced(advanced), 104.0)
    publisher.publish(payloads.session_ended("finished"), 104.5)


@contextlib.contextmanager
def publishing() -> Iterator[str]:
    """A real EventPublisher sending :func:`one_session` over and over from a thread (a
    subscriber joins at any moment); yields its endpoint."""
    publisher = EventPublisher("tcp://127.0.0.1:0")
    stop = threading.Event()

    def run() -> None:
        k = 0
        while not stop.wait(0.01):
            one_session(publisher, k)
            k += 1

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        yield publisher.endpoint
    finally:
        stop.set()
        thread.join(10)
        publisher.close()


def rows(out: str) -> list[tuple[str, str, str]]:
    """(time, topic, what) of each table row after the header."""
    lines = out.splitlines()
    assert lines[0] == TABLE_HEADER
    assert lines[0].split() == ["time", "topic", "seq", "what"]
    parsed = []
    for line in lines[1:]:
        time, rest = line[:10].strip(), line[12:]
        topic, _seq, what = rest.split(maxsplit=2)
        parsed.append((time, topic, what))
    return parsed


def full_session(table: list[tuple[str, str, str]]) -> list[tuple[str, str, str]]:
    """The rows of the first session seen from its start to its end."""
    begin = next(i for i, row in enumerate(table) if row[2].startswith("started "))
    end = next(i for i, row in enumerate(table) if i > begin and row[2].startswith("ended "))
    return table[begin : end + 1]


def test_the_table_counts_from_the_session_start_and_leaves_gaze_out() -> None:
    with publishing() as endpoint:
        result = run_cli("events", "--endpoint", endpoint, "--count", "20")
    assert result.code == 0, result.err
    assert f"listening on {endpoint}" in result.err
    table = rows(result.out)
    assert len(table) == 20
    assert all(topic != "gaze" for _, topic, _ in table)
    assert ("no session", "health") in {(time, topic) for time, topic, _ in table}
    session = full_session(table)
    # The origin is the session's first frame (t = 100.5): its gaze is not shown, its time is.
    assert [(time, topic) for time, topic, _ in session] == [
        ("0.000", "session"),
        ("0.750", "page"),
        ("2.000", "state"),
        ("3.500", "page"),
        ("4.000", "session"),
    ]
    assert session[0][2].endswith(": participant 'p07', condition gaze, 1 pages")
    assert [what for _, _, what in session[1:4]] == [
        "page 1 shown",
        "page 1 idle -> engaged",
        "page 1 advanced (gaze)",
    ]
    assert session[4][2].endswith("(finished)")


def test_health_rows_print_on_a_change_not_every_second() -> None:
    # The publisher's health changes only its frame count: one row for the lot, unless
    # --health asks for each.
    with publishing() as endpoint:
        quiet = run_cli("events", "--endpoint", endpoint, "--count", "40")
        every = run_cli("events", "--endpoint", endpoint, "--count", "40", "--health")
    assert quiet.code == every.code == 0, quiet.err + every.err
    assert [topic for _, topic, _ in rows(quiet.out)].count("health") == 1
    assert [topic for _, topic, _ in rows(every.out)].count("health") >= 5


def test_a_health_row_that_changes_is_printed() -> None:
    shown = HealthRows()
    assert shown.shows(events.health(frames_in=1))
    assert not shown.shows(events.health(frames_in=2))
    assert shown.shows(events.health(frames_in=3, robot_connected=False))
    assert not shown.shows(events.health(frames_in=4, robot_connected=False))
    assert shown.shows(events.health(frames_in=5, robot_connected=False, images_dropped=1))
    assert shown.shows(payloads.page_shown(1, None))  # other topics, always
    quiet = [shown.shows(events.health(robot_connected=False, images_dropped=1))]
    quiet += [
        shown.shows(events.health(robot_connected=False, images_dropped=1))
        for _ in range(HEALTH_EVERY)
    ]
    assert quiet.count(True) == 1  # the HEALTH_EVERYth, nothing having changed


def test_all_shows_the_gaze_lines_labelled() -> None:
    with publishing() as endpoint:
        result = run_cli("events", "--endpoint", endpoint, "--count", "30", "--all")
    assert result.code == 0, result.err
    session = full_session(rows(result.out))
    gaze = [(time, what) for time, topic, what in session if topic == "gaze"]
    assert gaze == [
        ("0.000", "yaw    1.0 pitch    2.0 deg, aoi tablet, latency 30.0 ms"),
        ("1.500", "no gaze, aoi none, latency 31.0 ms"),
    ]


def test_a_topic_alone_still_counts_from_the_session_start() -> None:
    with publishing() as endpoint:
        result = run_cli("events", "--endpoint", endpoint, "--count", "6", "--topic", "page")
    assert result.code == 0, result.err
    table = rows(result.out)
    assert {topic for _, topic, _ in table} == {"page"}
    # Whatever session it joined in the middle of, the later ones count from their start.
    assert ("0.750", "page", "page 1 shown") in table
    assert ("3.500", "page", "page 1 advanced (gaze)") in table


def test_json_is_every_event_as_sent() -> None:
    with publishing() as endpoint:
        result = run_cli("events", "--endpoint", endpoint, "--count", "30", "--json")
        gaze_only = run_cli(
            "events", "--endpoint", endpoint, "--count", "5", "--json", "--topic", "gaze"
        )
    assert result.code == 0, result.err
    events = result.json_lines()  # no header: only JSON on stdout
    assert len(events) == 30
    assert "gaze" in {e["topic"] for e in events}
    page = next(e for e in events if e["topic"] == "page" and e["event"] == "shown")
    assert page["t"] == 101.25  # the frame clock, untouched
    assert list(page) == ["topic", "v", "seq", "t", "session", "page", "event", "deadline"]
    assert {e["topic"] for e in gaze_only.json_lines()} == {"gaze"}


def test_topic_and_all_do_not_go_together() -> None:
    result = run_cli("events", "--topic", "page", "--all")
    assert result.code == 2
    assert "not allowed with argument" in result.err


# Ctrl-C as in a terminal: a suite started in the background of a script (`pytest &`)
# hands its children SIGINT ignored, and Python then never raises KeyboardInterrupt.
AS_IN_A_TERMINAL = (
    "import runpy, signal, sys; signal.signal(signal.SIGINT, signal.default_int_handler); "
    "sys.argv[0] = 'gazed'; runpy.run_module('gazed.cli', run_name='__main__')"
)


def test_without_a_daemon_it_says_what_it_waits_for_and_stops_on_ctrl_c() -> None:
    endpoint = f"tcp://127.0.0.1:{free_port()}"
    process = subprocess.Popen(
        [sys.executable, "-c", AS_IN_A_TERMINAL, "events", "--endpoint", endpoint],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    two = threading.Event()

    def read() -> None:
        assert process.stderr is not None
        for line in process.stderr:
            lines.append(line)
            if len(lines) == 2:
                two.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert two.wait(60), lines
        process.send_signal(signal.SIGINT)
        code = process.wait(30)
    finally:
        process.kill()
        out, _ = process.communicate()
        reader.join(10)
    assert code == 0
    assert lines[0] == (
        f"gazed events: listening on {endpoint} (every topic but gaze: --topic gaze or --all "
        "for it); waiting for gazed run to publish\n"
    )
    assert lines[1].startswith(f"gazed events: nothing from {endpoint} after ")
    assert "is gazed run running" in lines[1]
    assert "events.pub" in lines[1]
    assert "Traceback" not in "".join(lines)
    assert not out  # no header without a row


def test_a_session_joined_midway_counts_from_its_first_event_seen(
    capsys: pytest.CaptureFixture[str],
) -> None:
    times = SessionTimes()
    shown, started = payloads.page_shown(1, None), payloads.session_started("p", Mode.GAZE, 2)
    assert times.time_of(events.event(events.health(), 5.0)) == "no session"
    assert times.time_of(events.event(shown, 10.0, session="s1")) == "0.000"
    assert "session s1 was running already" in capsys.readouterr().err
    assert times.time_of(events.event(shown, 12.5, session="s1")) == "2.500"
    # The next session starts from its own start, without a word.
    assert times.time_of(events.event(started, None, session="s2")) == "0.000"
    assert times.time_of(events.event(shown, 20.0, session="s2")) == "0.000"
    assert times.time_of(events.event(shown, 21.0, session="s2")) == "1.000"
    assert times.time_of(events.event(started, 30.0, session="s3")) == "0.000"
    assert times.time_of(events.event(shown, 30.5, session="s3")) == "0.500"
    assert not capsys.readouterr().err


def test_format_event_without_a_subscriber_clock_shows_the_frame_clock() -> None:
    payload = {"v": 1, "seq": 3, "t": 1234.5, "session": "", "page": 2, "event": "shown"}
    event = read("page", {**payload, "deadline": None})
    assert format_event(event).split() == ["1234.500", "page", "3", "page", "2", "shown"]


def test_health_is_worded_and_keeps_fields_it_does_not_know() -> None:
    health = {
        "v": 1,
        "seq": 0,
        "t": 5.0,
        "session": "",
        "frames_in": 120,
        "frames_rejected": 1,
        "frames_skipped": 4,
        "inference_ms": 31.04,
        "fps_processed": 2.4,
        "provider": "CPUExecutionProvider",
        "robot_connected": False,
        "recording_ok": False,
        "recording_error": "disk full",
        "images_dropped": 0,
        "subscription_floods": 2,
        "subscribers": 0,
        "events_unpublishable": 0,
        "accept_failures": 0,
        "control_refused": 0,
        "new_field": 7,
    }
    assert format_event(read("health", health), "no session").endswith(
        "  health          0  frames 120 in, 1 rejected, 4 skipped, inference 31.0 ms on "
        "CPUExecutionProvider, 2.4 frames/s processed, robot away, recording failing (disk full), "
        "subscription floods 2, new_field=7"
    )


def test_a_message_of_other_fields_is_skipped_with_one_line_naming_its_field() -> None:
    # A daemon of other fields (hostile, or another version's) on the events' address:
    # each of its messages is one warning naming the topic and the field, the good ones print.
    context = zmq.Context()
    socket = context.socket(zmq.PUB)
    socket.setsockopt(zmq.LINGER, 0)
    port = socket.bind_to_random_port("tcp://127.0.0.1")
    good = events.event(payloads.page_shown(1, None), 2.0, session="s").fields()
    bad = {**good, "page": "one"}
    stop = threading.Event()

    def run() -> None:
        while not stop.wait(0.01):
            for payload in (bad, good):
                socket.send_multipart([b"page", msgpack.packb(payload)])

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    try:
        result = run_cli(
            "events", "--endpoint", f"tcp://127.0.0.1:{port}", "--count", "2", "--json"
        )
    finally:
        stop.set()
        thread.join(10)
        socket.close()
        context.term()
    assert result.code == 0, result.err
    assert [e["page"] for e in result.json_lines()] == [1, 1]
    assert "a 'page' event: field 'page' is 'one', expected int" in result.err
    assert "Traceback" not in result.err
