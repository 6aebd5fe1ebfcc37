"""The providers' options and the bound input (gazed/vision/providers.py). The GPU
providers cannot run here: what is tested is what gazed hands ONNX Runtime for them, and
the I/O binding's path on the CPU provider, whose buffer is in host memory."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gazed.vision.gaze_model import GazeModel
from gazed.vision.providers import CUDA, ENGINE_CACHE, TENSORRT, engine_cache, with_options
from tests.support.models import write_model


def test_tensorrt_keeps_its_engines_beside_the_model_and_fp16_is_asked(tmp_path: Path) -> None:
    model = tmp_path / "l2cs.onnx"
    (trt, options), (cuda, cuda_options), cpu = with_options(
        [TENSORRT, CUDA, "CPUExecutionProvider"], model, fp16=True
    )
    assert (trt, cuda, cpu) == (TENSORRT, CUDA, "CPUExecutionProvider")
    cache = tmp_path / ENGINE_CACHE
    assert options == {
        "device_id": "0",
        "trt_fp16_enable": "True",
        "trt_engine_cache_enable": "True",
        "trt_engine_cache_path": str(cache),
        "trt_timing_cache_enable": "True",
        "trt_timing_cache_path": str(cache),
    }
    assert cache.is_dir()
    assert cache.stat().st_mode & 0o777 == 0o700  # engines are the lab's, no one else's
    assert cuda_options == {"device_id": "0"}
    ((_, fp32),) = with_options([TENSORRT], model, fp16=False)
    assert fp32["trt_fp16_enable"] == "False"


def test_a_cache_that_cannot_be_made_means_no_engine_cache(tmp_path: Path) -> None:
    # A file in its place fails the mkdir as a read-only folder would (and does so as root).
    (tmp_path / ENGINE_CACHE).write_text("")
    assert engine_cache(tmp_path / "l2cs.onnx") is None
    ((_, options),) = with_options([TENSORRT], tmp_path / "l2cs.onnx", fp16=False)
    assert options == {"device_id": "0", "trt_fp16_enable": "False"}


@pytest.mark.parametrize("batch", ["batch", 1])
def test_the_bound_input_gives_what_the_plain_run_gives(tmp_path: Path, batch: int | str) -> None:
    path = write_model(tmp_path / "m.onnx", batch=batch)
    plain, bound = GazeModel(path, bind=False), GazeModel(path, bind=True)
    rng = np.random.default_rng(3)
    # Frames of one face, then of two (a new buffer), then of one again.
    for faces in (1, 1, 2, 1, 1):
        x = rng.standard_normal((faces, 3, 448, 448)).astype(np.float32)
        for want, got in zip(plain.run(x), bound.run(x), strict=True):
            np.testing.assert_array_equal(got, want)
    assert bound._bound is not None
    assert GazeModel(path)._bound is None  # the CPU provider runs plain unless asked
