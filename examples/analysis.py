"""A study's recordings summed up, per participant and condition, over every session under
a folder (or the recordings named):

    python examples/analysis.py recordings/ [--csv summary.csv] [--premature-s 1.0]

For each participant and condition it prints the sessions and pages, the share of the pages
that advanced by gaze, by timeout and by the tablet's button, the median time a page stayed
on the tablet (shown to advanced), the median reading time (shown to the end of reading) and
the premature advances (more than --premature-s seconds before the end of reading). The end
of reading is the page's ground truth (the recording's annotations.csv, else the
experimenter's marks, else in a button session the presses: docs/recording.md, "Ground
truth"); without one the reading time and the premature advances are "-". `--csv` writes
the same table as CSV.

It reads the recordings with `gazed.record.load_tables` (docs/recording.md, "Recordings as
tables"), so it needs pandas: `pip install 'gazed[analysis]'`. A recording gazed cannot read,
or a folder with none, is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from gazed.errors import GazedError
from gazed.record import Tables, load_tables

REASONS = ("gaze", "timeout", "button")
"""Why a page advanced (the advance record's reason), each a share in the table."""
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
"""A CSV cell starting so is a formula to a spreadsheet: a participant's id stays text."""


def summarise(tables: Tables, premature_s: float) -> Any:
    """One row per participant and condition (a pandas DataFrame)."""
    import pandas as pd

    pages = tables.pages
    rows = []
    for (participant, condition), sessions in tables.sessions.groupby(
        ["participant", "condition"], sort=True
    ):
        own = pages[(pages["participant"] == participant) & (pages["condition"] == condition)]
        advanced = own.dropna(subset=["reason"])
        judged = advanced.dropna(subset=["truth_t_s"])
        early = judged["advanced_t_s"] < judged["truth_t_s"] - premature_s
        reading_s = (own["truth_t_s"] - own["t_s"]).dropna()
        row = {
            "participant": participant,
            "condition": condition,
            "sessions": len(sessions),
            "pages": len(own),
        }
        for reason in REASONS:
            share = (advanced["reason"] == reason).mean() * 100 if len(advanced) else pd.NA
            row[f"{reason}_pct"] = share
        row["median_page_s"] = own["duration_s"].median() if len(advanced) else pd.NA
        row["median_reading_s"] = reading_s.median() if len(reading_s) else pd.NA
        row["premature"] = int(early.sum()) if len(judged) else pd.NA
        rows.append(row)
    return pd.DataFrame(rows).convert_dtypes()


def show(summary: Any) -> str:
    """The table as text, "-" where there is nothing to say."""
    formats = {f"{reason}_pct": "{:.0f} %".format for reason in REASONS}
    formats |= {"median_page_s": "{:.1f}".format, "median_reading_s": "{:.1f}".format}
    text = summary.astype(object).where(summary.notna(), None)
    for column, form in formats.items():
        text[column] = [("-" if v is None else form(v)) for v in text[column]]
    text["premature"] = ["-" if v is None else str(v) for v in text["premature"]]
    headings = {f"{reason}_pct": reason for reason in REASONS}
    headings |= {"median_page_s": "median page s", "median_reading_s": "median reading s"}
    return str(text.rename(columns=headings).to_string(index=False))


def write_csv(summary: Any, path: Path) -> None:
    """The table as CSV, a participant's id that looks like a formula kept as text."""
    safe = summary.copy()
    safe["participant"] = [
        f"'{p}" if str(p).startswith(FORMULA_STARTS) else p for p in safe["participant"]
    ]
    try:
        safe.to_csv(path, index=False)
    except OSError as why:
        raise GazedError(f"{path}: cannot write the CSV ({why.strerror})") from None


def seconds(text: str) -> float:
    """A --premature-s: a finite number of seconds, >= 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number of seconds >= 0")
    return value


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("recordings", nargs="+", type=Path, help="recordings or folders of them")
    parser.add_argument("--csv", type=Path, help="also write the table to this CSV file")
    parser.add_argument(
        "--premature-s",
        type=seconds,
        default=1.0,
        help="an advance more than this before the end of reading is premature (default 1.0)",
    )
    args = parser.parse_args(argv)
    try:
        summary = summarise(load_tables(*args.recordings), args.premature_s)
        print(show(summary) if len(summary) else "no sessions")
        if args.csv is not None:
            write_csv(summary, args.csv)
            print(f"written: {args.csv}")
    except GazedError as why:
        print(f"{parser.prog}: {why}", file=sys.stderr)
        return why.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
