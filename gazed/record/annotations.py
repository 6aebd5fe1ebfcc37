"""Ground truth for a session: when the participant finished reading each page.

A CSV file with a header and the columns ``page`` (1-based) and ``t`` (seconds on the
recording's frame clock); docs/recording.md, "Ground truth", says where the times come from
and which ground truth a session is scored against.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from gazed.core.timebase import to_s, to_us
from gazed.errors import MissingFileError, TraceError
from gazed.record.writer import private_text


def read_annotations(path: Path) -> dict[int, int]:
    """Page -> finish time in integer microseconds; a bad row is one TraceError line, a
    file that is not there a MissingFileError."""
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as why:
        raise MissingFileError(f"{path}: cannot read the annotations ({why})") from None
    except (OSError, UnicodeDecodeError) as why:
        raise TraceError(f"{path}: cannot read the annotations ({why})") from None
    rows = csv.DictReader(text.splitlines())
    if rows.fieldnames is None or not {"page", "t"} <= set(rows.fieldnames):
        raise TraceError(f"{path}:1: annotations need the columns page,t")
    truth: dict[int, int] = {}
    for number, row in enumerate(rows, start=2):
        try:
            page, t = int(row["page"]), float(row["t"])
        except (TypeError, ValueError):
            raise TraceError(f"{path}:{number}: page must be an integer and t a number") from None
        if page < 1 or not math.isfinite(t):
            raise TraceError(f"{path}:{number}: page must be >= 1 and t finite")
        if page in truth:
            raise TraceError(f"{path}:{number}: page {page} is annotated twice")
        truth[page] = to_us(t)
    return truth


def write_annotations(path: Path, truth: dict[int, int]) -> None:
    """``truth`` (page -> finish time, microseconds) as the CSV :func:`read_annotations` reads."""
    lines = ["page,t", *(f"{page},{to_s(t)}" for page, t in sorted(truth.items()))]
    with private_text(path) as stream:  # a session's ground truth, private as its recording
        stream.write("\n".join(lines) + "\n")
