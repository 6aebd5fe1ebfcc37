"""``gazed report``: the paper's figures and tables for your own sessions.

From recordings (live, analysed or simulated) it writes, into one folder:

- ``success_per_participant.png``: success rate per participant by condition (violin, one
  dot per participant side by side where rates are equal, mean and median as lines, the
  axis fitted to the rates); in ``button`` sessions the rate is the shadow detector's;
- ``page_durations.png``: how long each page stayed, by condition and page;
- ``gaze_allocation.png``: the share of page samples on the tablet, the face and elsewhere;
- ``gaze_heatmap.png``: where the gaze met the robot plane, with the AOI rectangles drawn
  white on a black edge;
- ``timeline_<session>.png``: smoothed yaw and pitch on one range of degrees for all
  sessions, pages shaded, state changes and the ground truth marked, and a strip with the
  AOI of every frame (:mod:`gazed.study.timelines`);
- ``index.html`` showing them with the numbers, and tidy CSV files for R or SPSS:
  ``samples.csv`` (one row per frame) and ``pages.csv`` (one row per page).

Every file is made ``0600`` and every folder made ``0700`` whatever the umask, as recordings
are: ``samples.csv`` is every frame's gaze. The decisions are the live ones, read from each
recording. The paper's exclusion rule (button trials longer than 10 s and the same
participant's gaze trial of that page) is an option. matplotlib is an optional extra
(``pip install 'gazed[report]'``).
"""

from __future__ import annotations

from collections.abc import Sequence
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
) -> Report:
    """Write every figure, the CSV files and ``index.html`` into ``out``."""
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
            *write_figures(out, recordings, pages, rates, excluded, truth_us=truth_us),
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
