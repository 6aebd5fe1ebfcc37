"""``gazed report``: the paper's figures and tables for your own sessions.

From recordings (live, analysed or simulated) it writes the figures, ``index.html`` and
tidy CSV files into one folder, as private as the recordings; the decisions are the live
ones, read from each recording. docs/recording.md, "Reports", lists the files.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from gazed.core.metrics import page_outcomes
from gazed.core.pages import Mode
from gazed.errors import OutputError, UsageError
from gazed.record.reader import Recording
from gazed.record.writer import private_folder
from gazed.study.figures import load_matplotlib, write_figures
from gazed.study.index_html import write_index
from gazed.study.replay import live_events
from gazed.study.tables import (
    PageRow,
    SessionSummary,
    exclude_slow_trials,
    page_rows,
    per_participant,
    session_summaries,
    write_pages,
    write_samples,
)


@dataclass(frozen=True, slots=True)
class Report:
    """What was written, and the numbers shown."""

    folder: Path
    files: list[Path]
    sessions: list[SessionSummary]
    pages: list[PageRow]
    per_participant: dict[Mode, dict[str, float]]
    """condition -> participant -> success rate (pooled over their sessions)."""


def build_report(
    recordings: Sequence[Recording],
    out: Path,
    *,
    exclude_slow_button: bool = False,
    slow_s: float = 10.0,
    truth: dict[str, dict[int, int]] | None = None,
    progress: Callable[[int], None] | None = None,
) -> Report:
    """Write every figure, the CSV files and ``index.html`` into ``out``; ``progress`` is
    told the sessions whose timeline is drawn so far."""
    load_matplotlib()
    if not recordings:
        raise UsageError("gazed report: no recordings given")
    outcomes = {r.session: page_outcomes(live_events(r)) for r in recordings}
    # The ground truth given, else each recording's own: the pages' table and the
    # timelines' marks are of the same truth.
    given = truth or {}
    truth_us = {r.session: given.get(r.session) or r.ground_truth() for r in recordings}
    pages = page_rows(recordings, outcomes, truth_us)
    if exclude_slow_button:
        pages = exclude_slow_trials(pages, slow_s)
    excluded = {(p.session, p.page) for p in pages if p.excluded}
    sessions = session_summaries(recordings, outcomes, excluded)
    rates = per_participant(sessions)
    try:
        private_folder(out, exist_ok=True)
        files = [
            write_samples(out / "samples.csv", recordings, excluded),
            write_pages(out / "pages.csv", pages),
            *write_figures(
                out, recordings, pages, rates, excluded, truth_us=truth_us, progress=progress
            ),
        ]
        files.append(
            write_index(
                out / "index.html",
                sessions,
                pages,
                rates,
                excluded_over_s=slow_s if exclude_slow_button else None,
            )
        )
    except OSError as why:
        raise OutputError(f"{out}: cannot write the report: {why.strerror}") from None
    return Report(out, files, sessions, pages, rates)
