"""``gazed detect``: the detection core as a sidecar, JSON lines in and out (docs/detect.md)."""

from __future__ import annotations

import argparse
import sys

import structlog

from gazed.cli.options import Subparsers, config_options
from gazed.config import load_config
from gazed.detect.sidecar import MAX_LINE_BYTES, Sidecar
from gazed.errors import EXIT_OK

log = structlog.get_logger("gazed.detect")


def register(commands: Subparsers) -> None:
    """Add ``gazed detect``."""
    detect = commands.add_parser(
        "detect",
        help="the detector as a sidecar: JSON lines on stdin, one reply line each on stdout",
        description="Read JSON lines on stdin (session, say, anchors, page, frame: "
        "docs/detect.md) and answer each with exactly one JSON line on stdout, flushed "
        "before the next line is read; a frame's reply carries the detector's state, label "
        "and any page advance. Logs go to stderr. End of input ends it, with exit code 0.",
    )
    config_options(detect)
    detect.set_defaults(handler=_detect)


def _detect(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    sidecar = Sidecar(config)
    read = sys.stdin.buffer.readline
    out = sys.stdout.buffer
    write, flush = out.write, out.flush
    log.info("detect ready", detector=config.detector.kind)
    lines = sessions = 0
    while line := read(MAX_LINE_BYTES + 1):
        if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
            # Too long: answered from what was read; the rest is read and thrown away in
            # pieces, so a line of any length costs no more memory than that.
            rest = line
            while rest and not rest.endswith(b"\n"):
                rest = read(MAX_LINE_BYTES)
        write(sidecar.answer(line).encode() + b"\n")
        flush()  # lockstep: the reply is out before the next line is read
        lines += 1
        if sidecar.sessions != sessions:
            sessions = sidecar.sessions
            log.info("session", participant=sidecar.participant)
    log.info("detect done", lines=lines, sessions=sessions)
    return EXIT_OK
