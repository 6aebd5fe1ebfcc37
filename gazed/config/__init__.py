"""Typed, frozen configuration loaded once from TOML, validated before anything starts.

Every key has a default; the detector's reproduce the paper's Table I. ``--set
section.key=value`` overrides take a TOML literal (a bare word is read as a string).
Errors are one line that names the source, the key, the bad value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from gazed.core.aoi import AoiMap, Rect
from gazed.core.detector import DetectorParams
from gazed.core.geometry import IDENTITY, Matrix3, PlanePose, Vec3, rotation_problem
from gazed.core.timebase import to_us
from gazed.errors import ConfigError


class _Invalid(ValueError):
    """Raised by a checker with the description of what is allowed."""


Check = Callable[[Any], Any]


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise _Invalid("must be a finite number")
    return float(value)


def _number_where(value: Any, ok: Callable[[float], bool], allowed: str) -> float:
    """A finite number for which ``ok`` holds, or the description of what is allowed."""
    try:
        number = _number(value)
    except _Invalid:
        raise _Invalid(allowed) from None
    if not ok(number):
        raise _Invalid(allowed)
    return number


def _float(lo: float, hi: float | None = None) -> Check:
    allowed = (
        f"must be a number >= {lo:g}" if hi is None else f"must be a number in [{lo:g}, {hi:g}]"
    )

    def check(value: Any) -> float:
        return _number_where(value, lambda v: v >= lo and (hi is None or v <= hi), allowed)

    return check


def _float_above(lo: float) -> Check:
    def check(value: Any) -> float:
        return _number_where(value, lambda v: v > lo, f"must be a number > {lo:g}")

    return check


def duration(value: Any) -> float:
    """Seconds that are at least one microsecond: the core compares integer microseconds."""
    allowed = "must be a duration in seconds >= 1e-06 (one microsecond)"
    return _number_where(value, lambda s: to_us(s) >= 1, allowed)


def _int(lo: int) -> Check:
    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise _Invalid(f"must be an integer >= {lo}")
        return value

    return check


def _sign(value: Any) -> int:
    if isinstance(value, bool) or value not in (1, -1) or not isinstance(value, int):
        raise _Invalid("must be +1 or -1")
    return int(value)


def _bool(value: Any) -> bool:
    if not isinstance(value, bool):
        raise _Invalid("must be true or false")
    return value


def _choice(*options: str) -> Check:
    def check(value: Any) -> str:
        if value not in options:
            raise _Invalid("must be one of " + " | ".join(json.dumps(o) for o in options))
        return str(value)

    return check


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise _Invalid("must be a string")
    return value


def _path(value: Any) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _Invalid("must be a non-empty file path")
    return value


def _sha256(value: Any) -> str:
    allowed = 'must be "" (not checked) or 64 hexadecimal digits'
    if not isinstance(value, str):
        raise _Invalid(allowed)
    digest = value.strip().lower()
    if digest and (len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest)):
        raise _Invalid(allowed)
    return digest


def _providers(value: Any) -> tuple[str, ...]:
    allowed = (
        "must be a non-empty list of ONNX Runtime provider names, e.g. "
        '["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]'
    )
    if not isinstance(value, list) or not value:
        raise _Invalid(allowed)
    if not all(isinstance(v, str) and v.endswith("ExecutionProvider") for v in value):
        raise _Invalid(allowed)
    if len(set(value)) != len(value):
        raise _Invalid(allowed + ", each once")
    return tuple(value)


def _scale(value: Any) -> float:
    return _number_where(value, lambda v: 0 < v <= 1, "must be a number in (0, 1]")


def _pixel_rect(value: Any) -> tuple[float, ...]:
    what = "[] (the whole frame) or [x_min, y_min, x_max, y_max] in pixels, 0 <= min < max"
    if value == []:
        return ()
    x0, y0, x1, y1 = _numbers(value, 4, what)
    if not (0 <= x0 < x1 and 0 <= y0 < y1):
        raise _Invalid(f"must be {what}")
    return (x0, y0, x1, y1)


def _numbers(value: Any, count: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != count:
        raise _Invalid(f"must be {what}")
    try:
        return tuple(_number(v) for v in value)
    except _Invalid:
        raise _Invalid(f"must be {what}") from None


def _vec3(value: Any) -> Vec3:
    x, y, z = _numbers(value, 3, "[x, y, z]: three finite numbers, metres")
    return (x, y, z)


def _rect(value: Any) -> Rect:
    what = "[x_min, y_min, x_max, y_max] in metres with x_min < x_max and y_min < y_max"
    try:
        return Rect(*_numbers(value, 4, what))
    except ValueError:
        raise _Invalid(f"must be {what}") from None


def _rotation(value: Any) -> Matrix3:
    what = "a 3x3 rotation written row by row, e.g. [[1, 0, 0], [0, 1, 0], [0, 0, 1]]"
    if not isinstance(value, list) or len(value) != 3:
        raise _Invalid(f"must be {what}")
    rows = tuple(_numbers(row, 3, what) for row in value)
    problem = rotation_problem(rows)
    if problem is not None:
        raise _Invalid(f"{problem}, tolerance 1e-6")
    r0, r1, r2 = rows
    return ((r0[0], r0[1], r0[2]), (r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2]))


def _key(default: Any, check: Check, doc: str) -> Any:
    return field(default=default, metadata={"check": check, "doc": doc})


@dataclass(frozen=True, slots=True)
class SmoothingConfig:
    """``[smoothing]``: the moving average in front of the detector."""

    window: int = _key(3, _int(1), "N, the number of gaze samples averaged (paper: 3)")
    max_gap_s: float = _key(
        0.5, duration, "a longer gap between gaze samples clears the buffer, seconds"
    )


@dataclass(frozen=True, slots=True)
class GazeConfig:
    """``[gaze]``: how the model's raw angles are read."""

    yaw_sign: int = _key(1, _sign, "+1 or -1, applied to the model's raw yaw")
    pitch_sign: int = _key(1, _sign, "+1 or -1, applied to the model's raw pitch")
    max_spread_deg: float = _key(
        0.0, _float(0.0), "a frame whose bin spread exceeds this has no gaze, degrees; 0: off"
    )


@dataclass(frozen=True, slots=True)
class RobotConfig:
    """``[robot]``: where frames come from and where pages and speech go."""

    adapter: str = _key(
        "file", _choice("file", "webcam", "pepper"), "the robot adapter, imported by name"
    )
    url: str = _key(
        "tcp://127.0.0.1:9559", _text, "pepper: the NAOqi address (tcps://IP:9503 for 2.9)"
    )
    video: str = _key("", _text, "file: a video file or a folder of images; relative as model.path")
    pace: str = _key(
        "source",
        _choice("source", "fixed", "fast"),
        "file: the video's own rate, robot.rate_hz, or as fast as possible",
    )
    rate_hz: float = _key(
        10.0, _float_above(0.0), "file: the fixed rate, and the rate of an image folder"
    )
    loop: bool = _key(False, _bool, "file: start again at the end instead of ending")
    resize: bool = _key(False, _bool, "file: resize every frame to 640x480")
    camera: str = _key("0", _text, "webcam: a device index or a video device path")
    user: str = _key("", _text, "pepper, NAOqi 2.9 (tcps://): the user name")
    password: str = _key("", _text, "pepper, NAOqi 2.9 (tcps://): the password")
    connect_timeout_s: float = _key(5.0, _float_above(0.0), "pepper: give up connecting after this")
    color_space: str = _key(
        "bgr", _choice("bgr", "rgb"), "pepper: the camera's colour space (kBGR 13 or kRGB 11)"
    )
    fps: int = _key(10, _int(1), "pepper: the frame rate asked of the top camera (VGA)")
    keep_still: bool = _key(
        True, _bool, "pepper: stop autonomous life, hold the head, restore on close"
    )
    head_yaw_rad: float = _key(0.0, _float(-2.0, 2.0), "pepper: the head's yaw while held")
    head_pitch_rad: float = _key(
        -0.1, _float(-0.7, 0.6), "pepper: the head's pitch while held (negative: up)"
    )


# How long idle ONNX Runtime threads busy-wait for the next operator (``model.spin_wait_us``).
SPIN_WAIT_US = 100


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """``[model]``: the gaze model (an ONNX file with the canonical L2CS signature)."""

    path: str = _key(
        "models/l2cs_gaze360.onnx",
        _path,
        "the ONNX model; in a file relative to the file's folder, else to the working directory",
    )
    sha256: str = _key("", _sha256, "the model file's sha256, checked at load; empty: not checked")
    providers: tuple[str, ...] = _key(
        ("CPUExecutionProvider",),
        _providers,
        "ONNX Runtime providers in order of preference; the first available one runs",
    )
    intra_op_threads: int = _key(0, _int(0), "threads for one inference; 0: ONNX Runtime's choice")
    spin_wait_us: int = _key(
        SPIN_WAIT_US,
        _int(0),
        "how long ONNX Runtime's idle threads busy-wait for the next operator before sleeping, "
        "microseconds; 0: at once. Long waits take the cores from the face detector",
    )
    graph_optimization: str = _key(
        "all", _choice("all", "extended", "basic", "disabled"), "ONNX Runtime graph optimisations"
    )


@dataclass(frozen=True, slots=True)
class FaceConfig:
    """``[face]``: finding the participant's face in the frame."""

    detector: str = _key(
        "yunet", _choice("yunet", "none"), "YuNet, or none: the frame (or roi) is the face"
    )
    model_path: str = _key(
        "models/face_detection_yunet_2023mar.onnx",
        _path,
        "the YuNet ONNX file for cv2.FaceDetectorYN; relative as model.path",
    )
    score_threshold: float = _key(0.6, _float(0.0, 1.0), "YuNet's minimum face score")
    nms_threshold: float = _key(0.3, _float(0.0, 1.0), "YuNet's non-maximum suppression IoU")
    roi: tuple[float, ...] = _key(
        (), _pixel_rect, "where the participant sits, pixels; faces outside are ignored"
    )
    detect_scale: float = _key(
        0.5,
        _scale,
        "YuNet runs on the frame scaled by this (0.5: 4x fewer pixels; a face 1 m away is "
        "still 50 px wide at VGA); 1.0 for the most precise landmarks",
    )


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """``[camera]``: the intrinsics of the camera, for eye positions from the face."""

    fx: float = _key(556.85, _float(1.0), "focal length x, pixels (Pepper top camera, VGA)")
    fy: float = _key(555.90, _float(1.0), "focal length y, pixels")
    cx: float = _key(309.37, _float(0.0), "principal point x, pixels")
    cy: float = _key(230.59, _float(0.0), "principal point y, pixels")


@dataclass(frozen=True, slots=True)
class GeometryConfig:
    """``[geometry]``: where the participant's eyes and the robot plane are, camera frame C."""

    eye: Literal["fixed", "face"] = _key(
        "fixed", _choice("fixed", "face"), "fixed eye position, or estimated from the face"
    )
    eye_position_m: Vec3 = _key(
        (0.0, -0.15, 1.0), _vec3, "the eyes in C when eye = fixed: about 1 m away, 0.15 m up"
    )
    plane_rotation: Matrix3 = _key(
        IDENTITY, _rotation, "R_s row by row: its columns are the plane's x, y axes and normal"
    )
    plane_origin_m: Vec3 = _key((0.0, 0.0, 0.0), _vec3, "T_s, the plane's origin in C")

    def pose(self) -> PlanePose:
        """The robot plane's pose."""
        return PlanePose(self.plane_rotation, self.plane_origin_m)


@dataclass(frozen=True, slots=True)
class AoiConfig:
    """``[aoi]``: the rectangles on the robot plane, metres (x right in the image, y down)."""

    tablet: Rect = _key(Rect(-0.15, 0.15, 0.15, 0.40), _rect, "Pepper's tablet, with a margin")
    face: Rect = _key(Rect(-0.15, -0.15, 0.15, 0.12), _rect, "Pepper's face around the camera")

    def mapping(self) -> AoiMap:
        """The AOI mapping M(p)."""
        return AoiMap(self.tablet, self.face)


@dataclass(frozen=True, slots=True)
class DetectorConfig:
    """``[detector]``: the state detector (paper's Table I)."""

    w_e: float = _key(1.0, duration, "engagement window W_e, seconds")
    w_d: float = _key(1.0, duration, "disengagement window W_d, seconds")
    tau_e: float = _key(0.40, _float(0.0, 1.0), "tablet share over W_e to exceed")
    tau_d: float = _key(0.50, _float(0.0, 1.0), "face share over W_d to exceed")
    min_samples: int = _key(2, _int(1), "the fewest samples a window needs for a decision")
    count_missing: bool = _key(False, _bool, "frames without gaze count in the denominator")

    def params(self) -> DetectorParams:
        """The detector's parameters in integer microseconds."""
        return DetectorParams(
            to_us(self.w_e),
            to_us(self.w_d),
            self.tau_e,
            self.tau_d,
            self.min_samples,
            self.count_missing,
        )


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """``[scenario]``: the page sequence and its watchdog."""

    timeout_s: float = _key(10.0, duration, "a page without a gaze completion advances after this")
    transition_s: float = _key(
        0.0, _float(0.0), "replay of a trace: time between an advance and the next page"
    )
    watchdog_grace_s: float = _key(
        0.5,
        _float(0.0),
        "live runs: how long frames captured before a deadline may still complete the page",
    )
    path: str = _key(
        "",
        _text,
        "the scenario folder (scenario.toml and its pages); empty: the shipped "
        "first-day-at-work; relative as model.path",
    )
    mode: str = _key(
        "gaze",
        _choice("gaze", "button"),
        "gaze: advance on gaze completion or timeout; button: the tablet button (shadow detector)",
    )
    autostart: bool = _key(
        False, _bool, "start a session when the daemon starts, not only from the control socket"
    )
    participant: str = _key("", _text, "the participant id of a session started at start-up")


def _endpoint(value: Any) -> str:
    allowed = "must be a ZeroMQ endpoint such as tcp://127.0.0.1:5570 or ipc:///run/gazed/events"
    if not isinstance(value, str) or "://" not in value or value.startswith("://"):
        raise _Invalid(allowed)
    return value


def _listen(value: Any) -> str:
    allowed = "must be host:port, e.g. 127.0.0.1:8080 (port 0: any free port)"
    if not isinstance(value, str):
        raise _Invalid(allowed)
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise _Invalid(allowed)
    return value


def _base_url(value: Any) -> str:
    allowed = 'must be "" (from pages.listen) or an http:// URL the tablet can reach'
    if not isinstance(value, str) or (value and not value.startswith(("http://", "https://"))):
        raise _Invalid(allowed)
    return value.rstrip("/")


@dataclass(frozen=True, slots=True)
class EventsConfig:
    """``[events]``: the ZeroMQ sockets for subscribers and for control."""

    pub: str = _key("tcp://127.0.0.1:5570", _endpoint, "the PUB socket of the live events")
    control: str = _key(
        "tcp://127.0.0.1:5571", _endpoint, "the control socket (status, start, stop), loopback"
    )
    hwm: int = _key(
        1000, _int(1), "messages kept for a slow subscriber; beyond them its messages are dropped"
    )
    health_s: float = _key(1.0, duration, "how often the health event is published, seconds")


@dataclass(frozen=True, slots=True)
class PagesConfig:
    """``[pages]``: the HTTP server of the tablet pages."""

    listen: str = _key(
        "127.0.0.1:8080",
        _listen,
        "host:port to bind; a real robot needs an address of this machine it can reach",
    )
    public_url: str = _key(
        "",
        _base_url,
        "the base URL the tablet loads pages from; empty: http://pages.listen (needed when "
        "binding 0.0.0.0)",
    )


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    """``[recording]``: where every session is written as it happens."""

    dir: str = _key("recordings", _text, "one folder per session is made here; empty: no recording")
    frames: bool = _key(
        False, _bool, "also keep the camera frames as JPEG (biometric data: ask for consent)"
    )


@dataclass(frozen=True, slots=True)
class LoggingConfig:
    """``[logging]``: the service's structured logs (stderr, for journald)."""

    level: str = _key(
        "info", _choice("debug", "info", "warning", "error"), "the least severe level written"
    )
    format: str = _key(
        "auto", _choice("auto", "json", "console"), "auto: JSON lines unless stderr is a terminal"
    )


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    face: FaceConfig = field(default_factory=FaceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    gaze: GazeConfig = field(default_factory=GazeConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    aoi: AoiConfig = field(default_factory=AoiConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    events: EventsConfig = field(default_factory=EventsConfig)
    pages: PagesConfig = field(default_factory=PagesConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)

    def as_dict(self) -> dict[str, dict[str, Any]]:
        """Plain values, section by section, as a TOML file would hold them."""
        return {
            f.name: {k: _plain(v) for k, v in dataclasses.asdict(getattr(self, f.name)).items()}
            for f in dataclasses.fields(self)
        }


def _plain(value: Any) -> Any:
    if isinstance(value, dict):  # a Rect, after asdict
        return [value["x_min"], value["y_min"], value["x_max"], value["y_max"]]
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


_SECTIONS: dict[str, type[Any]] = {
    f.name: f.default_factory  # type: ignore[misc]
    for f in dataclasses.fields(Config)
}


def _section_keys(section: str) -> dict[str, dataclasses.Field[Any]]:
    return {f.name: f for f in dataclasses.fields(_SECTIONS[section])}


def _suggest(word: str, options: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, options, n=1, cutoff=0.6)
    return f" (did you mean {close[0]}?)" if close else ""


def _all_keys() -> list[str]:
    return [f"{section}.{key}" for section in _SECTIONS for key in _section_keys(section)]


def _show(value: Any) -> str:
    try:
        return json.dumps(value)
    except (TypeError, ValueError):
        return repr(value)


def _check_value(source: str, section: str, key: str, value: Any) -> Any:
    if section not in _SECTIONS:
        raise ConfigError(
            f"{source}: [{section}]: unknown section{_suggest(section, list(_SECTIONS))}; "
            f"allowed: {', '.join(_SECTIONS)}"
        )
    keys = _section_keys(section)
    if key not in keys:
        # A key put in the wrong section is found there too.
        elsewhere = [f"{s}.{key}" for s in _SECTIONS if key in _section_keys(s)]
        hint = (
            f" (did you mean {elsewhere[0]}?)"
            if elsewhere
            else _suggest(f"{section}.{key}", [f"{section}.{k}" for k in keys])
        )
        raise ConfigError(
            f"{source}: {section}.{key}: unknown key{hint}; [{section}] allows {', '.join(keys)}"
        )
    try:
        return keys[key].metadata["check"](value)
    except _Invalid as why:
        raise ConfigError(f"{source}: {section}.{key} = {_show(value)}: {why}") from None


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split ``section.key=value`` into its parts, the value read as a TOML literal."""
    name, sep, raw = text.partition("=")
    section, dot, key = name.strip().partition(".")
    if not sep or not dot or not section or not key:
        raise ConfigError(f"--set {text}: expected section.key=value, e.g. detector.tau_e=0.4")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        # A bare word, path or address such as `face`, `models/m.onnx` or
        # `tcp://127.0.0.1:5570` is meant as a string;
        # anything else is a typo.
        if not raw or not all(c.isalnum() or c in "_-./:" for c in raw):
            raise ConfigError(f"--set {text}: {raw!r} is not a TOML value") from None
        value = raw
    return section, key.strip(), value


def load_config(path: Path | None = None, overrides: Sequence[str] = ()) -> Config:
    """Load ``path`` (or the defaults), apply ``--set`` overrides, validate, freeze."""
    values: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}  # "section.key" -> where its value came from
    if path is not None:
        source = str(path)
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as why:
            raise ConfigError(f"{source}: cannot read the config: {why.strerror}") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{source}: not a UTF-8 text file") from None
        except tomllib.TOMLDecodeError as why:
            raise ConfigError(f"{source}: not valid TOML: {why}") from None
        for section, table in data.items():
            if not isinstance(table, dict):
                if section in _SECTIONS:
                    raise ConfigError(
                        f"{source}: {section} = {_show(table)}: [{section}] must be a table"
                    )
                owner = [k for k in _all_keys() if k.endswith(f".{section}")]
                hint = f" (did you mean {owner[0]}?)" if owner else ""
                raise ConfigError(
                    f"{source}: {section} = {_show(table)}: keys belong in a [section]{hint}"
                )
            for key, value in table.items():
                values.setdefault(section, {})[key] = _check_value(source, section, key, value)
                sources[f"{section}.{key}"] = source
    for text in overrides:
        section, key, value = parse_override(text)
        values.setdefault(section, {})[key] = _check_value("--set", section, key, value)
        sources[f"{section}.{key}"] = "--set"
    # Paths become absolute: a file's own relative to its folder (wherever the service
    # starts), defaults and --set relative to the working directory.
    for section, key in _PATH_KEYS:
        given = values.get(section, {}).get(key, _section_keys(section)[key].default)
        if not given:  # an optional path left empty
            continue
        from_file = path is not None and sources.get(f"{section}.{key}") == str(path)
        base = path.parent if from_file and path is not None else Path.cwd()
        values.setdefault(section, {})[key] = str((base / given).absolute())
    config = Config(**{name: cls(**values.get(name, {})) for name, cls in _SECTIONS.items()})
    _check_whole(config, sources)
    return config


_PATH_KEYS = (
    ("model", "path"),
    ("face", "model_path"),
    ("robot", "video"),
    ("scenario", "path"),
    ("recording", "dir"),
)


def _check_whole(config: Config, sources: Mapping[str, str]) -> None:
    geometry = config.geometry
    if geometry.eye == "face" and config.face.detector == "none":
        source = sources.get("geometry.eye", sources.get("face.detector", "defaults"))
        raise ConfigError(
            f'{source}: geometry.eye = "face": needs face landmarks, which face.detector = '
            '"none" does not give; use face.detector = "yunet" or geometry.eye = "fixed"'
        )
    pose = geometry.pose()
    normal = tuple(pose.rotation[i][2] for i in range(3))
    eye, origin = geometry.eye_position_m, pose.origin_m
    distance = sum(normal[i] * (eye[i] - origin[i]) for i in range(3))
    if abs(distance) < 1e-6:
        names = ("eye_position_m", "plane_origin_m", "plane_rotation")
        source = next(
            (sources[f"geometry.{n}"] for n in names if f"geometry.{n}" in sources), "defaults"
        )
        raise ConfigError(
            f"{source}: geometry.eye_position_m = {_show(list(eye))}: lies on the robot plane "
            "(geometry.plane_origin_m, plane_rotation); the eyes must be in front of it"
        )


def to_toml(config: Config) -> str:
    """The configuration as a TOML file, each key with its meaning as a comment; it loads
    back into an equal configuration."""
    docs = describe_keys()
    lines: list[str] = []
    for section, values in config.as_dict().items():
        lines.append(f"[{section}]")
        for key, value in values.items():
            lines.append(f"# {docs[section][key]}")
            lines.append(f"{key} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml_value(v) for v in value) + "]"


def describe_keys() -> Mapping[str, Mapping[str, str]]:
    """Each section's keys with their one-line meaning, for documentation and help."""
    return {
        section: {name: f.metadata["doc"] for name, f in _section_keys(section).items()}
        for section in _SECTIONS
    }
