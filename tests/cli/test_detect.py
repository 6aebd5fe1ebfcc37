"""``gazed detect`` as a client runs it: a subprocess, pipes, one line at a time."""

from __future__ import annotations

import json
import os
import selectors
import subprocess
import sys
from pathlib import Path
from typing import Any

from gazed.config import load_config
from gazed.detect.sidecar import MAX_LINE_BYTES, Sidecar
from tests.support.paths import REPO

WAIT_S = 60.0
"""The longest wait for one reply: a sidecar that does not answer fails, it does not hang."""


class Detect:
    """``python -m MODULE detect ARGS`` (``gazed.cli``, or ``gazed``) with its stdin and
    stdout as pipes."""

    def __init__(self, *args: str, module: str = "gazed.cli") -> None:
        self.process = subprocess.Popen(
            [sys.executable, "-m", module, "detect", *args],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            cwd=REPO,
        )
        assert self.process.stdout is not None
        self._out = self.process.stdout.fileno()
        self._selector = selectors.DefaultSelector()
        self._selector.register(self._out, selectors.EVENT_READ)
        self._buffer = b""

    def send(self, data: bytes) -> None:
        stdin = self.process.stdin
        assert stdin is not None
        stdin.write(data)
        stdin.flush()

    def reply(self) -> bytes:
        """The next line on stdout; fails if none comes (a reply not flushed)."""
        while b"\n" not in self._buffer:
            assert self._selector.select(WAIT_S), "no reply: the sidecar did not flush"
            chunk = os.read(self._out, 65536)
            assert chunk, "stdout closed before the reply"
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return line

    def ask(self, message: Any) -> dict[str, Any]:
        """Send one line, wait for its reply: lockstep."""
        self.send(json.dumps(message).encode() + b"\n")
        answer: dict[str, Any] = json.loads(self.reply())
        return answer

    def close(self) -> tuple[int, bytes, bytes]:
        """End of input: the exit code, what stdout still had, and stderr."""
        out, err = self.process.communicate(timeout=WAIT_S)  # closes stdin first
        return self.process.returncode, self._buffer + out, err

    def __enter__(self) -> Detect:
        return self

    def __exit__(self, *exc: object) -> None:
        self._selector.close()
        if self.process.poll() is None:  # a failed test: no process left behind
            self.process.kill()
        self.process.__exit__(None, None, None)  # closes the pipes, waits


def _logs_only(err: bytes) -> list[dict[str, Any]]:
    """Every stderr line is a structured log record (JSON: stderr is not a terminal)."""
    records = [json.loads(line) for line in err.decode().splitlines()]
    assert all("event" in r and "level" in r for r in records), records
    return records


def test_it_answers_each_line_in_lockstep_and_ends_at_end_of_input() -> None:
    with Detect() as detect:
        assert detect.ask({"kind": "session", "participant": "p01"}) == {"ok": True}
        assert detect.ask({"kind": "page", "page": 1, "t_us": 0}) == {"ok": True}
        replies = [
            detect.ask({"kind": "frame", "t_us": t, "yaw": 0.0, "pitch": -23.0})
            for t in range(0, 1_100_000, 100_000)
        ]
        assert replies[0] == {
            "t_us": 0,
            "page": 1,
            "state": "idle",
            "label": "tablet",
            "advance": None,
        }
        assert replies[-1]["state"] == "engaged"
        detect.send(b"not json\n")
        assert "not JSON" in json.loads(detect.reply())["error"]
        timeout = detect.ask({"kind": "frame", "t_us": 10_000_000, "yaw": None, "pitch": None})
        assert timeout["advance"] == {"reason": "timeout", "t_us": 10_000_000}
        # The last line may lack its newline: it is still a line, and is answered.
        detect.send(b'{"kind": "say", "t_us": 1, "end_us": 2}')
        code, rest, err = detect.close()
    assert code == 0
    assert rest == b'{"ok": true}\n'  # that last reply, and nothing more
    events = [r["event"] for r in _logs_only(err)]
    assert events == ["detect ready", "session", "detect done"]


def test_python_m_gazed_detect_is_the_same_command() -> None:
    # Where the console script is not on the PATH (a robot stack's own Python).
    with Detect(module="gazed") as detect:
        assert detect.ask({"kind": "page", "page": 1, "t_us": 0}) == {"ok": True}
        reply = detect.ask({"kind": "frame", "t_us": 0, "yaw": 0.0, "pitch": -23.0})
        assert reply == {"t_us": 0, "page": 1, "state": "idle", "label": "tablet", "advance": None}
        code, rest, _ = detect.close()
    assert (code, rest) == (0, b"")


def test_a_line_too_long_gets_one_error_and_the_stream_goes_on() -> None:
    with Detect() as detect:
        huge = json.dumps({"kind": "frame", "pad": "x" * (3 * MAX_LINE_BYTES)}).encode()
        detect.send(huge + b"\n")
        assert "longer than 65536 bytes" in json.loads(detect.reply())["error"]
        exactly = b'{"kind": "page", "page": 1, "t_us": 5}'
        exactly += b" " * (MAX_LINE_BYTES - len(exactly) - 1) + b"\n"
        detect.send(exactly)  # the longest line answered, newline included
        assert json.loads(detect.reply()) == {"ok": True}
        detect.send(b"\xff\xfe\n")
        assert "UTF-8" in json.loads(detect.reply())["error"]
        assert detect.ask({"kind": "frame", "t_us": 6, "yaw": 0, "pitch": -23})["page"] == 1
        code, rest, err = detect.close()
    assert (code, rest) == (0, b"")
    assert [r["lines"] for r in _logs_only(err) if r["event"] == "detect done"] == [4]


def test_its_configuration_comes_from_config_and_set(tmp_path: Path) -> None:
    config = tmp_path / "adaptive.toml"
    config.write_text('[detector]\nkind = "adaptive"\n\n[scenario]\ntimeout_s = 2.0\n')
    lines = [
        {"kind": "page", "page": 1, "t_us": 0},
        {"kind": "frame", "t_us": 0, "yaw": 0, "pitch": -23, "spread_yaw": 12.0},
        {"kind": "frame", "t_us": 2_000_000, "yaw": 0, "pitch": -23, "spread_pitch": 1.0},
    ]
    with Detect("--config", str(config), "--set", "gaze.max_spread_deg=10.0") as detect:
        replies = [detect.ask(line) for line in lines]
        code, _, err = detect.close()
    assert code == 0
    assert replies[1]["label"] == "none"  # gated by the spread
    assert replies[2]["advance"] == {"reason": "timeout", "t_us": 2_000_000}
    ready = next(r for r in _logs_only(err) if r["event"] == "detect ready")
    assert ready["detector"] == "adaptive"
    # The engine in this process, with the same configuration, answers the same.
    engine = Sidecar(load_config(config, ["gaze.max_spread_deg=10.0"]))
    assert [json.loads(engine.answer(json.dumps(line))) for line in lines] == replies


def test_a_bad_configuration_is_one_line_and_exit_2() -> None:
    done = subprocess.run(
        [sys.executable, "-m", "gazed.cli", "detect", "--set", "detector.kind=3"],
        input=b'{"kind": "session", "participant": "p"}\n',
        capture_output=True,
        timeout=WAIT_S,
        check=False,
        cwd=REPO,
    )
    assert done.returncode == 2
    assert done.stdout == b""
    assert done.stderr.decode().startswith("gazed detect: ")
    assert done.stderr.count(b"\n") == 1


def test_the_example_in_the_docs_is_what_it_answers() -> None:
    text = (REPO / "docs" / "detect.md").read_text()
    sent = [line[6:] for line in text.splitlines() if line.startswith("    > ")]
    answered = [line[6:] for line in text.splitlines() if line.startswith("    < ")]
    assert len(sent) == len(answered) > 10
    engine = Sidecar(load_config())
    assert [engine.answer(line) for line in sent] == answered
