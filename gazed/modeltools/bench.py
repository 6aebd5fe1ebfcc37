"""``gazed bench``: the real per-frame path, stage by stage, beside the reference pipeline.

The stages are :data:`STAGES`; with ``--reference`` the official torch-eager pipeline
(:class:`_Reference`) runs in alternation on the same frames, face boxes and weights.
Medians and p95s exclude the warm-up frames. docs/performance.md says how to measure and
what was measured.
"""

from __future__ import annotations

import dataclasses
import importlib
import resource
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from gazed.config import Config
from gazed.config.builders import gaze_mapper
from gazed.core.detector import StateDetector
from gazed.errors import BenchError
from gazed.modeltools.bench_providers import providers_report, providers_table
from gazed.registry import ESTIMATORS, resolve
from gazed.vision.decoding import decode
from gazed.vision.int8 import this_cpu
from gazed.vision.l2cs import L2csEstimator
from gazed.vision.preprocess import FIRST_SIZE, INPUT_SIZE, MEAN_RGB, STD_RGB, crop

Image = npt.NDArray[np.uint8]
STAGES = ("decode", "face", "preprocess", "model", "postprocess", "core")


@dataclass
class _Timings:
    samples: dict[str, list[float]] = field(default_factory=dict)

    def add(self, stage: str, ms: float) -> None:
        self.samples.setdefault(stage, []).append(ms)

    def summary(self) -> dict[str, dict[str, float]]:
        return {
            stage: {
                "median_ms": round(float(np.median(v)), 3),
                "p95_ms": round(float(np.percentile(v, 95)), 3),
            }
            for stage, v in self.samples.items()
        }


def _frames(video: Path | None, count: int) -> Iterator[tuple[Image, float]]:
    """Frames and the time each took to decode (ms); synthetic ones without a video,
    made before the timing starts."""
    if video is None:
        rng = np.random.default_rng(0)
        base = np.linspace(0, 255, 640, dtype=np.float32)[None, :, None]
        made = [
            np.clip(base + rng.normal(0, 8, (480, 640, 3)), 0, 255).astype(np.uint8)
            for _ in range(min(count, 16))
        ]
        for index in range(count):
            t0 = time.perf_counter()
            synthetic = made[index % len(made)]
            yield synthetic, (time.perf_counter() - t0) * 1e3
        return
    import cv2

    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise BenchError(f"--video {video}: cannot be opened as a video")
    produced = 0
    try:
        while produced < count:
            t0 = time.perf_counter()
            ok, decoded = capture.read()
            if not ok:  # loop the clip until enough frames were measured
                capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, decoded = capture.read()
                if not ok:
                    raise BenchError(f"--video {video}: has no frames")
            yield np.asarray(decoded, dtype=np.uint8), (time.perf_counter() - t0) * 1e3
            produced += 1
    finally:
        capture.release()


class _Reference:
    """The official pipeline's way: torch eager with PIL-based preprocessing, as L2CS's own
    (RGB crop, cv2 resize to 224, PIL bilinear resize to 448, ToTensor, Normalize)."""

    def __init__(self, checkpoint: Path) -> None:
        import torch

        from gazed.modeltools.export import arch_of, build_l2cs, load_checkpoint

        self.torch = torch
        state = load_checkpoint(checkpoint)
        self.model = build_l2cs(arch_of(state))
        self.model.load_state_dict(state, strict=True)
        self.model.eval()
        self.mean = torch.tensor(MEAN_RGB).view(3, 1, 1)
        self.std = torch.tensor(STD_RGB).view(3, 1, 1)

    def tensor(self, pixels: Image) -> Any:
        import cv2
        from PIL import Image as PILImage

        torch = self.torch
        rgb = cv2.resize(cv2.cvtColor(pixels, cv2.COLOR_BGR2RGB), (FIRST_SIZE, FIRST_SIZE))
        # torchvision's Resize(448) on a square image: PIL bilinear to 448x448.
        large = PILImage.fromarray(rgb).resize(
            (INPUT_SIZE, INPUT_SIZE), PILImage.Resampling.BILINEAR
        )
        x = torch.from_numpy(np.asarray(large, dtype=np.float32) / 255.0).permute(2, 0, 1)
        return ((x - self.mean) / self.std).unsqueeze(0)

    def logits(self, x: Any) -> tuple[Any, Any]:
        """The torch model's two heads for one input tensor."""
        with self.torch.no_grad():
            yaw, pitch = self.model(x)
            return yaw, pitch

    def angles(self, x: Any) -> tuple[float, float]:
        """Decoded (yaw, pitch) of the torch model for one input tensor."""
        return _decoded(self.logits(x))

    def timed(self, pixels: Image) -> tuple[tuple[float, float], dict[str, float]]:
        """The reference's angles for a face crop, with its stage timings."""
        t0 = time.perf_counter()
        x = self.tensor(pixels)
        t1 = time.perf_counter()
        heads = self.logits(x)
        t2 = time.perf_counter()
        yaw, pitch = _decoded(heads)
        t3 = time.perf_counter()
        timings = {
            "preprocess": (t1 - t0) * 1e3,
            "model": (t2 - t1) * 1e3,
            "postprocess": (t3 - t2) * 1e3,
        }
        return (yaw, pitch), timings


def _decoded(heads: tuple[Any, Any]) -> tuple[float, float]:
    yaw, pitch = heads
    return float(decode(yaw.numpy())[0][0]), float(decode(pitch.numpy())[0][0])


def _random_checkpoint(folder: Path, arch: str) -> Path:
    import torch

    from gazed.modeltools.export import build_l2cs

    torch.manual_seed(0)
    state = build_l2cs(arch).state_dict()
    for head in ("fc_yaw_gaze", "fc_pitch_gaze"):  # peaked bins, like trained weights
        state[f"{head}.weight"] = state[f"{head}.weight"] * 300.0
    path = folder / "random_l2cs.pkl"
    torch.save(state, path)
    return path


def _need(module: str, why: str) -> None:
    try:
        importlib.import_module(module)
    except ImportError:
        raise BenchError(
            f"{why} needs {module}: pip install torch==2.13.0 && pip install 'gazed[export]'"
        ) from None


def run_bench(
    config: Config,
    *,
    model: Path | None = None,
    checkpoint: Path | None = None,
    arch: str | None = None,
    video: Path | None = None,
    frames: int = 60,
    warmup: int = 5,
    face: str = "yunet",
    reference: bool = False,
    providers: bool = False,
) -> dict[str, Any]:
    """Measure the per-frame path (and the reference; with ``providers``, the model alone
    on every provider of :data:`PROVIDER_RUNS`); returns the report as a dict."""
    notes: list[str] = []
    named = config.model.estimator
    if not issubclass(resolve(ESTIMATORS, named, "model.estimator"), L2csEstimator):
        raise BenchError(
            f"model.estimator = {named!r}: gazed bench times the stages of the l2cs estimator "
            '(face, preprocess, model, postprocess); run it with model.estimator = "l2cs"'
        )
    if arch is not None and (model is not None or checkpoint is not None):
        raise BenchError(
            "--arch is the backbone of a random-weight export: not with --model "
            "or --checkpoint, whose backbone is theirs"
        )
    if video is not None and not video.exists():  # before any export; OpenCV says less
        raise BenchError(f"--video {video}: no such file")
    if model is None and checkpoint is None and Path(config.model.path).is_file():
        model = Path(config.model.path)
    if reference and model is not None and checkpoint is None:
        raise BenchError("--reference needs the torch weights of --model: give --checkpoint PKL")
    if reference:
        _need("torch", "--reference")
        _need("PIL", "--reference")
    if model is None:
        _need("torch", f"there is no model at {config.model.path}; a random-weight export")
    with tempfile.TemporaryDirectory(prefix="gazed-bench-") as scratch:
        folder = Path(scratch)
        sha256 = config.model.sha256
        if model is None:
            from gazed.modeltools.export import DEFAULT_ARCH, export_l2cs

            if checkpoint is None:
                backbone = arch or DEFAULT_ARCH
                checkpoint = _random_checkpoint(folder, backbone)
                notes.append(f"random weights ({backbone}): no real L2CS weights were given")
            model = folder / "l2cs.onnx"
            export_l2cs(checkpoint, model)
            sha256 = ""  # made here, so nothing to check it against
            notes.append(f"model exported from {checkpoint.name} for this run (not kept)")
        if reference or "torch" in sys.modules:
            notes.append("peak RSS includes torch, loaded for the export or the reference")
        measured = dataclasses.replace(
            config,
            model=dataclasses.replace(config.model, path=str(model), sha256=sha256),
            face=dataclasses.replace(config.face, detector=face),
        )
        estimator = L2csEstimator.from_config(measured)
        ref = _Reference(checkpoint) if reference and checkpoint is not None else None
        report = _measure(
            measured,
            estimator=estimator,
            ref=ref,
            frames=_frames(video, frames + warmup),
            warmup=warmup,
        )
        if providers:
            report["providers"] = providers_report(measured, frames=frames, warmup=warmup)
    if ref is not None and report["max_model_diff_deg"] > 0.01 and not estimator.model.decoded:
        notes.append(
            "the two models differ by more than 0.01 deg on the same tensor: an int8 model, "
            "or --checkpoint does not hold the weights of --model"
        )
    report.update(
        {
            "frames": frames,
            "video": str(video) if video else "synthetic 640x480",
            "face": face,
            "model": str(model),
            "provider": estimator.provider,
            "notes": notes,
            **_int8_report(estimator.model.int8_target),
        }
    )
    return report


def _int8_report(target: str | None) -> dict[str, str]:
    """This CPU and the int8 kernels it runs, and which CPUs the model is exact on."""
    cpu = this_cpu()
    if target is None:
        described = "none (not an int8 model of gazed's)"
    else:  # a model gazed refuses never gets here (gazed/vision/int8.py)
        described = f"{target} (exact on this CPU)"
    return {
        "cpu": cpu.name if cpu is not None else "unknown",
        "int8_path": cpu.int8_path if cpu is not None else "unknown: no x86 flags to read",
        "int8_target": described,
    }


def _measure(
    config: Config,
    *,
    estimator: L2csEstimator,
    ref: _Reference | None,
    frames: Iterator[tuple[Image, float]],
    warmup: int,
) -> dict[str, Any]:
    ours, theirs = _Timings(), _Timings()
    mapper = gaze_mapper(config)
    state = StateDetector(config.detector.params())
    state.reset(0)
    totals: list[float] = []
    ref_totals: list[float] = []
    angle_diff = model_diff = 0.0
    no_face = 0
    for index, (frame, decode_ms) in enumerate(frames):
        measured = index >= warmup
        t0 = time.perf_counter()
        face = estimator.primary_face(frame)
        face_ms = (time.perf_counter() - t0) * 1e3
        pixels = None if face is None else crop(frame, face.box)
        if face is None or pixels is None:
            no_face += measured
            continue
        # The same box for both pipelines; which runs first alternates from frame to frame,
        # so neither always finds the caches warm.
        ref_result = ref.timed(pixels) if ref is not None and index % 2 == 1 else None
        estimate = estimator.gaze_of(frame, face)
        t1 = time.perf_counter()
        t_us = index * 100_000
        sample = mapper.label(t_us, estimate)
        state(t_us, sample.aoi)
        core_ms = (time.perf_counter() - t1) * 1e3
        if ref is not None and ref_result is None:
            ref_result = ref.timed(pixels)
        if not measured:
            continue
        stage_ms = {"decode": decode_ms, "face": face_ms, **estimate.timings_ms, "core": core_ms}
        for stage, ms in stage_ms.items():
            ours.add(stage, ms)
        totals.append(sum(stage_ms.values()))
        if ref is not None and ref_result is not None:
            (ref_yaw, ref_pitch), ref_ms = ref_result
            for stage, ms in ref_ms.items():
                theirs.add(stage, ms)
            # The same frame, the same face box and the same core for both.
            ref_totals.append(decode_ms + face_ms + core_ms + sum(ref_ms.values()))
            # Outside the timings: our angles without the spread gate, and the reference
            # model on our tensor, which isolates the models from the preprocessing.
            tensor = estimator.model.tensor([pixels])
            ours_angles = estimator.model.angles(tensor)
            yaw, pitch = float(ours_angles.yaw_deg[0]), float(ours_angles.pitch_deg[0])
            angle_diff = max(angle_diff, abs(ref_yaw - yaw), abs(ref_pitch - pitch))
            same = ref.angles(ref.torch.from_numpy(tensor))
            model_diff = max(model_diff, abs(same[0] - yaw), abs(same[1] - pitch))
    if not totals:
        raise BenchError("no frame had a face to measure; try --face none")
    report: dict[str, Any] = {
        "fps": round(1e3 / float(np.mean(totals)), 2),
        "total": {
            "median_ms": round(float(np.median(totals)), 3),
            "p95_ms": round(float(np.percentile(totals, 95)), 3),
        },
        "stages": ours.summary(),
        "frames_without_face": no_face,
        "peak_rss_mb": round(_peak_rss_mb(), 1),
    }
    if ref is not None:
        reference_fps = 1e3 / float(np.mean(ref_totals))
        report.update(
            {
                "reference_fps": round(reference_fps, 2),
                "reference_stages": theirs.summary(),
                "ratio_vs_reference": round(report["fps"] / reference_fps, 2),
                "max_angle_diff_deg": round(angle_diff, 4),
                "max_model_diff_deg": round(model_diff, 6),
            }
        )
    return report


def _peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def format_report(report: dict[str, Any]) -> str:
    """The report as a table for a terminal."""
    lines = [
        f"gazed bench: {report['frames']} frames of {report['video']}, face {report['face']}, "
        f"provider {report['provider']}",
        f"model {report['model']}, int8 target {report['int8_target']}",
        f"CPU {report['cpu']}, int8 path {report['int8_path']}",
        *(f"note: {n}" for n in report["notes"]),
        "",
    ]
    reference = report.get("reference_stages", {})
    header = f"{'stage':<12}{'median ms':>11}{'p95 ms':>10}"
    if reference:
        header += f"{'ref median':>12}{'ref p95':>10}"
    lines.append(header)
    for stage in (*STAGES, "total"):
        row = report["total"] if stage == "total" else report["stages"].get(stage)
        if row is None:
            continue
        line = f"{stage:<12}{row['median_ms']:>11.2f}{row['p95_ms']:>10.2f}"
        if stage in reference:
            line += f"{reference[stage]['median_ms']:>12.2f}{reference[stage]['p95_ms']:>10.2f}"
        lines.append(line)
    lines.append("")
    lines.append(f"fps {report['fps']:.2f}, peak RSS {report['peak_rss_mb']:.0f} MB")
    if "providers" in report:
        lines += ["", "the model alone, one face a run:", providers_table(report["providers"])]
    if reference:
        lines.append(
            f"reference fps {report['reference_fps']:.2f}: gazed is "
            f"{report['ratio_vs_reference']:.2f}x; largest angle difference end to end "
            f"{report['max_angle_diff_deg']:.3f} deg, same tensor "
            f"{report['max_model_diff_deg']:.6f} deg"
        )
    return "\n".join(lines)
