"""Configuration text past the limits (huge, deep, a dotted key of thousands of parts) is one
clear error naming the source, never a RecursionError nor minutes of parsing."""

from __future__ import annotations

from pathlib import Path

import pytest

from gazed.config import load_config, to_toml
from gazed.config.loading import MAX_SET_CHARS
from gazed.config.toml import MAX_DEPTH, MAX_TOML_BYTES
from gazed.errors import ConfigError
from tests.support.cli import run_cli


def _file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "gazed.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_a_huge_config_file_is_refused_by_its_size(tmp_path: Path) -> None:
    # Valid TOML: comments past the limit, after a full configuration.
    text = to_toml(load_config()) + ("# padding\n" * (MAX_TOML_BYTES // 10 + 1))
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"^{path}: larger than 1024 KiB"):
        load_config(path)
    result = run_cli("config", "--config", path)
    assert result.code == 2
    (line,) = result.err.splitlines()
    assert "larger than 1024 KiB" in line


@pytest.mark.parametrize(
    "text",
    [
        "[detector]\nw_e = " + "[" * 100_000 + "]" * 100_000 + "\n",
        "[detector]\nw_e = " + "{a = " * 5_000 + "1" + "}" * 5_000 + "\n",
        "[detector]\nw_e = " + "[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1) + "\n",
        ".".join(["a"] * (MAX_DEPTH + 1)) + " = 1\n",
        ".".join(["a"] * 100_000) + " = 1\n",
        ".".join(['"a"'] * 100_000) + " = 1\n",
    ],
    ids=["deep-array", "deep-inline-table", "just-too-deep", "dotted", "long-dotted", "quoted"],
)
def test_deep_toml_is_one_clear_error(tmp_path: Path, text: str) -> None:
    path = _file(tmp_path, text)
    with pytest.raises(ConfigError, match=rf"^{path}: (nested deeper than|a dotted key of)"):
        load_config(path)


def test_a_config_as_deep_as_gazed_needs_reads(tmp_path: Path) -> None:
    path = _file(tmp_path, to_toml(load_config()))
    assert load_config(path) == load_config()


def test_huge_and_deep_set_values_are_refused(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=rf"--set model.path=: the value is .* {MAX_SET_CHARS}"):
        load_config(overrides=["model.path=" + "m" * (MAX_SET_CHARS + 1)])
    with pytest.raises(ConfigError, match=r"--set detector\.w_e=: the value is nested deeper"):
        load_config(overrides=["detector.w_e=" + "[" * 3_000 + "]" * 3_000])
    with pytest.raises(ConfigError, match=r"--set detector\.w_e=: the value is nested deeper"):
        load_config(overrides=["detector.w_e=" + "[" * MAX_DEPTH + "]" * MAX_DEPTH])
    # A long path is still a path.
    path = "/" + "d" * 4000 + "/m.onnx"
    assert load_config(overrides=[f"model.path={path}"]).model.path == path
    result = run_cli("config", "--set", "detector.w_e=" + "[" * 3000 + "]" * 3000)
    assert result.code == 2
    (line,) = result.err.splitlines()
    assert "nested deeper than" in line
