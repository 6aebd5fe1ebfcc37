"""`gazed bench`: the report's shape on a tiny model, and the reference on a real export."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gazed.config import load_config
from gazed.errors import BenchError
from gazed.modeltools.bench import run_bench
from gazed.vision.int8 import this_cpu
from tests.support.cli import run_cli
from tests.support.models import marked, write_model
from tests.support.paths import asset


def test_bench_reports_every_stage(tmp_path: Path) -> None:
    model = write_model(tmp_path / "m.onnx")
    result = run_cli(
        "bench", "--model", model, "--face", "none", "--frames", "4", "--warmup", "1", "--json"
    )
    assert result.code == 0, result.err
    report = json.loads(result.out)
    assert set(report["stages"]) == {"decode", "face", "preprocess", "model", "postprocess", "core"}
    assert all(v["p95_ms"] >= v["median_ms"] >= 0 for v in report["stages"].values())
    assert report["fps"] > 0
    assert report["peak_rss_mb"] > 0
    assert report["provider"] == "CPUExecutionProvider"
    assert "reference_fps" not in report
    cpu = this_cpu()
    assert report["int8_path"] == (cpu.int8_path if cpu else "unknown: no x86 flags to read")
    assert report["int8_target"] == "none (not an int8 model of gazed's)"


def test_the_providers_side_by_side_with_those_missing_named(tmp_path: Path) -> None:
    import onnxruntime as ort

    model = write_model(tmp_path / "m.onnx")
    base: list[str | Path] = ["bench", "--model", model, "--face", "none", "--frames", "3"]
    base += ["--warmup", "1"]
    result = run_cli(*base, "--providers", "--json")
    assert result.code == 0, result.err
    rows = json.loads(result.out)["providers"]
    assert [r["provider"] for r in rows] == [
        "CPUExecutionProvider",
        "CUDAExecutionProvider",
        "TensorrtExecutionProvider",
        "TensorrtExecutionProvider fp16",
    ]
    cpu = rows[0]
    assert cpu["max_diff_vs_cpu_deg"] == 0
    assert cpu["fps"] > 0
    assert cpu["open_s"] >= 0
    available = ort.get_available_providers()
    for row in rows[1:]:
        if row["provider"].split()[0] not in available:
            assert row == {"provider": row["provider"], "missing": "not in this onnxruntime"}
    table = run_cli(*base, "--providers").out
    assert "the model alone, one face a run:" in table
    assert "TensorrtExecutionProvider fp16" in table
    assert "providers" not in json.loads(run_cli(*base, "--json").out)


def test_bench_text_table(tmp_path: Path) -> None:
    model = write_model(tmp_path / "m.onnx")
    result = run_cli("bench", "--model", model, "--face", "none", "--frames", "2", "--warmup", "0")
    assert result.code == 0, result.err
    assert "median ms" in result.out
    assert "fps" in result.out
    assert "int8 path " in result.out.splitlines()[2]
    int8 = marked(write_model(tmp_path / "int8.onnx"), "any")
    result = run_cli("bench", "--model", int8, "--face", "none", "--frames", "1", "--warmup", "0")
    assert result.out.splitlines()[1] == f"model {int8}, int8 target any (exact on this CPU)"


def test_bench_on_the_real_clip_with_yunet(tmp_path: Path) -> None:
    video = asset("faces_classroom_640x480.mp4")
    config = load_config(overrides=[f"face.model_path={asset('face_detection_yunet.onnx')}"])
    report = run_bench(
        config, model=write_model(tmp_path / "m.onnx"), video=video, frames=3, warmup=1
    )
    assert report["frames_without_face"] == 0
    assert report["stages"]["face"]["median_ms"] > 0


@pytest.mark.parametrize(
    ("args", "expected"),
    [(["--warmup", "-3"], "-3 must be from 0 to 1000"), (["--frames", "0"], "0 must be from 1")],
)
def test_bad_counts(tmp_path: Path, args: list[str], expected: str) -> None:
    result = run_cli("bench", "--model", write_model(tmp_path / "m.onnx"), *args)
    assert result.code == 2
    assert expected in result.err


def test_the_reference_needs_the_weights_of_the_model(tmp_path: Path) -> None:
    with pytest.raises(BenchError, match="give --checkpoint"):
        run_bench(load_config(), model=write_model(tmp_path / "m.onnx"), reference=True)
    not_a_video = tmp_path / "notes.mp4"
    not_a_video.write_text("not a video\n")
    args: list[str | Path] = ["--video", not_a_video, "--model", tmp_path / "m.onnx"]
    args += ["--face", "none"]
    result = run_cli("bench", *args)
    assert result.code == 2
    assert "cannot be opened as a video" in result.err


def test_the_reference_on_a_random_weight_export() -> None:
    pytest.importorskip("torch", reason="the reference pipeline needs torch")
    pytest.importorskip("PIL", reason="the reference pipeline needs pillow")
    # ResNet-18: the reference's path is the same for every backbone, at a fraction of the
    # export's time.
    report = run_bench(
        load_config(), face="none", frames=2, warmup=0, reference=True, arch="resnet18"
    )
    assert "random weights (resnet18): no real L2CS weights were given" in report["notes"]
    assert "peak RSS includes torch, loaded for the export or the reference" in report["notes"]
    assert report["max_model_diff_deg"] <= 0.01  # the same tensor in both models
    assert report["max_angle_diff_deg"] < 5.0  # PIL vs cv2 resize: about one grey level
    assert report["ratio_vs_reference"] > 0
    assert set(report["reference_stages"]) == {"preprocess", "model", "postprocess"}


def test_arch_is_for_the_random_weight_export_only(tmp_path: Path) -> None:
    result = run_cli("bench", "--model", write_model(tmp_path / "m.onnx"), "--arch", "resnet18")
    assert result.code == 2
    assert result.err.strip().endswith(
        "--arch is the backbone of a random-weight export: not with --model or --checkpoint, "
        "whose backbone is theirs"
    )
