"""The configuration's sections, each a frozen dataclass of checked keys, and the whole.

Every key is a field made by :func:`gazed.config.checks.key` (its default, checker and
one-line meaning). ``[robot]`` is the robot adapters' own
:class:`robot_adapters.settings.RobotSettings`: its keys are declared there, with their
limits, and checked here like every other key.
"""

from __future__ import annotations

import dataclasses
import ipaddress
from dataclasses import dataclass, field
from typing import Any, Literal

from gazed.config import checks
from gazed.config.checks import key
from gazed.config.detection import AdaptiveConfig, CalibrationConfig, DetectorConfig
from gazed.core.aoi import AoiMap, Rect
from gazed.core.geometry import IDENTITY, Matrix3, PlanePose, Vec3
from gazed.core.pages import Mode
from gazed.registry import ESTIMATORS
from robot_adapters.settings import RobotSettings


@dataclass(frozen=True, slots=True)
class SmoothingConfig:
    """``[smoothing]``: the moving average in front of the detector."""

    window: int = key(3, checks.integer(1), "N, the number of gaze samples averaged (paper: 3)")
    max_gap_s: float = key(
        0.5, checks.duration, "a longer gap between gaze samples clears the buffer, seconds"
    )


@dataclass(frozen=True, slots=True)
class GazeConfig:
    """``[gaze]``: how the model's raw angles are read."""

    yaw_sign: int = key(1, checks.sign, "+1 or -1, applied to the model's raw yaw")
    pitch_sign: int = key(1, checks.sign, "+1 or -1, applied to the model's raw pitch")
    max_spread_deg: float = key(
        0.0,
        checks.number_in(0.0),
        "a frame whose bin spread exceeds this has no gaze, degrees; 0: off",
    )


# How long idle ONNX Runtime threads busy-wait for the next operator (``model.spin_wait_us``).
SPIN_WAIT_US = 100


@dataclass(frozen=True, slots=True)
class ModelConfig:
    """``[model]``: the gaze model (an ONNX file with the canonical L2CS signature)."""

    estimator: str = key(
        "l2cs",
        checks.named(ESTIMATORS),
        "the gaze estimator, imported by name (l2cs: the face detector in front of the "
        "model below)",
    )
    path: str = key(
        "models/l2cs_gaze360.onnx",
        checks.file_path,
        "the ONNX model; in a file relative to the file's folder, else to the working directory",
    )
    sha256: str = key(
        "", checks.sha256, "the model file's sha256, checked at load; empty: not checked"
    )
    providers: tuple[str, ...] = key(
        ("CPUExecutionProvider",),
        checks.providers,
        "ONNX Runtime providers in order of preference; the first available one runs",
    )
    intra_op_threads: int = key(
        0, checks.integer(0), "threads for one inference; 0: ONNX Runtime's choice"
    )
    spin_wait_us: int = key(
        SPIN_WAIT_US,
        checks.integer(0),
        "how long ONNX Runtime's idle threads busy-wait for the next operator before sleeping, "
        "microseconds; 0: at once. Long waits take the cores from the face detector",
    )
    graph_optimization: str = key(
        "all",
        checks.choice("all", "extended", "basic", "disabled"),
        "ONNX Runtime graph optimisations",
    )
    layout: str = key(
        "auto",
        checks.choice("auto", "l2cs", "mobilegaze"),
        "the file's inputs and outputs: L2CS (gazed export-l2cs), MobileGaze "
        "(yakhyo/gaze-estimation's ONNX files: the crop resized once, the horizontal head "
        "first whatever its name), or auto: MobileGaze when the input is named 'input'",
    )
    fp16: bool = key(
        False,
        checks.boolean,
        "TensorrtExecutionProvider builds its engine in half precision (its engines are kept "
        "in trt-cache/ beside the model); other providers run the file as it is",
    )
    min_fps: float = key(
        5.0,
        checks.number_above(0.0),
        "`gazed check` warns when the model alone runs fewer inferences a second than this "
        "(5: half the camera's 10 Hz, about 5 samples in the paper's 1 s windows)",
    )


@dataclass(frozen=True, slots=True)
class FaceConfig:
    """``[face]``: finding the participant's face in the frame."""

    detector: str = key(
        "yunet", checks.choice("yunet", "none"), "YuNet, or none: the frame (or roi) is the face"
    )
    model_path: str = key(
        "models/face_detection_yunet_2023mar.onnx",
        checks.file_path,
        "the YuNet ONNX file for cv2.FaceDetectorYN; relative as model.path",
    )
    score_threshold: float = key(0.6, checks.number_in(0.0, 1.0), "YuNet's minimum face score")
    nms_threshold: float = key(
        0.3, checks.number_in(0.0, 1.0), "YuNet's non-maximum suppression IoU"
    )
    roi: tuple[float, ...] = key(
        (), checks.pixel_rect, "where the participant sits, pixels; faces outside are ignored"
    )
    detect_scale: float = key(
        0.5,
        checks.scale,
        "YuNet runs on the frame scaled by this (0.5: 4x fewer pixels; a face 1 m away is "
        "still 50 px wide at VGA); 1.0 for the most precise landmarks",
    )


@dataclass(frozen=True, slots=True)
class CameraConfig:
    """``[camera]``: the intrinsics of the camera, for eye positions from the face."""

    fx: float = key(
        556.85, checks.number_in(1.0), "focal length x, pixels (Pepper top camera, VGA)"
    )
    fy: float = key(555.90, checks.number_in(1.0), "focal length y, pixels")
    cx: float = key(309.37, checks.number_in(0.0), "principal point x, pixels")
    cy: float = key(230.59, checks.number_in(0.0), "principal point y, pixels")


@dataclass(frozen=True, slots=True)
class GeometryConfig:
    """``[geometry]``: where the participant's eyes and the robot plane are, camera frame C."""

    eye: Literal["fixed", "face"] = key(
        "fixed", checks.choice("fixed", "face"), "fixed eye position, or estimated from the face"
    )
    eye_position_m: Vec3 = key(
        (0.0, -0.15, 1.0), checks.vec3, "the eyes in C when eye = fixed: about 1 m away, 0.15 m up"
    )
    plane_rotation: Matrix3 = key(
        IDENTITY,
        checks.rotation,
        "R_s row by row: its columns are the plane's x, y axes and normal",
    )
    plane_origin_m: Vec3 = key((0.0, 0.0, 0.0), checks.vec3, "T_s, the plane's origin in C")

    def pose(self) -> PlanePose:
        """The robot plane's pose."""
        return PlanePose(self.plane_rotation, self.plane_origin_m)


@dataclass(frozen=True, slots=True)
class AoiConfig:
    """``[aoi]``: the rectangles on the robot plane, metres (x right in the image, y down)."""

    tablet: Rect = key(Rect(-0.15, 0.15, 0.15, 0.40), checks.rect, "Pepper's tablet, with a margin")
    face: Rect = key(Rect(-0.15, -0.15, 0.15, 0.12), checks.rect, "Pepper's face around the camera")

    def mapping(self) -> AoiMap:
        """The AOI mapping M(p)."""
        return AoiMap(self.tablet, self.face)


@dataclass(frozen=True, slots=True)
class ScenarioConfig:
    """``[scenario]``: the page sequence and its watchdog."""

    timeout_s: float = key(
        10.0, checks.duration, "a page without a gaze completion advances after this"
    )
    transition_s: float = key(
        0.0, checks.number_in(0.0), "replay of a trace: time between an advance and the next page"
    )
    watchdog_grace_s: float = key(
        0.5,
        checks.number_in(0.0),
        "live runs: how long frames captured before a deadline may still complete the page",
    )
    path: str = key(
        "",
        checks.text,
        "the scenario folder (scenario.toml and its pages); empty: the shipped "
        "first-day-at-work; relative as model.path",
    )
    mode: Mode = key(
        Mode.GAZE,
        checks.member(Mode),
        "gaze: advance on gaze completion or timeout; button: the tablet button (shadow detector)",
    )
    autostart: bool = key(
        False,
        checks.boolean,
        "start a session when the daemon starts, not only from the control socket",
    )
    participant: str = key("", checks.text, "the participant id of a session started at start-up")


def _socket_int(value: Any) -> int:
    """An integer ZeroMQ's socket options take: 1 to 2**31 - 1 (a C ``int``)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= 2**31 - 1:
        raise checks.Invalid(f"must be an integer from 1 to {2**31 - 1}")
    return value


@dataclass(frozen=True, slots=True)
class EventsConfig:
    """``[events]``: the ZeroMQ sockets for subscribers and for control."""

    pub: str = key("tcp://127.0.0.1:5570", checks.endpoint, "the PUB socket of the live events")
    control: str = key(
        "tcp://127.0.0.1:5571",
        checks.endpoint,
        "the control socket (status, start, stop), loopback",
    )
    hwm: int = key(
        1000,
        _socket_int,
        "messages kept for a slow subscriber; beyond them its messages are dropped",
    )
    health_s: float = key(1.0, checks.duration, "how often the health event is published, seconds")
    curve_server_secret: str = key(
        "",
        checks.text,
        "the server's .key_secret file (gazed keys new): both sockets then use CURVE; empty: off",
    )
    curve_allowed_clients: str = key(
        "",
        checks.text,
        "with CURVE, the folder of the public .key files of the clients allowed in",
    )


def _client_addresses(value: Any) -> tuple[str, ...]:
    """``pages.allow``: IP addresses or networks, each as :mod:`ipaddress` writes it."""
    allowed = 'must be a list of IP addresses or networks, e.g. ["192.168.1.20", "10.0.0.0/24"]'
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise checks.Invalid(allowed)
    try:
        return tuple(str(ipaddress.ip_network(v.strip(), strict=False)) for v in value)
    except ValueError:
        raise checks.Invalid(allowed) from None


@dataclass(frozen=True, slots=True)
class PagesConfig:
    """``[pages]``: the HTTP server of the tablet pages."""

    listen: str = key(
        "127.0.0.1:8080",
        checks.listen_address,
        "host:port to bind; a real robot needs an address of this machine it can reach",
    )
    public_url: str = key(
        "",
        checks.base_url,
        "the base URL the tablet loads pages from; empty: http://pages.listen (needed when "
        "binding 0.0.0.0)",
    )
    allow: tuple[str, ...] = key(
        (),
        _client_addresses,
        "the client addresses (IPs or networks such as 192.168.1.0/24) served; others get "
        '403. Empty: the host of robot.url when robot.adapter = "pepper", loopback otherwise',
    )
    max_connections: int = key(
        64, checks.integer(1), "open connections at most; more are closed at once (503)"
    )
    idle_timeout_s: float = key(
        15.0,
        checks.number_above(0.0),
        "a connection idle this long, or still sending its request, is closed, seconds",
    )


@dataclass(frozen=True, slots=True)
class ConsoleConfig:
    """``[console]``: the experimenter's live web page (docs/console.md)."""

    enabled: bool = key(True, checks.boolean, "serve the console at http://console.listen/console")
    listen: str = key(
        "127.0.0.1:8081",
        checks.listen_address,
        "host:port to bind; it shows biometric data and controls the study: keep it on "
        "loopback, or set console.token_file",
    )
    token_file: str = key(
        "",
        checks.text,
        "a file holding the token every request must carry (?token=...); required to bind "
        "an address other than loopback; empty: none",
    )
    preview: bool = key(
        True,
        checks.boolean,
        "show the camera at up to 5 frames a second, with the face and the gaze drawn",
    )


@dataclass(frozen=True, slots=True)
class LslConfig:
    """``[lsl]``: Lab Streaming Layer outlets (docs/events.md; the ``lsl`` extra)."""

    enabled: bool = key(
        False, checks.boolean, "open the outlets gazed-gaze and gazed-markers (needs pylsl)"
    )
    config_file: str = key(
        "",
        checks.text,
        "liblsl's own settings for the outlets (an lsl_api.cfg: lab.SessionID keeps them "
        "from inlets of another session id; docs/security.md); empty: liblsl's search",
    )


@dataclass(frozen=True, slots=True)
class RecordingConfig:
    """``[recording]``: where every session is written as it happens."""

    dir: str = key(
        "recordings", checks.text, "one folder per session is made here; empty: no recording"
    )
    frames: bool = key(
        False,
        checks.boolean,
        "also keep the camera frames as JPEG (biometric data: ask for consent)",
    )
    min_free_mb: int = key(
        500,
        checks.integer(0),
        "MB that must be free in recording.dir when gazed starts and at each session's start",
    )


@dataclass(frozen=True, slots=True)
class LoggingConfig:
    """``[logging]``: the service's structured logs (stderr, for journald)."""

    level: str = key(
        "info", checks.choice("debug", "info", "warning", "error"), "the least severe level written"
    )
    format: str = key(
        "auto",
        checks.choice("auto", "json", "console"),
        "auto: JSON lines unless stderr is a terminal",
    )


@dataclass(frozen=True, slots=True)
class Config:
    """The whole configuration."""

    robot: RobotSettings = field(default_factory=RobotSettings)
    model: ModelConfig = field(default_factory=ModelConfig)
    face: FaceConfig = field(default_factory=FaceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    smoothing: SmoothingConfig = field(default_factory=SmoothingConfig)
    gaze: GazeConfig = field(default_factory=GazeConfig)
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    aoi: AoiConfig = field(default_factory=AoiConfig)
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    adaptive: AdaptiveConfig = field(default_factory=AdaptiveConfig)
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    scenario: ScenarioConfig = field(default_factory=ScenarioConfig)
    events: EventsConfig = field(default_factory=EventsConfig)
    pages: PagesConfig = field(default_factory=PagesConfig)
    console: ConsoleConfig = field(default_factory=ConsoleConfig)
    lsl: LslConfig = field(default_factory=LslConfig)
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


SECTIONS: dict[str, type[Any]] = {
    f.name: f.default_factory  # type: ignore[misc]
    for f in dataclasses.fields(Config)
}
"""Each section's name and its class, in the order of a configuration file."""


def section_keys(section: str) -> dict[str, dataclasses.Field[Any]]:
    """A section's keys, each with its default and its metadata (checker or limits, doc)."""
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}
