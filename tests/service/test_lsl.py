"""The Lab Streaming Layer outlets, read by real pylsl inlets on this machine."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import socket
import sys
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
import structlog.testing

pytest.importorskip("pylsl", reason="the outlets need pylsl (pip install 'gazed[lsl]')")

import pylsl  # type: ignore[import-untyped]

from gazed.core.aoi import Aoi
from gazed.core.clock import FrameClock
from gazed.core.pages import Mode
from gazed.errors import ConfigError
from gazed.service.bus import payloads
from gazed.service.bus.control import request
from gazed.service.bus.events import Event
from gazed.service.bus.lsl import (
    AOI_CODES,
    GAZE_CHANNELS,
    GAZE_STREAM,
    MARKER_STREAM,
    MARKER_TOPICS,
    LslOutlets,
    LslTime,
    gaze_sample,
)
from gazed.service.bus.payloads import read
from tests.support import events
from tests.support.live import FPS, live_config, participant, running, start_session
from tests.support.streams import until

FRAME_S = 1 / FPS
LSL_CONFIG = """\
[multicast]
ResolveScope = machine
[lab]
KnownPeers = {127.0.0.1}
"""
"""Streams are found on this machine by unicast to loopback: it works without a multicast
route (containers, CI) and never picks up another machine's gazed."""


@pytest.fixture(scope="module", autouse=True)
def _lsl_on_loopback(tmp_path_factory: pytest.TempPathFactory) -> Iterator[None]:
    # liblsl reads its configuration once, at its first use in the process.
    config = tmp_path_factory.mktemp("lsl") / "lsl_api.cfg"
    config.write_text(LSL_CONFIG)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("LSLAPICFG", str(config))
        yield


def open_inlet(name: str, source_id: str, events: str = "") -> Any:
    """A subscribed inlet of the stream ``name`` from ``source_id``; with ``events``, the
    one whose description names that events address (another gazed on this host shares
    the source id)."""
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        for info in pylsl.resolve_byprop("source_id", source_id, 1, 1.0):
            if info.name() != name:
                continue
            inlet = pylsl.StreamInlet(info, processing_flags=0)
            said = inlet.info(5.0).desc().child("acquisition").child_value("events")
            if not events or said == events:
                inlet.open_stream(5.0)
                return inlet
    raise AssertionError(f"no stream {name} from {source_id} {events} within 20 s")


@dataclass
class Pulled:
    """What an inlet has delivered so far: its samples and their timestamps."""

    inlet: Any
    samples: list[Any] = field(default_factory=list)
    stamps: list[float] = field(default_factory=list)

    def pull(self) -> Pulled:
        """Take everything the inlet holds now, without waiting."""
        while True:
            chunk, times = self.inlet.pull_chunk(timeout=0.0, max_samples=4096)
            if not chunk:
                return self
            self.samples += chunk
            self.stamps += times


def same(a: list[float], b: list[float]) -> bool:
    """Equal samples, NaN equal to NaN."""
    return len(a) == len(b) and all(
        x == y or (math.isnan(x) and math.isnan(y)) for x, y in zip(a, b, strict=True)
    )


def test_the_frame_clock_on_lsl_clock() -> None:
    clock = FrameClock(10_000_000)
    lsl = LslTime(clock, 0.25)
    assert lsl.of(1.0) is None  # no frame yet: the event is "now"
    clock.observe(host_us=7_000_000, capture_us=2_000_000)  # host = frame + 5 s
    assert lsl.of(3.0) == pytest.approx(3.0 + 5.0 + 0.25)
    assert lsl.of(None) is None


@pytest.mark.skipif(sys.platform != "linux", reason="the two clocks are one only on Linux")
def test_lsl_clock_is_the_monotonic_clock_on_linux() -> None:
    outlets = LslOutlets(FrameClock(10_000_000), FPS, host=f"test-{uuid.uuid4().hex}")
    try:
        assert abs(outlets.time.lsl_minus_host_s) < 0.01
    finally:
        outlets.close()


def test_the_outlets_say_once_that_they_are_open_and_their_names() -> None:
    host = f"test-{uuid.uuid4().hex}"
    with structlog.testing.capture_logs() as logs:
        outlets = LslOutlets(FrameClock(10_000_000), FPS, host=host)
        outlets.close()
    opened = [entry for entry in logs if entry["event"] == "LSL outlets open"]
    assert len(opened) == 1
    assert opened[0]["log_level"] == "info"
    assert (opened[0]["gaze"], opened[0]["markers"]) == (GAZE_STREAM, MARKER_STREAM)
    assert opened[0]["source_ids"] == [f"gazed-{host}-gaze", f"gazed-{host}-markers"]


def test_every_aoi_has_its_own_code() -> None:
    assert set(AOI_CODES) == {a.value for a in Aoi}
    assert sorted(AOI_CODES.values()) == list(range(len(Aoi)))
    assert AOI_CODES[Aoi.NONE] == 0


def test_without_pylsl_one_line_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pylsl", None)  # import pylsl now fails
    with pytest.raises(ConfigError) as error:
        LslOutlets(FrameClock(10_000_000), FPS)
    assert str(error.value) == "lsl.enabled = true needs pylsl: pip install 'gazed[lsl]'"


async def test_gaze_with_nan_for_what_is_missing_and_markers_as_json() -> None:
    clock = FrameClock(10_000_000)
    clock.observe(host_us=9_000_000, capture_us=1_000_000)
    host = f"test-{uuid.uuid4().hex}"
    outlets = LslOutlets(clock, 12.5, events="tcp://127.0.0.1:1", host=host)
    try:
        gaze = open_inlet(GAZE_STREAM, f"gazed-{host}-gaze")
        markers = open_inlet(MARKER_STREAM, f"gazed-{host}-markers")
        info = gaze.info(5.0)
        assert (info.type(), info.nominal_srate(), info.channel_count()) == ("Gaze", 12.5, 6)
        channel = info.desc().child("channels").child("channel")
        described = []
        while not channel.empty():
            described.append((channel.child_value("label"), channel.child_value("unit")))
            channel = channel.next_sibling()
        assert tuple(described) == GAZE_CHANNELS
        codes = info.desc().child("aoi_codes")
        assert {a.value: int(codes.child_value(a.value)) for a in Aoi} == AOI_CODES
        assert markers.info(5.0).nominal_srate() == pylsl.IRREGULAR_RATE
        looked = events.event(events.gaze(3.5, -1.25, x=0.1, y=-0.2, aoi="face"), 2.0)
        outlets.on_event(looked)
        outlets.on_event(events.event(events.gaze(), 2.1))
        outlets.on_event(events.event(events.health(frames_in=3), 2.1))
        outlets.on_event(events.event(payloads.page_shown(1, None), 2.2, seq=4, session="s"))
        before = pylsl.local_clock()
        started = payloads.session_started("p07", Mode.GAZE, 2)
        outlets.on_event(events.event(started, None, session="s"))
        after = pylsl.local_clock()
        outlets.on_event(events.event(payloads.calibration_started("c1", "p07")))
        mapped = outlets.time.of(0.0)
        assert mapped is not None
        samples = Pulled(gaze)
        await until(lambda: len(samples.pull().samples) >= 2)
        assert same(samples.samples[0], [3.5, -1.25, 0.1, -0.2, 2.0, math.nan])
        assert same(samples.samples[1], [math.nan] * 4 + [0.0, math.nan])
        assert samples.stamps == pytest.approx([mapped + 2.0, mapped + 2.1], abs=1e-6)
        strings = Pulled(markers)
        await until(lambda: len(strings.pull().samples) >= 2)
        assert [s[0] for s in strings.samples] == [
            '{"topic":"page","v":1,"seq":4,"t":2.2,"session":"s","page":1,"event":"shown",'
            '"deadline":null}',
            '{"topic":"session","v":1,"seq":0,"t":null,"session":"s","event":"started",'
            '"participant":"p07","condition":"gaze","pages":2}',
        ]
        assert strings.stamps[0] == pytest.approx(mapped + 2.2, abs=1e-6)
        assert before <= strings.stamps[1] <= after
        await asyncio.sleep(0.2)
        assert len(strings.pull().samples) == 2  # neither health nor calibration are markers
    finally:
        outlets.close()
    outlets.on_event(looked)  # closed: nothing, and no error


@dataclass
class Heard:
    """Every event as the daemon published it, with LSL's clock at that moment."""

    events: list[tuple[str, dict[str, Any], float]] = field(default_factory=list)

    def __call__(self, event: Event[Any]) -> None:
        self.events.append((event.topic.value, event.fields(), pylsl.local_clock()))

    def expected_stamps(
        self, session: str
    ) -> tuple[list[Any], list[float], list[Any], list[float]]:
        """The session's gaze events and markers with the LSL times they should carry.

        A gaze event's frame was captured ``latency_ms`` before it was published, which
        puts its capture on LSL's clock independently of the daemon's clock offset; a
        marker's ``t`` is moved by the latest gaze event's difference between the two,
        and a marker without ``t`` happened when it was published."""
        gaze: list[Any] = []
        gaze_at: list[float] = []
        markers: list[Any] = []
        markers_at: list[float] = []
        lsl_minus_frame = math.nan
        for topic, payload, heard_at in self.events:
            if topic == "gaze":
                lsl_minus_frame = heard_at - payload["latency_ms"] / 1e3 - payload["t"]
            if payload["session"] != session:
                continue
            if topic == "gaze":
                gaze.append(payload)
                gaze_at.append(payload["t"] + lsl_minus_frame)
            elif topic in MARKER_TOPICS:
                markers.append({"topic": topic, **payload})
                t = payload["t"]
                markers_at.append(heard_at if t is None else t + lsl_minus_frame)
        return gaze, gaze_at, markers, markers_at


async def test_a_session_reaches_real_inlets_in_order_and_on_time(
    tmp_path: Path, robot: Any
) -> None:
    from gazed.service.daemon import Daemon

    # Page 1 is read by gaze (time enough on a loaded machine), page 2 is marked, then
    # times out.
    config = live_config(tmp_path, robot.url, 2, "lsl.enabled=true", timeouts={1: 10.0})
    heard = Heard()
    daemon = Daemon(config, listeners=[heard])
    async with running(daemon) as subscriber:
        events = daemon.publisher.endpoint
        host = socket.gethostname()
        gaze_inlet, marker_inlet = await asyncio.gather(
            asyncio.to_thread(open_inlet, GAZE_STREAM, f"gazed-{host}-gaze", events),
            asyncio.to_thread(open_inlet, MARKER_STREAM, f"gazed-{host}-markers", events),
        )
        reader = asyncio.create_task(participant(robot, {1: "gaze", 2: "timeout"}))
        try:
            session = await start_session(daemon.control.endpoint, participant="p01")
            await until(lambda: any(p["page"] == 2 for p in subscriber.of("page", session)), 20)
            reply = await request(daemon.control.endpoint, {"cmd": "mark"})
            assert reply["ok"], reply
            await until(lambda: bool(daemon.finished_sessions), 20)
        finally:
            reader.cancel()
        strings = Pulled(marker_inlet)

        def all_markers() -> bool:
            last = json.loads(s[-1][0]) if (s := strings.pull().samples) else {}
            return (last.get("topic"), last.get("event")) == ("session", "ended")

        await until(all_markers, 10)
        # The session's last gaze sample is on its way: wait for it (LSL keeps the order).
        gaze, gaze_at, markers, markers_at = heard.expected_stamps(session)
        assert gaze
        pulled = Pulled(gaze_inlet)
        await until(
            lambda: bool(pulled.pull().stamps) and pulled.stamps[-1] >= gaze_at[-1] - FRAME_S, 10
        )
        samples, gaze_times, marker_times = pulled.samples, pulled.stamps, strings.stamps
    # Every marker, in order, as the ZeroMQ subscriber saw the events.
    received = [json.loads(s[0]) for s in strings.samples]
    seen = [{"topic": t, **p} for t, p in subscriber.events if t in MARKER_TOPICS]
    assert received == [m for m in seen if m["session"] == session] == markers
    kinds = [(m["topic"], m.get("event") or m.get("to")) for m in received]
    assert kinds[0] == ("session", "started")
    assert kinds[-1] == ("session", "ended")
    for kind in [("page", "shown"), ("state", "engaged"), ("page", "advanced"), ("mark", None)]:
        assert kind in kinds
    assert [m["seq"] for m in received] == sorted(m["seq"] for m in received)
    for stamp, expected in zip(marker_times, markers_at, strict=True):
        assert abs(stamp - expected) < FRAME_S, (stamp, expected)
    # Every gaze sample of the session, in order, with its values, on time: the session's
    # first one is found by its time, the rest follow it one by one.
    first = min(range(len(gaze_times)), key=lambda k: abs(gaze_times[k] - gaze_at[0]))
    assert len(samples) >= first + len(gaze)
    for k, payload in enumerate(gaze):
        channels = gaze_sample(read("gaze", payload).payload)
        assert same(samples[first + k], channels), (k, samples[first + k], payload)
        assert abs(gaze_times[first + k] - gaze_at[k]) < FRAME_S
    assert all(b > a for a, b in itertools.pairwise(gaze_times))


_OUTLETS_OF_A_SESSION_ID = """
import sys, time
from gazed.core.clock import FrameClock
from gazed.logs import configure_logging
from gazed.service.bus.lsl import LslOutlets
configure_logging(stream=sys.stderr)
outlets = LslOutlets(FrameClock(10_000_000), 10.0, host=sys.argv[2], config_file=sys.argv[1])
print("open", flush=True)
time.sleep(30)
"""

_RESOLVE = """
import json, os, sys
if len(sys.argv) > 2:
    os.environ["LSLAPICFG"] = sys.argv[2]
import pylsl
found = pylsl.resolve_byprop("source_id", sys.argv[1], timeout=3.0)
print(json.dumps([info.name() for info in found]))
"""


def test_the_outlets_take_liblsls_settings_from_lsl_config_file(tmp_path: Path) -> None:
    # lab.SessionID, one of liblsl's own restrictions: an inlet of another session id (any
    # of the lab's by default) does not find the streams.
    import subprocess

    settings = tmp_path / "lsl_api.cfg"
    settings.write_text("[lab]\nSessionID = gazed-test\n")
    host = f"test-{uuid.uuid4().hex}"
    outlets = subprocess.Popen(
        [sys.executable, "-c", _OUTLETS_OF_A_SESSION_ID, str(settings), host],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert outlets.stdout is not None
        assert outlets.stdout.readline() == "open\n"

        def resolve(*config: str) -> list[str]:
            done = subprocess.run(
                [sys.executable, "-c", _RESOLVE, f"gazed-{host}-gaze", *config],
                capture_output=True,
                text=True,
                timeout=60,
                check=True,
            )
            found: list[str] = json.loads(done.stdout)
            return found

        assert resolve() == []
        assert resolve(str(settings)) == [GAZE_STREAM]
    finally:
        outlets.kill()
        _, err = outlets.communicate()
    assert "LSL outlets reachable from the network without authentication" in err


def test_an_lsl_config_file_that_cannot_be_read_is_one_line(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.cfg"
    with pytest.raises(ConfigError, match=r"^lsl.config_file = '.*nowhere.cfg': cannot be read"):
        LslOutlets(FrameClock(10_000_000), FPS, config_file=str(missing))
