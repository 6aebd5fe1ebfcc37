"""Where the repository, the design notes and the shared test assets are."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("GAZED_SHARED", REPO.parent / "shared"))
ASSETS = Path(os.environ.get("GAZED_TEST_ASSETS", SHARED / "assets"))


def asset(name: str) -> Path:
    """A file of the shared test assets; the test is skipped when it is absent."""
    path = ASSETS / name
    if not path.is_file():
        pytest.skip(f"test asset {name} not found in {ASSETS} (set GAZED_TEST_ASSETS)")
    return path
