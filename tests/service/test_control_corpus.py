"""Every control command and every kind of malformed request, sent to a real daemon on the
stepped rig through the control socket and the console, against the replies it gave
before (tests/service/golden/control_replies.json): keys, their order, values and error
strings stay as they are. Only what changes from run to run is masked: the stamps of ids,
the temporary folder, and the values of ``status`` (counters of a live daemon).

After a deliberate change of a reply, write the file again with
``GAZED_WRITE_GOLDEN=1 pytest tests/service/test_control_corpus.py`` and review its diff.
"""

from __future__ import annotations

import asyncio
import json
import os
import re
from pathlib import Path
from typing import Any

import aiohttp
import msgpack
import pytest
import zmq
import zmq.asyncio

from gazed.service.bus import control
from tests.support.live import live_config
from tests.support.stepped import stepped
from tests.support.streams import until

GOLDEN = Path(__file__).parent / "golden" / "control_replies.json"
CHECK = ("calibration.settle_s=0.2", "calibration.collect_s=0.5")
LONG_PAGES = {1: 600.0, 2: 600.0}
READ = {1: "timeout", 2: "timeout"}
"""The session stays on its first page until the corpus stops it."""
MARK_PACE = (1, 30.0)
"""A second mark is refused however slowly the machine sends it."""
STAMP = re.compile(r"\d{8}T\d{6}\.\d{6}Z")

JSON = "application/json"


def packed(message: Any) -> bytes:
    return bytes(msgpack.packb(message, use_bin_type=True, unicode_errors="surrogatepass"))


def sent(message: Any) -> tuple[str, list[bytes]]:
    """A map (or any value) sent on the control socket as one part."""
    return ("control", [packed(message)])


START = {"cmd": "start", "participant": "p07", "condition": "button"}

CORPUS: list[tuple[str, Any]] = [
    # Not a request at all.
    ("control", [b"\xc1"]),
    ("control", [b"\x93\x01"]),  # truncated msgpack
    ("control", []),
    sent([1, 2]),
    sent("status"),
    sent(5),
    sent(None),
    ("control", [packed({"cmd": "status"}), b"extra"]),
    # Past msgpack's limits, and text that is not UTF-8.
    sent({"cmd": "status", **{f"k{k}": k for k in range(33)}}),
    sent({"cmd": "status", "items": [0] * 65}),
    sent({"cmd": "status", "text": "x" * 5000}),
    sent({"cmd": "start", "participant": "\ud800"}),
    sent({"cmd": "status", "\udcff": 1}),
    # The command.
    sent({}),
    sent({"cmd": "dance"}),
    sent({"cmd": "STATUS"}),
    sent({"cmd": 5}),
    sent({"cmd": None}),
    sent({"cmd": b"status"}),
    sent({"cmd": ["status"]}),
    sent({"cmd": "x" * 100}),
    sent({"participant": "p07"}),
    # Each command's fields.
    sent({"cmd": "status"}),
    sent({"cmd": "status", "participant": 5, "extra": {"a": 1}}),
    sent({"cmd": "stop"}),
    sent({"cmd": "mark"}),
    sent({"cmd": "start", "participant": 5}),
    sent({"cmd": "start", "participant": None}),
    sent({"cmd": "start", "participant": "x" * 65}),
    sent({"cmd": "start", "participant": b"p07"}),
    sent({"cmd": "start", "participant": "p07", "condition": "maybe"}),
    sent({"cmd": "start", "participant": "p07", "condition": None}),
    sent({"cmd": "start", "participant": "p07", "condition": 1}),
    sent({"cmd": "start", "participant": "p07", "condition": ["gaze"]}),
    sent({"cmd": "start", "participant": "p07", "condition": "GAZE"}),
    sent({"cmd": "start", "participant": "p07", "calibration": "yes"}),
    sent({"cmd": "start", "participant": "p07", "calibration": None}),
    sent({"cmd": "start", "participant": "p07", "calibration": 1}),
    sent({"cmd": "start", "participant": 7, "condition": "maybe", "calibration": 0}),
    sent({"cmd": "start", "condition": "maybe", "calibration": 0}),
    sent({"cmd": "mark", "label": 5}),
    sent({"cmd": "mark", "label": "z" * 65}),
    sent({"cmd": "mark", "label": "question 3"}),
    sent({"cmd": "calibrate", "participant": 5}),
    sent({"cmd": "calibrate", "participant": "y" * 65}),
    # A check, then a session and what it decides.
    sent({"cmd": "calibrate", "participant": "p07"}),
    sent(START),
    sent(START),
    sent({"cmd": "calibrate", "participant": "p07"}),
    sent({"cmd": "status"}),
    ("wait", "page"),
    sent({"cmd": "mark"}),
    sent({"cmd": "mark"}),
    sent({"cmd": "stop", "session": "whatever"}),
    ("wait", "idle"),
    sent({"cmd": "stop"}),
    sent({"cmd": "mark"}),
    # The console: the same requests as JSON.
    ("console", ("text/plain", b'{"cmd": "status"}')),
    ("console", ("application/json; charset=latin-9000", b'{"cmd": "status"}')),
    ("console", (JSON, b"{")),
    ("console", (JSON, b"[]")),
    ("console", (JSON, b'"status"')),
    ("console", (JSON, b"{}")),
    ("console", (JSON, b'{"cmd": "dance"}')),
    ("console", (JSON, b'{"cmd": 1.5}')),
    ("console", (JSON, b'{"cmd": "status", "\\ud800": 1}')),
    ("console", (JSON, b'{"cmd": "start", "participant": "\\udcff"}')),
    ("console", (JSON, b'{"cmd": "status"}')),
    ("console", (JSON, b'{"cmd": "stop"}')),
    ("console", (JSON, b'{"cmd": "mark"}')),
    ("console", (JSON, b'{"cmd": "start", "participant": 5}')),
    ("console", (JSON, b'{"cmd": "start", "participant": "p07", "condition": "maybe"}')),
    ("console", (JSON, b'{"cmd": "start", "participant": "p07", "calibration": "no"}')),
    ("console", (JSON, b'{"cmd": "calibrate", "participant": ["p07"]}')),
    ("console", (JSON, b'{"cmd": "start", "participant": "p08", "condition": "gaze"}')),
    ("console", (JSON, b'{"cmd": "start", "participant": "p08"}')),
    ("wait", "page"),
    ("console", (JSON, b'{"cmd": "mark"}')),
    ("console", (JSON, b'{"cmd": "stop"}')),
    ("wait", "idle"),
]
"""What is sent, in order: a session's commands need the session the ones before started."""


def masked(value: Any, tmp: str) -> Any:
    """``value`` with what changes from run to run replaced by names of what it was."""
    if isinstance(value, str):
        return STAMP.sub("<stamp>", value.replace(tmp, "<tmp>"))
    if isinstance(value, dict):
        if "frames_in" in value:  # a status: its keys, in order, are what stays
            return {k: (v if k == "ok" else "<status>") for k, v in value.items()}
        return {masked(k, tmp): masked(v, tmp) for k, v in value.items()}
    if isinstance(value, list):
        return [masked(v, tmp) for v in value]
    return value


def shortened(text: str, most: int = 80) -> str:
    """A long request as the golden file names it: its start and its length."""
    return text if len(text) <= most else f"{text[:most]}... ({len(text)} characters)"


async def ask_control(endpoint: str, parts: list[bytes]) -> Any:
    """One request as a REQ socket frames it (the empty delimiter first); the reply map."""
    socket = zmq.asyncio.Context.instance().socket(zmq.DEALER)
    socket.setsockopt(zmq.LINGER, 0)
    socket.connect(endpoint)
    try:
        await socket.send_multipart([b"", *parts])
        async with asyncio.timeout(30):
            reply = await socket.recv_multipart()
    finally:
        socket.close()
    assert len(reply) == 2, reply
    assert reply[0] == b"", reply
    return msgpack.unpackb(reply[1], raw=False)


async def ask_console(http: aiohttp.ClientSession, api: str, post: tuple[str, bytes]) -> Any:
    content_type, body = post
    async with http.post(api, data=body, headers={"Content-Type": content_type}) as response:
        text = (await response.read()).decode("utf-8")
        shown: Any = json.loads(text) if response.content_type == JSON else text
        return {"status": response.status, "type": response.content_type, "body": shown}


async def replies(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    """The corpus sent to a daemon; each request with its masked reply."""
    monkeypatch.setitem(control.PACES, "mark", MARK_PACE)
    config = live_config(tmp_path, "tcp://127.0.0.1:9", 2, *CHECK, timeouts=LONG_PAGES)
    got: list[dict[str, Any]] = []
    async with stepped(config, READ) as (daemon, _, _), aiohttp.ClientSession() as http:
        assert daemon.console is not None
        api = daemon.console.url.removesuffix("/console") + "/console/api"
        for kind, what in CORPUS:
            if kind == "wait":
                if what == "page":
                    await until(lambda: bool(daemon.status()["page"]), 20)
                else:
                    await until(lambda: not daemon.status()["session"], 20)
                continue
            if kind == "control":
                reply = await ask_control(daemon.control.endpoint, what)
                request = [shortened(part.hex()) for part in what]
            else:
                reply = await ask_console(http, api, what)
                request = [what[0], what[1].decode()]
            got.append({"to": [kind, *request], "reply": masked(reply, str(tmp_path))})
    return got


async def test_every_request_of_the_corpus_gets_the_reply_it_always_got(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    got = await replies(tmp_path, monkeypatch)
    if os.environ.get("GAZED_WRITE_GOLDEN"):
        GOLDEN.parent.mkdir(exist_ok=True)
        lines = ",\n".join(json.dumps(entry) for entry in got)
        GOLDEN.write_text(f"[\n{lines}\n]\n", encoding="utf-8")
    expected = json.loads(GOLDEN.read_text(encoding="utf-8"))
    for entry, before in zip(got, expected, strict=True):
        assert entry == before
        # Their order too: a dict's equality does not see it.
        assert json.dumps(entry) == json.dumps(before)
