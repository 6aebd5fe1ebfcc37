"""examples/analysis.py run as a researcher runs it, over a folder of simulated sessions
and one live session against the mock robot with the experimenter's marks: its table and
its CSV say what the records say."""

from __future__ import annotations

import asyncio
import csv
import os
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from gazed.record.reader import read_recording
from gazed.record.schema import Kind
from tests.support.paths import REPO
from tests.support.recordings import simulated_by_cli

pytest.importorskip("pandas", reason="examples/analysis.py needs pandas (gazed[analysis])")

SCRIPT = REPO / "examples" / "analysis.py"
PREMATURE_S = 1.0


def _run(*args: str | Path, path: str = str(REPO)) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(SCRIPT), *map(str, args)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": path},
        timeout=120,
        check=False,
    )


def _truth(folder: Path) -> dict[int, float]:
    """Page -> end of reading, seconds: annotations.csv, else the first marks, else the
    presses (docs/recording.md, "Ground truth"), read straight from the files."""
    own = folder / "annotations.csv"
    if own.exists():
        rows = csv.DictReader(own.read_text().splitlines())
        return {int(r["page"]): float(r["t"]) for r in rows}
    recording = read_recording(folder)
    truth: dict[int, float] = {}
    for mark in recording.of(Kind.MARK):
        truth.setdefault(mark["page"], mark["t_us"] / 1e6)
    if truth or recording.condition.value == "gaze":
        return truth
    return {r["page"]: r["t_us"] / 1e6 for r in recording.of(Kind.ADVANCE)}


def _expected(folder: Path) -> dict[str, Any]:
    """The script's row for one session, computed from its records."""
    recording = read_recording(folder)
    advances = {r["page"]: r for r in recording.of(Kind.ADVANCE)}
    truth = _truth(folder)
    shown = recording.of(Kind.PAGE)
    times = [(advances[p["page"]]["t_us"] - p["t_us"]) / 1e6 for p in shown]
    reading = [truth[p["page"]] - p["t_us"] / 1e6 for p in shown if p["page"] in truth]
    judged = [p for p in shown if p["page"] in truth]
    early = [p for p in judged if advances[p["page"]]["t_us"] / 1e6 < truth[p["page"]] - 1.0]
    reasons = [r["reason"] for r in advances.values()]
    return {
        "participant": recording.participant,
        "condition": recording.condition.value,
        "sessions": "1",
        "pages": str(len(shown)),
        **{
            reason: f"{100 * reasons.count(reason) / len(reasons):.0f} %"
            for reason in ("gaze", "timeout", "button")
        },
        "median page s": f"{statistics.median(times):.1f}",
        "median reading s": f"{statistics.median(reading):.1f}" if reading else "-",
        "premature": str(len(early)) if judged else "-",
    }


HEADINGS = ["participant", "condition", "sessions", "pages", "gaze", "timeout", "button"]
HEADINGS += ["median page s", "median reading s", "premature"]


def _table(out: str) -> list[dict[str, str]]:
    """The printed table's rows (its cells hold no spaces but the headings' and "N %")."""
    lines = out.splitlines()
    header = lines[0].split()
    assert " ".join(header) == " ".join(HEADINGS)
    rows = []
    for line in lines[1:]:
        if line.startswith("written: "):
            continue
        cells = line.replace(" %", "%").split()
        rows.append(
            {k: v.replace("%", " %") for k, v in zip(HEADINGS, cells, strict=True)},
        )
    return rows


async def _live_session(root: Path) -> Path:
    """A gaze session on the daemon against the mock robot: page 1 read by gaze and marked
    by the experimenter while it is read, page 2 left to its timeout."""
    from gazed.service.bus.control import request
    from tests.support.live import participant, record_session, start_session
    from tests.support.streams import until

    async def drive(daemon: Any, robot: Any) -> None:
        reader = asyncio.create_task(participant(robot, {1: "gaze", 2: "timeout"}))
        endpoint = daemon.control.endpoint
        await start_session(endpoint, participant="live07", condition="gaze")
        await until(lambda: len(robot.log.named("showWebview")) >= 1, 20)
        assert (await request(endpoint, {"cmd": "mark"}))["ok"]
        await until(lambda: bool(daemon.finished_sessions), 30)
        reader.cancel()

    return await record_session(root, 2, drive)


def test_the_analysis_sums_up_simulated_sessions(tmp_path: Path) -> None:
    study = tmp_path / "study"
    folders = [
        simulated_by_cli(study, "p01", "gaze", 1, 5),
        simulated_by_cli(study, "p01", "button", 1, 5),
        simulated_by_cli(study, "p02", "gaze", 3, 5, "--noise-deg", "15", "--reading-s", "8"),
        simulated_by_cli(study, "p02", "button", 2, 5, "--reading-s", "8"),
    ]
    done = _run(study, "--csv", tmp_path / "summary.csv")
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    rows = _table(done.stdout)
    expected = sorted(
        (_expected(f) for f in folders), key=lambda r: (r["participant"], r["condition"])
    )
    assert rows == expected
    # The noisy reader's pages timed out before they were read: premature advances.
    assert any(r["premature"] not in {"0", "-"} for r in rows)
    assert done.stdout.splitlines()[-1] == f"written: {tmp_path / 'summary.csv'}"
    written = list(csv.DictReader((tmp_path / "summary.csv").read_text().splitlines()))
    assert [(r["participant"], r["condition"], r["premature"]) for r in written] == [
        (r["participant"], r["condition"], r["premature"]) for r in rows
    ]
    assert [f"{float(w['median_page_s']):.1f}" for w in written] == [
        r["median page s"] for r in rows
    ]


@pytest.mark.needs_qi
def test_the_analysis_reads_a_live_session_with_marks(tmp_path: Path) -> None:
    live = asyncio.run(_live_session(tmp_path / "live"))
    assert read_recording(live).of(Kind.MARK)
    simulated = simulated_by_cli(tmp_path / "live" / "recordings", "p01", "gaze", 1, 3)
    done = _run(tmp_path / "live" / "recordings")
    assert done.returncode == 0, done.stderr
    assert _table(done.stdout) == [_expected(live), _expected(simulated)]


def test_bad_input_and_missing_pandas_are_one_line(tmp_path: Path) -> None:
    done = _run(tmp_path / "absent")
    assert (done.returncode, done.stdout) == (2, "")
    assert (
        done.stderr
        == f"analysis.py: {tmp_path / 'absent'}: not a recording, nor a folder of recordings\n"
    )
    folder = simulated_by_cli(tmp_path, "p01", "gaze", 1, 2)
    stream = folder / "session.jsonl"
    stream.write_text(stream.read_text().replace('"yaw": ', '"yaw": 1e999, "was": ', 1))
    done = _run(folder)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert "session.jsonl:3: the frame record's yaw must be null or a finite number" in done.stderr
    blocker = tmp_path / "blocker" / "pandas"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('pandas is not installed')\n")
    done = _run(tmp_path, path=os.pathsep.join([str(blocker.parent), str(REPO)]))
    assert (done.returncode, done.stdout) == (2, "")
    assert done.stderr == (
        "analysis.py: gazed's recording tables need pandas: pip install 'gazed[analysis]'\n"
    )
