"""Traces and configurations made in a line."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gazed.config import Config, load_config
from gazed.record.trace import parse_trace
from gazed.study.replay import replay_trace


def aoi_trace(*pairs: tuple[float, str]) -> list[str]:
    """The lines of a ``t,aoi`` trace."""
    return ["t,aoi", *(f"{t},{aoi}" for t, aoi in pairs)]


def replay_lines(
    lines: Sequence[str], *overrides: str, pages: int = 7, transition_s: float | None = None
) -> list[dict[str, Any]]:
    """Replay trace lines with overrides; the timeline without samples."""
    config = load_config(overrides=overrides)
    transitions = None if transition_s is None else round(transition_s * 1e6)
    result = replay_trace(
        parse_trace(lines, "test"), config, pages=pages, transitions_us=transitions
    )
    return [e for e in result.timeline if e["event"] != "sample"]


def config(*overrides: str) -> Config:
    """The built-in configuration with ``--set`` overrides."""
    return load_config(overrides=overrides)
