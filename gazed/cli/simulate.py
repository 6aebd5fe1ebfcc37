"""``gazed simulate``: a synthetic participant, in closed loop with the core, as a trace or a
recording; or a population of them with the paper's and the adaptive detector side by side
(``--population N``, docs/simulation.md)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
from pathlib import Path

import structlog

from gazed.cli.options import Subparsers, config_options, count, non_negative, pages, progress
from gazed.config import Config, load_config
from gazed.core.pages import Mode
from gazed.core.timebase import to_s
from gazed.errors import EXIT_OK, OutputError, OverwriteError, UsageError
from gazed.record.paths import inside, safe_name
from gazed.record.trace import format_angle_rows
from gazed.study.participant import Profile
from gazed.study.population import (
    MAX_PARTICIPANTS,
    MAX_SEEDS,
    POPULATION_SPEECH_S,
    SESSIONS_PER_MEMBER,
    population_report,
)
from gazed.study.population_table import format_report
from gazed.study.simulate import Camera, simulate_session

log = structlog.get_logger("gazed")


def register(commands: Subparsers) -> None:
    """Add ``gazed simulate``."""
    simulate = commands.add_parser(
        "simulate",
        help="write a synthetic participant's trace, or report on a simulated population",
        description="Simulate a participant in closed loop with the core and write the "
        "t,yaw,pitch trace of raw model angles (or a recording); with --population N, run "
        "N drawn participants with detector.kind paper and adaptive and report both side "
        "by side.",
    )
    simulate.add_argument(
        "--population",
        type=count(1, MAX_PARTICIPANTS),
        metavar="N",
        help="report on N simulated participants, biased and without bias, with both "
        "detector kinds (docs/simulation.md)",
    )
    simulate.add_argument(
        "--seeds",
        type=count(1, MAX_SEEDS),
        metavar="K",
        help="--population: K draws of N, from --seed, --seed + 1, ...: the report pools "
        "them and gives each target figure's range over the draws (default 1)",
    )
    simulate.add_argument(
        "--bias-scale",
        type=non_negative,
        metavar="X",
        help="--population: multiply every drawn bias by X (default 1; 0: no bias at all; "
        "larger: a population the bias costs more)",
    )
    simulate.add_argument(
        "--json", action="store_true", help="--population: the report as one JSON object"
    )
    simulate.add_argument("--out", help="output CSV trace, or - for stdout")
    simulate.add_argument(
        "--recording",
        type=Path,
        help="also (or instead) write the session as a recording in this folder, with its "
        "ground truth (annotations.csv), for replay, tune and report; it is named "
        "simulated-<participant>-<condition>-seed<seed>",
    )
    simulate.add_argument(
        "--participant", help="--recording: the participant id (default: the session's name)"
    )
    simulate.add_argument(
        "--condition",
        choices=[m.value for m in Mode],
        help="button: the participant presses the tablet button after reading (no timeout; "
        "default gaze)",
    )
    config_options(simulate)
    simulate.add_argument(
        "--check",
        action="store_true",
        help="start every session with the calibration check ([calibration] settle_s and "
        "collect_s at the robot's eyes, then at the tablet's dot); one session needs "
        "--recording, which keeps the check's anchors (a trace cannot)",
    )
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    simulate.add_argument("--pages", type=pages, default=7, help="pages (default 7)")
    simulate.add_argument(
        "--speech-s",
        type=non_negative,
        help="the robot speaks this long before every page, which is shown when it ends "
        f"(replaces scenario.transition_s; default 0, with --population {POPULATION_SPEECH_S:g})",
    )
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
    # The participant's knobs default to None, so that --population can refuse them.
    for flag, default, text in knobs:
        simulate.add_argument(flag, type=non_negative, help=f"{text} ({default:g})")
    for flag, text in (("--bias-yaw-deg", "yaw"), ("--bias-pitch-deg", "pitch")):
        simulate.add_argument(flag, type=float, help=f"constant {text} error, deg (0)")
    shares: list[tuple[str, float, str]] = [
        ("--lookback-share", defaults_p.lookback_share, "share of pages with a look back"),
        ("--speech-tablet", defaults_p.speech_tablet, "share of speeches spent reading on"),
        ("--speech-away", defaults_p.speech_away, "share of speeches spent looking away"),
        (
            "--elsewhere-share",
            defaults_p.elsewhere_share,
            "share of pages given up for a look at someone else, held until the page changes",
        ),
    ]
    for flag, default, text in shares:
        simulate.add_argument(flag, type=non_negative, help=f"{text} ({default:g})")
    simulate.add_argument(
        "--never-looks-back",
        action="store_true",
        default=None,
        help="a reader who never looks at the face",
    )
    simulate.set_defaults(handler=_simulate)


SINGLE_ONLY = ("out", "recording", "participant", "condition")
"""The options of one participant's session, besides the profile's and camera's knobs."""


def _simulate(args: argparse.Namespace) -> int:
    config = load_config(args.config, args.overrides)
    if args.population is not None:
        return _population(args, config)
    alone = {"--json": args.json or None, "--seeds": args.seeds, "--bias-scale": args.bias_scale}
    for flag, value in alone.items():
        if value is not None:
            raise UsageError(f"{flag} goes with --population N")
    if args.out is None and args.recording is None:
        raise UsageError("gazed simulate needs --out FILE, --recording DIR, or both")
    if args.check and args.recording is None:
        raise UsageError(
            "--check needs --recording DIR: a trace has no room for the check's anchors, "
            "and a replay of it alone would not be the session"
        )
    condition = Mode(args.condition or Mode.GAZE.value)
    try:
        profile, camera = _participant(args)
        session = simulate_session(
            config,
            profile=profile,
            camera=camera,
            seed=args.seed,
            pages=args.pages,
            condition=condition,
            speech_s=args.speech_s or 0.0,
            check=args.check,
        )
    except ValueError as why:
        raise UsageError(str(why)) from None
    rows = session.rows
    if args.recording is not None:
        from gazed.record.offline import write_recording

        name = _session_name(args.participant, condition, args.seed)
        if inside(args.recording, name).exists():
            raise OverwriteError(
                f"--recording {args.recording}: {name} exists already (a session is named "
                "by --participant, --condition and --seed: change one of them)"
            )
        folder = write_recording(
            args.recording,
            name,
            config,
            session,
            participant=args.participant or name,
            pages=args.pages,
            condition=condition,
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


def _session_name(participant: str | None, condition: Mode, seed: int) -> str:
    """The recording's name: ``simulated-<participant>-<condition>-seed<seed>``, so that a
    study's participants, conditions and seeds go into one folder side by side; without a
    participant ``simulated-<condition>-seed<seed>`` (the name is then the participant's
    id). The participant's id is made safe for a folder name."""
    who = "" if participant is None else f"{safe_name(participant)}-"
    return f"simulated-{who}{condition.value}-seed{seed}"


def _participant(args: argparse.Namespace) -> tuple[Profile, Camera]:
    """The one participant the options describe, the defaults where not given."""
    given = {name: value for name, value in vars(args).items() if value is not None}
    profile_keys = {f.name for f in dataclasses.fields(Profile)}
    camera_keys = {f.name for f in dataclasses.fields(Camera)}
    profile = Profile(**{k: v for k, v in given.items() if k in profile_keys})
    camera = Camera(**{k: v for k, v in given.items() if k in camera_keys})
    return profile, camera


def _population(args: argparse.Namespace, config: Config) -> int:
    """``--population N``: the side-by-side report on stdout."""
    knobs = {f.name for f in dataclasses.fields(Profile)} | {
        f.name for f in dataclasses.fields(Camera)
    }
    given = sorted(
        "--" + name.replace("_", "-")
        for name, value in vars(args).items()
        if value is not None and (name in knobs or name in SINGLE_ONLY)
    )
    if given:
        raise UsageError(
            f"--population draws its participants and reports on stdout: {', '.join(given)} "
            "describe one participant's session (allowed: --seed, --seeds, --bias-scale, "
            "--pages, --speech-s, --check, --json, --config, --set)"
        )
    speech_s = POPULATION_SPEECH_S if args.speech_s is None else args.speech_s
    seeds = args.seeds or 1
    total = SESSIONS_PER_MEMBER * args.population * seeds
    try:
        with progress(total, "sessions", quiet=args.json) as bar:
            report = population_report(
                config,
                args.population,
                seed=args.seed,
                seeds=seeds,
                bias_scale=1.0 if args.bias_scale is None else args.bias_scale,
                pages=args.pages,
                speech_s=speech_s,
                check=args.check,
                progress=bar,
            )
    except ValueError as why:
        raise UsageError(str(why)) from None
    sys.stdout.write(json.dumps(report) + "\n" if args.json else format_report(report))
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
