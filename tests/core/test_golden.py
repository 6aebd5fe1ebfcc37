"""Hand-computed traces (tests/core/golden, worked out in its README) against `gazed replay`."""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path
from typing import Any

import pytest

from tests.support.cli import run_cli

GOLDEN = Path(__file__).parent / "golden"
CASES = sorted(p.stem for p in GOLDEN.glob("*.csv"))


def _close(a: Any, b: Any) -> bool:
    if isinstance(a, float | int) and isinstance(b, float | int) and not isinstance(a, bool):
        return math.isclose(a, b, abs_tol=1e-6)
    return bool(a == b)


def test_there_are_golden_cases() -> None:
    assert len(CASES) >= 8


@pytest.mark.parametrize("name", CASES)
def test_replay_matches_the_hand_computation(name: str) -> None:
    args = shlex.split((GOLDEN / f"{name}.args").read_text())
    result = run_cli("replay", GOLDEN / f"{name}.csv", "--json", "--samples", *args)
    assert result.code == 0, result.err
    got = result.json_lines()
    expected = [
        json.loads(line) for line in (GOLDEN / f"{name}.jsonl").read_text().splitlines() if line
    ]
    assert len(got) == len(expected), (got, expected)
    for line, (g, e) in enumerate(zip(got, expected, strict=True), start=1):
        assert list(g) == list(e), f"line {line}: keys {list(g)} != {list(e)}"
        assert all(_close(g[k], e[k]) for k in e), f"line {line}: {g} != {e}"
