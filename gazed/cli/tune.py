"""``gazed tune``: search N, W_e, W_d, tau_e, tau_d over recordings, against their truth
(and, with ``detector.kind = "adaptive"``, the adaptive detector's own parameters)."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import structlog

from gazed.cli.options import (
    Progress,
    Subparsers,
    count,
    non_negative,
    progress,
    value_list,
)
from gazed.core.timebase import to_us
from gazed.errors import EXIT_OK, RecordingError, UsageError
from gazed.study.tuning import ADAPTIVE, PAPER_N, PAPER_W_S, Score, Session

log = structlog.get_logger("gazed")

_LABELS = {
    "sigma_deg": "sigma",
    "bias_sd_deg": "bias",
    "tablet_span_s": "span",
    "face_lag_s": "lag",
    "tablet_from_s": "from",
    "min_offset_deg": "dead",
}
"""Column headers of the adaptive parameters in the ranked table."""


def _option(key: str) -> str:
    return "--" + key.replace("_", "-")


def register(commands: Subparsers) -> None:
    """Add ``gazed tune``."""
    tune = commands.add_parser(
        "tune",
        help="search N, W_e, W_d, tau_e, tau_d over recordings",
        description="Score parameter points by the timing-aware accuracy (algorithm.md 9) "
        "against each recording's ground truth (its annotations.csv, annotations given with "
        "--annotations DIR/<session>.csv, or the presses of a button session), ties broken "
        "by the lower mean absolute latency. The paper's grid by default; --trials K adds a "
        "Bayesian search (optuna). Prints a ranked table, leave-one-participant-out, and "
        "the best point as a TOML snippet. Recordings whose configuration (with --set) has "
        'detector.kind = "adaptive" are scored exactly, a replay per point and session, and '
        "the adaptive parameters join the search.",
    )
    tune.add_argument(
        "recordings", nargs="+", type=Path, help="recording folders, or folders of them"
    )
    tune.add_argument("--annotations", type=Path, help="a folder of <session>.csv ground truths")
    tune.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key of every recording's configuration with a TOML literal, e.g. "
        'detector.kind="adaptive" (repeatable)',
    )
    tune.add_argument(
        "--n", type=value_list(int), default=list(PAPER_N), help="N values (1,3,5,10,15)"
    )
    tune.add_argument(
        "--w-e", type=value_list(float), default=list(PAPER_W_S), help="W_e values, s"
    )
    tune.add_argument(
        "--w-d", type=value_list(float), default=list(PAPER_W_S), help="W_d values, s"
    )
    thresholds = value_list(float, zero=True)
    tune.add_argument("--tau-e", type=thresholds, help="tau_e values (default: the recorded)")
    tune.add_argument("--tau-d", type=thresholds, help="tau_d values (default: the recorded)")
    for knob in ADAPTIVE:
        tune.add_argument(
            _option(knob.key),
            dest=knob.key,
            type=value_list(float, zero=knob.low == 0),
            help=f"adaptive.{knob.key} values (detector.kind = adaptive; default: the recorded)",
        )
    tune.add_argument("--early-s", type=non_negative, default=1.0, help="window before (1.0)")
    tune.add_argument("--late-s", type=non_negative, default=2.0, help="window after (2.0)")
    tune.add_argument("--top", type=count(1, 10_000), default=10, help="rows shown (10)")
    tune.add_argument("--trials", type=count(1, 100_000), help="Bayesian search trials (optuna)")
    tune.add_argument("--json", action="store_true", help="one JSON object instead of tables")
    tune.set_defaults(handler=_tune)


def _tune(args: argparse.Namespace) -> int:
    from gazed.record.annotations import read_annotations
    from gazed.record.reader import read_recording
    from gazed.study.search import grid, leave_one_participant_out, rank
    from gazed.study.tuning import detector_kind, session_of, tally_table

    if args.trials:
        from gazed.study.search import optuna_module

        optuna_module()  # refused now, not after the grid
    from gazed.record.reader import recording_folders

    folders = recording_folders(args.recordings)
    sessions = []
    for folder in folders:
        recording = read_recording(folder)
        own = None if args.annotations is None else args.annotations / f"{recording.session}.csv"
        truth = read_annotations(own) if own and own.is_file() else None
        session = session_of(recording, truth, args.overrides)
        if not session.truth_us:
            log.warning("no ground truth: not scored", recording=str(folder))
            continue
        sessions.append(session)
    if not sessions:
        raise RecordingError(
            "no recording has a ground truth (annotations.csv, --annotations, the "
            "experimenter's marks, or button presses)"
        )
    exact = detector_kind(sessions) == "adaptive"
    given = [_option(k.key) for k in ADAPTIVE if getattr(args, k.key) is not None]
    if given and not exact:
        raise UsageError(
            f"{', '.join(given)}: parameters of detector.kind = adaptive, and these recordings "
            "use paper (tune them as adaptive with --set detector.kind=adaptive)"
        )
    detector = sessions[0].config.detector
    if any(not 0 <= tau <= 1 for tau in [*(args.tau_e or []), *(args.tau_d or [])]):
        raise UsageError("--tau-e, --tau-d: thresholds must be in [0, 1]")
    points = grid(
        args.n,
        args.w_e,
        args.w_d,
        args.tau_e or [detector.tau_e],
        args.tau_d or [detector.tau_d],
        adaptive=_adaptive_values(args, sessions[0]) if exact else None,
    )
    window = {"early_us": to_us(args.early_s), "late_us": to_us(args.late_s)}
    with progress(len(points), "points", quiet=args.json) as bar:
        table = tally_table(points, sessions, progress=_timed(bar, sessions, exact), **window)
    # Cross-validated on the grid alone: the Bayesian points were found with every
    # participant in view, so choosing among them would flatter the held-out scores.
    folds = leave_one_participant_out(dict(table), sessions)
    if args.trials:
        from gazed.study.search import bayesian

        with progress(args.trials, "trials", quiet=args.json) as bar:
            shown = _timed(bar, sessions, exact)
            table.update(bayesian(sessions, args.trials, progress=shown, **window))
    ranked = rank(table, range(len(sessions)))
    best = ranked[0]
    if args.json:
        print(
            json.dumps(
                {
                    "sessions": len(sessions),
                    "points": len(table),
                    "ranked": [_score_json(s) for s in ranked[: args.top]],
                    "leave_one_participant_out": [
                        {"participant": f.participant, **_score_json(f.held_out)} for f in folds
                    ],
                }
            )
        )
        return EXIT_OK
    print(
        f"{len(sessions)} sessions, {len(table)} points; acceptance window "
        f"[-{args.early_s:g} s, +{args.late_s:g} s]\n"
    )
    adaptive_header = "".join(f" {_LABELS[key]:>5}" for key, _ in best.params.adaptive)
    print(
        f"{'rank':>4}  {'N':>3} {'W_e':>5} {'W_d':>5} {'tau_e':>6} {'tau_d':>6}"
        f"{adaptive_header}  {'accuracy':>8}  {'on time':>9}  {'|latency|':>9}"
    )
    for i, s in enumerate(ranked[: args.top], start=1):
        p = s.params
        latency = "-" if s.mean_abs_latency_s is None else f"{s.mean_abs_latency_s:.3f} s"
        columns = "".join(f" {value:>5.3g}" for _, value in p.adaptive)
        print(
            f"{i:>4}  {p.n:>3} {p.w_e_s:>5g} {p.w_d_s:>5g} {p.tau_e:>6.3g} {p.tau_d:>6.3g}"
            f"{columns}  {100 * s.accuracy:>7.1f}%  {s.on_time:>4}/{s.evaluated:<4}  {latency:>9}"
        )
    if len(folds) > 1:
        held = sum(f.held_out.on_time for f in folds) / max(
            1, sum(f.held_out.evaluated for f in folds)
        )
        print(
            f"\nleave-one-participant-out: {100 * held:.1f} % on the held-out participants "
            f"(in-sample best: {100 * best.accuracy:.1f} %)"
        )
        for f in folds:
            p = f.chosen
            adaptive = "".join(f" {key}={value:.3g}" for key, value in p.adaptive)
            print(
                f"  {f.participant}: chosen N={p.n} W_e={p.w_e_s:g} W_d={p.w_d_s:g} "
                f"tau_e={p.tau_e:.3g} tau_d={p.tau_d:.3g}{adaptive}: "
                f"{100 * f.held_out.accuracy:.1f} % ({f.held_out.on_time}/{f.held_out.evaluated})"
            )
    print(f"\n{_snippet(best, len(table), len(sessions), exact)}")
    return EXIT_OK


def _snippet(best: Score, points: int, sessions: int, exact: bool) -> str:
    """The best point as TOML to paste into a configuration; an adaptive point names its
    kind (the recordings may have been made adaptive by --set) and its [adaptive] keys."""
    p = best.params
    kind = 'kind = "adaptive"\n' if exact else ""
    text = (
        f"# gazed tune: best of {points} points over {sessions} sessions, "
        f"accuracy {100 * best.accuracy:.1f} %\n[smoothing]\nwindow = {p.n}\n\n[detector]\n"
        f"{kind}w_e = {p.w_e_s!r}\nw_d = {p.w_d_s!r}\ntau_e = {p.tau_e!r}\ntau_d = {p.tau_d!r}"
    )
    if p.adaptive:
        text += "\n\n[adaptive]" + "".join(f"\n{key} = {value!r}" for key, value in p.adaptive)
    return text


def _adaptive_values(args: argparse.Namespace, session: Session) -> dict[str, list[float]]:
    """Each adaptive parameter's grid values: the given ones, checked as the configuration
    checks them, else the (first) recording's own single value."""
    from gazed.config.checks import Invalid, check_of
    from gazed.config.sections import section_keys

    keys = section_keys("adaptive")
    values: dict[str, list[float]] = {}
    for knob in ADAPTIVE:
        given: list[float] | None = getattr(args, knob.key)
        for value in given or []:
            try:
                check_of(keys[knob.key])(value)
            except Invalid as why:
                raise UsageError(f"{_option(knob.key)} {value:g}: {why}") from None
        values[knob.key] = given or [getattr(session.config.adaptive, knob.key)]
    return values


def _timed(bar: Progress, sessions: Sequence[Session], exact: bool) -> Callable[[int], None]:
    """The progress bar; on the exact path, first the cost measured on the first point."""
    if not exact:
        return bar
    started = time.monotonic()

    def show(done: int) -> None:
        if done == 1:
            each = time.monotonic() - started
            total = bar.total or 0
            bar.note(
                f"  adaptive detector: every point replays the {len(sessions)} sessions, "
                f"{each:.2f} s for the first: about {_duration(each * total)} for {total}"
            )
        bar(done)

    return show


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s" if seconds >= 10 else f"{seconds:.1f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _score_json(score: Score) -> dict[str, Any]:
    p = score.params
    return {
        "n": p.n,
        "w_e": p.w_e_s,
        "w_d": p.w_d_s,
        "tau_e": p.tau_e,
        "tau_d": p.tau_d,
        **dict(p.adaptive),
        "accuracy": score.accuracy,
        "on_time": score.on_time,
        "evaluated": score.evaluated,
        "mean_abs_latency_s": score.mean_abs_latency_s,
    }
