"""Make a static QDQ int8 gaze model calibrated on real face crops, and report its cost.

U8 activations and S8 per-channel weights (dynamic quantisation is several times slower on
this kind of CPU). By default (``--target any``) the weights have 7 bits, [-64, 64], so the
int8 sums are exact on every x86-64 CPU; ``--target vnni`` keeps 8 bits, exact only on CPUs
with VNNI or AMX, where gazed alone will run the file (gazed/vision/int8.py says why). The
target is written in the model's metadata. Calibration crops are the faces YuNet finds in
a video, preprocessed exactly as at run time; a held-out set of crops (other frames)
measures the deviation of the int8 angles from the fp32 ones, in degrees, and the speed of
both, side by side:

    python scripts/quantize_int8.py --model l2cs.onnx --video faces.mp4 \\
        --face-model face_detection_yunet.onnx --out l2cs_int8.onnx [--json]

The stem convolution is first rewritten as a space-to-depth and a stride-1 convolution
(``gazed/modeltools/space_to_depth.py``), which the int8 kernels run faster. Each
convolution then gets the ONNX Runtime kernel that is faster for it on this machine
(``gazed/modeltools/int8_kernels.py``: the direct VNNI kernel or im2col plus QGEMM, which
runs on AMX where the CPU has it), measured alone and then checked on the whole model; the
numbers do not change. Run it on the machine that will run gazed, or pass ``--conv-kernels direct``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import onnx
from onnx import helper

from gazed.errors import GazedError, KernelError
from gazed.modeltools.int8_kernels import (
    choose_gemm,
    movable,
    on_gemm,
    quantized_convs,
    route_to_gemm,
    single_conv,
)
from gazed.modeltools.int8_marks import mark
from gazed.modeltools.space_to_depth import rewrite_stem
from gazed.study.analyze import video_frames
from gazed.vision.faces import YunetDetector
from gazed.vision.gaze_model import GazeModel, session_options
from gazed.vision.int8 import TARGET_ANY, TARGETS, WEIGHTS_KEY, metadata, this_cpu
from gazed.vision.preprocess import crop

Tensor = npt.NDArray[np.float32]


def face_tensors(video: Path, face_model: Path, model: GazeModel) -> Iterator[tuple[int, Tensor]]:
    """(frame index, [1, 3, 448, 448] tensor, preprocessed for ``model``'s layout) for every
    face in every frame of ``video``."""
    detector = YunetDetector(face_model)
    for _, index, image in video_frames(video, 0):
        for face in detector.detect(image):
            pixels = crop(image, face.box)
            if pixels is not None:
                yield index, model.tensor([pixels])


class _Reader:
    """onnxruntime's calibration data reader over a list of tensors."""

    def __init__(self, name: str, tensors: list[Tensor]) -> None:
        self._items = iter([{name: t} for t in tensors])

    def get_next(self) -> dict[str, Tensor] | None:
        return next(self._items, None)


def quantize(
    model: Path, out: Path, calibration: list[Tensor], input_name: str, target: str = TARGET_ANY
) -> None:
    """Static QDQ quantisation of ``model`` into ``out``, exact on the CPUs of ``target``."""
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
            # ONNX Runtime's reduced range is [-64, 64] for S8 weights, and leaves activations
            # at 8 bits: exactly the weights whose pairs of products fit 16 bits.
            reduce_range=target == TARGET_ANY,
            calibrate_method=CalibrationMethod.MinMax,
        )


@contextmanager
def _runtime_errors(what: str) -> Iterator[None]:
    """onnxruntime's own exceptions (plain ``Exception`` subclasses) as one-line errors."""
    try:
        yield
    except Exception as why:
        if not type(why).__module__.startswith("onnxruntime"):
            raise
        first = (str(why).strip().splitlines() or [type(why).__name__])[0]
        raise KernelError(f"{what}: onnxruntime failed: {first}") from None


def _session(model: onnx.ModelProto) -> Any:
    import onnxruntime as ort

    return ort.InferenceSession(
        model.SerializeToString(), session_options(), providers=["CPUExecutionProvider"]
    )


def tensors_of(
    model: onnx.ModelProto, tensor: Tensor, names: list[str]
) -> dict[str, npt.NDArray[Any]]:
    """The values the uint8 tensors ``names`` of ``model`` take for the input ``tensor``."""
    probe = onnx.ModelProto()
    probe.CopyFrom(model)
    known = {o.name for o in probe.graph.output}
    probe.graph.output.extend(
        helper.make_tensor_value_info(name, onnx.TensorProto.UINT8, None)
        for name in names
        if name not in known
    )
    session = _session(probe)
    outputs = [o.name for o in session.get_outputs()]
    values = session.run(None, {session.get_inputs()[0].name: tensor})
    found = dict(zip(outputs, values, strict=True))
    return {name: found[name] for name in names}


def time_convs(
    model: onnx.ModelProto, tensor: Tensor, repeats: int = 15
) -> dict[str, tuple[float, float]]:
    """(direct ms, QGEMM ms) for each convolution that can be moved, each alone on its real
    input (NHWC, as the CPU provider runs it), the two kernels in alternation."""
    convs = [c for c in quantized_convs(model) if movable(model, c)]
    inputs = tensors_of(model, tensor, sorted({c.activation for c in convs}))
    timings = {}
    for conv in convs:
        x = np.ascontiguousarray(inputs[conv.activation][:1].transpose(0, 2, 3, 1))
        hw = (int(x.shape[1]), int(x.shape[2]))
        sessions = [_session(single_conv(model, conv, hw, gemm=gemm)) for gemm in (False, True)]
        times: tuple[list[float], list[float]] = ([], [])
        for session in sessions:
            session.run(None, {conv.activation: x})  # warm-up
        for _ in range(repeats):
            for session, spent in zip(sessions, times, strict=True):
                start = time.perf_counter()
                session.run(None, {conv.activation: x})
                spent.append((time.perf_counter() - start) * 1e3)
        timings[conv.name] = (statistics.median(times[0]), statistics.median(times[1]))
    return timings


def time_models(
    models: dict[str, GazeModel], tensors: list[Tensor], rounds: int
) -> dict[str, float]:
    """Median ms per inference of each model on the same crops. Each model runs a block of
    inferences in turn, its first one untimed, as the daemon runs one model back to back;
    the blocks alternate over ``rounds`` so that the machine's noise falls on all of them."""
    times: dict[str, list[float]] = {label: [] for label in models}
    for _ in range(rounds):
        for label, model in models.items():
            model.run(tensors[0])
            for tensor in tensors:
                start = time.perf_counter()
                model.run(tensor)
                times[label].append((time.perf_counter() - start) * 1e3)
    return {label: round(statistics.median(spent), 2) for label, spent in times.items()}


def _same_outputs(a: onnx.ModelProto, b: onnx.ModelProto, tensors: list[Tensor]) -> bool:
    first, second = _session(a), _session(b)
    for tensor in tensors:
        feed = {first.get_inputs()[0].name: tensor}
        for x, y in zip(first.run(None, feed), second.run(None, feed), strict=True):
            if not np.array_equal(x, y):
                return False
    return True


def choose_kernels(
    qdq: Path, out: Path, tensors: list[Tensor], mode: str, target: str = TARGET_ANY
) -> dict[str, object]:
    """Write ``qdq`` to ``out`` with each convolution on the kernel ``mode`` asks for,
    marked for ``target`` (gazed/modeltools/int8_marks.py), after checking that the written
    model's outputs are bit for bit those of ``qdq`` on ``tensors``.

    ``measure`` times every convolution on both kernels, then the whole model three ways
    (all direct, which is ONNX Runtime's own choice, as measured, all QGEMM) and keeps the
    fastest of the three medians.
    """
    model = onnx.load(str(qdq))
    names = [conv.name for conv in quantized_convs(model) if movable(model, conv)]
    candidates: dict[str, set[str]] = {"direct": set()}
    if mode == "gemm":
        candidates = {"gemm": set(names)}
    elif mode == "measure" and names:
        with _runtime_errors("timing the convolutions"):
            measured = choose_gemm(time_convs(model, tensors[0]))
        candidates = {"direct": set(), "measured": measured, "gemm": set(names)}
    whole: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="gazed-kernels-") as scratch:
        paths = {label: Path(scratch) / f"{label}.onnx" for label in candidates}
        routed = {label: route_to_gemm(model, chosen) for label, chosen in candidates.items()}
        for label, candidate in routed.items():
            mark(candidate, target)
            onnx.save(candidate, str(paths[label]))
        with _runtime_errors("timing the whole model"):
            if len(paths) > 1:
                opened = {label: GazeModel(path) for label, path in paths.items()}
                whole = time_models(opened, tensors, 6)
        best = min(whole, key=whole.__getitem__) if whole else next(iter(candidates))
        with _runtime_errors("checking the outputs"):
            if best != "direct" and not _same_outputs(model, routed[best], tensors):
                raise KernelError(
                    f"the {best} choice changes the model's outputs with this onnxruntime "
                    "(it needs 1.32 or later); use --conv-kernels direct"
                )
        shutil.copyfile(paths[best], out)
    written = routed[best]
    moved = sorted(c.name for c in quantized_convs(written) if on_gemm(written, c))
    report: dict[str, object] = {
        "conv_kernels": best,
        "gemm_convs": len(moved),
        "direct_convs": len(quantized_convs(written)) - len(moved),
        "moved_to_gemm": moved,
    }
    if whole:
        report["whole_model_ms"] = whole
    return report


def compare(fp32: GazeModel, int8: GazeModel, held_out: list[Tensor]) -> dict[str, float]:
    """How far the int8 angles are from the fp32 ones, and how fast each model runs."""
    diffs = []
    for tensor in held_out:
        a, b = fp32.angles(tensor), int8.angles(tensor)
        diffs += [
            abs(float(a.yaw_deg[0] - b.yaw_deg[0])),
            abs(float(a.pitch_deg[0] - b.pitch_deg[0])),
        ]
    speed = time_models({"fp32": fp32, "int8": int8}, held_out[:10], 2)
    fp32_ms, int8_ms = speed["fp32"], speed["int8"]
    return {
        "held_out_crops": len(held_out),
        "max_diff_deg": round(max(diffs), 4),
        "median_diff_deg": round(statistics.median(diffs), 4),
        "fp32_ms": fp32_ms,
        "int8_ms": int8_ms,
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
    parser.add_argument(
        "--conv-kernels",
        choices=("measure", "direct", "gemm"),
        default="measure",
        help="ONNX Runtime kernel per convolution: measured here (default), all direct "
        "(VNNI), or all im2col + QGEMM (AMX where the CPU has it)",
    )
    parser.add_argument(
        "--target",
        choices=TARGETS,
        default=TARGET_ANY,
        help="the CPUs the file is exact on: every x86-64 CPU, with 7-bit weights (default), "
        "or only CPUs with VNNI or AMX, with 8-bit weights",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    try:
        fp32 = GazeModel(args.model)  # the signature is checked before any work
        if not args.out.parent.is_dir():
            print(f"quantize_int8: --out {args.out}: its folder does not exist", file=sys.stderr)
            return 2
        cpu = this_cpu()
        if args.target != TARGET_ANY and (cpu is None or not cpu.vnni):
            print(
                f"quantize_int8: --target {args.target}: "
                + (
                    "this CPU's features cannot be read"
                    if cpu is None
                    else f"{cpu.name} has no VNNI"
                )
                + ", so the file could not be checked here; make it on the machine that will "
                f"run it, or use --target {TARGET_ANY}",
                file=sys.stderr,
            )
            return 2
        # Even frames calibrate, odd frames measure: the two sets never share a crop.
        calibration: list[Tensor] = []
        held_out: list[Tensor] = []
        for index, tensor in face_tensors(args.video, args.face_model, fp32):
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
        report: dict[str, object] = {
            "calibration_crops": len(calibration),
            "out": str(args.out),
            "target": args.target,
            "cpu": cpu.name if cpu is not None else "unknown",
            "int8_path": cpu.int8_path if cpu is not None else "unknown",
        }
        with tempfile.TemporaryDirectory(prefix="gazed-int8-") as scratch:
            source, qdq = args.model, Path(scratch) / "qdq.onnx"
            stem = rewrite_stem(onnx.load(str(args.model)))
            if stem is not None:
                source = Path(scratch) / "stem.onnx"
                onnx.save(stem, str(source))
            report["stem"] = "space-to-depth" if stem is not None else "as exported"
            quantize(source, qdq, calibration, fp32.input_name, args.target)
            timed = held_out[:10]
            report.update(choose_kernels(qdq, args.out, timed, args.conv_kernels, args.target))
        report.update(compare(fp32, GazeModel(args.out, layout=fp32.layout), held_out))
    except GazedError as why:
        print(f"quantize_int8: {why}", file=sys.stderr)
        return 2
    except OSError as why:
        where = f"{why.filename}: {why.strerror}" if why.filename else str(why)
        print(f"quantize_int8: {where}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(report))
    else:
        print(
            f"int8 model {args.out}: calibrated on {report['calibration_crops']} face crops; "
            f"on {report['held_out_crops']} held-out crops the angles differ from fp32 by "
            f"{report['median_diff_deg']} deg (median), {report['max_diff_deg']} deg (max); "
            f"{report['fp32_ms']} ms fp32 vs {report['int8_ms']} ms int8 "
            f"({report['speedup']}x); convolutions on the {report['conv_kernels']} choice: "
            f"{report['gemm_convs']} on QGEMM, {report['direct_convs']} direct"
        )
        print(
            f"target: {report['target']}, {metadata(args.target)[WEIGHTS_KEY]}; "
            f"this CPU ({report['cpu']}): {report['int8_path']}"
        )
        print(f"stem: {report['stem']}")
        if "whole_model_ms" in report:
            print(f"whole model, ms per inference by choice: {report['whole_model_ms']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
