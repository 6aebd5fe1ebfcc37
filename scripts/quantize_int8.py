"""Make a static QDQ int8 gaze model calibrated on real face crops, and report its cost.

U8 activations and S8 per-channel weights (dynamic quantisation is several times slower on
this kind of CPU). Calibration crops are the faces YuNet finds in a video, preprocessed
exactly as at run time; a held-out set of crops (other frames) measures the deviation of
the int8 angles from the fp32 ones, in degrees, and the speed of both, side by side:

    python scripts/quantize_int8.py --model l2cs.onnx --video faces.mp4 \\
        --face-model face_detection_yunet.onnx --out l2cs_int8.onnx [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from gazed.faces import FaceError, YunetDetector
from gazed.gaze_model import GazeModel, ModelError
from gazed.preprocess import crop, to_tensor

Tensor = npt.NDArray[np.float32]


def face_tensors(video: Path, face_model: Path, *, every: int = 1) -> Iterator[tuple[int, Tensor]]:
    """(frame index, [1, 3, 448, 448] tensor) for every face in every ``every``-th frame."""
    detector = YunetDetector(face_model)
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise FaceError(f"{video}: cannot be opened as a video")
    index = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                return
            if index % every == 0:
                image = np.asarray(frame, dtype=np.uint8)
                for face in detector.detect(image):
                    pixels = crop(image, face.box)
                    if pixels is not None:
                        yield index, to_tensor([pixels])
            index += 1
    finally:
        capture.release()


class _Reader:
    """onnxruntime's calibration data reader over a list of tensors."""

    def __init__(self, name: str, tensors: list[Tensor]) -> None:
        self._items = iter([{name: t} for t in tensors])

    def get_next(self) -> dict[str, Tensor] | None:
        return next(self._items, None)


def quantize(model: Path, out: Path, calibration: list[Tensor], input_name: str) -> None:
    """Static QDQ quantisation of ``model`` into ``out``."""
    from onnxruntime.quantization import (
        CalibrationMethod,
        QuantFormat,
        QuantType,
        quantize_static,
    )
    from onnxruntime.quantization.shape_inference import quant_pre_process

    with tempfile.TemporaryDirectory(prefix="gazed-int8-") as scratch:
        prepared = Path(scratch) / "prepared.onnx"
        quant_pre_process(str(model), str(prepared), skip_symbolic_shape=True)
        quantize_static(
            str(prepared),
            str(out),
            _Reader(input_name, calibration),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
            calibrate_method=CalibrationMethod.MinMax,
        )


def _median_ms(model: GazeModel, tensors: list[Tensor], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        for tensor in tensors:
            start = time.perf_counter()
            model.run(tensor)
            times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


def compare(fp32: GazeModel, int8: GazeModel, held_out: list[Tensor]) -> dict[str, float]:
    """How far the int8 angles are from the fp32 ones, and how fast each model runs."""
    diffs = []
    for tensor in held_out:
        a, b = fp32.angles(tensor), int8.angles(tensor)
        diffs += [
            abs(float(a.yaw_deg[0] - b.yaw_deg[0])),
            abs(float(a.pitch_deg[0] - b.pitch_deg[0])),
        ]
    timed = held_out[: min(len(held_out), 10)]
    fp32.run(timed[0])  # warm-up
    int8.run(timed[0])
    fp32_ms, int8_ms = _median_ms(fp32, timed, 2), _median_ms(int8, timed, 2)
    return {
        "held_out_crops": len(held_out),
        "max_diff_deg": round(max(diffs), 4),
        "median_diff_deg": round(statistics.median(diffs), 4),
        "fp32_ms": round(fp32_ms, 2),
        "int8_ms": round(int8_ms, 2),
        "speedup": round(fp32_ms / int8_ms, 2),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="the fp32 ONNX model")
    parser.add_argument("--video", type=Path, required=True, help="a video with faces")
    parser.add_argument("--face-model", type=Path, required=True, help="YuNet ONNX")
    parser.add_argument("--out", type=Path, required=True, help="the int8 ONNX model to write")
    parser.add_argument("--calibration", type=int, default=64, help="calibration crops (64)")
    parser.add_argument("--held-out", type=int, default=32, help="crops for the comparison (32)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        fp32 = GazeModel(args.model)  # the signature is checked before any work
        # Even frames calibrate, odd frames measure: the two sets never share a crop.
        calibration: list[Tensor] = []
        held_out: list[Tensor] = []
        for index, tensor in face_tensors(args.video, args.face_model):
            chosen, limit = (
                (calibration, args.calibration) if index % 2 == 0 else (held_out, args.held_out)
            )
            if len(chosen) < limit:
                chosen.append(tensor)
            if len(calibration) >= args.calibration and len(held_out) >= args.held_out:
                break
        if not calibration or not held_out:
            print(f"{args.video}: no faces found to calibrate on", file=sys.stderr)
            return 2
        quantize(args.model, args.out, calibration, fp32.input_name)
        report = {"calibration_crops": len(calibration), "out": str(args.out)}
        report.update(compare(fp32, GazeModel(args.out), held_out))
    except (ModelError, FaceError) as why:
        print(f"quantize_int8: {why}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"int8 model {args.out}: calibrated on {report['calibration_crops']} face crops; "
            f"on {report['held_out_crops']} held-out crops the angles differ from fp32 by "
            f"{report['median_diff_deg']} deg (median), {report['max_diff_deg']} deg (max); "
            f"{report['fp32_ms']} ms fp32 vs {report['int8_ms']} ms int8 "
            f"({report['speedup']}x)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
