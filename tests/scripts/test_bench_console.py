"""``scripts/bench_console.py`` with tiny numbers: one round of 2 s windows against a real
``gazed run``, so that the benchmark cannot rot (its 20 s windows are the script's own).
Without a browser the console window is left out and the rest still runs."""

from __future__ import annotations

import json
import sys

import pytest

from tests.support.browser import CHROMEDRIVER, CHROMIUM
from tests.support.paths import REPO


def _has_browser() -> bool:
    try:
        import selenium  # noqa: F401
    except ImportError:
        return False
    return CHROMIUM.is_file() and CHROMEDRIVER.is_file()


def test_one_tiny_round_measures_every_window(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.syspath_prepend(str(REPO / "scripts"))
    monkeypatch.delitem(sys.modules, "bench_console", raising=False)
    import bench_console

    assert bench_console.main(["--window-s", "2", "--rounds", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    kinds = [w["kind"] for w in report["windows"]]
    browser = _has_browser()
    assert kinds == (["none", "console", "frozen"] if browser else ["none", "frozen"])
    assert ("browser" in report) is not browser
    for w in report["windows"]:
        assert w["daemon_cpu_pct"] > 0, w  # the daemon processes 10 frames a second
        assert w["relay_cpu_pct"] is not None, w  # the relay was found, and kept running
        assert w["fps_processed"] > 0, w
    assert report["daemon_exit_code"] == 0  # SIGTERM: a clean stop
    frozen = report["windows"][-1]
    assert frozen["queued_max_bytes"] > 0  # it never read: the daemon's sends backed up
    summary = report["summary"]
    assert summary["frozen"]["windows"] == 1
    assert summary["frozen"]["closed"] == (frozen["closed_after_s"] is not None)
    if browser:
        assert summary["added_points"]["median"] == pytest.approx(
            report["windows"][1]["daemon_cpu_pct"] - report["windows"][0]["daemon_cpu_pct"]
        )
    else:
        assert summary["added_points"] is None
        pytest.skip(f"the console window was {report['browser']}")


def test_the_table_ends_with_the_verdict(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(REPO / "scripts"))
    monkeypatch.delitem(sys.modules, "bench_console", raising=False)
    import bench_console

    def w(kind: str, cpu: float, fps: float, closed: float | None = None) -> dict[str, object]:
        row: dict[str, object] = {
            "kind": kind,
            "seconds": 20.0,
            "daemon_cpu_pct": cpu,
            "relay_cpu_pct": 1.0,
            "fps_processed": fps,
            "fps_in": 10.0,
            "skipped": 0,
        }
        if kind == "frozen":
            row.update(closed_after_s=closed, cut_off_after_s=None, queued_max_bytes=70000)
        return row

    windows = [
        w("none", 10.0, 10.0),
        w("console", 11.0, 10.0),
        w("frozen", 12.0, 9.8, 6.5),
        w("none", 12.0, 10.0),
        w("console", 12.5, 10.0),
        w("frozen", 12.0, 10.0, None),
    ]
    report = {"window_s": 20.0, "windows": windows, "summary": bench_console.summary(windows)}
    text = bench_console.table(report)
    lines = text.splitlines()
    assert lines[3] == (
        "frozen       12.00     1.00    10.0       9.8  70000 bytes queued at most, closed by "
        "the daemon after 6.5 s"
    )
    assert lines[-1] == (
        "verdict: one console adds 0.75 points of one core (0.50 to 1.00), 7 % of the "
        "daemon's own CPU (4 to 10 %); a frozen tab: 9.9 fps processed against 10.0 "
        "without, closed by the daemon in 1 of 2 windows, by its own cut-off in 0"
    )
