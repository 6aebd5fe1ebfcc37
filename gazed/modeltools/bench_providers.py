"""``gazed bench --providers``: the model alone on every ONNX Runtime provider side by side
(the CPU, CUDA, TensorRT in fp32 and fp16), on one face's tensor: how long the model takes
to open (TensorRT builds or reads its engine then), its median run, and how far its angles
are from the CPU's."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from gazed.config import Config
from gazed.vision.gaze_model import GazeModel
from gazed.vision.preprocess import INPUT_SIZE

PROVIDER_RUNS = (
    ("CPUExecutionProvider", False),
    ("CUDAExecutionProvider", False),
    ("TensorrtExecutionProvider", False),
    ("TensorrtExecutionProvider", True),
)
"""(provider, TensorRT in fp16) for ``--providers``: the CPU first, the others beside it."""


def providers_report(config: Config, *, frames: int, warmup: int) -> list[dict[str, Any]]:
    """The model alone on each of :data:`PROVIDER_RUNS`: the open (TensorRT builds its
    engine then, or reads it from its cache), the median run on one face's tensor, and how
    far its angles are from the CPU's on the same tensor."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    model = config.model
    rng = np.random.default_rng(1)
    tensor = rng.standard_normal((1, 3, INPUT_SIZE, INPUT_SIZE)).astype(np.float32)
    rows: list[dict[str, Any]] = []
    baseline: tuple[float, float] | None = None
    for name, fp16 in PROVIDER_RUNS:
        row: dict[str, Any] = {"provider": name + (" fp16" if fp16 else "")}
        rows.append(row)
        if name not in available:
            row["missing"] = "not in this onnxruntime"
            continue
        t0 = time.perf_counter()
        gaze = GazeModel(
            Path(model.path),
            providers=(name,),
            intra_op_threads=model.intra_op_threads,
            spin_wait_us=model.spin_wait_us,
            graph_optimization=model.graph_optimization,
            layout=model.layout,
            fp16=fp16,
        )
        row["open_s"] = round(time.perf_counter() - t0, 3)
        if gaze.provider != name:
            row["missing"] = f"fell back to {gaze.provider}"
            continue
        spent = []
        for index in range(warmup + frames):
            t0 = time.perf_counter()
            angles = gaze.angles(tensor)
            if index >= warmup:
                spent.append((time.perf_counter() - t0) * 1e3)
        got = (float(angles.yaw_deg[0]), float(angles.pitch_deg[0]))
        baseline = got if baseline is None else baseline
        median = float(np.median(spent))
        row |= {
            "median_ms": round(median, 3),
            "fps": round(1e3 / median, 2),
            "max_diff_vs_cpu_deg": round(
                max(abs(a - b) for a, b in zip(got, baseline, strict=True)), 4
            ),
        }
    return rows


def providers_table(rows: list[dict[str, Any]]) -> str:
    """The rows of :func:`providers_report` as a table for a terminal."""
    lines = [f"{'provider':<32}{'open s':>8}{'median ms':>11}{'fps':>9}{'vs CPU deg':>12}"]
    for row in rows:
        if "median_ms" in row:
            lines.append(
                f"{row['provider']:<32}{row['open_s']:>8.2f}{row['median_ms']:>11.2f}"
                f"{row['fps']:>9.2f}{row['max_diff_vs_cpu_deg']:>12.4f}"
            )
        else:
            lines.append(f"{row['provider']:<32}{row['missing']}")
    return "\n".join(lines)
