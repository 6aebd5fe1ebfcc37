"""The exporter: a random-weight checkpoint in the official key layout, exported and checked.

The real L2CSNet_gaze360.pkl is not available here; a state dict with its exact keys and
shapes, loaded with strict=True, shows that the real file loads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="the exporter needs torch (the export extra)")
onnx = pytest.importorskip("onnx", reason="the exporter check needs onnx")

from gazed.errors import ExportError  # noqa: E402
from gazed.modeltools.export import (  # noqa: E402
    arch_of,
    build_l2cs,
    export_l2cs,
    load_checkpoint,
)
from gazed.vision.gaze_model import GazeModel  # noqa: E402
from gazed.vision.preprocess import INPUT_SIZE  # noqa: E402
from tests.support.cli import run_cli  # noqa: E402

OFFICIAL_PREFIXES = {"conv1", "bn1", "layer1", "layer2", "layer3", "layer4"}
OFFICIAL_HEADS = {"fc_yaw_gaze", "fc_pitch_gaze", "fc_finetune"}


def _state(scale: float = 300.0, seed: int = 0) -> dict[str, Any]:
    torch.manual_seed(seed)
    state: dict[str, Any] = build_l2cs().state_dict()
    # Random init gives nearly flat bins; larger head weights make the check meaningful.
    for head in ("fc_yaw_gaze", "fc_pitch_gaze"):
        state[f"{head}.weight"] = state[f"{head}.weight"] * scale
    return state


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("ckpt") / "L2CSNet_gaze360.pkl"
    torch.save(_state(), path)
    return path


@pytest.fixture(scope="module")
def exported(checkpoint: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("onnx") / "l2cs.onnx"
    check = export_l2cs(checkpoint, out)
    assert check.max_logit_diff is not None
    assert check.max_logit_diff <= 1e-4
    assert check.max_angle_diff_deg <= 0.01
    return out


def test_the_rebuilt_architecture_has_the_official_key_layout() -> None:
    keys = build_l2cs().state_dict().keys()
    assert {k.split(".")[0] for k in keys} == OFFICIAL_PREFIXES | OFFICIAL_HEADS
    shapes = {k: tuple(v.shape) for k, v in build_l2cs().state_dict().items()}
    assert shapes["fc_yaw_gaze.weight"] == (90, 2048)
    assert shapes["fc_finetune.weight"] == (3, 2051)
    assert shapes["layer3.5.conv3.weight"] == (1024, 256, 1, 1)
    assert len([k for k in keys if k.endswith("conv1.weight")]) == 1 + 16  # stem + blocks


def test_the_export_is_opset_17_with_a_dynamic_batch(exported: Path) -> None:
    model = onnx.load(str(exported))
    assert [o.version for o in model.opset_import if o.domain in ("", "ai.onnx")] == [17]
    (image,) = model.graph.input
    dims = image.type.tensor_type.shape.dim
    assert dims[0].dim_param == "batch"
    assert [d.dim_value for d in dims[1:]] == [3, INPUT_SIZE, INPUT_SIZE]
    assert [o.name for o in model.graph.output] == ["yaw", "pitch"]


def test_the_exported_model_agrees_with_torch(checkpoint: Path, exported: Path) -> None:
    model = build_l2cs()
    model.load_state_dict(load_checkpoint(checkpoint), strict=True)
    model.eval()
    x = np.random.default_rng(7).standard_normal((3, 3, 448, 448)).astype(np.float32)
    with torch.no_grad():
        yaw, pitch = (t.numpy() for t in model(torch.from_numpy(x)))
    from gazed.vision.decoding import decode

    got = GazeModel(exported).angles(x)
    assert np.abs(got.yaw_deg - decode(yaw)[0]).max() <= 0.01
    assert np.abs(got.pitch_deg - decode(pitch)[0]).max() <= 0.01
    assert np.ptp(got.yaw_deg) > 1.0  # the inputs give different angles: the check has teeth


def test_the_decoded_variant_agrees_with_the_plain_one(
    checkpoint: Path, exported: Path, tmp_path: Path
) -> None:
    decoded = tmp_path / "decoded.onnx"
    export_l2cs(checkpoint, decoded, decoded=True)
    x = np.random.default_rng(8).standard_normal((2, 3, 448, 448)).astype(np.float32)
    plain, inline = GazeModel(exported).angles(x), GazeModel(decoded).angles(x)
    assert GazeModel(decoded).decoded
    for name in ("yaw_deg", "pitch_deg", "yaw_spread_deg", "pitch_spread_deg"):
        assert np.abs(getattr(plain, name) - getattr(inline, name)).max() <= 0.01


def test_the_first_head_is_yaw(tmp_path: Path) -> None:
    """The L2CS naming trap, pinned: fc_yaw_gaze comes out as `yaw` (on ResNet-18: the
    heads are named alike on every backbone, and it exports in a fraction of the time)."""
    state = build_l2cs("resnet18").state_dict()
    for head, peak in (("fc_yaw_gaze", 60), ("fc_pitch_gaze", 30)):
        state[f"{head}.weight"] = torch.zeros_like(state[f"{head}.weight"])
        bias = torch.full((90,), -50.0)
        bias[peak] = 50.0
        state[f"{head}.bias"] = bias
    path = tmp_path / "trap.pkl"
    torch.save(state, path)
    export_l2cs(path, tmp_path / "trap.onnx")
    got = GazeModel(tmp_path / "trap.onnx").angles(np.zeros((1, 3, 448, 448), np.float32))
    assert got.yaw_deg == pytest.approx([60 * 4 - 180])  # +60 degrees
    assert got.pitch_deg == pytest.approx([30 * 4 - 180])  # -60 degrees


def _save(tmp_path: Path, obj: object) -> Path:
    path = tmp_path / "c.pkl"
    torch.save(obj, path)
    return path


def test_checkpoint_errors(tmp_path: Path) -> None:
    state = build_l2cs().state_dict()
    missing = {k: v for k, v in state.items() if not k.startswith("fc_pitch_gaze")}
    with pytest.raises(ExportError, match=r"keys 2 missing \(e\.g\. fc_pitch_gaze\.bias"):
        load_checkpoint(_save(tmp_path, missing))
    extra = {**state, "fc.weight": torch.zeros(1)}
    with pytest.raises(ExportError, match=r"1 unexpected \(e\.g\. fc\.weight\)"):
        load_checkpoint(_save(tmp_path, extra))
    shaped = {**state, "fc_yaw_gaze.weight": torch.zeros(28, 2048)}
    with pytest.raises(ExportError, match=r"fc_yaw_gaze\.weight has shape \[28, 2048\]"):
        load_checkpoint(_save(tmp_path, shaped))
    with pytest.raises(ExportError, match="not a state dict"):
        load_checkpoint(_save(tmp_path, [1, 2, 3]))
    junk = tmp_path / "junk.pkl"
    junk.write_bytes(b"\x00\x01 definitely not a checkpoint")
    with pytest.raises(ExportError, match="not a torch checkpoint"):
        load_checkpoint(junk)
    with pytest.raises(ExportError, match="no such checkpoint file"):
        load_checkpoint(tmp_path / "absent.pkl")


def test_non_finite_weights_and_a_folder_as_output_are_refused(tmp_path: Path) -> None:
    state = build_l2cs().state_dict()
    state["fc_yaw_gaze.weight"] = torch.full_like(state["fc_yaw_gaze.weight"], float("nan"))
    with pytest.raises(ExportError, match=r"fc_yaw_gaze\.weight holds nan or inf"):
        load_checkpoint(_save(tmp_path, state))
    good = _save(tmp_path, build_l2cs().state_dict())
    with pytest.raises(ExportError, match="is a folder"):
        export_l2cs(good, tmp_path)


def test_a_dataparallel_checkpoint_loads(tmp_path: Path) -> None:
    state = {f"module.{k}": v for k, v in build_l2cs().state_dict().items()}
    assert set(load_checkpoint(_save(tmp_path, state))) == set(build_l2cs().state_dict())


def test_the_command_exits_2_on_a_bad_checkpoint(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pkl"
    junk.write_bytes(b"junk")
    result = run_cli("export-l2cs", junk, tmp_path / "out.onnx")
    assert result.code == 2
    assert "not a torch checkpoint" in result.err
    assert not (tmp_path / "out.onnx").exists()


@pytest.mark.parametrize(
    ("arch", "features", "last_block"),
    [("resnet18", 512, "layer4.1.conv2.weight"), ("resnet34", 512, "layer3.5.conv2.weight")],
)
def test_the_lighter_backbones_of_getarch_export_and_run(
    tmp_path: Path, arch: str, features: int, last_block: str
) -> None:
    """ResNet-18 and 34 (L2CS's BasicBlock backbones): read off the checkpoint's keys,
    exported, and run by gazed as it runs the paper's ResNet-50."""
    torch.manual_seed(1)
    state: dict[str, Any] = build_l2cs(arch).state_dict()
    assert state["fc_yaw_gaze.weight"].shape == (90, features)
    assert last_block in state
    assert not any(".conv3." in key for key in state)  # no bottlenecks
    assert arch_of(state) == arch
    for head in ("fc_yaw_gaze", "fc_pitch_gaze"):
        state[f"{head}.weight"] = state[f"{head}.weight"] * 300.0
    path = tmp_path / f"{arch}.pkl"
    torch.save(state, path)
    check = export_l2cs(path, tmp_path / f"{arch}.onnx")
    assert check.arch == arch
    assert check.max_logit_diff is not None
    assert check.max_logit_diff <= 1e-4
    model = GazeModel(tmp_path / f"{arch}.onnx")
    x = np.random.default_rng(2).standard_normal((1, 3, INPUT_SIZE, INPUT_SIZE))
    assert np.isfinite(model.angles(x.astype(np.float32)).yaw_deg).all()


def test_a_checkpoint_of_no_known_backbone_is_told_against_resnet_50(tmp_path: Path) -> None:
    state = build_l2cs("resnet18").state_dict()
    odd = {k: v for k, v in state.items() if not k.startswith("layer4.1.")}
    assert arch_of(odd) == "resnet50"
    with pytest.raises(ExportError, match=r"not an L2CS-Net ResNet-50 checkpoint: keys"):
        load_checkpoint(_save(tmp_path, odd))
