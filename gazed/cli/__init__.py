"""The ``gazed`` command line: thin over the library, distinct exit codes, errors in one line."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, NoReturn, TextIO

import structlog

from gazed.checksum import sha256_of
from gazed.config import Config, load_config, to_toml
from gazed.core.metrics import success
from gazed.core.timebase import to_s, to_us
from gazed.errors import ConfigError, GazedError
from gazed.logs import configure_logging
from gazed.modeltools.fetch import fetch as fetch_models
from gazed.record.trace import format_angle_rows, read_trace
from gazed.study.participant import Profile
from gazed.study.replay import ReplayResult, replay_trace
from gazed.study.simulate import Camera, simulate_session
from gazed.study.tuning import PAPER_N, PAPER_W_S
from robot_adapters.base import AdapterError

EXIT_OK = 0
EXIT_BAD_INPUT = 2
MAX_PAGES = 1000

log = structlog.get_logger("gazed")


class _Parser(argparse.ArgumentParser):
    """argparse with usage errors on one line and exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: {message}\n")


def example_trace() -> Path:
    """The example trace shipped with the package (made by ``gazed simulate``)."""
    return Path(str(resources.files("gazed") / "examples" / "first_day_at_work.csv"))


def _config_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--config", type=Path, help="a TOML configuration (default: built in)")
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a key with a TOML literal, e.g. --set detector.tau_e=0.3 (repeatable)",
    )


def _count(low: int, high: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} must be from {low} to {high}")
        return value

    return parse


_pages = _count(1, MAX_PAGES)


def _list(kind: Callable[[str], float], *, zero: bool = False) -> Callable[[str], list[Any]]:
    """Comma-separated values, each > 0 (or >= 0 with ``zero``)."""

    def parse(text: str) -> list[Any]:
        try:
            values = [kind(v) for v in text.split(",") if v.strip()]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected values like 1,3,5") from None
        if not values or any(
            not math.isfinite(v) or v < 0 or (v == 0 and not zero) for v in values
        ):
            raise argparse.ArgumentTypeError(f"{text!r}: expected values {'>=' if zero else '>'} 0")
        return values

    return parse


def _positive(text: str) -> float:
    value = _non_negative(text)
    if value == 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def _non_negative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 0")
    return value


def _build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gazed",
        description="Notice, from a robot's RGB camera alone, when a person has finished "
        "reading a page: the detection core, replays and simulated participants.",
    )
    from gazed import __version__

    parser.add_argument("--version", action="version", version=f"gazed {__version__}")
    parser.add_argument(
        "--log-level",
        choices=["debug", "info", "warning", "error"],
        help="log level (default info; gazed run: logging.level)",
    )
    commands = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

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
    _config_options(replay)
    replay.add_argument("--pages", type=_pages, default=7, help="pages (default 7)")
    replay.add_argument(
        "--transition-s",
        type=_non_negative,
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
        "--early-s", type=_non_negative, default=1.0, help="acceptance window before (1.0)"
    )
    replay.add_argument(
        "--late-s", type=_non_negative, default=2.0, help="acceptance window after (2.0)"
    )

    export = commands.add_parser(
        "export-l2cs",
        help="convert the official L2CS-Net checkpoint to the canonical ONNX model",
        description="Rebuild L2CS-Net (ResNet-50, 90 bins), load CHECKPOINT strictly, export "
        "ONNX opset 17 with outputs yaw and pitch, and check the file against torch. "
        "Needs torch: pip install torch==2.13.0 && pip install 'gazed[export]'.",
    )
    export.add_argument("checkpoint", type=Path, help="L2CSNet_gaze360.pkl")
    export.add_argument("out", type=Path, help="the ONNX file to write")
    export.add_argument(
        "--decoded",
        action="store_true",
        help="decode in the graph: outputs yaw_deg, pitch_deg, yaw_spread_deg, pitch_spread_deg",
    )

    bench = commands.add_parser(
        "bench",
        help="per-stage latency and throughput, optionally beside the reference pipeline",
        description="Run the real per-frame path (decode, face, preprocess, model, "
        "postprocess, core) and print per-stage medians and p95s, frames per second and peak "
        "RSS; --reference runs the torch-eager official pipeline in alternation on the same "
        "frames, boxes and weights. Without real weights a random-weight export is used.",
    )
    _config_options(bench)
    bench.add_argument("--model", type=Path, help="ONNX model (default: model.path if present)")
    bench.add_argument(
        "--checkpoint", type=Path, help="L2CS .pkl: the weights for --reference (and the export)"
    )
    bench.add_argument("--video", type=Path, help="a video file (default: synthetic frames)")
    bench.add_argument("--frames", type=_count(1, 100_000), default=60, help="frames measured (60)")
    bench.add_argument(
        "--warmup", type=_count(0, 1000), default=5, help="frames run before measuring (5)"
    )
    bench.add_argument("--face", choices=["yunet", "none"], help="default: face.detector")
    bench.add_argument("--reference", action="store_true", help="also run the torch reference")
    bench.add_argument("--json", action="store_true", help="one JSON object")

    models = commands.add_parser(
        "models",
        help="download and verify the model files",
        description="fetch: download what can be downloaded (YuNet) and verify its sha256; "
        "say how to get the rest (the L2CS-Net weights). See models/README.md.",
    )
    models_commands = models.add_subparsers(dest="models_command", required=True)
    fetch = models_commands.add_parser("fetch", help="download and verify")
    fetch.add_argument("--dir", type=Path, default=Path("models"), help="target folder (models)")
    fetch.add_argument("names", nargs="*", help="which models (default: all)")

    mock = commands.add_parser(
        "mock-robot",
        help="a NAOqi-speaking fake Pepper (a real qi server)",
        description="Serve ALVideoDevice (frames from --video), ALTabletService, "
        "ALTextToSpeech and ALMemory over NAOqi until SIGINT or SIGTERM; log every call as "
        "a JSON line. Needs qi: pip install 'gazed[pepper]'.",
    )
    mock.add_argument("--listen", default="tcp://127.0.0.1:9559", help="the NAOqi address")
    mock.add_argument("--video", type=Path, required=True, help="a video file or image folder")
    mock.add_argument("--fps", type=_positive, default=10.0, help="camera rate (10)")
    mock.add_argument("--log", type=Path, help="append every call as a JSON line here")
    mock.add_argument("--seconds-per-word", type=_non_negative, default=0.3, help="speech (0.3)")
    mock.add_argument("--close-after", type=_positive, help="fault: close after S seconds")
    mock.add_argument("--stall-after", type=_non_negative, help="fault: stall frames after S s")
    mock.add_argument("--wrong-size", action="store_true", help="fault: half-size images")

    run = commands.add_parser(
        "run",
        help="the daemon",
        description="Serve: capture, inference, the core, the robot, events, tablet pages and "
        "recordings. SIGTERM or SIGINT stops it cleanly within 5 s.",
    )
    _config_options(run)
    run.add_argument(
        "--once", action="store_true", help="run one session at start-up and exit when it ends"
    )

    check = commands.add_parser(
        "check",
        help="validate a config, the model files and that the robot answers",
        description="Load the configuration, the scenario, the model and face detector, and "
        "connect to the robot once; start no session. Exit 0 when all is well, 1 when the "
        "robot does not answer, 2 for a bad configuration or model.",
    )
    _config_options(check)

    demo = commands.add_parser(
        "demo",
        help="mock robot + daemon + simulated participant: no robot, no weights, no network",
        description="Start a mock Pepper on loopback, the daemon against it, and a simulated "
        "participant who reads the pages the robot shows, and print the timeline. With "
        "--model the real vision path runs on the mock robot's video instead. Needs qi: "
        "pip install 'gazed[pepper]'.",
    )
    _config_options(demo)
    demo.add_argument("--model", type=Path, help="an L2CS ONNX model: run the vision path")
    demo.add_argument("--video", type=Path, help="the mock robot's camera (default: synthetic)")
    demo.add_argument("--seed", type=int, default=1, help="the participant's seed (1)")
    demo.add_argument(
        "--reading-s", type=_positive, default=4.0, help="mean reading time per page (4)"
    )
    demo.add_argument(
        "--seconds-per-word", type=_non_negative, default=0.08, help="robot speech (0.08)"
    )

    events = commands.add_parser(
        "events",
        help="print a running daemon's live events",
        description="Subscribe to the daemon's ZeroMQ events and print one line per event.",
    )
    events.add_argument(
        "--endpoint", default="tcp://127.0.0.1:5570", help="the PUB socket (events.pub)"
    )
    events.add_argument(
        "--topic",
        action="append",
        default=[],
        choices=["session", "page", "state", "gaze", "health"],
        help="only these topics (repeatable; default all)",
    )
    events.add_argument("--json", action="store_true", help="one JSON object per line")
    events.add_argument("--count", type=_count(1, 10**9), help="exit after N events")

    control = commands.add_parser(
        "control",
        help="ask a running daemon for its status, start or stop a session",
        description="Send one request to the control socket and print the reply as JSON; "
        "exit 1 when the daemon answers ok = false.",
    )
    control.add_argument("cmd", choices=["status", "start", "stop", "mark"])
    control.add_argument(
        "--endpoint", default="tcp://127.0.0.1:5571", help="the control socket (events.control)"
    )
    control.add_argument("--participant", default="", help="start: the participant id")
    control.add_argument("--condition", choices=["gaze", "button"], help="start: the condition")

    tune = commands.add_parser(
        "tune",
        help="search N, W_e, W_d, tau_e, tau_d over recordings",
        description="Score parameter points by the timing-aware accuracy (algorithm.md 9) "
        "against each recording's ground truth (its annotations.csv, annotations given with "
        "--annotations DIR/<session>.csv, or the presses of a button session), ties broken "
        "by the lower mean absolute latency. The paper's grid by default; --trials K adds a "
        "Bayesian search (optuna). Prints a ranked table, leave-one-participant-out, and "
        "the best point as a TOML snippet.",
    )
    tune.add_argument(
        "recordings", nargs="+", type=Path, help="recording folders, or folders of them"
    )
    tune.add_argument("--annotations", type=Path, help="a folder of <session>.csv ground truths")
    tune.add_argument("--n", type=_list(int), default=list(PAPER_N), help="N values (1,3,5,10,15)")
    tune.add_argument("--w-e", type=_list(float), default=list(PAPER_W_S), help="W_e values, s")
    tune.add_argument("--w-d", type=_list(float), default=list(PAPER_W_S), help="W_d values, s")
    thresholds = _list(float, zero=True)
    tune.add_argument("--tau-e", type=thresholds, help="tau_e values (default: the recorded)")
    tune.add_argument("--tau-d", type=thresholds, help="tau_d values (default: the recorded)")
    tune.add_argument("--early-s", type=_non_negative, default=1.0, help="window before (1.0)")
    tune.add_argument("--late-s", type=_non_negative, default=2.0, help="window after (2.0)")
    tune.add_argument("--top", type=_count(1, 10_000), default=10, help="rows shown (10)")
    tune.add_argument("--trials", type=_count(1, 100_000), help="Bayesian search trials (optuna)")
    tune.add_argument("--json", action="store_true", help="one JSON object instead of tables")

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
    _config_options(analyze)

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
    report.add_argument("--slow-s", type=_positive, default=10.0, help="the rule's limit (10)")

    show = commands.add_parser(
        "config",
        help="print the effective configuration",
        description="Validate a configuration and print it with every default filled in, "
        "as TOML with the meaning of each key.",
    )
    _config_options(show)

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
        choices=["gaze", "button"],
        default="gaze",
        help="button: the participant presses the tablet button after reading (no timeout)",
    )
    _config_options(simulate)
    simulate.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    simulate.add_argument("--pages", type=_pages, default=7, help="pages (default 7)")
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
            flag, type=_non_negative, default=default, help=f"{text} ({default:g})"
        )
    for flag, text in (("--bias-yaw-deg", "yaw"), ("--bias-pitch-deg", "pitch")):
        simulate.add_argument(flag, type=float, default=0.0, help=f"constant {text} error, deg")
    simulate.add_argument(
        "--never-looks-back", action="store_true", help="a reader who never looks at the face"
    )
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    args = _build_parser().parse_args(argv)
    configure_logging(args.log_level or "info")
    try:
        if args.command == "export-l2cs":
            return _export(args)
        if args.command == "mock-robot":
            return _mock_robot(args)
        if args.command == "models":
            for line in fetch_models(args.dir, args.names):
                print(line)
            return EXIT_OK
        if args.command == "events":
            return _events(args)
        if args.command == "control":
            return _control(args)
        if args.command == "demo":
            return _demo(args)
        if args.command == "tune":
            return _tune(args)
        if args.command == "report":
            return _report(args)
        if args.command == "analyze":
            return _analyze(args)
        config = load_config(args.config, args.overrides)
        if args.command == "run":
            return _run(args, config)
        if args.command == "check":
            return _check(config)
        if args.command == "replay":
            return _replay(args, config, sys.stdout)
        if args.command == "config":
            sys.stdout.write(to_toml(config))
            return EXIT_OK
        if args.command == "bench":
            return _bench(args, config)
        return _simulate(args, config)
    except BrokenPipeError:  # before OSError, which it is
        # The reader went away (`gazed replay --json | head`): nothing of ours failed.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except (GazedError, AdapterError, OSError) as why:
        print(f"gazed {args.command}: {why}", file=sys.stderr)
        return EXIT_BAD_INPUT


def entry() -> NoReturn:
    """The ``gazed`` console script."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # Everything of ours is closed and flushed by now. qi's native threads can still abort
    # the interpreter's own teardown ("terminate called without an active exception",
    # naoqi.md), and the daemon's worker threads may still be in a robot call that nobody
    # waits for: leave without the teardown, with our exit code.
    os._exit(code)


def _run(args: argparse.Namespace, config: Config) -> int:
    from gazed.service.daemon import Daemon, serve

    if args.log_level is None:
        json_output = {"auto": None, "json": True, "console": False}[config.logging.format]
        configure_logging(config.logging.level, json_output=json_output)
    return serve(Daemon(config, once=args.once))


def _check(config: Config) -> int:
    import asyncio

    from gazed.service.scenario_folder import load_scenario
    from gazed.vision.estimator import estimator_from_config
    from robot_adapters import adapter_from_config

    scenario = load_scenario(config.scenario.path)
    print(f"ok    scenario: {scenario.title!r}, {len(scenario.pages)} pages in {scenario.root}")
    if config.robot.adapter == "file" and not config.robot.video:
        raise ConfigError('robot.adapter = "file" needs robot.video (a video file or folder)')
    estimator = estimator_from_config(config)
    print(f"ok    model: {config.model.path} on {estimator.provider}")
    robot = adapter_from_config(config)

    async def reach() -> str | None:
        try:
            await asyncio.wait_for(robot.connect(), config.robot.connect_timeout_s + 1.0)
        except AdapterError as why:
            return str(why)
        except TimeoutError:
            return f"no answer within {config.robot.connect_timeout_s:g} s"
        finally:
            await robot.close()
        return None

    problem = asyncio.run(reach())
    if problem is not None:
        print(f"FAIL  robot ({config.robot.adapter}): {problem}")
        return 1
    print(f"ok    robot: {config.robot.adapter} answers")
    return EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from gazed.cli.demo import Timeline, participant_for, synthetic_frames
    from gazed.service.daemon import Daemon, serve

    try:
        from robot_adapters.mock_robot import CallLog, MockRobot, load_frames
    except ImportError:
        raise ConfigError("gazed demo needs qi: pip install 'gazed[pepper]'") from None
    import qi

    qi.logging.setLevel(qi.logging.WARNING)  # the timeline, not qi's service registrations
    if args.log_level is None:
        configure_logging("warning")
    base = load_config(args.config, args.overrides)
    estimator = None
    if args.model is None:
        estimator = participant_for(base, seed=args.seed, reading_s=args.reading_s)
    try:
        frames = load_frames(args.video) if args.video else synthetic_frames()
    except ValueError as why:
        raise ConfigError(f"--video {why}") from None
    robot = MockRobot(
        frames,
        fps=10.0,
        log=CallLog(listener=None if estimator is None else estimator.robot_did),
        seconds_per_word=args.seconds_per_word,
    )
    url = robot.start("tcp://127.0.0.1:0")
    try:
        demo_keys = ["robot.adapter=pepper", f"robot.url={json.dumps(url)}"]
        if args.model is not None:
            demo_keys.append(f"model.path={json.dumps(str(args.model))}")
        else:
            demo_keys.append("face.detector=none")  # the scripted estimator needs no face
        config = load_config(args.config, [*args.overrides, *demo_keys])
        who = (
            "the participant reads each page, then looks at the robot"
            if estimator is not None
            else f"the vision path runs {args.model} on the mock robot's camera"
        )
        print(f"mock robot at {url}; {who}")
        daemon = Daemon(config, once=True, estimator=estimator, listeners=[Timeline(sys.stdout)])
        code = serve(daemon)
        for session in daemon.finished_sessions:
            turns = session.advances[:-1]
            by_gaze = sum(a.reason.value == "gaze" for a in turns)
            where = "" if session.recorder is None else f"; recording: {session.recorder.folder}"
            print(f"{by_gaze} of {len(turns)} turns by gaze{where}")
        return code
    finally:
        robot.close()


def _tune(args: argparse.Namespace) -> int:
    from gazed.record.annotations import read_annotations
    from gazed.record.reader import read_recording
    from gazed.study.tuning import grid, leave_one_participant_out, rank, session_of, tally_table

    folders = _recording_folders(args.recordings)
    sessions = []
    for folder in folders:
        recording = read_recording(folder)
        own = None if args.annotations is None else args.annotations / f"{recording.session}.csv"
        session = session_of(recording, read_annotations(own) if own and own.is_file() else None)
        if not session.truth_us:
            log.warning("no ground truth: not scored", recording=str(folder))
            continue
        sessions.append(session)
    if not sessions:
        raise ConfigError(
            "no recording has a ground truth (annotations.csv, --annotations, the "
            "experimenter's marks, or button presses)"
        )
    detector = sessions[0].config.detector
    points = grid(
        args.n, args.w_e, args.w_d, args.tau_e or [detector.tau_e], args.tau_d or [detector.tau_d]
    )
    if any(not 0 <= tau <= 1 for tau in [*(args.tau_e or []), *(args.tau_d or [])]):
        raise ConfigError("--tau-e, --tau-d: thresholds must be in [0, 1]")
    window = {"early_us": to_us(args.early_s), "late_us": to_us(args.late_s)}
    table = tally_table(points, sessions, progress=_progress(len(points)), **window)
    # Cross-validated on the grid alone: the Bayesian points were found with every
    # participant in view, so choosing among them would flatter the held-out scores.
    folds = leave_one_participant_out(dict(table), sessions)
    if args.trials:
        from gazed.study.tuning import bayesian

        table.update(bayesian(sessions, args.trials, progress=_progress(args.trials), **window))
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
    print(
        f"{'rank':>4}  {'N':>3} {'W_e':>5} {'W_d':>5} {'tau_e':>6} {'tau_d':>6}  "
        f"{'accuracy':>8}  {'on time':>9}  {'|latency|':>9}"
    )
    for i, s in enumerate(ranked[: args.top], start=1):
        p = s.params
        latency = "-" if s.mean_abs_latency_s is None else f"{s.mean_abs_latency_s:.3f} s"
        print(
            f"{i:>4}  {p.n:>3} {p.w_e_s:>5g} {p.w_d_s:>5g} {p.tau_e:>6.3g} {p.tau_d:>6.3g}  "
            f"{100 * s.accuracy:>7.1f}%  {s.on_time:>4}/{s.evaluated:<4}  {latency:>9}"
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
            print(
                f"  {f.participant}: chosen N={p.n} W_e={p.w_e_s:g} W_d={p.w_d_s:g} "
                f"tau_e={p.tau_e:.3g} tau_d={p.tau_d:.3g}: {100 * f.held_out.accuracy:.1f} % "
                f"({f.held_out.on_time}/{f.held_out.evaluated})"
            )
    p = best.params
    print(
        f"\n# gazed tune: best of {len(table)} points over {len(sessions)} sessions, "
        f"accuracy {100 * best.accuracy:.1f} %\n[smoothing]\nwindow = {p.n}\n\n[detector]\n"
        f"w_e = {p.w_e_s!r}\nw_d = {p.w_d_s!r}\ntau_e = {p.tau_e!r}\ntau_d = {p.tau_d!r}"
    )
    return EXIT_OK


def _recording_folders(paths: Sequence[Path]) -> list[Path]:
    """Recording folders, each given or found one level inside a given folder."""
    from gazed.record.reader import is_recording

    folders: list[Path] = []
    for path in paths:
        if is_recording(path):
            folders.append(path)
        elif path.is_dir() and (found := sorted(p for p in path.iterdir() if is_recording(p))):
            folders.extend(found)
        else:
            raise ConfigError(f"{path}: not a recording, nor a folder of recordings")
    return folders


def _analyze(args: argparse.Namespace) -> int:
    from gazed.record.reader import is_recording, read_recording
    from gazed.study.analyze import analyze, recorded_frames, start_of, video_frames
    from gazed.vision.estimator import estimator_from_config

    source_is_recording = is_recording(args.source)
    pages_path = args.pages_from or (args.source if source_is_recording else None)
    if pages_path is None:
        raise ConfigError("--pages-from: a video needs the recording of its session (the pages)")
    pages_from = read_recording(pages_path)
    if args.config is not None:
        config = load_config(args.config, args.overrides)
    else:
        config = pages_from.config(args.overrides)
    estimator = estimator_from_config(config)
    if source_is_recording:
        frames = recorded_frames(read_recording(args.source))
    elif args.source.is_file():
        start = start_of(pages_from) if args.start_s is None else to_us(args.start_s)
        frames = video_frames(args.source, start)
    else:
        raise ConfigError(f"{args.source}: neither a video file nor a recording")
    name = f"{pages_from.session}-analysed"
    if (args.out / name).exists():
        raise ConfigError(f"--out {args.out}: {name} exists already")
    folder = analyze(
        frames, pages_from, config=config, estimator=estimator, out=args.out, name=name
    )
    print(f"recording written: {folder}")
    return EXIT_OK


def _report(args: argparse.Namespace) -> int:
    from gazed.record.reader import read_recording
    from gazed.study.report import build_report

    recordings = [read_recording(f) for f in _recording_folders(args.recordings)]
    truth = {}
    for r in recordings:
        own = None if args.annotations is None else args.annotations / f"{r.session}.csv"
        truth[r.session] = r.ground_truth(own if own is not None and own.is_file() else None)
    report = build_report(
        recordings,
        args.out,
        exclude_slow_button=args.exclude_slow_button,
        slow_s=args.slow_s,
        truth=truth,
    )
    for condition, rates in report.per_participant.items():
        values = list(rates.values())
        print(
            f"{condition}: {len(values)} participants, success rate mean "
            f"{100 * sum(values) / len(values):.1f} %"
        )
    print(f"{len(report.files)} files in {report.folder}; open {report.folder / 'index.html'}")
    return EXIT_OK


def _score_json(score: Any) -> dict[str, Any]:
    p = score.params
    return {
        "n": p.n,
        "w_e": p.w_e_s,
        "w_d": p.w_d_s,
        "tau_e": p.tau_e,
        "tau_d": p.tau_d,
        "accuracy": score.accuracy,
        "on_time": score.on_time,
        "evaluated": score.evaluated,
        "mean_abs_latency_s": score.mean_abs_latency_s,
    }


def _progress(total: int) -> Callable[[int], None]:
    """A progress bar on stderr; in a log (not a terminal), a line per quarter."""
    width = 30
    terminal = sys.stderr.isatty()

    def show(done: int) -> None:
        if terminal:
            filled = width * done // total
            end = "\n" if done == total else ""
            bar = "#" * filled + "." * (width - filled)
            print(f"\r  [{bar}] {done}/{total}", end=end, file=sys.stderr, flush=True)
        elif done == total or (4 * done) // total != (4 * (done - 1)) // total:
            print(f"  {done}/{total} points", file=sys.stderr, flush=True)

    return show


def _events(args: argparse.Namespace) -> int:
    import zmq

    from gazed.service.events import decode, format_event

    context = zmq.Context()
    socket = context.socket(zmq.SUB)
    socket.setsockopt(zmq.LINGER, 0)
    for topic in args.topic or [""]:
        socket.setsockopt(zmq.SUBSCRIBE, topic.encode())
    try:
        socket.connect(args.endpoint)
    except zmq.ZMQError as why:
        raise ConfigError(f"--endpoint {args.endpoint!r}: {why}") from None
    seen = 0
    try:
        while args.count is None or seen < args.count:
            try:
                topic, payload = decode(socket.recv_multipart())
            except ValueError as why:
                log.warning("not a gazed event", why=str(why))
                continue
            line = (
                json.dumps({"topic": topic, **payload})
                if args.json
                else format_event(topic, payload)
            )
            print(line, flush=True)
            seen += 1
    except KeyboardInterrupt:
        pass
    finally:
        socket.close()
        context.term()
    return EXIT_OK


def _control(args: argparse.Namespace) -> int:
    import asyncio

    from gazed.service.control import request

    message: dict[str, object] = {"cmd": args.cmd}
    if args.cmd == "start":
        message["participant"] = args.participant
        if args.condition:
            message["condition"] = args.condition
    try:
        reply = asyncio.run(request(args.endpoint, message))
    except TimeoutError as why:
        print(f"gazed control: {why}", file=sys.stderr)
        return 1
    print(json.dumps(reply))
    return EXIT_OK if reply.get("ok") else 1


def _export(args: argparse.Namespace) -> int:
    from gazed.modeltools.export import export_l2cs

    check = export_l2cs(args.checkpoint, args.out, decoded=args.decoded)
    log.info(
        "exported",
        out=str(args.out),
        sha256=sha256_of(args.out),
        max_logit_diff=check.max_logit_diff,
        max_angle_diff_deg=check.max_angle_diff_deg,
    )
    return EXIT_OK


def _mock_robot(args: argparse.Namespace) -> int:
    import signal
    import threading

    try:
        from robot_adapters.mock_robot import CallLog, Faults, MockRobot, load_frames
    except ImportError:
        raise ConfigError("gazed mock-robot needs qi: pip install 'gazed[pepper]'") from None
    try:
        frames = load_frames(args.video)
    except ValueError as why:
        raise ConfigError(f"--video {why}") from None
    stop = threading.Event()
    for number in (signal.SIGINT, signal.SIGTERM):
        signal.signal(number, lambda *_: stop.set())
    log_file = args.log.open("a", encoding="utf-8") if args.log else None
    faults = Faults(args.close_after, args.stall_after, args.wrong_size)
    robot = MockRobot(
        frames,
        fps=args.fps,
        log=CallLog(log_file),
        faults=faults,
        seconds_per_word=args.seconds_per_word,
    )
    try:
        try:
            url = robot.start(args.listen)
        except RuntimeError as why:
            raise ConfigError(f"--listen {args.listen}: cannot listen ({why})") from None
        log.info("mock robot listening", url=url, frames=len(frames), fps=args.fps)
        stop.wait()
    finally:
        # Close every qi session before the interpreter exits, or qi may abort it.
        robot.close()
        if log_file is not None:
            log_file.close()
    # qi's native threads can still abort the interpreter's own teardown ("terminate
    # called without an active exception", naoqi.md): everything is closed and flushed,
    # so leave without it.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(EXIT_OK)


def _bench(args: argparse.Namespace, config: Config) -> int:
    from gazed.modeltools.bench import format_report, run_bench

    report = run_bench(
        config,
        model=args.model,
        checkpoint=args.checkpoint,
        video=args.video,
        frames=args.frames,
        warmup=args.warmup,
        face=args.face or config.face.detector,
        reference=args.reference,
    )
    print(json.dumps(report) if args.json else format_report(report))
    return EXIT_OK


def _replay(args: argparse.Namespace, config: Config, out: TextIO) -> int:
    from gazed.record.reader import is_recording

    if args.trace is not None and is_recording(args.trace):
        return _replay_recording(args, out)
    path: Path = args.trace or example_trace()
    if args.trace is None:
        print(f"gazed replay: replaying the example trace {path}", file=sys.stderr)
    trace = read_trace(path)
    transition = config.scenario.transition_s if args.transition_s is None else args.transition_s
    result = replay_trace(trace, config, pages=args.pages, transitions_us=to_us(transition))
    if args.json:
        for entry in result.timeline:
            if args.samples or entry["event"] != "sample":
                out.write(json.dumps(entry) + "\n")
    else:
        _print_timeline(result, config, path, transition, samples=args.samples, out=out)
    return EXIT_OK


def _replay_recording(args: argparse.Namespace, out: TextIO) -> int:
    from gazed.core.metrics import timing_accuracy
    from gazed.record.reader import read_recording
    from gazed.study.replay import live_events, replay_recording

    if args.config is not None:
        raise ConfigError("--config: a recording brings the configuration it ran with; use --set")
    recording = read_recording(args.trace)
    config = recording.config(args.overrides)
    result = replay_recording(recording, config)
    if args.json:
        for entry in result.timeline:
            if args.samples or entry["event"] != "sample":
                out.write(json.dumps(entry) + "\n")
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
    )
    live = live_events(recording)
    if not args.overrides:
        ended = bool(recording.of("end")) and not recording.torn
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
    if recording.condition == "button":
        presses = recording.presses()
        print("\nbutton condition: the gaze detector's would-be completion per page", file=out)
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
        print(
            f"timing-aware accuracy [-{args.early_s:g} s, +{args.late_s:g} s]: {accuracy} of "
            f"{score.evaluated} turns with ground truth; mean latency {latency}",
            file=out,
        )
    return EXIT_OK


def _print_timeline(
    result: ReplayResult,
    config: Config,
    path: Path,
    transition_s: float | None,
    *,
    samples: bool,
    out: TextIO,
    origin_s: float = 0.0,
) -> None:
    d = config.detector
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
            text = f"{e['from']} -> {e['to']}"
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
    print(f"\nturns: {summary.turns}, by gaze: {summary.successful} ({rate})", end="", file=out)
    last = summary.last_page
    if last is None:
        print(f"; page {result.pages} was not shown", file=out)
    elif last.advanced_us is None:
        print(f"; page {result.pages} unfinished", file=out)
    else:
        took = to_s(last.advanced_us - last.shown_us)
        reason = last.reason.value if last.reason else "?"
        print(f"; page {result.pages} ended by {reason} after {took:.3f} s", file=out)


def _simulate(args: argparse.Namespace, config: Config) -> int:
    if args.out is None and args.recording is None:
        raise ConfigError("gazed simulate needs --out FILE, --recording DIR, or both")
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
        raise ConfigError(str(why)) from None
    session = simulate_session(
        config,
        profile=profile,
        camera=camera,
        seed=args.seed,
        pages=args.pages,
        condition=args.condition,
    )
    rows = session.rows
    if args.recording is not None:
        from gazed.study.simulate import write_recording

        name = f"simulated-{args.condition}-seed{args.seed}"
        if (args.recording / name).exists():
            raise ConfigError(f"--recording {args.recording}: {name} exists already")
        folder = write_recording(
            args.recording,
            name,
            config,
            session,
            participant=args.participant or name,
            pages=args.pages,
            condition=args.condition,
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
        raise ConfigError(f"--out {args.out}: cannot write the trace: {why.strerror}") from None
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
