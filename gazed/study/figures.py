"""The report's figures (matplotlib, the ``report`` extra, imported only when drawing).

The four over all sessions, and one timeline per session (drawn by
:mod:`gazed.study.timelines`); docs/recording.md, "Reports", lists the files.
"""

from __future__ import annotations

import statistics
from collections import defaultdict
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Literal

from gazed.core.pages import Mode
from gazed.errors import DependencyError
from gazed.record.reader import Recording
from gazed.record.schema import Kind
from gazed.study.tables import Excluded, PageRow, condition_label
from gazed.study.timelines import AOI_COLOURS, degree_range, save_figure, timeline_figure

CONDITIONS = tuple(Mode)
# The success figure's dots: a dot's height as a share of the axis span (closer ones share
# a row), the step between neighbours in a row and the widest a row may be, in x units.
DOT_SHARE, DOT_STEP, SWARM_HALF_WIDTH = 0.035, 0.05, 0.3
# Around the success rates shown: at least this many points, or this share of their span.
RATE_MARGIN, RATE_MARGIN_SHARE = 5.0, 0.1


def load_matplotlib() -> None:
    """Select matplotlib's file-only backend; a DependencyError when the extra is missing."""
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
    *,
    truth_us: dict[str, dict[int, int]],
    progress: Callable[[int], None] | None = None,
) -> list[Path]:
    """Draw every figure into ``out``: the four over all sessions, then one timeline each,
    with ``truth_us`` (session -> page -> end of reading) marked on it; ``progress`` is
    told the timelines drawn so far."""
    files = [
        _success_figure(out / "success_per_participant.png", per_participant),
        _durations_figure(out / "page_durations.png", pages),
        _allocation_figure(out / "gaze_allocation.png", recordings, excluded),
        _heatmap_figure(out / "gaze_heatmap.png", recordings, excluded),
    ]
    degrees = degree_range(recordings)
    for done, r in enumerate(recordings, start=1):
        files.append(timeline_figure(out, r, truth_us.get(r.session, {}), degrees))
        if progress is not None:
            progress(done)
    return files


def _success_figure(path: Path, per_participant: dict[Mode, dict[str, float]]) -> Path:
    import matplotlib.pyplot as plt

    conditions = [c for c in CONDITIONS if c in per_participant]
    low, high = rate_limits([100 * v for c in conditions for v in per_participant[c].values()])
    figure, axes = plt.subplots(figsize=(6.8, 4.5))
    for x, condition in enumerate(conditions, start=1):
        rates = sorted(100 * v for v in per_participant[condition].values())
        if len(set(rates)) > 1:  # a violin of one value is no distribution
            parts = axes.violinplot([rates], positions=[x], showextrema=False)
            for body in parts["bodies"]:  # type: ignore[attr-defined]
                body.set_alpha(0.3)
        slots = swarm_slots(rates, DOT_SHARE * (high - low))
        step = min(DOT_STEP, SWARM_HALF_WIDTH / max(1, *map(abs, slots)))
        # Lines, not markers, for the median and the mean: they never hide a dot; the mean
        # dashed over the median, so that both show where they are equal.
        lines: tuple[tuple[float, Literal["solid", "dashed"], str, str], ...] = (
            (statistics.median(rates), "solid", "C2", "median"),
            (statistics.mean(rates), "dashed", "C3", "mean"),
        )
        for value, style, colour, label in lines:
            axes.hlines(
                value,
                x - 0.35,
                x + 0.35,
                color=colour,
                linestyles=style,
                linewidth=1.6,
                zorder=3,
                clip_on=False,
                label=label if x == 1 else "_nolegend_",
            )
        # Dots and lines on the axis's edge (a rate of 100 %) are drawn whole.
        axes.scatter(
            [x + step * slot for slot in slots],
            rates,
            s=22,
            color="black",
            edgecolors="white",
            linewidths=0.6,
            zorder=4,
            clip_on=False,
            label="participant" if x == 1 else "_nolegend_",
        )
    axes.set_xticks(
        range(1, len(conditions) + 1),
        [condition_label(c).replace(" (", "\n(") for c in conditions],
    )
    axes.set_xlim(0.4, len(conditions) + 0.6)
    axes.set_ylim(low, high)
    # No frame line at the top, where a rate of 100 % often lies.
    axes.spines[["top", "right"]].set_visible(False)
    axes.set_ylabel("turns completed per participant (%)")
    axes.set_title("Success per participant (button: the shadow detector's)", pad=12)
    if axes.get_legend_handles_labels()[0]:  # no rate to draw, nothing to name
        axes.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0))
    return save_figure(figure, path)


def rate_limits(rates: Sequence[float]) -> tuple[float, float]:
    """The success figure's range of percent: the rates with a margin, within 0 to 100."""
    low, high = (min(rates), max(rates)) if rates else (0.0, 100.0)
    margin = max(RATE_MARGIN, RATE_MARGIN_SHARE * (high - low))
    return max(0.0, low - margin), min(100.0, high + margin)


def swarm_slots(values: Sequence[float], close: float) -> list[int]:
    """A deterministic beeswarm: for each value, in order, the slot (0, 1, -1, 2, -2, ...:
    steps to the right or left of the centre) nearest the centre that no value closer than
    ``close`` already holds. Equal rates, common when a session has six turns, sit side by
    side instead of on top of each other."""
    taken: list[tuple[float, int]] = []
    slots = []
    for value in values:
        near = {slot for other, slot in taken if abs(other - value) < close}
        slot = next(s for k in range(len(values) + 1) for s in (k, -k) if s not in near)
        taken.append((value, slot))
        slots.append(slot)
    return slots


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
    if axes.get_legend_handles_labels()[0]:  # no page to draw, nothing to name
        axes.legend()
    return save_figure(figure, path)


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
    return save_figure(figure, path)


def _heatmap_figure(path: Path, recordings: Sequence[Recording], excluded: Excluded) -> Path:
    import matplotlib.pyplot as plt
    from matplotlib import patheffects
    from matplotlib.patches import Rectangle

    xs, ys = [], []
    for r in recordings:
        for f in _in_pages(r, excluded):
            if f.get("x") is not None and f.get("y") is not None:
                xs.append(float(f["x"]))
                ys.append(float(f["y"]))
    aoi = recordings[0].config().aoi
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
    # The figure takes the plane's shape (equal axes), with room for the colour bar.
    aspect = (y_hi - y_lo) / (x_hi - x_lo)
    figure, axes = plt.subplots(figsize=(7, min(8.0, max(3.5, 5.2 * aspect + 1.2))))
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
    # White lines on a dark edge: visible on every colour of viridis and on the blank
    # background; the face's dashed, so that the two are told apart where they touch.
    edge = [patheffects.withStroke(linewidth=4, foreground="black")]
    for name, rect, style in (("tablet", aoi.tablet, "solid"), ("face", aoi.face, "dashed")):
        axes.add_patch(
            Rectangle(
                (rect.x_min, rect.y_min),
                rect.x_max - rect.x_min,
                rect.y_max - rect.y_min,
                fill=False,
                linewidth=2,
                linestyle=style,
                edgecolor="white",
                path_effects=edge,
                zorder=3,
            )
        )
        # Beside the rectangle, left of it: on the sparse side, never on the other AOI.
        axes.text(
            rect.x_min - 0.01,
            (rect.y_min + rect.y_max) / 2,
            name,
            color="black",
            ha="right",
            va="center",
            zorder=4,
            bbox={"facecolor": "white", "alpha": 0.85, "edgecolor": "black", "pad": 2},
        )
    axes.set_xlim(x_lo, x_hi)
    axes.set_ylim(y_hi, y_lo)  # y grows downwards on the robot plane
    axes.set_aspect("equal")
    axes.set_xlabel("x on the robot plane (m; camera's right)")
    axes.set_ylabel("y on the robot plane (m; down)")
    axes.set_title(f"Gaze density on the robot plane ({len(xs)} samples)")
    return save_figure(figure, path)


def _in_pages(recording: Recording, excluded: Excluded) -> list[dict[str, Any]]:
    """Frames that counted for a page that is not excluded."""
    return [
        f
        for f in recording.of(Kind.FRAME)
        if f.get("page") is not None and (recording.session, f["page"]) not in excluded
    ]
