"""``scripts/soak.py`` with tiny numbers: three sessions against the faulty mock robot, the
hostile client running, every target met (the 200-session run is the script's own)."""

from __future__ import annotations

import json
import sys

import pytest

from tests.support.paths import REPO

pytest.importorskip("qi", reason="the mock robot needs qi (pip install 'gazed[pepper]')")


def test_three_sessions_meet_every_target(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # On sys.path, not loaded from its file: the hostile client's process imports it by name.
    monkeypatch.syspath_prepend(str(REPO / "scripts"))
    monkeypatch.delitem(sys.modules, "soak", raising=False)
    import soak

    assert soak.main(["--sessions", "3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["started"] == 3
    assert report["ended"] == {"finished": 3}
    assert report["replays"] == {"equal": 3}
    assert report["forged_presses"] == 0
    assert report["hostile"]["forged_tried"] > 0
    assert report["hostile"]["oversized_dropped"] > 0
    assert report["failures"] == []
