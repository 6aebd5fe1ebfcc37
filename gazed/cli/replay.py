"""``gazed replay``: the detection core over a trace or a session recording, and its timeline."""

from __future__ import annotations

import argparse
import json
import sys
from importlib import resources
from pathlib import Path
from typing import TextIO

from gazed.cli.options import Subparsers, config_options, non_negative, pages
from gazed.config import Config, load_config
from gazed.core.metrics import success
from gazed.core.pages import Mode
from gazed.core.timebase import to_s, to_us
from gazed.errors import EXIT_OK, UsageError
from gazed.record.schema import Kind
from gazed.record.trace import read_trace
from gazed.study.replay import ReplayResult, replay_trace


def example_trace() -> Path:
    """The example trace shipped with the package (made by ``gazed simulate``)."""
    return Path(str(resources.files("gazed") / "examples" / "first_day_at_work.csv"))


def register(commands: Subparsers) -> None:
    """Add ``gazed replay``."""
    replay = commands.add_parser(
        "replay",
        help="run the detection core over a trace",
        description="Run the detection core over a t,yaw,pitch or t,aoi trace (algorithm.md "
        "10), or over a session recording with its own parameters (or --set overrides): "
        "with its own it reproduces the live run's decisions exactly.",
    )
    replay.add_argument(
        "trace", nargs="?", type=Path, help="CSV trace (default: the shipped example trace)"
    )
    config_options(replay)
    replay.add_argument("--pages", type=pages, default=7, help="pages (default 7)")
    replay.add_argument(
        "--transition-s",
        type=non_negative,
        help="seconds between an advance and the next page (default: scenario.transition_s)",
    )
    replay.add_argument("--json", action="store_true", help="one JSON object per line")
    replay.add_argument("--samples", action="store_true", help="also one line per input row")
    replay.add_argument(
        "--annotations",
        type=Path,
        help="a recording's ground truth: CSV page,t (seconds, frame clock) of each finish",
    )
    replay.add_argument(
        "--early-s", type=non_negative, default=1.0, help="acceptance window before (1.0)"
    )
    replay.add_argument(
        "--late-s", type=non_negative, default=2.0, help="acceptance window after (2.0)"
    )
    replay.set_defaults(handler=_replay)


def _replay(args: argparse.Namespace) -> int:
    from gazed.record.reader import is_recording

    # Loaded first even for a recording: a bad --config or --set is reported as such.
    config = load_config(args.config, args.overrides)
    out = sys.stdout
    if args.trace is not None and is_recording(args.trace):
        return _replay_recording(args, out)
    path: Path = args.trace or example_trace()
    if args.trace is None:
        print(f"gazed replay: replaying the example trace {path}", file=sys.stderr)
    trace = read_trace(path)
    transition = config.scenario.transition_s if args.transition_s is None else args.transition_s
    result = replay_trace(trace, config, pages=args.pages, transitions_us=to_us(transition))
    if args.json:
        _print_json(result, samples=args.samples, out=out)
    else:
        _print_timeline(result, config, path, transition, samples=args.samples, out=out)
    return EXIT_OK


def _replay_recording(args: argparse.Namespace, out: TextIO) -> int:
    from gazed.core.metrics import timing_accuracy
    from gazed.record.reader import read_recording
    from gazed.study.replay import live_events, replay_recording

    if args.config is not None:
        raise UsageError("--config: a recording brings the configuration it ran with; use --set")
    recording = read_recording(args.trace)
    config = recording.config(args.overrides)
    result = replay_recording(recording, config)
    if args.json:
        _print_json(result, samples=args.samples, out=out)
        return EXIT_OK
    print(f"times in seconds from page 1 (t = {to_s(result.events[0].t_us):.6f} s)", file=out)
    _print_timeline(
        result,
        config,
        recording.folder,
        None,
        samples=args.samples,
        out=out,
        origin_s=to_s(result.events[0].t_us),
        mode=recording.condition,
    )
    live = live_events(recording)
    if not args.overrides:
        ended = bool(recording.of(Kind.END)) and not recording.torn
        # Cut short (kill -9, a torn last record), the live decisions on record stop early:
        # the replay must agree as far as they go.
        agrees = result.events == live if ended else result.events[: len(live)] == live
        same = (
            "the same decisions as the live run"
            + ("" if ended else " (as far as the recording goes: it was cut short)")
            if agrees
            else "DIFFERENT decisions from the live run (a bug: please report it)"
        )
        print(f"replayed with the recorded parameters: {same}", file=out)
    if recording.condition == Mode.BUTTON:
        presses = recording.presses()
        print(
            "\nbutton condition: the shadow detector's would-be completion per page, "
            "against the press",
            file=out,
        )
        for outcome in result.outcomes:
            press = presses.get(outcome.page)
            if outcome.completion_us is None or press is None:
                text = "no completion" if press is not None else "not pressed"
            else:
                text = f"{to_s(outcome.completion_us - press):+.3f} s from the press"
            print(f"  page {outcome.page}: {text}", file=out)
    truth = recording.ground_truth(args.annotations)
    if truth:
        score = timing_accuracy(
            result.outcomes,
            truth,
            pages=result.pages,
            early_us=to_us(args.early_s),
            late_us=to_us(args.late_s),
        )
        accuracy = "n/a" if score.accuracy is None else f"{100 * score.accuracy:.1f} %"
        latency = "n/a" if score.mean_latency_s is None else f"{score.mean_latency_s:+.3f} s"
        whose = " of the shadow detector" if recording.condition == Mode.BUTTON else ""
        print(
            f"timing-aware accuracy{whose} [-{args.early_s:g} s, +{args.late_s:g} s]: "
            f"{accuracy} of "
            f"{score.evaluated} turns with ground truth; mean latency {latency}",
            file=out,
        )
    return EXIT_OK


def _print_json(result: ReplayResult, *, samples: bool, out: TextIO) -> None:
    for entry in result.timeline:
        if samples or entry["event"] != "sample":
            out.write(json.dumps(entry) + "\n")


def _print_timeline(
    result: ReplayResult,
    config: Config,
    path: Path,
    transition_s: float | None,
    *,
    samples: bool,
    out: TextIO,
    origin_s: float = 0.0,
    mode: Mode = Mode.GAZE,
) -> None:
    d = config.detector
    # In a button session the detector only runs in shadow: its states and completions are
    # what it would have done, never what turned the page.
    shadow = "shadow detector " if mode is Mode.BUTTON else ""
    frames = sum(1 for e in result.timeline if e["event"] == "sample")
    print(f"replay of {path}: {frames} frames, {result.pages} pages", file=out)
    print(
        f"N={config.smoothing.window}  W_e={d.w_e:g} s  W_d={d.w_d:g} s  tau_e={d.tau_e:g}  "
        f"tau_d={d.tau_d:g}  timeout {config.scenario.timeout_s:g} s  "
        + ("recorded transitions" if transition_s is None else f"transition {transition_s:g} s"),
        file=out,
    )
    print(f"\n{'t (s)':>9}  page  event", file=out)
    shown: dict[int, float] = {}
    for e in result.timeline:
        kind, page = e["event"], e["page"]
        if kind == "page":
            shown[page] = e["t"]
            text = "shown"
        elif kind == "state":
            text = f"{shadow}{e['from']} -> {e['to']}"
        elif kind == "advance":
            text = f"advanced by {e['reason']} after {e['t'] - shown[page]:.3f} s"
        elif samples:
            point = "" if e["x"] is None else f"  ({e['x']:+.3f}, {e['y']:+.3f}) m"
            text = f"  {e['aoi']}{point}"
        else:
            continue
        print(f"{e['t'] - origin_s:9.3f}  {'-' if page is None else page:>4}  {text}", file=out)
    summary = success(result.outcomes, result.pages)
    rate = "n/a" if summary.rate is None else f"{100 * summary.rate:.1f} %"
    counted = "completed by the shadow detector" if shadow else "by gaze"
    print(f"\nturns: {summary.turns}, {counted}: {summary.successful} ({rate})", end="", file=out)
    last = summary.last_page
    if last is None:
        print(f"; page {result.pages} was not shown", file=out)
    elif last.advanced_us is None:
        print(f"; page {result.pages} unfinished", file=out)
    else:
        took = to_s(last.advanced_us - last.shown_us)
        reason = last.reason.value if last.reason else "?"
        print(f"; page {result.pages} ended by {reason} after {took:.3f} s", file=out)
