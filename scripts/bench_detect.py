"""Throughput of ``gazed detect`` through pipes, in frame lines per second (target: 20,000).

Spawns ``python -m gazed.cli detect`` with pipes and feeds it a simulated session's frames,
with its page lines where a replay shows the pages: in lockstep (write one line, read its
reply, then the next: what the protocol promises a client) and pipelined (a thread writes
every line while the reader takes the replies as they come). For ``detector.kind`` paper
and adaptive, and for the pipes' own floor (a Python process that answers every line with
a fixed reply, doing nothing else); the best and the median of several runs, each in a
fresh process, its start not counted. A lockstep figure is mostly how fast the machine
wakes a process on a pipe: on a busy machine even the floor falls. Run it, don't assert
on it:

    python scripts/bench_detect.py [--frames 50000] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

from gazed.config import load_config
from gazed.core.pages import PageShown
from gazed.record.trace import Trace
from gazed.study.replay import replay_trace
from gazed.study.simulate import Camera, simulate_session

TARGET = 20_000
REPO = Path(__file__).resolve().parent.parent


def stream(frames: int) -> tuple[list[bytes], int]:
    """One simulated session's lines, each page where a replay of its frames shows it;
    and how many are frames."""
    config = load_config()
    camera = Camera(jitter_ms=5, drop=0.03, face_loss=0.01)
    pages = frames // 50 + 2  # about 60 frames a page: enough of them for ``frames``
    rows = simulate_session(config, camera=camera, seed=1, pages=pages).rows[:frames]
    replayed = replay_trace(Trace("angles", rows), config, pages=pages)
    shows = [e for e in replayed.events if isinstance(e, PageShown)]
    lines = [b'{"kind": "session", "participant": "bench"}\n']
    for row in rows:
        while shows and shows[0].t_us <= row.t_us:
            show = shows.pop(0)
            lines.append(b'{"kind": "page", "page": %d, "t_us": %d}\n' % (show.page, show.t_us))
        gaze = (
            b'"yaw": null, "pitch": null'
            if row.yaw_deg is None or row.pitch_deg is None
            else b'"yaw": %.4f, "pitch": %.4f' % (row.yaw_deg, row.pitch_deg)
        )
        lines.append(b'{"kind": "frame", "t_us": %d, %s, "spread_yaw": 5.1}\n' % (row.t_us, gaze))
    return lines, len(rows)


ECHO = (
    "import sys\n"
    "read, out = sys.stdin.buffer.readline, sys.stdout.buffer\n"
    "while read(65537):\n"
    '    out.write(b\'{"t_us": 1, "page": 1, "state": "idle", "label": "tablet", '
    '"advance": null}\\n\')\n'
    "    out.flush()\n"
)
"""The pipes' own floor: a Python process that answers every line with a fixed reply."""

COMMANDS = {
    "paper": ["-m", "gazed.cli", "detect", "--set", 'detector.kind="paper"'],
    "adaptive": ["-m", "gazed.cli", "detect", "--set", 'detector.kind="adaptive"'],
    "echo": ["-c", ECHO],
}


def spawn(what: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, *COMMANDS[what]],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        cwd=REPO,
    )


def answered(reply: bytes) -> None:
    if not reply.endswith(b"}\n") or reply.startswith(b'{"error"'):
        raise SystemExit(f"gazed detect answered {reply[:200]!r}")


def lockstep(what: str, lines: list[bytes]) -> float:
    """Seconds for every line after the first, each written only once the one before it
    was answered."""
    process = spawn(what)
    assert process.stdin is not None
    assert process.stdout is not None
    write, read = process.stdin.fileno(), process.stdout.readline
    os.write(write, lines[0])
    read()  # started and answering
    start = time.perf_counter()
    for line in lines[1:]:
        os.write(write, line)
        answered(read())
    elapsed = time.perf_counter() - start
    finish(process)
    return elapsed


def pipelined(what: str, lines: list[bytes]) -> float:
    """Seconds for every line after the first, written as fast as the pipe takes them."""
    process = spawn(what)
    assert process.stdin is not None
    assert process.stdout is not None
    write, read = process.stdin.fileno(), process.stdout.readline
    os.write(write, lines[0])
    read()
    data = b"".join(lines[1:])

    def feed() -> None:
        view = memoryview(data)
        while view:
            view = view[os.write(write, view[:65536]) :]

    writer = threading.Thread(target=feed)
    start = time.perf_counter()
    writer.start()
    for _ in lines[1:]:
        answered(read())
    elapsed = time.perf_counter() - start
    writer.join()
    finish(process)
    return elapsed


def finish(process: subprocess.Popen[bytes]) -> None:
    out, _ = process.communicate(timeout=60)
    if process.returncode != 0 or out:
        raise SystemExit(f"gazed detect ended with {process.returncode} and {len(out)} bytes left")


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--frames", type=int, default=50_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    lines, frames = stream(args.frames)
    runs: dict[str, list[float]] = {}
    # Round after round, every case once: a machine busy for a while slows them all alike.
    for _ in range(args.repeats):
        for what in COMMANDS:
            for mode, run in (("lockstep", lockstep), ("pipelined", pipelined)):
                runs.setdefault(f"{what}_{mode}", []).append(frames / run(what, lines))
    result: dict[str, object] = {"frames": frames, "lines": len(lines) - 1, "target": TARGET}
    for case, rates in runs.items():
        result[f"{case}_best"] = round(max(rates))
        result[f"{case}_median"] = round(statistics.median(rates))
    if args.json:
        print(json.dumps(result))
        return
    print(f"{frames} frame lines ({len(lines) - 1} lines in all), {args.repeats} runs each")
    print(f"  {'':<22} {'best':>8} {'median':>8}  frame lines/s (target {TARGET:,})")
    for case, rates in runs.items():
        what, mode = case.split("_")
        label = f"{what} {mode}" if what != "echo" else f"echo {mode} (floor)"
        print(f"  {label:<22} {max(rates):>8,.0f} {statistics.median(rates):>8,.0f}")


if __name__ == "__main__":
    main()
