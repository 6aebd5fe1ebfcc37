"""``gazed simulate``: a synthetic participant, in closed loop with the core, as a trace or a
recording."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import structlog

from gazed.cli.options import Subparsers, config_options, non_negative, pages
from gazed.config import load_config
from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.errors import EXIT_OK, OutputError, OverwriteError, UsageError
from gazed.record.trace import format_angle_rows
from gazed.study.participant import Profile
from gazed.study.simulate import Camera, simulate_session

log = structlog.get_logger("gazed")


def register(commands: Subparsers) -> None:
    """Add ``gazed simulate``."""
    simulate = commands.add_parser(
        "simulate",
        help="write a synthetic participant's trace",
        description="Simulate a participant in closed loop with the core and write the "
        "t,yaw,pitch trace of raw model angles.",
    )
    simulate.add_argument("--out", help="output CSV trace, or - for stdout")
    simulate.add_argument(
        "--recording",
        type=Path,
        help="also (or instead) write the session as a recording in this folder, with its "
        "ground truth (annotations.csv), for replay and tune",
    )
    simulate.add_argument("--participant", default="", help="--recording: the participant id")
    simulate.add_argument(
        "--condition",
        choices=[m.value for m in Mode],
        default=Mode.GAZE.value,
        help="button: the participant presses the tablet button after reading (no timeout)",
    )
    config_options(simulate)
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    simulate.add_argument("--pages", type=pages, default=7, help="pages (default 7)")
    defaults_p, defaults_c = Profile(), Camera()
    knobs: list[tuple[str, float, str]] = [
        ("--reading-s", defaults_p.reading_s, "mean reading time per page, s"),
        ("--reading-sd-s", defaults_p.reading_sd_s, "spread of the reading time, s"),
        ("--reaction-s", defaults_p.reaction_s, "page shown to eyes on the tablet, s"),
        ("--lookback-s", defaults_p.lookback_s, "length of a look back at the face, s"),
        ("--reread-s", defaults_p.reread_s, "reading on after a look back, s"),
        ("--noise-deg", defaults_p.noise_deg, "model error per frame and angle (sd), deg"),
        ("--glance-rate-hz", defaults_p.glance_rate_hz, "glances elsewhere while reading, 1/s"),
        ("--rate-hz", defaults_c.rate_hz, "camera frame rate, Hz"),
        ("--jitter-ms", defaults_c.jitter_ms, "capture time jitter (sd), ms"),
        ("--drop", defaults_c.drop, "probability that a frame is lost"),
        ("--face-loss", defaults_c.face_loss, "probability per frame that face loss starts"),
        ("--face-loss-s", defaults_c.face_loss_s, "length of a face loss, s"),
    ]
    for flag, default, text in knobs:
        simulate.add_argument(
            flag, type=non_negative, default=default, help=f"{text} ({default:g})"
        )
    for flag, text in (("--bias-yaw-deg", "yaw"), ("--bias-pitch-deg", "pitch")):
        simulate.add_argument(flag, type=float, default=0.0, help=f"constant {text} error, deg")
    simulate.add_argument(
        "--never-looks-back", action="store_true", help="a reader who never looks at the face"
    )
    simulate.set_defaults(handler=_simulate)


def _simulate(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    if args.out is None and args.recording is None:
        raise UsageError("gazed simulate needs --out FILE, --recording DIR, or both")
    try:
        profile = Profile(
            reading_s=args.reading_s,
            reading_sd_s=args.reading_sd_s,
            reaction_s=args.reaction_s,
            lookback_s=args.lookback_s,
            reread_s=args.reread_s,
            noise_deg=args.noise_deg,
            bias_yaw_deg=args.bias_yaw_deg,
            bias_pitch_deg=args.bias_pitch_deg,
            glance_rate_hz=args.glance_rate_hz,
            never_looks_back=args.never_looks_back,
        )
        camera = Camera(
            rate_hz=args.rate_hz,
            jitter_ms=args.jitter_ms,
            drop=args.drop,
            face_loss=args.face_loss,
            face_loss_s=args.face_loss_s,
        )
    except ValueError as why:
        raise UsageError(str(why)) from None
    session = simulate_session(
        config,
        profile=profile,
        camera=camera,
        seed=args.seed,
        pages=args.pages,
        condition=Mode(args.condition),
    )
    rows = session.rows
    if args.recording is not None:
        from gazed.record.offline import write_recording

        name = f"simulated-{args.condition}-seed{args.seed}"
        if (args.recording / name).exists():
            raise OverwriteError(f"--recording {args.recording}: {name} exists already")
        folder = write_recording(
            args.recording,
            name,
            config,
            session,
            participant=args.participant or name,
            pages=args.pages,
            condition=Mode(args.condition),
        )
        log.info("recording written", path=str(folder), frames=len(rows))
        if args.out is None:
            return EXIT_OK
    text = "".join(format_angle_rows(rows))
    if args.out == "-":
        sys.stdout.write(text)
        return EXIT_OK
    try:
        _write_atomically(Path(args.out), text)
    except OSError as why:
        raise OutputError(f"--out {args.out}: cannot write the trace: {why.strerror}") from None
    log.info("trace written", path=args.out, frames=len(rows), seconds=to_s(rows[-1].t_us))
    return EXIT_OK


def _write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a crash never leaves half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as handle:
            handle.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
