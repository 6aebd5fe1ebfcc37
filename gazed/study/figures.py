"""The report's figures (matplotlib, the ``report`` extra, imported only when drawing).

``success_per_participant.png``, ``page_durations.png``, ``gaze_allocation.png``,
``gaze_heatmap.png`` and one ``timeline_<session>.png`` per session (the session's name made
safe, :func:`timeline_name`).
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.errors import DependencyError
from gazed.record.paths import inside, safe_name
from gazed.record.reader import Recording
from gazed.record.schema import Kind
from gazed.study.tables import Excluded, PageRow

CONDITIONS = tuple(Mode)
AOI_COLOURS = {"tablet": "#1f77b4", "face": "#d62728", "elsewhere": "#7f7f7f"}


def timeline_name(session: str) -> str:
    """The file of a session's timeline: its name is recorded text, made safe here for the
    figure and for ``index.html``'s link to it."""
    return f"timeline_{safe_name(session)}.png"


def load_matplotlib() -> None:
    """Select matplotlib's file-only backend; a ConfigError when the extra is missing."""
    try:
        import matplotlib

        matplotlib.use("Agg")
    except ImportError:
        raise DependencyError(
            "gazed report needs matplotlib: pip install 'gazed[report]'"
        ) from None


def write_figures(
    out: Path,
    recordings: Sequence[Recording],
    pages: list[PageRow],
    per_participant: dict[Mode, dict[str, float]],
    excluded: Excluded,
) -> list[Path]:
    """Draw every figure into ``out``: the four over all sessions, then one timeline each."""
    files = [
        _success_figure(out / "success_per_participant.png", per_participant),
        _durations_figure(out / "page_durations.png", pages),
        _allocation_figure(out / "gaze_allocation.png", recordings, excluded),
        _heatmap_figure(out / "gaze_heatmap.png", recordings, excluded),
    ]
    return files + [_timeline_figure(out, r) for r in recordings]


def _success_figure(path: Path, per_participant: dict[Mode, dict[str, float]]) -> Path:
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
    conditions = [c for c in CONDITIONS if any(p.condition is c for p in kept)] or [Mode.GAZE]
    figure, axes = plt.subplots(figsize=(max(6, 1.1 * len(numbers) + 2), 4.5))
    width = 0.8 / len(conditions)
    for j, condition in enumerate(conditions):
        data = [
            [
                p.duration_s
                for p in kept
                if p.page == n and p.condition is condition and p.duration_s is not None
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


def _allocation_figure(path: Path, recordings: Sequence[Recording], excluded: Excluded) -> Path:
    import matplotlib.pyplot as plt

    counts: dict[Mode, dict[str, int]] = {c: defaultdict(int) for c in CONDITIONS}
    for r in recordings:
        for f in _in_pages(r, excluded):
            if f.get("aoi") in AOI_COLOURS:
                counts[Mode(r.condition)][f["aoi"]] += 1
    conditions = [c for c in CONDITIONS if sum(counts[c].values())] or [Mode.GAZE]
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


def _heatmap_figure(path: Path, recordings: Sequence[Recording], excluded: Excluded) -> Path:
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

    frames = recording.of(Kind.FRAME)
    shown = recording.of(Kind.PAGE)
    origin = recording.first_shown_us
    if origin is None:
        origin = int(frames[0]["t_us"]) if frames else 0
    figure, axes = plt.subplots(figsize=(12, 4))
    t = [to_s(int(f["t_us"]) - origin) for f in frames]
    for key, label in (("yaw", "yaw"), ("pitch", "pitch")):
        values = [float("nan") if f.get(key) is None else float(f[key]) for f in frames]
        axes.plot(t, values, linewidth=1, label=f"smoothed {label}")
    advances = {int(r["page"]): int(r["t_us"]) for r in recording.of(Kind.ADVANCE)}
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
    for state in recording.of(Kind.STATE):
        colour = "C2" if state["to"] == "engaged" else "C3"
        axes.axvline(to_s(int(state["t_us"]) - origin), color=colour, linewidth=1, alpha=0.8)
    for r in recording.of(Kind.ADVANCE):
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
    return _save(figure, inside(out, timeline_name(recording.session)))


def _save(figure: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


def _in_pages(recording: Recording, excluded: Excluded) -> list[dict[str, Any]]:
    """Frames that counted for a page that is not excluded."""
    return [
        f
        for f in recording.of(Kind.FRAME)
        if f.get("page") is not None and (recording.session, f["page"]) not in excluded
    ]
