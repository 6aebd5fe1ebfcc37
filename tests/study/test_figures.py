"""The report's figures as drawn: the success figure's dots, lines and range, the heatmap's
outlines, the timelines' shared range, legend, AOI strip and ground truth, and the shadow
detector's name on a button session's labels. Each figure is looked at as matplotlib drew
it, just before it is written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("matplotlib", reason="gazed report needs matplotlib (gazed[report])")

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PathCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.text import Text

from gazed.record.reader import read_recording
from gazed.study import figures, timelines
from gazed.study.figures import rate_limits, swarm_slots
from gazed.study.timelines import STRIP_COLOURS, aoi_runs
from tests.support.cli import run_cli
from tests.support.recordings import simulated_by_cli

WHITE = to_rgba("white")


@pytest.fixture
def drawn(monkeypatch: pytest.MonkeyPatch) -> dict[str, Figure]:
    """File name -> the figure written to it, kept (the real saving still happens)."""
    kept: dict[str, Figure] = {}
    save = timelines.save_figure

    def keep(figure: Figure, path: Path) -> Path:
        kept[path.name] = figure
        return save(figure, path)

    monkeypatch.setattr(timelines, "save_figure", keep)
    monkeypatch.setattr(figures, "save_figure", keep)
    return kept


def _study(root: Path) -> Path:
    """Two participants in both conditions; p02's bias moves their angles elsewhere."""
    study = root / "study"
    for participant, seed, knobs in (("p01", 1, []), ("p02", 2, ["--bias-pitch-deg", "9"])):
        for condition in ("gaze", "button"):
            simulated_by_cli(study, participant, condition, seed, 4, *knobs)
    return study


def _texts(figure: Figure) -> list[str]:
    return [t.get_text() for t in figure.findobj(Text)]


def test_the_figures_as_drawn(tmp_path: Path, drawn: dict[str, Figure]) -> None:
    study = _study(tmp_path)
    result = run_cli("report", study, "--out", tmp_path / "out")
    assert result.code == 0, result.err
    assert "button: 2 participants, the shadow detector's success rate mean" in result.out

    success = drawn["success_per_participant.png"].axes[0]
    low, high = success.get_ylim()
    dots = [c for c in success.collections if isinstance(c, PathCollection)]
    assert len(dots) == 2  # one set of dots per condition, and no mean marker
    points = [(float(x), float(y)) for c in dots for x, y in np.asarray(c.get_offsets())]
    assert len(set(points)) == len(points)  # no dot on another
    rates = [y for _, y in points]
    assert 0 <= low <= min(rates)
    assert max(rates) <= high <= 100
    assert high - low < 100  # fitted to the rates, not the whole 0 to 100
    assert "button\n(shadow detector)" in [t.get_text() for t in success.get_xticklabels()]

    heatmap = drawn["gaze_heatmap.png"].axes[0]
    outlines = [p for p in heatmap.patches if isinstance(p, Rectangle)]
    assert len(outlines) == 2
    for outline in outlines:
        assert outline.get_edgecolor() == WHITE
        assert outline.get_path_effects()  # the dark edge under the white line
    assert {"tablet", "face"} <= set(_texts(drawn["gaze_heatmap.png"]))

    names = sorted(n for n in drawn if n.startswith("timeline_"))
    assert len(names) == 4
    ranges = set()
    for name in names:
        figure = drawn[name]
        axes, strip = figure.axes
        ranges.add(axes.get_ylim())
        legend = axes.get_legend()
        assert legend is not None
        assert legend.get_window_extent().x0 >= axes.get_window_extent().x1
        colours = {
            to_rgba(np.asarray(c.get_facecolor())[0])
            for c in strip.collections
            if isinstance(c, PolyCollection)
        }
        assert colours <= {to_rgba(c) for c in STRIP_COLOURS.values()}
        assert to_rgba(STRIP_COLOURS["tablet"]) in colours
        session = name.removeprefix("timeline_").removesuffix(".png")
        truth = read_recording(study / session).ground_truth()
        marks = [line for line in axes.get_lines() if line.get_linestyle() == "--"]
        assert len(truth) == 4
        assert len(marks) == len(truth)
        numbers = [t.get_text() for t in axes.texts if t.get_text() in {"1", "2", "3", "4"}]
        assert numbers == [str(page) for page in truth]
        shadow = "(shadow detector)" in " ".join(_texts(figure))
        assert shadow is ("-button-" in name)
    assert len(ranges) == 1  # one range of degrees for every timeline


def test_the_dots_of_equal_rates_sit_side_by_side() -> None:
    rates = [50.0, 100.0, 100.0, 100.0, 83.3, 100.0, 83.4]
    slots = swarm_slots(rates, close=3.0)
    assert slots == [0, 0, 1, -1, 0, 2, 1]
    placed = list(zip(rates, slots, strict=True))
    for i, (rate, slot) in enumerate(placed):
        for other, other_slot in placed[i + 1 :]:
            assert abs(rate - other) >= 3.0 or slot != other_slot
    assert swarm_slots(rates, close=3.0) == slots  # the same figure every time


@pytest.mark.parametrize(
    ("rates", "expected"),
    [
        ([100.0, 100.0], (95.0, 100.0)),
        ([0.0, 20.0], (0.0, 25.0)),
        ([40.0, 90.0], (35.0, 95.0)),
        ([0.0, 100.0], (0.0, 100.0)),
    ],
)
def test_the_rate_axis_shows_the_rates_within_0_to_100(
    rates: list[float], expected: tuple[float, float]
) -> None:
    assert rate_limits(rates) == pytest.approx(expected)


def test_aoi_runs_join_frames_and_leave_long_gaps_blank() -> None:
    t = [0.0, 0.1, 0.2, 0.3, 0.4, 1.4, 1.5]
    aois = ["tablet", "tablet", "face", "none", "tablet", "tablet", "elsewhere"]
    runs = {
        aoi: [round(x, 6) for span in spans for x in span]
        for aoi, spans in aoi_runs(t, aois).items()
    }
    assert runs == {
        "tablet": [0.0, 0.2, 0.4, 0.25, 1.4, 0.1],
        "face": [0.2, 0.1],
        "none": [0.3, 0.1],
        "elsewhere": [1.5, 0.1],
    }


def test_a_dollar_in_a_participants_id_is_drawn_as_text(tmp_path: Path) -> None:
    # Recorded text in a title: matplotlib would read "$...$" as a formula, and fail on it.
    study = tmp_path / "study"
    made = run_cli("simulate", "--recording", study, "--participant", "p$\\frac{$", "--pages", "2")
    assert made.code == 0, made.err
    result = run_cli("report", study, "--out", tmp_path / "out")
    assert result.code == 0, result.err


def test_a_timeline_names_only_what_it_draws_and_keeps_its_title_whole(
    tmp_path: Path, drawn: dict[str, Figure]
) -> None:
    study = tmp_path / "study"
    # A gaze session with no ground truth (its annotations gone), with a long participant id,
    # and a button session, whose presses are its truth.
    long_id = "participant-" + "x" * 300  # the folder's name is cut to 80, not the id
    made = run_cli("simulate", "--recording", study, "--participant", long_id, "--pages", "3")
    assert made.code == 0, made.err
    (untruthful,) = study.iterdir()
    (untruthful / "annotations.csv").unlink()
    simulated_by_cli(study, "p02", "button", 4, 3)
    result = run_cli("report", study, "--out", tmp_path / "out")
    assert result.code == 0, result.err
    lonely = timelines.timeline_name(read_recording(untruthful).session)
    timelines_drawn = {n: f for n, f in drawn.items() if n.startswith("timeline_")}
    assert len(timelines_drawn) == 2
    for name, figure in timelines_drawn.items():
        axes, strip = figure.axes
        legend = axes.get_legend()
        assert legend is not None
        labels = [t.get_text() for t in legend.get_texts()]
        marks = [line for line in axes.get_lines() if line.get_linestyle() == "--"]
        assert ("ground truth (page)" in labels) is (name != lonely)
        assert bool(marks) is (name != lonely)
        strip_colours = {
            to_rgba(np.asarray(c.get_facecolor())[0])
            for c in strip.collections
            if isinstance(c, PolyCollection)
        }
        named = {
            to_rgba(STRIP_COLOURS[label.removeprefix("AOI ")])
            for label in labels
            if label.startswith("AOI ")
        }
        assert named == strip_colours  # an AOI in the legend is one in the strip
        (title,) = [t for t in figure.findobj(Text) if t.get_text().startswith("simulated-")]
        renderer = FigureCanvasAgg(figure).get_renderer()  # type: ignore[no-untyped-call]
        box = title.get_window_extent(renderer)
        whole = figure.bbox
        assert whole.x0 <= box.x0 < box.x1 <= whole.x1
        assert whole.y0 <= box.y0 < box.y1 <= whole.y1
        if name == lonely:  # cut in its middle, both ends shown
            assert title.get_text().startswith("simulated-participant-xxx")
            assert "…" in title.get_text()
            assert title.get_text().endswith("xxx, gaze)")
