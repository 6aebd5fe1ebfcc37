"""Structured logs: JSON lines for journald and files, a console renderer on a terminal."""

from __future__ import annotations

import logging
import sys
from typing import TextIO

import structlog


def configure_logging(
    level: str = "info", *, json_output: bool | None = None, stream: TextIO | None = None
) -> None:
    """Send structlog's output to ``stream`` (stderr), as JSON unless it is a terminal."""
    out = stream if stream is not None else sys.stderr
    as_json = not out.isatty() if json_output is None else json_output
    renderer: structlog.typing.Processor = (
        structlog.processors.JSONRenderer() if as_json else structlog.dev.ConsoleRenderer()
    )
    structlog.configure(
        processors=[
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(
            logging.getLevelNamesMapping()[level.upper()]
        ),
        logger_factory=structlog.PrintLoggerFactory(file=out),
        cache_logger_on_first_use=False,
    )


def worth_logging(count: int) -> bool:
    """Whether the ``count``-th of a repeated event (a refusal, a failed write) is logged:
    the 1st, 2nd, 4th, 8th..., so that a flood cannot flood the journal too."""
    return count & (count - 1) == 0
