"""gazed: notice, from a robot's RGB camera alone, when a person has finished reading a page.

The public API for experiment code is what this module exports: the configuration and the
pure detection core of ``docs/algorithm.md``. For example, a replay by hand::

    from gazed import Mode, gaze_mapper, load_config, page_sequence

    config = load_config()
    mapper, pages = gaze_mapper(config), page_sequence(config, 7, mode=Mode.GAZE)

Everything else (the daemon, the study tools, the vision path) is reached through the
``gazed`` command or its own subpackage; docs/architecture.md maps them.
"""

from importlib import metadata

try:
    __version__ = metadata.version("gazed")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

# After __version__: the modules below may read it while this package initialises.
from gazed.config import Config, load_config
from gazed.config.builders import gaze_mapper, offline_scenario, page_sequence
from gazed.core.aoi import Aoi, AoiMap, Rect
from gazed.core.detector import DetectorParams, State, StateDetector, Transition
from gazed.core.labels import GazeMapper, LabelledSample
from gazed.core.pages import (
    Mode,
    OfflineScenario,
    PageAdvanced,
    PageSequence,
    PageShown,
    Reason,
    StateChanged,
)
from gazed.errors import GazedError

__all__ = [
    "Aoi",
    "AoiMap",
    "Config",
    "DetectorParams",
    "GazeMapper",
    "GazedError",
    "LabelledSample",
    "Mode",
    "OfflineScenario",
    "PageAdvanced",
    "PageSequence",
    "PageShown",
    "Reason",
    "Rect",
    "State",
    "StateChanged",
    "StateDetector",
    "Transition",
    "__version__",
    "gaze_mapper",
    "load_config",
    "offline_scenario",
    "page_sequence",
]
