"""The live daemon's latency and frame drops, model by model, side by side in one run.

For each model a whole session runs against the mock robot over qi at 10 Hz, on a real
video: every frame goes through the real vision path (YuNet, preprocessing, the ONNX
model), so the inference stage is as busy as in a study; the angles the core sees come
from a simulated participant, so that pages advance by gaze and there are decisions to
time. Reported per model:

- capture -> command: from the deciding frame's capture (the mock camera's stamp) to the
  next robot command (the transition's ``say``) reaching the mock robot;
- capture -> decision and decision -> command, the two halves;
- inference time per frame (face + preprocess + model + postprocess);
- frames the robot delivered, frames processed, and stale frames dropped by the slot.

    python scripts/bench_daemon.py --model l2cs.onnx --model l2cs_int8.onnx \\
        --video faces_640x480.mp4 --face-model face_detection_yunet.onnx [--json] \\
        [--set 'model.providers=["CUDAExecutionProvider","CPUExecutionProvider"]']

Without real weights use a random-weight export (``gazed bench`` makes one) and its int8
variant (``scripts/quantize_int8.py``): speed does not depend on the weights.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

from gazed.config import load_config
from gazed.logs import configure_logging
from gazed.service.bus.events import Event
from gazed.service.bus.payloads import PageAdvanced
from gazed.service.daemon import Daemon
from gazed.study.scripted import ParticipantEstimator, participant_for
from gazed.vision.estimator import GazeEstimate, Image, estimator_from_config
from robot_adapters.call_log import CallLog
from robot_adapters.mock_robot import MockRobot, load_frames

CAMERA_HZ = 10
MOCK_GRID_HZ = 100  # the mock stamps frames on a 10 ms grid: capture times within 10 ms


class VisionPacedParticipant:
    """Runs the real vision path on every frame (its cost and timings), answers with a
    simulated participant's angles (decisions to time)."""

    def __init__(self, vision: Any, participant: ParticipantEstimator) -> None:
        self._vision = vision
        self._participant = participant
        self.provider = str(vision.provider)

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        seen = self._vision.estimate(image_bgr, t_capture_s)
        scripted = self._participant.estimate(image_bgr, t_capture_s)
        return replace(scripted, timings_ms=seen.timings_ms)


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None, "max": None, "n": 0}
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, round(0.95 * (len(ordered) - 1)))]
    return {"median": statistics.median(ordered), "p95": p95, "max": ordered[-1], "n": len(ordered)}


async def _session(
    model: Path, video: Path, face_model: Path, reading_s: float, sets: list[str]
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="gazed-bench-") as folder:
        frames = load_frames(video)
        overrides = [
            f"model.path={json.dumps(str(model))}",
            f"face.model_path={json.dumps(str(face_model))}",
            "face.detector=yunet",
            'events.pub="tcp://127.0.0.1:0"',
            'events.control="tcp://127.0.0.1:0"',
            'pages.listen="127.0.0.1:0"',
            'console.listen="127.0.0.1:0"',
            f"recording.dir={json.dumps(folder)}",
            "robot.adapter=pepper",
            f"robot.fps={CAMERA_HZ}",
            *sets,
        ]
        config = load_config(overrides=overrides)
        participant = participant_for(config, seed=3, reading_s=reading_s)
        commands: list[tuple[float, str]] = []

        def robot_did(call: Mapping[str, Any]) -> None:
            participant.robot_did(call)
            if call["method"] in {"say", "showWebview"}:
                commands.append((float(call["t"]), str(call["method"])))

        # The mock repeats its frames at the camera grid: MOCK_GRID_HZ stamps, but the
        # video's frames are shown at CAMERA_HZ (each repeated, with a new stamp).
        repeat = MOCK_GRID_HZ // CAMERA_HZ
        mock = MockRobot(
            [f for f in frames for _ in range(repeat)],
            fps=MOCK_GRID_HZ,
            log=CallLog(listener=robot_did),
            seconds_per_word=0.05,
        )
        url = mock.start("tcp://127.0.0.1:0")
        decisions: list[tuple[float, float]] = []  # (capture, published), wall clock

        def on_event(event: Event[Any]) -> None:
            advanced = event.payload
            if isinstance(advanced, PageAdvanced) and advanced.reason == "gaze":
                assert event.t is not None  # an advance has a frame's time
                decisions.append((event.t, time.time()))

        try:
            config = load_config(overrides=[*overrides, f"robot.url={json.dumps(url)}"])
            vision = await asyncio.to_thread(estimator_from_config, config)
            estimator = VisionPacedParticipant(vision, participant)
            daemon = Daemon(config, once=True, estimator=estimator, listeners=[on_event])
            started = time.monotonic()
            await daemon.run()
            elapsed = time.monotonic() - started
            health = daemon.health().fields()
        finally:
            mock.close()
        (session,) = daemon.finished_sessions
        assert session.recorder is not None
        lines = (session.recorder.folder / "session.jsonl").read_text().splitlines()
        frames_seen = [json.loads(line) for line in lines if line.startswith('{"type": "frame"')]
    says = sorted(t for t, method in commands if method == "say")
    capture_to_command, capture_to_decision, decision_to_command = [], [], []
    for captured, decided in decisions:
        after = [t for t in says if t >= decided - 0.001]
        if not after:
            continue  # the last page: no command follows
        capture_to_command.append((after[0] - captured) * 1e3)
        capture_to_decision.append((decided - captured) * 1e3)
        decision_to_command.append((after[0] - decided) * 1e3)
    inference = [sum(v for k, v in f["timings_ms"].items() if k != "core") for f in frames_seen]
    return {
        "model": str(model),
        "provider": health["provider"],
        "seconds": round(elapsed, 1),
        "frames_in": health["frames_in"],
        "frames_processed": len(frames_seen),
        "frames_skipped": health["frames_skipped"],
        "skipped_share": round(health["frames_skipped"] / max(1, health["frames_in"]), 3),
        "inference_ms": _stats(inference),
        "capture_to_command_ms": _stats(capture_to_command),
        "capture_to_decision_ms": _stats(capture_to_decision),
        "decision_to_command_ms": _stats(decision_to_command),
        "turns_by_gaze": len(decisions),
    }


def _line(report: dict[str, Any]) -> str:
    def f(s: dict[str, float | None]) -> str:
        if s["median"] is None:
            return "n/a"
        return f"{s['median']:.1f} / {s['p95']:.1f}"

    return (
        f"{Path(report['model']).name}: {report['frames_in']} frames in, "
        f"{report['frames_processed']} processed, {report['frames_skipped']} skipped "
        f"({100 * report['skipped_share']:.1f} %); median / p95 ms: inference "
        f"{f(report['inference_ms'])}, capture->command {f(report['capture_to_command_ms'])} "
        f"(capture->decision {f(report['capture_to_decision_ms'])}, decision->command "
        f"{f(report['decision_to_command_ms'])}) over {report['capture_to_command_ms']['n']} "
        f"gaze turns"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, action="append", required=True)
    parser.add_argument("--video", type=Path, required=True, help="a 640x480 video of faces")
    parser.add_argument("--face-model", type=Path, required=True, help="YuNet ONNX")
    parser.add_argument("--reading-s", type=float, default=2.5)
    parser.add_argument("--json", action="store_true")
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a configuration key for every model's session (model.providers, model.fp16)",
    )
    args = parser.parse_args(argv)
    import qi

    qi.logging.setLevel(qi.logging.WARNING)
    configure_logging("warning")
    reports = [
        asyncio.run(_session(model, args.video, args.face_model, args.reading_s, args.set))
        for model in args.model
    ]
    if args.json:
        print(json.dumps(reports, indent=2))
    else:
        for report in reports:
            print(_line(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
