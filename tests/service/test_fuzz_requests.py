"""Fuzz what a client can send: every field of every control and console request, and
every ``gazed detect`` line. Whatever comes in, the daemon and the sidecar go on, and every
reply is one reply: a map with ``ok`` and, when refused, one line of error.

The control socket and the console are the real daemon's on the stepped rig
(tests/support/stepped.py), so that a ``start``, ``mark`` or ``calibrate`` that passes the
checks reaches the real session manager: some examples start a session and wait for its
page before their fuzzed requests. Each example then stops what it started, so the next
begins with no session. Hypothesis runs in a worker thread and sends its requests on the
daemon's own event loop, which keeps serving between examples.

Derandomized (no example database), so CI fuzzes the same examples every run; a failure
prints its example. About 30 s on two cores.
"""

from __future__ import annotations

import asyncio
import json
import string
from collections.abc import Awaitable, Callable
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import aiohttp
import msgpack
import pytest
import zmq
import zmq.asyncio
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from gazed.config import Config, load_config
from gazed.detect.sidecar import KINDS, Sidecar
from gazed.service.bus import control
from gazed.service.bus.control import MAX_REQUEST_BYTES, request
from gazed.service.bus.requests import Command
from tests.support.live import live_config
from tests.support.stepped import stepped
from tests.support.streams import until

T = TypeVar("T")

LIVE = settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
"""A daemon's examples cost round trips and real sessions: a hundred."""
PURE = settings(
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
"""The sidecar answers in microseconds: many."""
CHECK = ("calibration.settle_s=0.2", "calibration.collect_s=0.5")
"""A short calibration check, for a ``calibrate`` the fuzz gets right."""
FAST_PACE = (3, 0.1)
"""``start`` and ``stop`` paced ten times faster than the daemon's: examples come faster
than one a second, and at the real pace nearly every start would be refused before it
reached the session manager. A fourth in a row is still refused, as it is live."""
LONG_PAGES = {1: 600.0, 2: 600.0}
READ = {1: "timeout", 2: "timeout"}
"""The participant never finishes a page, and a page's timeout is far: a session stays on
its page until the example ends it, so that a ``mark`` has a page to mark."""
REPLY_S = 30.0
"""The longest a reply may take: a ``calibrate`` runs a whole check first."""

SURROGATES = ("\ud800", "\udbff", "\udc00", "\udcff", "\udfff")
"""Lone surrogates: JSON's ``"\\ud800"`` decodes to one, no encoder takes it."""

# --- values -------------------------------------------------------------------------------


def weighted(*choices: tuple[st.SearchStrategy[Any], int]) -> st.SearchStrategy[Any]:
    """One of the strategies, each drawn about as often as its weight says."""
    return st.one_of(*(strategy for strategy, weight in choices for _ in range(weight)))


def mostly(right: st.SearchStrategy[Any], wrong: st.SearchStrategy[Any]) -> st.SearchStrategy[Any]:
    """``right`` three times in four: most requests get past the first check, to the next."""
    return weighted((right, 3), (wrong, 1))


def sequences(
    step: st.SearchStrategy[T], live: st.SearchStrategy[T], start: T, wait: T
) -> st.SearchStrategy[list[T]]:
    """A few requests (``step``); or a right ``start``, a wait for its page, then a few
    requests, mostly ``live`` ones, so that fuzzed ``mark``, ``stop``, ``start`` and
    ``calibrate`` meet a running session."""
    return st.one_of(
        st.lists(step, min_size=1, max_size=6),
        st.lists(mostly(live, step), min_size=1, max_size=4).map(
            lambda steps: [start, wait, *steps]
        ),
    )


any_char = st.characters(exclude_categories=())  # surrogates included
texts = weighted(
    (st.text(max_size=12), 4),
    (st.text(any_char, max_size=12), 1),
    (
        st.builds(
            lambda a, s, b: a + s + b,
            st.text(max_size=4),
            st.sampled_from(SURROGATES),
            st.text(max_size=4),
        ),
        1,
    ),
    # Past every bound: control's 4096-byte strings, the participant's 64 characters.
    (
        st.builds(
            lambda c, n: c * n,
            st.sampled_from(["a", "\u00e9", "\U0001f600", "\ud800"]),
            st.integers(60, 6000),
        ),
        1,
    ),
    (st.sampled_from(["", "\n", "a\nb", "\x00", "\x1b[2J", "../..", "/", "p07", "gaze"]), 2),
)
names = weighted(
    (texts, 2),
    # Names that a refusal quoting them could break: newlines, escapes, a long one.
    (st.sampled_from(["\n", "a\nb", "\r", "\x1b[2J", "k" * 100, "a.b", "[0]"]), 1),
)
"""A map's keys."""
floats = st.floats(allow_nan=True, allow_infinity=True)


def values(wire: str) -> st.SearchStrategy[Any]:
    """Any value of ``wire`` (``msgpack`` or ``json``), nested: maps and lists in each
    other."""
    if wire == "msgpack":
        # msgpack has no integer beyond 64 bits; its own bytes type instead.
        ints = st.integers(-(2**63), 2**64 - 1)
        scalars = st.one_of(st.none(), st.booleans(), ints, floats, texts, st.binary(max_size=16))
    else:
        ints = st.one_of(st.integers(), st.sampled_from([2**64, -(2**63) - 1, 10**400]))
        scalars = st.one_of(st.none(), st.booleans(), ints, floats, texts)
    keys = names if wire == "json" else st.one_of(names, st.integers(-3, 3), st.binary(max_size=3))
    return st.recursive(
        scalars,
        lambda inner: weighted(
            (st.lists(inner, max_size=4), 8),
            (st.dictionaries(keys, inner, max_size=4), 8),
            # Past the control socket's 64 items and 32 keys (cheap to draw as they are).
            (st.just([None] * 65), 1),
            (st.just({f"k{k}": None for k in range(33)}), 1),
        ),
        max_leaves=8,
    )


COMMANDS = ("start", "mark", "stop", "calibrate", "status")
"""Every command, the one that does most first: Hypothesis draws it the most often."""
IN_SESSION = st.sampled_from(("mark", "stop", "start", "calibrate"))
"""What a running session's manager decides on."""
assert set(COMMANDS) == set(Command)


def requests(wire: str, commands: Any = None) -> st.SearchStrategy[dict[Any, Any]]:
    """A request map: the real commands (or one of ``commands``, always right) and fields,
    each mostly right, or any value; and unknown keys, before or after the known ones."""
    value = values(wire)
    command = mostly(st.sampled_from(COMMANDS), value) if commands is None else commands
    fields = {
        "participant": mostly(st.sampled_from(["p07", "", "x" * 64]), value),
        "condition": mostly(st.sampled_from(["gaze", "button"]), value),
        "calibration": mostly(st.booleans(), value),
    }
    known = st.fixed_dictionaries({"cmd": command}, optional=fields)
    keys = names if wire == "json" else st.one_of(names, st.binary(max_size=4))
    unknown = st.one_of(st.just({}), st.dictionaries(keys, value, max_size=2))
    return st.one_of(
        st.builds(lambda k, u: {**u, **k}, known, unknown),
        st.builds(lambda k, u: {**k, **u}, known, unknown),
    )


# --- running on the daemon's loop from Hypothesis's thread ----------------------------------


def on(loop: asyncio.AbstractEventLoop) -> Callable[[Awaitable[T]], T]:
    """Run an awaitable on ``loop`` (the daemon's) from another thread, and wait for it."""

    def run(awaitable: Awaitable[T]) -> T:
        async def wrapped() -> T:
            return await awaitable

        done: Future[T] = asyncio.run_coroutine_threadsafe(wrapped(), loop)
        return done.result(REPLY_S + 30)

    return run


async def idle(daemon: Any) -> None:
    """Until the daemon runs neither a session nor a check: a session the fuzz started is
    stopped (again while the stop is paced), a check runs to its end."""
    async with asyncio.timeout(60):
        while any(daemon.status()[k] for k in ("session", "calibration")):
            if daemon.status()["session"]:
                await daemon.control.answerer.answer({"cmd": "stop"})
            await asyncio.sleep(0.05)


async def on_screen(daemon: Any) -> None:
    """Until a page is on screen, or no session runs: a ``mark`` next reaches a page (a
    session's first page, 1, comes after the robot's sentence; 0 before it)."""
    await until(lambda: bool(daemon.status()["page"]) or not daemon.status()["session"], 20)


def stages_run() -> None:
    """The daemon and its control socket still serve: their tasks have not ended."""
    names = {"Daemon.run", "ControlServer.serve"}
    found = [t for t in asyncio.all_tasks() if getattr(t.get_coro(), "__qualname__", "") in names]
    assert len(found) == 2, found
    assert not any(t.done() for t in found), found


def one_line_refusal(reply: Any) -> None:
    """A reply is a map with ``ok``; a refusal says why in one line."""
    assert isinstance(reply, dict), reply
    assert type(reply.get("ok")) is bool, reply
    if not reply["ok"]:
        error = reply.get("error")
        assert isinstance(error, str), reply
        assert error.strip(), reply
        assert "\n" not in error, reply
        assert "\r" not in error, reply
        assert not error.startswith("internal error"), reply  # a bug answered, still a bug
        error.encode("utf-8")  # the error quotes what came in: still text that can leave


# --- the control socket ---------------------------------------------------------------------


def _packed(message: Any) -> bytes:
    """msgpack as a hostile client writes it: text with lone surrogates packed as the bytes
    they would be (the server cannot decode them), and keys of any type."""
    return bytes(msgpack.packb(message, use_bin_type=True, unicode_errors="surrogatepass"))


control_maps = requests("msgpack").map(lambda m: ("map", m))
control_bodies = st.one_of(
    control_maps,
    control_maps,
    control_maps,
    control_maps,
    st.binary(max_size=64).map(lambda b: ("frames", [b])),  # garbage
    st.builds(  # truncated msgpack
        lambda m, cut: ("frames", [_packed(m)[: max(0, len(_packed(m)) - cut)]]),
        requests("msgpack"),
        st.integers(1, 8),
    ),
    st.lists(  # several parts, REQ's empty delimiter among them or not
        st.one_of(st.binary(max_size=8), st.just(b""), requests("msgpack").map(_packed)),
        min_size=2,
        max_size=4,
    ).map(lambda parts: ("frames", parts)),
    st.sampled_from([b"\xc1", b"\x91\xc0", b"\xa5start", b"\x80", b"\xdd" + b"\xff" * 4]).map(
        lambda b: ("frames", [b])
    ),
    st.just(("wait", None)),  # for a page on screen, so that a mark may count
)


async def ask_control(endpoint: str, body: tuple[str, Any]) -> list[bytes]:
    """Send one request, as a REQ socket (a map) or a DEALER (raw parts); the reply's
    parts, after checking that exactly one reply came."""
    kind, payload = body
    context = zmq.asyncio.Context.instance()
    socket = context.socket(zmq.REQ if kind == "map" else zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(endpoint)
    try:
        async with asyncio.timeout(REPLY_S):
            if kind == "map":
                await socket.send(_packed(payload))
            else:
                await socket.send_multipart(payload)
            reply: list[bytes] = await socket.recv_multipart()
        if kind != "map":  # REQ takes one reply by design; a DEALER would see a second
            assert not await socket.poll(20), "a second reply to one request"
        return reply
    finally:
        socket.close()


async def test_every_control_request_gets_one_reply_and_the_daemon_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(control.PACES, "start", FAST_PACE)
    monkeypatch.setitem(control.PACES, "stop", FAST_PACE)
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2, *CHECK, timeouts=LONG_PAGES)
    async with stepped(config, READ) as (daemon, _, _):
        endpoint = daemon.control.endpoint
        run = on(asyncio.get_running_loop())

        start = ("map", {"cmd": "start", "participant": "p07"})

        live = requests("msgpack", IN_SESSION).map(lambda m: ("map", m))

        @LIVE
        @given(sequences(control_bodies, live, start, ("wait", None)))
        def fuzz(bodies: list[tuple[str, Any]]) -> None:
            for body in bodies:
                if body[0] == "wait":
                    continue
                if body[0] == "map":
                    # Longer is dropped by ZeroMQ unanswered, as documented.
                    assume(len(_packed(body[1])) <= MAX_REQUEST_BYTES)
                else:
                    assume(sum(map(len, body[1])) <= MAX_REQUEST_BYTES)
            for body in bodies:
                if body[0] == "wait":
                    run(on_screen(daemon))
                    continue
                parts = run(ask_control(endpoint, body))
                one_line_refusal(msgpack.unpackb(parts[-1], raw=False))
            run(idle(daemon))

        await asyncio.to_thread(fuzz)
        stages_run()
        final = await request(endpoint, {"cmd": "status"})
        assert final["ok"] is True
        assert daemon.health().events_unpublishable == 0


# --- the console ----------------------------------------------------------------------------

JSON_TYPES = ("application/json", "application/json; charset=utf-8")
content_types = st.one_of(
    st.sampled_from(JSON_TYPES),
    st.sampled_from(JSON_TYPES),
    st.sampled_from(JSON_TYPES),
    st.sampled_from(
        [
            "text/plain",
            "application/x-www-form-urlencoded",
            "multipart/form-data; boundary=x",
            "application/json; charset=latin-1",
            "application/json; charset=utf-16",
            "application/JSON",
            "",
        ]
    ),
    st.text(string.ascii_letters + string.digits + "-_", min_size=1, max_size=12).map(
        lambda charset: f"application/json; charset={charset}"
    ),
)


def _json(message: Any) -> bytes:
    """JSON as a hostile client writes it: lone surrogates as their escapes, NaN and
    Infinity as Python writes them."""
    return json.dumps(message).encode()


console_maps = requests("json").map(_json)
console_bodies = st.one_of(
    console_maps,
    console_maps,
    console_maps,
    console_maps,
    st.binary(max_size=64),
    st.builds(
        lambda m, cut: _json(m)[: max(0, len(_json(m)) - cut)], requests("json"), st.integers(1, 8)
    ),
    st.sampled_from([b"", b" ", b"null", b"[]", b'"start"', b"1e400", b"NaN", b"{", b"\xff"]),
    st.builds(
        lambda opener, n: opener * n,
        st.sampled_from([b"[", b'{"a":', b"[{}"]),
        st.sampled_from([500, 1000, 3000, 100_000]),
    ),
)


async def ask_console(
    http: aiohttp.ClientSession, api: str, body: bytes, content_type: str
) -> tuple[int, str, str]:
    """POST one body; the status, the reply's content type and its text."""
    headers = {"Content-Type": content_type} if content_type else {}
    async with asyncio.timeout(REPLY_S):
        async with http.post(api, data=body, headers=headers) as response:
            raw = await response.read()
            return response.status, response.content_type, raw.decode("utf-8")


def console_answer(status: int, content_type: str, text: str) -> None:
    """A JSON map with ``ok`` and a one-line error, or a refusal of aiohttp's own (the
    body too large, not JSON at all) in one line of text; never a server error."""
    assert status in {200, 400, 413, 415}, (status, text)
    if content_type == "application/json":
        reply = json.loads(text)
        one_line_refusal(reply)
        if status != 200:
            assert reply["ok"] is False, (status, reply)
    else:
        assert status >= 400, (status, text)
        assert text.strip(), (status, text)
        assert "\n" not in text.strip(), (status, text)


async def test_every_console_request_gets_one_answer_and_the_daemon_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(control.PACES, "start", FAST_PACE)
    monkeypatch.setitem(control.PACES, "stop", FAST_PACE)
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2, *CHECK, timeouts=LONG_PAGES)
    async with stepped(config, READ) as (daemon, _, _), aiohttp.ClientSession() as http:
        assert daemon.console is not None
        api = daemon.console.url.rsplit("/console", 1)[0] + "/console/api"
        run = on(asyncio.get_running_loop())

        # None: wait for a page on screen, so that a mark may count.
        post: st.SearchStrategy[tuple[bytes, str] | None] = st.one_of(
            st.tuples(console_bodies, content_types), st.none()
        )

        start = (b'{"cmd": "start", "participant": "p07"}', JSON_TYPES[0])

        live = st.tuples(requests("json", IN_SESSION).map(_json), st.sampled_from(JSON_TYPES))

        @LIVE
        @given(sequences(post, live, start, None))
        def fuzz(posts: list[tuple[bytes, str] | None]) -> None:
            for post in posts:
                if post is None:
                    run(on_screen(daemon))
                    continue
                body, content_type = post
                console_answer(*run(ask_console(http, api, body, content_type)))
            run(idle(daemon))

        await asyncio.to_thread(fuzz)
        stages_run()
        status, _, text = await ask_console(http, api, b'{"cmd": "status"}', JSON_TYPES[0])
        assert status == 200
        assert json.loads(text)["ok"] is True
        assert (await request(daemon.control.endpoint, {"cmd": "status"}))["ok"] is True
        assert daemon.health().events_unpublishable == 0


# --- gazed detect ---------------------------------------------------------------------------

SIDECARS: dict[str, Config] = {
    "paper": load_config(overrides=["scenario.timeout_s=3"]),
    "adaptive": load_config(overrides=["scenario.timeout_s=3", 'detector.kind="adaptive"']),
    "eye from the face": load_config(overrides=["scenario.timeout_s=3", 'geometry.eye="face"']),
}
"""The configurations whose lines differ: the adaptive detector takes ``say`` lines, a
face-measured eye makes ``eye`` a frame's field. A short timeout: a fuzzed session's pages
time out too."""

times = st.one_of(
    st.integers(-10, 10**7),
    st.integers(),
    st.sampled_from([2**63 - 1, 2**63, -(2**63), -(2**63) - 1, 10**400]),
)
angles = st.one_of(st.floats(-200, 200), st.integers(-200, 200), st.none())


def line_objects() -> st.SearchStrategy[dict[str, Any]]:
    """A line of one of the kinds, or of none: each field right or any value."""
    value = values("json")
    fields = {
        "participant": st.one_of(st.just("p1"), value),
        "t_us": st.one_of(times, value),
        "end_us": st.one_of(times, value),
        "page": st.one_of(st.integers(0, 3), times, value),
        "yaw": st.one_of(angles, value),
        "pitch": st.one_of(angles, value),
        "spread_yaw": st.one_of(st.floats(0, 50), value),
        "spread_pitch": st.one_of(st.floats(0, 50), value),
        "eye": st.one_of(st.lists(st.floats(-1, 1), min_size=3, max_size=3), value),
    }
    known = st.fixed_dictionaries(
        {"kind": st.one_of(st.sampled_from(KINDS), value)}, optional=fields
    )
    return (
        st.builds(lambda k, u: {**u, **k}, known, st.dictionaries(names, value, max_size=2)) | known
    )


def _line(message: dict[str, Any], ascii_only: bool) -> str:
    return json.dumps(message, ensure_ascii=ascii_only)


lines = st.one_of(
    st.builds(_line, line_objects(), st.booleans()),
    st.builds(_line, line_objects(), st.booleans()),
    st.text(any_char, max_size=40),
    st.binary(max_size=40),
    st.builds(
        lambda opener, n: opener * n,
        st.sampled_from(["[", "{", '{"a":', "[{}"]),
        st.sampled_from([2, 1000, 100_000]),
    ),
    st.sampled_from(
        [
            "",
            "\n",
            "null",
            "[]",
            "1e400",
            "NaN",
            '{"kind": "frame", "t_us": NaN}',
            "1" * 5000,
            '{"kind": "page", "page": 1, "t_us": ' + "9" * 5000 + "}",
        ]
    ),
    # Surrogates and bytes that are not UTF-8, as a line of bytes comes off stdin.
    st.builds(lambda m: _line(m, False).encode("utf-8", "surrogatepass"), line_objects()),
)


GAZE: dict[str, tuple[float, float] | None] = {
    "tablet": (0.0, -23.0),
    "face": (0.0, -7.7),
    "away": (35.0, 25.0),
    "no face": None,
}
"""Raw model degrees in the middle of each AOI with the built-in geometry (as in
test_sidecar.py), and a frame without a face."""
EYE = list(load_config().geometry.eye_position_m)
json_values = values("json")


@st.composite
def sessions(draw: st.DrawFn) -> list[str | bytes]:
    """A session as a client sends it, frames about every 0.1 s, pages and speech among
    them; a page is read for a while, then the robot's face is looked at, and now and then
    the gaze goes anywhere, so that pages advance by gaze and by timeout;
    and among its lines, fuzzed lines and lines with one field fuzzed."""
    sent: list[str | bytes] = []
    t_us, page, gaze, reading = 0, 0, "face", 0
    for _ in range(draw(st.integers(1, 150))):
        # Hypothesis draws small integers most: a step drawn from 0 to 0.2 s was mostly 0.
        t_us += draw(st.sampled_from((100_000, 50_000, 100_000, 0, 150_000, 1_000_000)))
        what = draw(st.sampled_from(("frame",) * 30 + ("page", "say", "fuzz", "fuzz")))
        if what == "fuzz":
            sent.append(draw(lines))
            continue
        message: dict[str, Any]
        if what == "frame":
            reading -= 1
            if reading == 0:  # read: back to the robot's face
                gaze = "face"
            if draw(st.integers(0, 19)) == 0:
                gaze = draw(st.sampled_from(sorted(GAZE)))
            angles = GAZE[gaze]
            yaw, pitch = (None, None) if angles is None else angles
            message = {"kind": "frame", "t_us": t_us, "yaw": yaw, "pitch": pitch, "eye": EYE}
        elif what == "page":
            page += 1
            message = {"kind": "page", "page": page, "t_us": t_us}
            gaze, reading = "tablet", draw(st.sampled_from((20, 30, 5, 60)))
        else:
            end_us = t_us + draw(st.integers(0, 2_000_000))
            message = {"kind": "say", "t_us": t_us, "end_us": end_us}
        if draw(st.integers(0, 19)) == 0:
            message[draw(st.sampled_from([*sorted(message), "spread_yaw", "x"]))] = draw(
                json_values
            )
        sent.append(_line(message, draw(st.booleans())))
    return sent


def sidecar_answer(reply: Any) -> dict[str, Any]:
    """One line of JSON, an object: ``{"ok": true}``, an error, or a frame's decision."""
    assert isinstance(reply, str)
    assert "\n" not in reply, reply
    assert "\r" not in reply, reply
    reply.encode("utf-8")  # the command writes it to stdout as UTF-8
    answer = json.loads(reply)
    assert isinstance(answer, dict), reply
    if "error" in answer:
        assert set(answer) == {"error"}, reply
        assert isinstance(answer["error"], str), reply
        assert "\n" not in answer["error"], reply  # one line, read as JSON or not
    elif "ok" not in answer:
        assert set(answer) == {"t_us", "page", "state", "label", "advance"}, reply
    return answer


@PURE
@given(st.sampled_from(sorted(SIDECARS)), st.one_of(st.lists(lines, min_size=1), sessions()))
def test_every_gazed_detect_line_gets_one_json_line_and_the_sidecar_goes_on(
    kind: str, sent: list[str | bytes]
) -> None:
    sidecar = Sidecar(SIDECARS[kind])
    for line in sent:
        sidecar_answer(sidecar.answer(line))
    # It goes on: a new session, then a frame of it, decided.
    assert sidecar_answer(sidecar.answer('{"kind": "session", "participant": "p2"}')) == {
        "ok": True
    }
    frame = {"kind": "frame", "t_us": 0, "yaw": None, "pitch": None}
    assert sidecar_answer(sidecar.answer(json.dumps(frame)))["t_us"] == 0
