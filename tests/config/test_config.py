"""Configuration: defaults, validation with one-line errors, overrides."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from gazed.config import Config, describe_keys, load_config, parse_override
from gazed.core.pages import Mode
from gazed.errors import ConfigError
from tests.support.cli import run_cli
from tests.support.paths import REPO


def test_defaults_are_the_papers_table_one() -> None:
    c = Config()
    assert c.smoothing.window == 3
    assert (c.detector.w_e, c.detector.w_d) == (1.0, 1.0)
    assert (c.detector.tau_e, c.detector.tau_d) == (0.40, 0.50)
    assert c.detector.min_samples == 2
    assert c.detector.count_missing is False
    assert c.scenario.timeout_s == 10.0
    assert c.scenario.transition_s == 0.0
    assert c.smoothing.max_gap_s == 0.5
    assert c.geometry.eye == "fixed"
    assert c.geometry.eye_position_m == (0.0, -0.15, 1.0)
    assert c.geometry.plane_origin_m == (0.0, 0.0, 0.0)
    assert (c.gaze.yaw_sign, c.gaze.pitch_sign) == (1, 1)
    loaded = load_config()
    assert loaded.detector == c.detector
    assert loaded.smoothing == c.smoothing
    assert loaded.geometry == c.geometry


def test_paths_are_absolute_and_a_files_own_are_relative_to_it(tmp_path: Path) -> None:
    assert load_config().model.path == str(Path.cwd() / "models" / "l2cs_gaze360.onnx")
    path = _write(
        tmp_path, '[model]\npath = "weights/m.onnx"\n[face]\nmodel_path = "/abs/y.onnx"\n'
    )
    config = load_config(path, ["detector.tau_e=0.3"])
    assert config.model.path == str(tmp_path / "weights" / "m.onnx")
    assert config.face.model_path == "/abs/y.onnx"
    overridden = load_config(path, ["model.path=other.onnx"])
    assert overridden.model.path == str(Path.cwd() / "other.onnx")
    # The console's token too: a service's working directory is not its config's.
    guarded = load_config(_write(tmp_path, '[console]\ntoken_file = "console.token"\n'))
    assert guarded.console.token_file == str(tmp_path / "console.token")


def test_the_mode_is_a_condition() -> None:
    assert load_config().scenario.mode is Mode.GAZE
    assert load_config(overrides=["scenario.mode=button"]).scenario.mode is Mode.BUTTON


def test_config_is_frozen() -> None:
    c = load_config()
    with pytest.raises(AttributeError):
        c.detector.tau_e = 0.3  # type: ignore[misc]


@pytest.mark.parametrize("name", ["pepper.toml", "webcam.toml"])
def test_shipped_configs_load(name: str) -> None:
    config = load_config(REPO / "configs" / name)
    assert config.aoi.tablet.y_min > config.aoi.face.y_max  # a gap between face and tablet
    # Participants' data is never written into the repository.
    recordings = Path(config.recording.dir)
    assert recordings == Path.home() / "gazed-recordings"
    assert not recordings.is_relative_to(REPO)


def test_recordings_are_ignored_by_git() -> None:
    ignored = subprocess.run(
        ["git", "check-ignore", "-q", "recordings/20261221T101500Z-p01-gaze/session.jsonl"],
        cwd=REPO,
        check=False,
    )
    assert ignored.returncode == 0, "recordings/ (the demo's default) is not in .gitignore"


def test_a_path_may_start_at_the_home_folder(tmp_path: Path) -> None:
    path = _write(tmp_path, '[recording]\ndir = "~/study"\n')
    assert load_config(path).recording.dir == str(Path.home() / "study")


def test_every_key_is_documented() -> None:
    keys = describe_keys()
    assert "tau_e" in keys["detector"]
    assert all(doc for section in keys.values() for doc in section.values())


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[detector]\ntau_e = 1.5\n", "detector.tau_e = 1.5: must be a number in [0, 1]"),
        (
            "[detector]\ntau_ee = 0.4\n",
            "detector.tau_ee: unknown key (did you mean detector.tau_e?)",
        ),
        ("[detectr]\nw_e = 1\n", "[detectr]: unknown section (did you mean detector?)"),
        ("[detector]\nw_e = 0\n", "detector.w_e = 0: must be a duration in seconds >= 1e-06"),
        ("[detector]\nw_d = -1\n", "detector.w_d = -1: must be a duration in seconds"),
        ("[detector]\nw_e = 4e-7\n", "detector.w_e = 4e-07: must be a duration in seconds"),
        ("[smoothing]\nmax_gap_s = 1e-7\n", "smoothing.max_gap_s = 1e-07: must be a duration"),
        ("tau_e = 0.3\n", "tau_e = 0.3: keys belong in a [section] (did you mean detector.tau_e?)"),
        ("[detector]\ntimeout_s = 5\n", "unknown key (did you mean scenario.timeout_s?)"),
        ("[detector]\nmin_samples = 0\n", "detector.min_samples = 0: must be an integer >= 1"),
        ("[detector]\ncount_missing = 1\n", "detector.count_missing = 1: must be true or false"),
        ("[smoothing]\nwindow = 2.5\n", "smoothing.window = 2.5: must be an integer >= 1"),
        ("[smoothing]\nwindow = true\n", "smoothing.window = true: must be an integer >= 1"),
        ("[gaze]\nyaw_sign = 0\n", "gaze.yaw_sign = 0: must be +1 or -1"),
        ('[geometry]\neye = "head"\n', 'geometry.eye = "head": must be one of "fixed" | "face"'),
        ("[geometry]\neye_position_m = [0, 1]\n", "geometry.eye_position_m = [0, 1]: must be"),
        (
            "[geometry]\nplane_rotation = [[1,0,0],[0,1,0],[0,0,-1]]\n",
            "must have determinant +1",
        ),
        (
            "[geometry]\nplane_rotation = [[1,0,0],[0,1,0],[0,1,0]]\n",
            "must be orthonormal",
        ),
        ("[aoi]\ntablet = [0.1, 0, 0.0, 1]\n", "aoi.tablet = [0.1, 0, 0.0, 1]: must be [x_min"),
        ('[aoi]\nface = [0, 0, 1, "x"]\n', "aoi.face"),
        ("[scenario]\ntimeout_s = 0\n", "scenario.timeout_s = 0: must be a duration"),
        (
            "[scenario]\ntransition_s = -0.5\n",
            "scenario.transition_s = -0.5: must be a number >= 0",
        ),
        ("detector = 3\n", "detector = 3: [detector] must be a table"),
        ("[detector\n", "not valid TOML"),
        ("[geometry]\neye_position_m = [0, 0, 0]\n", "lies on the robot plane"),
        (
            '[robot]\nadapter = "nao"\n',
            'robot.adapter = "nao": must be one of "file" | "webcam" | "pepper"',
        ),
        ("[robot]\nrate_hz = 0\n", "robot.rate_hz = 0: must be a number > 0"),
        ("[robot]\nfps = 0\n", "robot.fps = 0: must be an integer >= 1"),
        (
            "[robot]\nhead_pitch_rad = 1\n",
            "robot.head_pitch_rad = 1: must be a number in [-0.7, 0.6]",
        ),
        ("[robot]\nloop = 1\n", "robot.loop = 1: must be true or false"),
        ("[robot]\ncamera = 0\n", "robot.camera = 0: must be a string"),
        (
            '[scenario]\nmode = "shadow"\n',
            'scenario.mode = "shadow": must be one of "gaze" | "button"',
        ),
    ],
)
def test_bad_files_get_one_line_naming_file_key_value(
    tmp_path: Path, text: str, expected: str
) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as caught:
        load_config(path)
    message = str(caught.value)
    assert "\n" not in message
    assert str(path) in message
    assert expected in message


def test_a_geometry_problem_names_where_the_value_came_from(tmp_path: Path) -> None:
    path = _write(tmp_path, "[detector]\ntau_e = 0.3\n")
    with pytest.raises(ConfigError, match=r"^--set: geometry.eye_position_m = \[0.0, 0.0, 0.0\]"):
        load_config(path, ["geometry.eye_position_m=[0,0,0]"])


def test_unknown_key_lists_what_is_allowed(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"\[smoothing\] allows window, max_gap_s"):
        load_config(_write(tmp_path, "[smoothing]\nsize = 3\n"))


def test_a_rotation_is_accepted_within_tolerance(tmp_path: Path) -> None:
    c, s = 0.8, 0.6
    path = _write(tmp_path, f"[geometry]\nplane_rotation = [[1,0,0],[0,{c},{-s}],[0,{s},{c}]]\n")
    assert load_config(path).geometry.plane_rotation[1] == (0.0, 0.8, -0.6)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read the config"):
        load_config(tmp_path / "absent.toml")


def test_overrides_replace_file_values(tmp_path: Path) -> None:
    path = _write(tmp_path, "[detector]\ntau_e = 0.2\n")
    c = load_config(path, ["detector.tau_e=0.3", "aoi.face=[-0.1,-0.1,0.1,0.1]"])
    assert c.detector.tau_e == 0.3
    assert c.aoi.face.x_min == -0.1
    assert load_config(path).detector.tau_e == 0.2


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("detector.tau_e=0.3", 0.3),
        ("smoothing.window=5", 5),
        ("geometry.eye=face", "face"),
        ('geometry.eye="face"', "face"),
        ("detector.count_missing=true", True),
        ("aoi.face=[-0.1, -0.1, 0.1, 0.1]", [-0.1, -0.1, 0.1, 0.1]),
    ],
)
def test_override_values_are_toml_literals(text: str, value: object) -> None:
    assert parse_override(text)[2] == value


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("tau_e=0.3", "expected section.key=value"),
        ("detector.tau_e", "expected section.key=value"),
        ("detector.tau_e=[1,", "is not a TOML value"),
        ("detector.tau_e=2", "--set: detector.tau_e = 2: must be a number in [0, 1]"),
    ],
)
def test_bad_overrides(text: str, expected: str) -> None:
    with pytest.raises(ConfigError, match=expected.replace("[", r"\[").replace("]", r"\]")):
        load_config(overrides=[text])


def test_cli_exits_2_with_one_line_on_a_bad_config(tmp_path: Path) -> None:
    path = _write(tmp_path, "[detector]\ntau_d = 2\n")
    result = run_cli("replay", "--config", path)
    assert result.code == 2
    assert result.out == ""
    assert result.err.strip().count("\n") == 0
    assert f"{path}: detector.tau_d = 2: must be a number in [0, 1]" in result.err


BAD_KEYS = """\
[detector]
tau_e = 7
tau_x = 0.3

[robto]
adapter = "pepper"
url = "x"

[events]
pub = 5
hwm = 10
"""


def test_every_bad_key_of_a_file_is_a_line_of_its_own(tmp_path: Path) -> None:
    path = _write(tmp_path, BAD_KEYS)
    result = run_cli("config", "--config", path, "--set", "scenario.nope=1")
    assert result.code == 2
    assert result.out == ""
    assert result.err.splitlines() == [
        f"gazed config: {path}: detector.tau_e = 7: must be a number in [0, 1]",
        f"gazed config: {path}: detector.tau_x: unknown key (did you mean detector.tau_e?); "
        "[detector] allows kind, w_e, w_d, tau_e, tau_d, min_samples, count_missing",
        f"gazed config: {path}: [robto]: unknown section (did you mean robot?); allowed: "
        "robot, model, face, camera, smoothing, gaze, geometry, aoi, detector, adaptive, "
        "calibration, scenario, events, pages, console, lsl, recording, logging",
        f"gazed config: {path}: events.pub = 5: must be a ZeroMQ endpoint such as "
        "tcp://127.0.0.1:5570 or ipc:///run/gazed/events",
        "gazed config: --set: scenario.nope: unknown key (did you mean scenario.mode?); "
        "[scenario] allows timeout_s, transition_s, watchdog_grace_s, path, mode, autostart, "
        "participant",
    ]


def test_gazed_config_prints_toml_that_loads_back_equal(tmp_path: Path) -> None:
    args: list[str | Path] = ["--config", REPO / "configs" / "webcam.toml"]
    args += ["--set", "detector.count_missing=true"]
    result = run_cli("config", *args)
    assert result.code == 0
    assert "# engagement window W_e, seconds\nw_e = 1.0\n" in result.out
    path = tmp_path / "effective.toml"
    path.write_text(result.out)
    expected = load_config(REPO / "configs" / "webcam.toml", ["detector.count_missing=true"])
    assert load_config(path) == expected


def test_as_dict_round_trips_through_overrides() -> None:
    original = load_config(overrides=["detector.tau_e=0.3", "aoi.face=[-0.1,-0.2,0.1,0.1]"])
    overrides = [
        f"{section}.{key}={json.dumps(value)}"
        for section, values in original.as_dict().items()
        for key, value in values.items()
    ]
    assert load_config(overrides=overrides) == original
