"""Typed, frozen configuration loaded once from TOML, validated before anything starts.

Every key has a default (the detector's reproduce the paper's Table I); a bad value is one
line that names the source, the key, the value and what is allowed. The sections are in
:mod:`gazed.config.sections` and :mod:`gazed.config.detection`; docs/architecture.md places
the other modules, and the README ("Configuration") says how a configuration is given.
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
