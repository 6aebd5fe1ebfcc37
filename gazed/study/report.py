"""``gazed report``: the paper's figures and tables for your own sessions.

From recordings (live, analysed or simulated) it writes, into one folder:

- ``success_per_participant.png``: success rate per participant by condition (violin,
  points, mean and median); in ``button`` sessions the rate is the shadow detector's;
- ``page_durations.png``: how long each page stayed, by condition and page;
- ``gaze_allocation.png``: the share of page samples on the tablet, the face and elsewhere;
- ``gaze_heatmap.png``: where the gaze met the robot plane, with the AOI rectangles;
- ``timeline_<session>.png``: smoothed yaw and pitch, pages shaded, state changes marked;
- ``index.html`` showing them with the numbers, and tidy CSV files for R or SPSS:
  ``samples.csv`` (one row per frame) and ``pages.csv`` (one row per page).

The decisions are the live ones, read from each recording. The paper's exclusion rule
(button trials longer than 10 s and the same participant's gaze trial of that page) is an
option. matplotlib is an optional extra (``pip install 'gazed[report]'``).
"""

from __future__ import annotations

import csv
import html
import statistics
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gazed.core.metrics import PageOutcome, page_outcomes, success
from gazed.core.timebase import to_s
from gazed.errors import ConfigError
from gazed.record.reader import Recording
from gazed.study.replay import live_events

CONDITIONS = ("gaze", "button")
AOI_COLOURS = {"tablet": "#1f77b4", "face": "#d62728", "elsewhere": "#7f7f7f"}


@dataclass(frozen=True, slots=True)
class PageRow:
    """One page of one session, for ``pages.csv`` and the figures."""

    session: str
    participant: str
    condition: str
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
    condition: str
    turns: int
    successful: int

    @property
    def rate(self) -> float | None:
        return self.successful / self.turns if self.turns else None


@dataclass(frozen=True, slots=True)
class Report:
    """What was written, and the numbers shown."""

    folder: Path
    files: list[Path]
    sessions: list[SessionSummary]
    pages: list[PageRow]
    per_participant: dict[str, dict[str, float]]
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
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        raise ConfigError("gazed report needs matplotlib: pip install 'gazed[report]'") from None
    if not recordings:
        raise ConfigError("gazed report: no recordings given")
    out.mkdir(parents=True, exist_ok=True)
    truth = truth or {}
    outcomes = {r.session: page_outcomes(live_events(r)) for r in recordings}
    pages = _page_rows(recordings, outcomes, truth)
    if exclude_slow_button:
        pages = _exclude(pages, slow_s)
    excluded = {(p.session, p.page) for p in pages if p.excluded}
    sessions = []
    for recording in recordings:
        kept = [
            o for o in outcomes[recording.session] if (recording.session, o.page) not in excluded
        ]
        counted = success(kept, recording.pages)
        sessions.append(
            SessionSummary(
                recording.session,
                recording.participant,
                recording.condition,
                counted.turns,
                counted.successful,
            )
        )
    per_participant = _per_participant(sessions)
    files = [
        _write_samples(out / "samples.csv", recordings, excluded),
        _write_pages(out / "pages.csv", pages),
        _success_figure(out / "success_per_participant.png", per_participant),
        _durations_figure(out / "page_durations.png", pages),
        _allocation_figure(out / "gaze_allocation.png", recordings, excluded),
        _heatmap_figure(out / "gaze_heatmap.png", recordings, excluded),
    ]
    files += [_timeline_figure(out, r) for r in recordings]
    report = Report(out, files, sessions, pages, per_participant)
    files.append(_write_html(out / "index.html", report, exclude_slow_button, slow_s))
    return report


def _page_rows(
    recordings: Sequence[Recording],
    outcomes: dict[str, list[PageOutcome]],
    truth: dict[str, dict[int, int]],
) -> list[PageRow]:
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
                    recording.condition,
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


def _exclude(pages: list[PageRow], slow_s: float) -> list[PageRow]:
    """The paper's rule: a button trial over ``slow_s`` goes, with the same participant's
    gaze trial of the same page."""
    slow = {
        (p.participant, p.page)
        for p in pages
        if p.condition == "button" and p.duration_s is not None and p.duration_s > slow_s
    }
    return [PageRow(**{**_fields(p), "excluded": (p.participant, p.page) in slow}) for p in pages]


def _fields(row: PageRow) -> dict[str, Any]:
    return {name: getattr(row, name) for name in PageRow.__slots__}


def _per_participant(sessions: list[SessionSummary]) -> dict[str, dict[str, float]]:
    turns: dict[tuple[str, str], list[int]] = defaultdict(lambda: [0, 0])
    for s in sessions:
        entry = turns[(s.condition, s.participant)]
        entry[0] += s.successful
        entry[1] += s.turns
    result: dict[str, dict[str, float]] = defaultdict(dict)
    for (condition, participant), (good, total) in sorted(turns.items()):
        if total:
            result[condition][participant] = good / total
    return dict(result)


def _in_pages(recording: Recording, excluded: set[tuple[str, int]]) -> list[dict[str, Any]]:
    """Frames that counted for a page that is not excluded."""
    return [
        f
        for f in recording.of("frame")
        if f.get("page") is not None and (recording.session, f["page"]) not in excluded
    ]


def _write_samples(
    path: Path, recordings: Sequence[Recording], excluded: set[tuple[str, int]]
) -> Path:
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
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(columns)
        for r in recordings:
            origin = r.first_shown_us or 0
            for f in r.of("frame"):
                page = f.get("page")
                writer.writerow(
                    [
                        r.session,
                        r.participant,
                        r.condition,
                        to_s(int(f["t_us"]) - origin),
                        "" if page is None else page,
                        _cell(f.get("yaw")),
                        _cell(f.get("pitch")),
                        _cell(f.get("x")),
                        _cell(f.get("y")),
                        f.get("aoi", ""),
                        int(bool(f.get("late"))),
                        int((r.session, page) in excluded),
                    ]
                )
    return path


def _cell(value: Any) -> Any:
    return "" if value is None else value


def _write_pages(path: Path, pages: list[PageRow]) -> Path:
    with path.open("w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream)
        writer.writerow(PageRow.__slots__)
        for p in pages:
            writer.writerow(
                [_cell(v) if not isinstance(v, bool) else int(v) for v in _fields(p).values()]
            )
    return path


def _success_figure(path: Path, per_participant: dict[str, dict[str, float]]) -> Path:
    import matplotlib.pyplot as plt

    conditions = [c for c in CONDITIONS if c in per_participant]
    figure, axes = plt.subplots(figsize=(6, 4.5))
    for x, condition in enumerate(conditions, start=1):
        rates = [100 * v for v in per_participant[condition].values()]
        if len(rates) > 1:
            parts = axes.violinplot([rates], positions=[x], showextrema=False)
            for body in parts["bodies"]:  # type: ignore[attr-defined]
                body.set_alpha(0.35)
        jitter = [x + 0.06 * ((i % 5) - 2) for i in range(len(rates))]
        axes.scatter(jitter, rates, s=18, color="black", zorder=3)
        axes.scatter(
            [x],
            [statistics.mean(rates)],
            marker="D",
            color="C3",
            zorder=4,
            label="mean" if x == 1 else "_nolegend_",
        )
        axes.hlines(
            statistics.median(rates),
            x - 0.25,
            x + 0.25,
            color="C2",
            label="median" if x == 1 else "_nolegend_",
        )
    axes.set_xticks(range(1, len(conditions) + 1), [f"{c}" for c in conditions])
    axes.set_ylabel("success rate per participant (%)")
    axes.set_ylim(-5, 105)
    axes.set_title("Turns advanced by gaze (button: the shadow detector)")
    axes.legend(loc="lower right")
    return _save(figure, path)


def _durations_figure(path: Path, pages: list[PageRow]) -> Path:
    import matplotlib.pyplot as plt

    kept = [p for p in pages if not p.excluded and p.duration_s is not None]
    numbers = sorted({p.page for p in kept}) or [1]
    conditions = [c for c in CONDITIONS if any(p.condition == c for p in kept)] or ["gaze"]
    figure, axes = plt.subplots(figsize=(max(6, 1.1 * len(numbers) + 2), 4.5))
    width = 0.8 / len(conditions)
    for j, condition in enumerate(conditions):
        data = [
            [
                p.duration_s
                for p in kept
                if p.page == n and p.condition == condition and p.duration_s is not None
            ]
            for n in numbers
        ]
        positions = [n + (j - (len(conditions) - 1) / 2) * width for n in numbers]
        present = [(pos, d) for pos, d in zip(positions, data, strict=True) if d]
        if present:
            boxes = axes.boxplot(
                [d for _, d in present],
                positions=[pos for pos, _ in present],
                widths=0.9 * width,
                patch_artist=True,
                manage_ticks=False,
            )
            for box in boxes["boxes"]:
                box.set_facecolor(f"C{j}")
                box.set_alpha(0.5)
            axes.plot([], [], color=f"C{j}", linewidth=6, alpha=0.5, label=condition)
    axes.set_xticks(numbers, [str(n) for n in numbers])
    axes.set_xlabel("page")
    axes.set_ylabel("time on page (s)")
    axes.set_title("Page durations by condition")
    axes.legend()
    return _save(figure, path)


def _allocation_figure(
    path: Path, recordings: Sequence[Recording], excluded: set[tuple[str, int]]
) -> Path:
    import matplotlib.pyplot as plt

    counts: dict[str, dict[str, int]] = {c: defaultdict(int) for c in CONDITIONS}
    for r in recordings:
        for f in _in_pages(r, excluded):
            if f.get("aoi") in AOI_COLOURS:
                counts[r.condition][f["aoi"]] += 1
    conditions = [c for c in CONDITIONS if sum(counts[c].values())] or ["gaze"]
    figure, axes = plt.subplots(figsize=(6, 4.5))
    bottoms = [0.0] * len(conditions)
    for aoi, colour in AOI_COLOURS.items():
        shares = [100 * counts[c][aoi] / max(1, sum(counts[c].values())) for c in conditions]
        axes.bar(conditions, shares, bottom=bottoms, color=colour, label=aoi)
        for i, share in enumerate(shares):
            if share >= 4:
                axes.text(
                    i,
                    bottoms[i] + share / 2,
                    f"{share:.0f} %",
                    ha="center",
                    va="center",
                    color="white",
                )
        bottoms = [b + s for b, s in zip(bottoms, shares, strict=True)]
    axes.set_ylabel("share of page samples (%)")
    axes.set_title("Gaze allocation by condition")
    axes.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return _save(figure, path)


def _heatmap_figure(
    path: Path, recordings: Sequence[Recording], excluded: set[tuple[str, int]]
) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    xs, ys = [], []
    for r in recordings:
        for f in _in_pages(r, excluded):
            if f.get("x") is not None and f.get("y") is not None:
                xs.append(float(f["x"]))
                ys.append(float(f["y"]))
    aoi = recordings[0].config().aoi
    figure, axes = plt.subplots(figsize=(6, 6))
    # The AOIs and the middle 98 % of the points, with a margin: far strays do not squash it.
    xs_in = sorted(xs)[len(xs) // 100 : len(xs) - len(xs) // 100] or [0.0]
    ys_in = sorted(ys)[len(ys) // 100 : len(ys) - len(ys) // 100] or [0.0]
    x_lo = min(aoi.tablet.x_min, aoi.face.x_min, xs_in[0]) - 0.1
    x_hi = max(aoi.tablet.x_max, aoi.face.x_max, xs_in[-1]) + 0.1
    y_lo = min(aoi.tablet.y_min, aoi.face.y_min, ys_in[0]) - 0.1
    y_hi = max(aoi.tablet.y_max, aoi.face.y_max, ys_in[-1]) + 0.1
    inside = [
        (x, y) for x, y in zip(xs, ys, strict=True) if x_lo <= x <= x_hi and y_lo <= y <= y_hi
    ]
    if inside:
        from matplotlib.colors import LogNorm

        _, _, _, image = axes.hist2d(
            [x for x, _ in inside],
            [y for _, y in inside],
            bins=48,
            range=[(x_lo, x_hi), (y_lo, y_hi)],
            cmap="viridis",
            norm=LogNorm(),
            cmin=1,
        )
        figure.colorbar(image, ax=axes, shrink=0.7, label="samples per cell")
    for name, rect in (("tablet", aoi.tablet), ("face", aoi.face)):
        axes.add_patch(
            Rectangle(
                (rect.x_min, rect.y_min),
                rect.x_max - rect.x_min,
                rect.y_max - rect.y_min,
                fill=False,
                linewidth=2,
                edgecolor=AOI_COLOURS[name],
            )
        )
        axes.text(
            rect.x_min,
            rect.y_min - 0.01,
            name,
            color=AOI_COLOURS[name],
            va="bottom",
            bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1},
        )
    axes.set_xlim(x_lo, x_hi)
    axes.set_ylim(y_hi, y_lo)  # y grows downwards on the robot plane
    axes.set_aspect("equal")
    axes.set_xlabel("x on the robot plane (m; camera's right)")
    axes.set_ylabel("y on the robot plane (m; down)")
    axes.set_title(f"Gaze density on the robot plane ({len(xs)} samples)")
    return _save(figure, path)


def _timeline_figure(out: Path, recording: Recording) -> Path:
    import matplotlib.pyplot as plt

    frames = recording.of("frame")
    shown = recording.of("page")
    origin = recording.first_shown_us
    if origin is None:
        origin = int(frames[0]["t_us"]) if frames else 0
    figure, axes = plt.subplots(figsize=(12, 4))
    t = [to_s(int(f["t_us"]) - origin) for f in frames]
    for key, label in (("yaw", "yaw"), ("pitch", "pitch")):
        values = [float("nan") if f.get(key) is None else float(f[key]) for f in frames]
        axes.plot(t, values, linewidth=1, label=f"smoothed {label}")
    advances = {int(r["page"]): int(r["t_us"]) for r in recording.of("advance")}
    for i, page in enumerate(shown):
        start = to_s(int(page["t_us"]) - origin)
        end_us = advances.get(int(page["page"]))
        end = to_s(end_us - origin) if end_us is not None else (t[-1] if t else start)
        axes.axvspan(start, end, color="0.85" if i % 2 == 0 else "0.93", zorder=0)
        axes.text(
            start,
            0.98,
            f"p{page['page']}",
            transform=axes.get_xaxis_transform(),
            va="top",
            fontsize=8,
        )
    for state in recording.of("state"):
        colour = "C2" if state["to"] == "engaged" else "C3"
        axes.axvline(to_s(int(state["t_us"]) - origin), color=colour, linewidth=1, alpha=0.8)
    for r in recording.of("advance"):
        axes.annotate(
            r["reason"],
            (to_s(int(r["t_us"]) - origin), 0.02),
            xycoords=("data", "axes fraction"),
            fontsize=7,
            rotation=90,
        )
    axes.plot([], [], color="C2", label="engaged")
    axes.plot([], [], color="C3", label="disengaged")
    axes.set_xlabel("time from page 1 (s)")
    axes.set_ylabel("degrees")
    axes.set_title(f"{recording.session} ({recording.participant}, {recording.condition})")
    axes.legend(loc="upper right", fontsize=8)
    return _save(figure, out / f"timeline_{recording.session}.png")


def _save(figure: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def _write_html(path: Path, report: Report, excluding: bool, slow_s: float) -> Path:
    e = html.escape
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>gazed report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px}"
        "img{max-width:100%}</style></head><body><h1>gazed report</h1>",
        f"<p>{len(report.sessions)} sessions, "
        f"{len({s.participant for s in report.sessions})} participants."
        + (
            f" Excluded: button trials over {slow_s:g} s and their paired gaze trials "
            f"({sum(p.excluded for p in report.pages)} pages)."
            if excluding
            else ""
        )
        + "</p>",
        "<h2>Success rate by condition</h2><table><tr><th>condition</th><th>participants"
        "</th><th>turns</th><th>by gaze</th><th>mean per participant</th><th>median</th>"
        "<th>mean page duration</th></tr>",
    ]
    for condition, rates in report.per_participant.items():
        chosen = [s for s in report.sessions if s.condition == condition]
        durations = [
            p.duration_s
            for p in report.pages
            if p.condition == condition and not p.excluded and p.duration_s is not None
        ]
        values = list(rates.values())
        mean_duration = f"{statistics.mean(durations):.2f} s" if durations else "n/a"
        parts.append(
            f"<tr><td>{e(condition)}</td><td>{len(rates)}</td>"
            f"<td>{sum(s.turns for s in chosen)}</td><td>{sum(s.successful for s in chosen)}</td>"
            f"<td>{100 * statistics.mean(values):.1f} %</td>"
            f"<td>{100 * statistics.median(values):.1f} %</td><td>{mean_duration}</td></tr>"
        )
    parts.append("</table>")
    for title, name in (
        ("Success rate per participant", "success_per_participant.png"),
        ("Page durations", "page_durations.png"),
        ("Gaze allocation", "gaze_allocation.png"),
        ("Gaze density on the robot plane", "gaze_heatmap.png"),
    ):
        parts.append(f"<h2>{title}</h2><img src='{name}' alt='{title}'>")
    parts.append(
        "<h2>Sessions</h2><table><tr><th>session</th><th>participant</th>"
        "<th>condition</th><th>turns</th><th>by gaze</th><th>rate</th></tr>"
    )
    for s in report.sessions:
        rate = "n/a" if s.rate is None else f"{100 * s.rate:.1f} %"
        parts.append(
            f"<tr><td>{e(s.session)}</td><td>{e(s.participant)}</td><td>{e(s.condition)}</td>"
            f"<td>{s.turns}</td><td>{s.successful}</td><td>{rate}</td></tr>"
        )
    parts.append("</table><h2>Timelines</h2>")
    for s in report.sessions:
        name = f"timeline_{s.session}.png"
        parts.append(f"<h3>{e(s.session)}</h3><img src='{e(name)}' alt='timeline'>")
    parts.append(
        "<p>Data: <a href='samples.csv'>samples.csv</a> (one row per frame), "
        "<a href='pages.csv'>pages.csv</a> (one row per page).</p></body></html>"
    )
    path.write_text("\n".join(parts), encoding="utf-8")
    return path
