"""``model.estimator``: the estimator is chosen by its name in the registry, checked when
the configuration loads, and the one named is the one that runs."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from gazed.config import Config, load_config, to_toml
from gazed.errors import BenchError, ConfigError
from gazed.modeltools.bench import run_bench
from gazed.record.reader import read_recording
from gazed.registry import ESTIMATORS
from gazed.vision.estimator import GazeEstimate, Image, estimator_from_config
from gazed.vision.l2cs import L2csEstimator
from tests.support.cli import run_cli
from tests.support.live import hand_made
from tests.support.models import write_brightness_model

SHOWN = {"event": "shown", "page": 1, "t_us": 0, "transition_us": None, "deadline_us": None}


class ConstantEstimator:
    """An estimator of another kind: every frame looks at the same raw angles."""

    provider = "constant"

    def __init__(self, config: Config) -> None:
        self.config = config

    @classmethod
    def from_config(cls, config: Config) -> ConstantEstimator:
        return cls(config)

    def estimate(self, image_bgr: Image, t_capture_s: float) -> GazeEstimate:
        return GazeEstimate(12.5, -3.0)


@pytest.fixture
def constant(monkeypatch: pytest.MonkeyPatch) -> str:
    """The constant estimator, registered under a name of its own."""
    monkeypatch.setitem(ESTIMATORS, "constant", f"{__name__}:ConstantEstimator")
    return 'model.estimator="constant"'


def test_the_default_is_the_l2cs_estimator(tmp_path: Path) -> None:
    model = write_brightness_model(tmp_path / "model.onnx")
    config = load_config(overrides=[f"model.path={json.dumps(str(model))}", "face.detector=none"])
    assert config.model.estimator == "l2cs"
    assert isinstance(estimator_from_config(config), L2csEstimator)
    assert 'estimator = "l2cs"' in to_toml(config).split("[model]")[1].split("[face]")[0]


def test_an_unknown_estimator_is_one_line_naming_the_ones_there_are(tmp_path: Path) -> None:
    path = tmp_path / "gazed.toml"
    path.write_text('[model]\nestimator = "mobilegaze"\n')
    with pytest.raises(ConfigError) as raised:
        load_config(path)
    assert str(raised.value).endswith('model.estimator = "mobilegaze": must be one of "l2cs"')
    assert "\n" not in str(raised.value)


def test_a_registered_estimator_is_the_one_built(constant: str) -> None:
    config = load_config(overrides=[constant])
    built = estimator_from_config(config)
    assert isinstance(built, ConstantEstimator)
    assert built.config is config
    with pytest.raises(ConfigError, match=r'must be one of "l2cs" \| "constant"$'):
        load_config(overrides=['model.estimator="other"'])


def test_analyze_runs_the_estimator_the_configuration_names(tmp_path: Path, constant: str) -> None:
    frames = [
        ("frame", {"t_us": 100_000 * seq, "seq": seq, "yaw_raw": 0.0, "pitch_raw": 0.0})
        for seq in (1, 2)
    ]
    recording = hand_made(tmp_path / "recs", "kept", [("page", SHOWN), *frames])
    (recording.folder / "frames").mkdir()
    ok, jpeg = cv2.imencode(".jpg", np.full((48, 64, 3), 200, np.uint8))
    assert ok
    for seq in (1, 2):
        (recording.folder / "frames" / f"{seq:08d}.jpg").write_bytes(jpeg.tobytes())
    result = run_cli("analyze", recording.folder, "--out", tmp_path / "out", "--set", constant)
    assert result.code == 0, result.err
    (made,) = (tmp_path / "out").iterdir()
    analysed = read_recording(made)
    assert [(f.yaw_raw, f.pitch_raw) for f in analysed.frames()] == [(12.5, -3.0)] * 2
    assert analysed.config().model.estimator == "constant"


def test_bench_times_only_the_l2cs_estimators_stages(constant: str) -> None:
    with pytest.raises(BenchError, match=r"^model\.estimator = 'constant': gazed bench times"):
        run_bench(load_config(overrides=[constant]))
