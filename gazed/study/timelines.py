"""The report's timelines (``timeline_<session>.png``, one per session), and what the report's
figures share: the AOI colours and how a figure is saved.

All timelines of one report share one range of degrees (:func:`degree_range`), so that two
sessions can be compared at a glance; docs/simulation.md, "One participant", says what a
timeline draws.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from gazed.core.aoi import Aoi
from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.record.paths import inside, safe_name
from gazed.record.reader import Recording
from gazed.record.schema import Kind
from gazed.record.writer import private_output

AOI_COLOURS = {"tablet": "#1f77b4", "face": "#d62728", "elsewhere": "#7f7f7f"}
"""The three AOIs' colours in every figure."""
STRIP_COLOURS = {**AOI_COLOURS, Aoi.NONE.value: "#222222"}
"""The AOI strip's colours: the AOIs, and a frame without gaze (no face)."""
TRUTH_STYLE: dict[str, Any] = {"color": "black", "linestyle": (0, (2, 2)), "linewidth": 1.4}
"""The ground-truth marks: dotted black, unlike the state changes' coloured lines."""
# A frame's AOI is drawn until the next frame, but across at most this many frame periods:
# a longer gap (frames lost, the camera away) stays blank rather than taking a colour.
MAX_FRAME_GAP = 2.5
# Above and below the data, as shares of its span: the page and reason labels go on top.
TOP_ROOM, BOTTOM_ROOM = 0.16, 0.04
# The vertical marks stop below the labels (the data ends at 1.04 / 1.2 = 0.87 of the axes).
LINES_TOP = 0.9
DPI = 110
"""The figures' resolution, in dots per inch."""
# A timeline's title spans at most this share of the figure's width, in type no smaller.
TITLE_ROOM, MIN_TITLE_PT = 0.96, 7.0


def timeline_name(session: str) -> str:
    """The file of a session's timeline: its name is recorded text, made safe here for the
    figure and for ``index.html``'s link to it."""
    return f"timeline_{safe_name(session)}.png"


def degree_range(recordings: Sequence[Recording]) -> tuple[float, float]:
    """The one range of degrees every timeline of these sessions is drawn with: all their
    smoothed angles, with room above for the labels."""
    values = [
        float(f[key])
        for r in recordings
        for f in r.of(Kind.FRAME)
        for key in ("yaw", "pitch")
        if f.get(key) is not None and math.isfinite(float(f[key]))
    ]
    low, high = (min(values), max(values)) if values else (-1.0, 1.0)
    span = max(high - low, 1.0)
    return low - BOTTOM_ROOM * span, high + TOP_ROOM * span


def timeline_figure(
    out: Path, recording: Recording, truth_us: dict[int, int], degrees: tuple[float, float]
) -> Path:
    """Draw one session's timeline into ``out``; ``truth_us``: page -> end of reading."""
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    frames = recording.of(Kind.FRAME)
    origin = recording.first_shown_us
    if origin is None:
        origin = int(frames[0]["t_us"]) if frames else 0

    def at(t_us: Any) -> float:
        return to_s(int(t_us) - origin)

    shadow = Mode(recording.condition) is Mode.BUTTON
    figure, (axes, strip) = plt.subplots(
        2,
        1,
        figsize=(12, 4.4),
        dpi=DPI,  # as saved: the title is measured to fit (text does not scale with dpi)
        sharex=True,
        gridspec_kw={"height_ratios": [14, 1]},
        layout="constrained",  # lays the legend out beside the axes, where tight_layout cannot
    )
    t = [at(f["t_us"]) for f in frames]
    for key in ("yaw", "pitch"):
        values = [float("nan") if f.get(key) is None else float(f[key]) for f in frames]
        axes.plot(t, values, linewidth=1, label=f"smoothed {key}")
    _pages(axes, recording, at, t)
    states = recording.of(Kind.STATE)
    for state in states:
        colour = "C2" if state["to"] == "engaged" else "C3"
        axes.axvline(at(state["t_us"]), ymax=LINES_TOP, color=colour, linewidth=1, alpha=0.8)
    bottom = axes.get_xaxis_transform()
    for page, when in truth_us.items():
        axes.axvline(at(when), ymax=LINES_TOP, **TRUTH_STYLE)
        # Its page's number: a premature advance puts a page's truth after the page.
        axes.text(
            at(when),
            0.01,
            str(page),
            transform=bottom,
            ha="center",
            va="bottom",
            fontsize=7,
            bbox={"facecolor": "white", "edgecolor": "black", "linewidth": 0.5, "pad": 1},
        )
    aois = [f.get("aoi") or Aoi.NONE.value for f in frames]
    _aoi_strip(strip, t, aois)
    axes.set_ylim(*degrees)
    axes.set_ylabel("degrees")
    whose = " (shadow detector)" if shadow else ""
    # The legend names what is drawn, nothing else: no ground truth where there is none.
    reached = {state["to"] for state in states}
    handles = [
        *axes.get_legend_handles_labels()[0],
        *(
            Line2D([], [], color=colour, label=f"{state}{whose}")
            for state, colour in (("engaged", "C2"), ("disengaged", "C3"))
            if state in reached
        ),
        *([Line2D([], [], **TRUTH_STYLE, label="ground truth (page)")] if truth_us else []),
        *(Patch(color=c, label=f"AOI {name}") for name, c in STRIP_COLOURS.items() if name in aois),
    ]
    # Outside the data, to the right: no page's trace is ever under it.
    axes.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=8)
    condition = "button, the detector in shadow" if shadow else recording.condition
    who = "" if recording.participant == recording.session else f"{recording.participant}, "
    _fitted_title(figure, f"{recording.session} ({who}{condition})")
    strip.set_xlabel("time from page 1 (s)")
    return save_figure(figure, inside(out, timeline_name(recording.session)))


def _fitted_title(figure: Any, text: str) -> None:
    """The figure's title, over the whole figure and within it: smaller for a long session
    name, and a name too long even so cut in its middle."""
    # Recorded text, drawn as it is: a "$" in it is no formula (parse_math would fail on it).
    title = figure.suptitle(text, parse_math=False)
    renderer = figure.canvas.get_renderer()
    room = TITLE_ROOM * figure.bbox.width

    def width() -> float:
        return float(title.get_window_extent(renderer).width)

    size = float(title.get_fontsize())
    title.set_fontsize(max(MIN_TITLE_PT, min(size, size * room / width())))
    keep = len(text)
    while width() > room and keep > 1:
        keep -= 1
        title.set_text(f"{text[: (keep + 1) // 2]}…{text[len(text) - keep // 2 :]}")


def _pages(axes: Any, recording: Recording, at: Callable[[Any], float], t: list[float]) -> None:
    """Shade each page, name it at its start, and give its advance's reason at its end,
    both above the data."""
    advances = {int(r["page"]): r for r in recording.of(Kind.ADVANCE)}
    top = axes.get_xaxis_transform()  # x in data, y as a share of the axes
    for i, page in enumerate(recording.of(Kind.PAGE)):
        start = at(page["t_us"])
        advance = advances.get(int(page["page"]))
        end = at(advance["t_us"]) if advance is not None else (t[-1] if t else start)
        axes.axvspan(start, end, color="0.85" if i % 2 == 0 else "0.93", zorder=0)
        axes.text(start, 0.99, f" p{page['page']}", transform=top, va="top", fontsize=8)
        if advance is not None:  # a row lower: a short page's labels do not run together
            axes.text(
                end,
                0.945,
                f"{advance['reason']} ",
                transform=top,
                va="top",
                ha="right",
                fontsize=7,
                color="0.3",
            )


def _aoi_strip(strip: Any, t: list[float], aois: list[str]) -> None:
    """A band coloured by each frame's AOI."""
    strip.set_yticks([])
    strip.set_ylabel("AOI", rotation=0, ha="right", va="center")
    for aoi, spans in aoi_runs(t, aois).items():
        strip.broken_barh(spans, (0, 1), color=STRIP_COLOURS.get(aoi, "white"), linewidth=0)
    strip.set_ylim(0, 1)


def aoi_runs(t: Sequence[float], aois: Sequence[str]) -> dict[str, list[tuple[float, float]]]:
    """AOI -> its (start, length) runs: each frame's AOI from its time to the next frame's,
    at most :data:`MAX_FRAME_GAP` median frame periods (the last frame: one period), and
    frames of one AOI in a row joined into one run."""
    period = statistics.median([b - a for a, b in itertools.pairwise(t)] or [0.1])
    runs: dict[str, list[tuple[float, float]]] = {}
    for i, (start, aoi) in enumerate(zip(t, aois, strict=True)):
        following = t[i + 1] if i + 1 < len(t) else start + period
        end = min(following, start + MAX_FRAME_GAP * period)
        spans = runs.setdefault(aoi, [])
        if spans and math.isclose(sum(spans[-1]), start):
            spans[-1] = (spans[-1][0], end - spans[-1][0])  # the same AOI goes on
        else:
            spans.append((start, end - start))
    return runs


def save_figure(figure: Any, path: Path) -> Path:
    """Lay ``figure`` out, write it as a PNG (``0600``, as every report file) and free it."""
    import matplotlib.pyplot as plt

    if figure.get_layout_engine() is None:
        figure.tight_layout()
    with private_output(path) as stream:
        figure.savefig(stream, format="png", dpi=DPI)
    plt.close(figure)
    return path
