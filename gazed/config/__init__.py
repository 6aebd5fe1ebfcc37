"""Typed, frozen configuration loaded once from TOML, validated before anything starts.

Every key has a default; the detector's reproduce the paper's Table I. ``--set
section.key=value`` overrides take a TOML literal (a bare word is read as a string).
Errors are one line that names the source, the key, the bad value and what is allowed.
The sections are in :mod:`gazed.config.sections` (the detector's in
:mod:`gazed.config.detection`), the checkers in
:mod:`gazed.config.checks`, loading in :mod:`gazed.config.loading`, the TOML output in
:mod:`gazed.config.toml`.
"""

from gazed.config.checks import duration
from gazed.config.detection import DetectorConfig
from gazed.config.loading import load_config, parse_override
from gazed.config.sections import (
    SPIN_WAIT_US,
    AoiConfig,
    CameraConfig,
    Config,
    EventsConfig,
    FaceConfig,
    GazeConfig,
    GeometryConfig,
    LoggingConfig,
    ModelConfig,
    PagesConfig,
    RecordingConfig,
    ScenarioConfig,
    SmoothingConfig,
)
from gazed.config.toml import describe_keys, to_toml

__all__ = [
    "SPIN_WAIT_US",
    "AoiConfig",
    "CameraConfig",
    "Config",
    "DetectorConfig",
    "EventsConfig",
    "FaceConfig",
    "GazeConfig",
    "GeometryConfig",
    "LoggingConfig",
    "ModelConfig",
    "PagesConfig",
    "RecordingConfig",
    "ScenarioConfig",
    "SmoothingConfig",
    "describe_keys",
    "duration",
    "load_config",
    "parse_override",
    "to_toml",
]
