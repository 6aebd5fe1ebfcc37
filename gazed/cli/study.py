"""``gazed analyze`` and ``gazed report``: a session's video into a recording, recordings into
figures and tables."""

from __future__ import annotations

import argparse
from pathlib import Path

from gazed.cli.options import (
    Subparsers,
    config_options,
    positive,
    progress,
)
from gazed.config import load_config
from gazed.core.pages import Mode
from gazed.core.timebase import to_us
from gazed.errors import EXIT_OK, MissingFileError, OverwriteError, RecordingError, UsageError


def register(commands: Subparsers) -> None:
    """Add ``gazed analyze`` and ``gazed report``."""
    analyze = commands.add_parser(
        "analyze",
        help="run the vision path over a session's video or frames, write a recording",
        description="Estimate gaze on every frame of a video (or of a recording's frames/), "
        "run the core with the pages of a session's recording (shown times, transitions, "
        "presses), and write a new recording for replay, tune and report.",
    )
    analyze.add_argument("source", type=Path, help="a video file, or a recording with frames/")
    analyze.add_argument("--out", type=Path, required=True, help="the folder to write into")
    analyze.add_argument(
        "--pages-from", type=Path, help="the session's recording (default: SOURCE)"
    )
    analyze.add_argument(
        "--start-s",
        type=float,
        help="a video: the frame clock time of its first frame (default: the session's first)",
    )
    config_options(analyze)
    analyze.set_defaults(handler=_analyze)

    report = commands.add_parser(
        "report",
        help="the paper's figures, an HTML page and tidy CSV files for recordings",
        description="Write PNG figures (success per participant, page durations, gaze "
        "allocation, a gaze heatmap on the robot plane, one timeline per session), "
        "index.html with the numbers, samples.csv and pages.csv. Needs matplotlib: pip "
        "install 'gazed[report]'.",
    )
    report.add_argument("recordings", nargs="+", type=Path, help="recordings or folders of them")
    report.add_argument("--out", type=Path, required=True, help="the folder to write")
    report.add_argument("--annotations", type=Path, help="a folder of <session>.csv ground truths")
    report.add_argument(
        "--exclude-slow-button",
        action="store_true",
        help="the paper's rule: leave out button trials over --slow-s and their gaze pairs",
    )
    report.add_argument("--slow-s", type=positive, default=10.0, help="the rule's limit (10)")
    report.set_defaults(handler=_report)


def _analyze(args: argparse.Namespace) -> int:
    from gazed.record.paths import inside
    from gazed.record.reader import is_recording, read_recording
    from gazed.study.analyze import (
        Skipped,
        analysed_name,
        analyze,
        frame_total,
        recorded_frames,
        start_of,
        video_frames,
    )
    from gazed.vision.estimator import estimator_from_config

    source_is_recording = is_recording(args.source)
    pages_path = args.pages_from or (args.source if source_is_recording else None)
    if pages_path is None:
        raise UsageError("--pages-from: a video needs the recording of its session (the pages)")
    pages_from = read_recording(pages_path)
    if args.config is not None:
        config = load_config(args.config, args.overrides)
    else:
        config = pages_from.config(args.overrides)
    estimator = estimator_from_config(config)
    skipped = Skipped() if source_is_recording else None
    if skipped is not None:
        frames = recorded_frames(read_recording(args.source), skipped)
    elif args.source.is_file():
        start = start_of(pages_from) if args.start_s is None else to_us(args.start_s)
        frames = video_frames(args.source, start)
    else:
        kind = RecordingError if args.source.exists() else MissingFileError
        raise kind(f"{args.source}: neither a video file nor a recording")
    name = analysed_name(pages_from)
    if inside(args.out, name).exists():
        raise OverwriteError(f"--out {args.out}: {name} exists already")
    with progress(frame_total(args.source), "frames") as bar:
        folder = analyze(
            frames,
            pages_from,
            config=config,
            estimator=estimator,
            out=args.out,
            name=name,
            progress=bar,
            skipped=skipped,
        )
    print(f"recording written: {folder}")
    if skipped is not None:
        print(skipped.summary())
    return EXIT_OK


def _report(args: argparse.Namespace) -> int:
    from gazed.record.paths import inside, safe_name
    from gazed.record.reader import read_recording, recording_folders
    from gazed.study.report import build_report
    from gazed.study.tables import counted_participants, headline

    folders = recording_folders(args.recordings)
    recordings = []
    with progress(len(folders), "recordings read") as bar:
        for done, folder in enumerate(folders, start=1):
            recordings.append(read_recording(folder))
            bar(done)
    truth = {}
    for r in recordings:
        # The session's name is recorded text: it names a file of --annotations only.
        own = (
            None
            if args.annotations is None
            else inside(args.annotations, f"{safe_name(r.session)}.csv")
        )
        truth[r.session] = r.ground_truth(own if own is not None and own.is_file() else None)
    with progress(len(recordings), "timelines drawn") as bar:
        report = build_report(
            recordings,
            args.out,
            exclude_slow_button=args.exclude_slow_button,
            slow_s=args.slow_s,
            truth=truth,
            progress=bar,
        )
    print(headline(report.sessions))
    for condition, rates in report.per_participant.items():
        values = list(rates.values())
        whose = "the shadow detector's " if condition is Mode.BUTTON else ""
        print(
            f"{condition}: {counted_participants(condition, report.sessions, rates)}, "
            f"{whose}success rate mean {100 * sum(values) / len(values):.1f} %"
        )
    print(f"{len(report.files)} files in {report.folder}; open {report.folder / 'index.html'}")
    return EXIT_OK
