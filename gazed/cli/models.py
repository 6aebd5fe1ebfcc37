"""``gazed export-l2cs``, ``gazed bench`` and ``gazed models``: the model files and their speed."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import structlog

from gazed.checksum import sha256_of
from gazed.cli.options import Subparsers, config_options, count
from gazed.config import load_config
from gazed.errors import EXIT_OK
from gazed.modeltools.export import ARCHS, DEFAULT_ARCH  # torch: only to build a model

log = structlog.get_logger("gazed")


def register(commands: Subparsers) -> None:
    """Add ``gazed export-l2cs``, ``gazed bench`` and ``gazed models``."""
    export = commands.add_parser(
        "export-l2cs",
        help="convert the official L2CS-Net checkpoint to the canonical ONNX model",
        description="Rebuild L2CS-Net (90 bins, on the ResNet-18, 34, 50, 101 or 152 "
        "backbone the checkpoint holds), load CHECKPOINT strictly, export "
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
    export.set_defaults(handler=_export)

    bench = commands.add_parser(
        "bench",
        help="per-stage latency and throughput, optionally beside the reference pipeline",
        description="Run the real per-frame path (decode, face, preprocess, model, "
        "postprocess, core) and print per-stage medians and p95s, frames per second and peak "
        "RSS; --reference runs the torch-eager official pipeline in alternation on the same "
        "frames, boxes and weights. Without real weights a random-weight export is used.",
    )
    config_options(bench)
    bench.add_argument("--model", type=Path, help="ONNX model (default: model.path if present)")
    bench.add_argument(
        "--checkpoint", type=Path, help="L2CS .pkl: the weights for --reference (and the export)"
    )
    bench.add_argument(
        "--arch",
        choices=list(ARCHS),
        help="the backbone of the random-weight export, without --model or --checkpoint "
        f"(default {DEFAULT_ARCH}, the paper's)",
    )
    bench.add_argument("--video", type=Path, help="a video file (default: synthetic frames)")
    bench.add_argument("--frames", type=count(1, 100_000), default=60, help="frames measured (60)")
    bench.add_argument(
        "--warmup", type=count(0, 1000), default=5, help="frames run before measuring (5)"
    )
    bench.add_argument("--face", choices=["yunet", "none"], help="default: face.detector")
    bench.add_argument("--reference", action="store_true", help="also run the torch reference")
    bench.add_argument(
        "--providers",
        action="store_true",
        help="also the model alone on every ONNX Runtime provider: CPU, CUDA, TensorRT "
        "(fp32 and fp16), those this onnxruntime lacks named as such",
    )
    bench.add_argument("--json", action="store_true", help="one JSON object")
    bench.set_defaults(handler=_bench)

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
    fetch.set_defaults(handler=_fetch)


def _export(args: argparse.Namespace) -> int:
    from gazed.modeltools.export import export_l2cs

    check = export_l2cs(args.checkpoint, args.out, decoded=args.decoded)
    log.info(
        "exported",
        out=str(args.out),
        arch=check.arch,
        sha256=sha256_of(args.out),
        max_logit_diff=check.max_logit_diff,
        max_angle_diff_deg=check.max_angle_diff_deg,
    )
    return EXIT_OK


def _bench(args: argparse.Namespace) -> int:
    from gazed.modeltools.bench import format_report, run_bench

    config = load_config(args.config, args.overrides)
    report = run_bench(
        config,
        model=args.model,
        checkpoint=args.checkpoint,
        arch=args.arch,
        video=args.video,
        frames=args.frames,
        warmup=args.warmup,
        face=args.face or config.face.detector,
        reference=args.reference,
        providers=args.providers,
    )
    print(json.dumps(report) if args.json else format_report(report))
    return EXIT_OK


def _fetch(args: argparse.Namespace) -> int:
    from gazed.modeltools.fetch import fetch

    for line in fetch(args.dir, args.names):
        print(line)
    return EXIT_OK
