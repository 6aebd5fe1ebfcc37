"""The report's ``index.html``: the numbers by condition and by session, with the figures."""

from __future__ import annotations

import html
import statistics
from pathlib import Path

from gazed.core.pages import Mode
from gazed.record.writer import private_text
from gazed.study.tables import (
    PageRow,
    SessionSummary,
    condition_label,
    counted_participants,
    headline,
)
from gazed.study.timelines import timeline_name

COMPLETED = "completed by gaze (button: by the shadow detector)"
"""The column of the turns the detector completed."""
SHADOW_NOTE = (
    "<p>In button sessions the tablet button turned every page; the detector ran in shadow, "
    "and the turns counted as completed are the shadow detector's would-be completions.</p>"
)


def write_index(
    path: Path,
    sessions: list[SessionSummary],
    pages: list[PageRow],
    per_participant: dict[Mode, dict[str, float]],
    *,
    excluded_over_s: float | None,
) -> Path:
    """Write ``index.html``; ``excluded_over_s``: the limit of the paper's exclusion rule,
    None when it was not applied."""
    e = html.escape
    parts = [
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>gazed report</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:4px 8px}"
        "img{max-width:100%}</style></head><body><h1>gazed report</h1>",
        f"<p>{e(headline(sessions))}."
        + (
            f" Excluded: button trials over {excluded_over_s:g} s and their paired gaze trials "
            f"({sum(p.excluded for p in pages)} pages)."
            if excluded_over_s is not None
            else ""
        )
        + "</p>",
        "<h2>Success rate by condition</h2><table><tr><th>condition</th><th>participants"
        f"</th><th>turns</th><th>{COMPLETED}</th><th>mean per participant</th><th>median</th>"
        "<th>mean page duration</th></tr>",
    ]
    for condition, rates in per_participant.items():
        chosen = [s for s in sessions if s.condition is condition]
        durations = [
            p.duration_s
            for p in pages
            if p.condition is condition and not p.excluded and p.duration_s is not None
        ]
        values = list(rates.values())
        mean_duration = f"{statistics.mean(durations):.2f} s" if durations else "n/a"
        parts.append(
            f"<tr><td>{e(condition_label(condition))}</td>"
            f"<td>{e(counted_participants(condition, sessions, rates))}</td>"
            f"<td>{sum(s.turns for s in chosen)}</td><td>{sum(s.successful for s in chosen)}</td>"
            f"<td>{100 * statistics.mean(values):.1f} %</td>"
            f"<td>{100 * statistics.median(values):.1f} %</td><td>{mean_duration}</td></tr>"
        )
    parts.append("</table>")
    if any(s.condition is Mode.BUTTON for s in sessions):
        parts.append(SHADOW_NOTE)
    for title, name in (
        ("Success rate per participant", "success_per_participant.png"),
        ("Page durations", "page_durations.png"),
        ("Gaze allocation", "gaze_allocation.png"),
        ("Gaze density on the robot plane", "gaze_heatmap.png"),
    ):
        parts.append(f"<h2>{title}</h2><img src='{name}' alt='{title}'>")
    parts.append(
        "<h2>Sessions</h2><table><tr><th>session</th><th>participant</th>"
        f"<th>condition</th><th>turns</th><th>{COMPLETED}</th><th>rate</th></tr>"
    )
    for s in sessions:
        rate = "n/a" if s.rate is None else f"{100 * s.rate:.1f} %"
        parts.append(
            f"<tr><td>{e(s.session)}</td><td>{e(s.participant)}</td>"
            f"<td>{e(condition_label(s.condition))}</td>"
            f"<td>{s.turns}</td><td>{s.successful}</td><td>{rate}</td></tr>"
        )
    parts.append("</table><h2>Timelines</h2>")
    for s in sessions:
        name = timeline_name(s.session)
        parts.append(f"<h3>{e(s.session)}</h3><img src='{e(name)}' alt='timeline'>")
    parts.append(
        "<p>Data: <a href='samples.csv'>samples.csv</a> (one row per frame), "
        "<a href='pages.csv'>pages.csv</a> (one row per page).</p></body></html>"
    )
    with private_text(path) as stream:
        stream.write("\n".join(parts))
    return path
