"""The report's tidy tables: one row per page and per session, the paper's exclusion rule,
the success rate per participant, and ``samples.csv`` and ``pages.csv`` for R or SPSS, with
no recorded text that a spreadsheet would run as a formula."""

from __future__ import annotations

import csv
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gazed.core.metrics import PageOutcome, success
from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.record.reader import Recording
from gazed.record.schema import Kind
from gazed.record.writer import private_text

Excluded = set[tuple[str, int]]
"""(session, page) of the pages left out."""
FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")
"""How a text cell begins that a spreadsheet would take as a formula (OWASP, CSV
injection): a participant named ``=HYPERLINK(...)`` must stay a name."""


@dataclass(frozen=True, slots=True)
class PageRow:
    """One page of one session, for ``pages.csv`` and the figures."""

    session: str
    participant: str
    condition: Mode
    page: int
    shown_s: float
    """From the session's first page, seconds."""
    duration_s: float | None
    reason: str | None
    engaged_after_s: float | None
    completion_after_s: float | None
    truth_after_s: float | None
    excluded: bool


@dataclass(frozen=True, slots=True)
class SessionSummary:
    """One session's numbers."""

    session: str
    participant: str
    condition: Mode
    turns: int
    successful: int
    """Turns the detector completed: by gaze, or in a button session the shadow detector's
    would-be completions."""

    @property
    def rate(self) -> float | None:
        """The share of turns the detector completed (by gaze; in a button session the
        shadow detector's would-be completions); None without turns."""
        return self.successful / self.turns if self.turns else None


def condition_label(condition: Mode) -> str:
    """A condition as the report names it: in ``button`` the detector's completions are the
    shadow detector's (the button turned the pages), and every count of them says so."""
    return "button (shadow detector)" if condition is Mode.BUTTON else condition.value


def page_rows(
    recordings: Sequence[Recording],
    outcomes: dict[str, list[PageOutcome]],
    truth: dict[str, dict[int, int]],
) -> list[PageRow]:
    """Every page of every session, none excluded; ground truth ``truth`` per session, else
    the recording's own."""
    rows = []
    for recording in recordings:
        session_truth = truth.get(recording.session) or recording.ground_truth()
        found = outcomes[recording.session]
        origin = found[0].shown_us if found else 0
        for o in found:

            def after(t_us: int | None, shown: int = o.shown_us) -> float | None:
                return None if t_us is None else to_s(t_us - shown)

            rows.append(
                PageRow(
                    recording.session,
                    recording.participant,
                    Mode(recording.condition),
                    o.page,
                    to_s(o.shown_us - origin),
                    after(o.advanced_us),
                    None if o.reason is None else o.reason.value,
                    after(o.engaged_us),
                    after(o.completion_us),
                    after(session_truth.get(o.page)),
                    excluded=False,
                )
            )
    return rows


def exclude_slow_trials(pages: list[PageRow], slow_s: float) -> list[PageRow]:
    """The paper's rule: a button trial over ``slow_s`` goes, with the same participant's
    gaze trial of the same page."""
    slow = {
        (p.participant, p.page)
        for p in pages
        if p.condition is Mode.BUTTON and p.duration_s is not None and p.duration_s > slow_s
    }
    return [PageRow(**{**_fields(p), "excluded": (p.participant, p.page) in slow}) for p in pages]


def session_summaries(
    recordings: Sequence[Recording], outcomes: dict[str, list[PageOutcome]], excluded: Excluded
) -> list[SessionSummary]:
    """Each session's turns and those the detector completed (button: the shadow
    detector), excluded pages left out."""
    summaries = []
    for recording in recordings:
        kept = [
            o for o in outcomes[recording.session] if (recording.session, o.page) not in excluded
        ]
        counted = success(kept, recording.pages)
        summaries.append(
            SessionSummary(
                recording.session,
                recording.participant,
                Mode(recording.condition),
                counted.turns,
                counted.successful,
            )
        )
    return summaries


def per_participant(sessions: list[SessionSummary]) -> dict[Mode, dict[str, float]]:
    """Condition -> participant -> success rate, pooled over their sessions (button: the
    shadow detector's)."""
    turns: dict[tuple[Mode, str], list[int]] = defaultdict(lambda: [0, 0])
    for s in sessions:
        entry = turns[(s.condition, s.participant)]
        entry[0] += s.successful
        entry[1] += s.turns
    result: dict[Mode, dict[str, float]] = defaultdict(dict)
    for (condition, participant), (good, total) in sorted(turns.items()):
        if total:
            result[condition][participant] = good / total
    return dict(result)


def headline(sessions: Sequence[SessionSummary]) -> str:
    """The report's first line, in the terminal and in ``index.html`` alike: its sessions
    and the participants they are of."""
    participants = {s.participant for s in sessions}
    return f"{_count(len(sessions), 'session')}, {_count(len(participants), 'participant')}"


def counted_participants(
    condition: Mode, sessions: Sequence[SessionSummary], rates: dict[str, float]
) -> str:
    """Over whom a condition's mean success rate is taken (``rates``, of
    :func:`per_participant`), and, when some of its participants have no turn to count
    (a one-page session, or every turn excluded), how many are left out."""
    every = {s.participant for s in sessions if s.condition is condition}
    if len(rates) == len(every):
        return _count(len(rates), "participant")
    left_out = len(every) - len(rates)
    return f"{len(rates)} of {len(every)} participants ({left_out} with no turn to count)"


def _count(n: int, thing: str) -> str:
    return f"{n} {thing}{'' if n == 1 else 's'}"


def write_samples(path: Path, recordings: Sequence[Recording], excluded: Excluded) -> Path:
    """``samples.csv``: one row per frame."""
    columns = [
        "session",
        "participant",
        "condition",
        "t_s",
        "page",
        "yaw_deg",
        "pitch_deg",
        "x_m",
        "y_m",
        "aoi",
        "late",
        "excluded",
    ]
    with private_text(path) as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for r in recordings:
            origin = r.first_shown_us or 0
            for f in r.of(Kind.FRAME):
                page = f.get("page")
                row = [
                    r.session,
                    r.participant,
                    r.condition,
                    to_s(int(f["t_us"]) - origin),
                    page,
                    f.get("yaw"),
                    f.get("pitch"),
                    f.get("x"),
                    f.get("y"),
                    f.get("aoi"),
                    int(bool(f.get("late"))),
                    int((r.session, page) in excluded),
                ]
                writer.writerow([_cell(v) for v in row])
    return path


def write_pages(path: Path, pages: list[PageRow]) -> Path:
    """``pages.csv``: one row per page."""
    with private_text(path) as stream:
        writer = csv.writer(stream)
        writer.writerow(PageRow.__slots__)
        for p in pages:
            writer.writerow(
                [_cell(v) if not isinstance(v, bool) else int(v) for v in _fields(p).values()]
            )
    return path


def _cell(value: Any) -> Any:
    """A CSV cell as written: None is empty; text that begins as a formula gets a leading
    ``'``, which spreadsheets show as text. Only strings are touched: every number is
    written as a number (``-0.5`` stays ``-0.5``), since numeric columns are never text."""
    if value is None:
        return ""
    if isinstance(value, str) and value.startswith(FORMULA_STARTS):
        return "'" + value
    return value


def _fields(row: PageRow) -> dict[str, Any]:
    return {name: getattr(row, name) for name in PageRow.__slots__}
