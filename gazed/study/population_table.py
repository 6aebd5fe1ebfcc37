"""``gazed simulate --population``'s report as a readable table (the figures are
:mod:`gazed.study.population`'s)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from gazed.study.population import KINDS


def format_report(report: dict[str, Any]) -> str:
    """The report as a readable table; over several draws, each target figure with its
    range over the draws."""
    pops, seeds, first = report["populations"], report["seeds"], report["seed"]
    drawn = f"seed {first}"
    if seeds > 1:
        drawn = f"{seeds} draws of {report['participants']}, seeds {first} to {first + seeds - 1}"
    lines = [
        f"{report['participants'] * seeds} simulated participants ({drawn}), "
        f"{report['pages']} pages, robot speech {report['speech_s']:g} s before each page"
        + ("" if report["bias_scale"] == 1 else f", biases x {report['bias_scale']:g}")
        + (", a calibration check first" if report.get("check") else ""),
        "",
        f"{'':30}{'biased':>20}{'without bias':>20}",
        f"{'':30}{'paper':>10}{'adaptive':>10}{'paper':>10}{'adaptive':>10}",
    ]
    early, late = report["accept_s"]
    rows: list[tuple[str, str, Callable[[Any], str]]] = [
        ("success (turns by gaze)", "success", _percent),
        ("  median participant", "success_median", _percent),
        (f"timing accuracy [{early:+g}, {late:+g}] s", "timing_accuracy", _percent),
        (f"premature (> {report['premature_s']:g} s early)", "premature_rate", _percent),
        ("  of which by gaze", "premature_gaze_rate", _percent),
        ("mean latency", "mean_latency_s", _seconds),
        ("turns", "turns", str),
    ]
    for label, key, show in rows:
        cells = [show(pops[name][kind][key]) for name in ("biased", "unbiased") for kind in KINDS]
        lines.append(f"{label:30}" + "".join(f"{c:>10}" for c in cells))
    t, spread = report["targets"], report["spread"]

    def target(key: str, percent: bool) -> str:
        """A target figure, and over several draws its smallest and largest."""

        def number(value: float) -> str:
            return f"{100 * value:.1f}" if percent else f"{value:+.1f}"

        unit = " %" if percent else " points"
        value = t[key]
        text = "-" if value is None else number(value) + unit
        if seeds > 1 and spread[key] is not None:
            low, high = spread[key]
            text += f" (draws {number(low)} to {number(high)}{unit})"
        return text

    lines += [
        "",
        f"bias costs the paper {target('bias_costs_paper', True)} of its successful turns",
        f"adaptive on the biased population reaches {target('adaptive_recovers', True)} "
        "of the paper's success without bias",
        "without bias, adaptive minus paper: "
        f"{target('unbiased_adaptive_minus_paper_points', False)}",
        "premature advances, adaptive minus paper, biased: "
        f"{target('premature_biased_adaptive_minus_paper_points', False)}",
        "premature advances, adaptive minus paper, without bias: "
        f"{target('premature_unbiased_adaptive_minus_paper_points', False)}",
        "participants with fewer gaze turns under adaptive than paper: "
        f"{report['adaptive_worse']['biased']} biased, "
        f"{report['adaptive_worse']['unbiased']} without bias",
        "",
        f"{'biased population, success by group':40}{'n':>6}{'paper':>10}{'adaptive':>10}",
    ]
    for trait, figures in report["groups"].items():
        lines.append(
            f"{trait:40}{figures['participants']:>6}"
            f"{_percent(figures['paper']):>10}{_percent(figures['adaptive']):>10}"
        )
    return "\n".join(lines) + "\n"


def _percent(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.1f} %"


def _seconds(value: float | None) -> str:
    return "-" if value is None else f"{value:+.2f} s"
