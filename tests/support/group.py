"""``gazed run`` in a process group of its own (the daemon and its events relay) with a
subscriber, signalled as a whole: Ctrl-C in a terminal, systemd's ``KillMode=control-group``.
Used by the service's test and the soak."""

from __future__ import annotations

import asyncio
import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import zmq
import zmq.asyncio

from gazed.config import Config, to_toml
from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from gazed.service.bus.control import request
from gazed.service.bus.events import decode
from gazed.service.daemon import SHUTDOWN_S
from tests.support.paths import REPO


async def signalled_group(
    config: Config, events: int, control: int, sent: signal.Signals
) -> dict[str, Any]:
    """Start ``gazed run`` with ``config`` (its events on port ``events``, its control on
    ``control``, on loopback), start a session over the control socket, send ``sent`` to the
    whole group; what the subscriber heard (``(event, reason)`` of each session event), the
    recording's end records, the exit code, and ``error`` (why it stopped short) or None.
    The configuration is written beside ``recording.dir``, which it must have."""
    path = Path(config.recording.dir).parent / "gazed-group.toml"
    path.write_text(to_toml(config))
    context = zmq.asyncio.Context()
    subscriber = context.socket(zmq.SUB)
    subscriber.setsockopt(zmq.LINGER, 0)
    for topic in (b"session", b"health"):
        subscriber.setsockopt(zmq.SUBSCRIBE, topic)
    subscriber.connect(f"tcp://127.0.0.1:{events}")
    # bandit B603: this interpreter and this package's command, no shell, no input.
    process = subprocess.Popen(  # nosec B603
        [sys.executable, "-m", "gazed.cli", "run", "--config", str(path)],
        cwd=REPO,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # a group of its own: the daemon and its relay
    )
    heard: list[dict[str, Any]] = []

    async def hear(event: str) -> None:
        while True:
            topic, payload = decode(await subscriber.recv_multipart())
            if topic == "session":
                heard.append(payload)
                if payload["event"] == event:
                    return
            elif event == "health":  # subscribed, past ZeroMQ's slow joining
                return

    result: dict[str, Any] = {"exit_code": None, "error": None, "recorded_end": []}
    try:
        async with asyncio.timeout(90):
            await hear("health")
            reply = await request(f"tcp://127.0.0.1:{control}", {"cmd": "start"}, 10.0)
            await hear("started")
            os.killpg(process.pid, sent)
            await hear("ended")
        result["exit_code"] = await asyncio.to_thread(process.wait, SHUTDOWN_S + 30)
        recording = read_recording(Path(config.recording.dir) / str(reply["session"]))
        result["recorded_end"] = [r["reason"] for r in recording.of(Kind.END)]
    except (TimeoutError, subprocess.TimeoutExpired, OSError, KeyError) as why:
        result["error"] = repr(why)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(process.pid, signal.SIGKILL)
        _, err = await asyncio.to_thread(process.communicate)
        subscriber.close()
        context.term()
    result["heard"] = [(p["event"], p.get("reason")) for p in heard]
    if result["exit_code"] != 0:
        result["stderr_tail"] = err.decode(errors="replace")[-2000:]
    return result
