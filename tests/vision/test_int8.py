"""int8 exactness on this CPU: the kernels' 16-bit sums, the CPU's flags, the refusal."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from gazed.errors import ModelError
from gazed.vision import gaze_model
from gazed.vision.gaze_model import GazeModel
from gazed.vision.int8 import (
    SAFE_WEIGHT,
    TARGET_KEY,
    Cpu,
    check_target,
    parse_cpuinfo,
    this_cpu,
)
from tests.support.models import marked, run_model, write_model

X86 = platform.machine().lower() in ("x86_64", "amd64")

AMD = """processor\t: 0
vendor_id\t: AuthenticAMD
model name\t: AMD EPYC
flags\t\t: fpu sse2 avx fma avx2 bmi2
"""
SAPPHIRE = """processor\t: 0
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: avx2 avx512f avx512dq avx512bw avx512vl avx512_vnni amx_tile amx_int8
processor\t: 1
model name\t: Intel(R) Xeon(R) Platinum 8480+
flags\t\t: avx2
"""


def test_the_cpus_flags_say_which_int8_path_it_takes() -> None:
    amd, xeon = parse_cpuinfo(AMD), parse_cpuinfo(SAPPHIRE)
    assert amd == Cpu("AMD EPYC", frozenset({"fpu", "sse2", "avx", "fma", "avx2", "bmi2"}))
    assert not amd.vnni
    assert amd.int8_path.startswith("AVX2 without VNNI: 16-bit pair sums")
    assert xeon is not None
    assert xeon.vnni
    assert xeon.int8_path.startswith("AMX (QGEMM) and AVX-512 VNNI")
    skylake = Cpu("Skylake", frozenset({"avx2", "avx512f", "avx512bw", "avx512dq", "avx512vl"}))
    assert skylake.int8_path.startswith("AVX-512 without VNNI")
    assert Cpu("Alder Lake", frozenset({"avx2", "avx_vnni"})).vnni
    assert parse_cpuinfo("processor\t: 0\nFeatures\t: fp asimd\n") is None  # not x86
    assert this_cpu(Path("/nonexistent/cpuinfo")) is None


def matmul_integer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """uint8 ``a`` @ int8 ``b`` in int32 by ONNX Runtime's CPU provider (its QGEMM kernel)."""
    graph = helper.make_graph(
        [helper.make_node("MatMulInteger", ["a", "b"], ["y"])],
        "qgemm",
        [helper.make_tensor_value_info("a", TensorProto.UINT8, list(a.shape))],
        [helper.make_tensor_value_info("y", TensorProto.INT32, None)],
        [numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    return run_model(model, {"a": a})[0]


@pytest.mark.skipif(not X86, reason="the 16-bit int8 sums are x86-64's; this is not x86-64")
def test_7_bit_weights_are_exact_here_and_8_bit_ones_only_with_vnni() -> None:
    """The cause, confirmed on whatever CPU runs the suite: full-range activations times the
    largest weights of each range, against the exact int32 products."""
    rng = np.random.default_rng(0)
    a = np.full((32, 256), 255, dtype=np.uint8)
    cpu = this_cpu()
    for limit in (SAFE_WEIGHT, 127):
        b = (rng.choice([-1, 1], size=(256, 64)) * limit).astype(np.int8)
        exact = a.astype(np.int64) @ b.astype(np.int64)
        wrong = int((matmul_integer(a, b) != exact).sum())
        if limit == SAFE_WEIGHT or (cpu is not None and cpu.vnni):
            assert wrong == 0, f"weights in +-{limit} on {cpu}"
        elif cpu is not None and cpu.flags & {"avx2", "avx512bw"}:
            # What --target vnni refuses: the vpmaddubsw kernels clip the pairs at 16 bits.
            assert wrong > 0, f"weights in +-{limit} on {cpu}"


NO_VNNI = Cpu("AMD EPYC", frozenset({"avx2"}))
VNNI = Cpu("Xeon", frozenset({"avx2", "avx512_vnni"}))


def test_a_vnni_model_is_refused_on_a_cpu_without_vnni(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    vnni = marked(write_model(tmp_path / "vnni.onnx"), "vnni")
    any_cpu = marked(write_model(tmp_path / "any.onnx"), "any")
    monkeypatch.setattr(gaze_model, "this_cpu", lambda: NO_VNNI)
    with pytest.raises(ModelError) as refused:
        GazeModel(vnni)
    assert str(refused.value) == (
        f"model.path = {str(vnni)!r}: an int8 model made with --target vnni, and AMD EPYC "
        "has no VNNI: its 16-bit int8 sums can saturate here and give wrong gaze; make the "
        "model again with scripts/quantize_int8.py --target any (exact on every x86-64 CPU), "
        "or use the fp32 model"
    )
    assert GazeModel(any_cpu).int8_target == "any"
    assert GazeModel(write_model(tmp_path / "fp32.onnx")).int8_target is None
    monkeypatch.setattr(gaze_model, "this_cpu", lambda: VNNI)
    assert GazeModel(vnni).int8_target == "vnni"
    monkeypatch.setattr(gaze_model, "this_cpu", lambda: None)
    with pytest.raises(ModelError, match="and this CPU's features cannot be read: its 16-bit"):
        GazeModel(vnni)


def test_an_unmarked_int8_file_is_exact_only_with_vnni(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """What scripts/quantize_int8.py made before the targets: ONNX Runtime's quantiser's
    file, 8-bit weights, nothing in the metadata."""
    path = write_model(tmp_path / "old.onnx")
    model = onnx.load(str(path))
    model.producer_name = "onnx.quantize"
    onnx.save(model, str(path))
    monkeypatch.setattr(gaze_model, "this_cpu", lambda: NO_VNNI)
    with pytest.raises(ModelError) as refused:
        GazeModel(path)
    assert str(refused.value).startswith(
        f"model.path = {str(path)!r}: an int8 model that does not say which CPUs it is exact "
        f"on (no {TARGET_KEY}: made before the targets, or elsewhere), and AMD EPYC has no "
        "VNNI: its 16-bit int8 sums can saturate here"
    )
    monkeypatch.setattr(gaze_model, "this_cpu", lambda: VNNI)
    assert GazeModel(path).int8_target == "unmarked"


def test_an_unknown_target_is_one_line() -> None:
    with pytest.raises(ModelError) as refused:
        check_target(Path("m.onnx"), "avx9", VNNI)
    assert str(refused.value) == (
        f"model.path = 'm.onnx': its metadata {TARGET_KEY} = 'avx9' is not one of any, vnni; "
        "make the file again with scripts/quantize_int8.py"
    )
