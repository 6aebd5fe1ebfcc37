"""gazed: notice, from a robot's RGB camera alone, when a person has finished reading a page.

The public API for experiment code is what this module exports: the configuration
(``load_config``, ``Config``, the builders) and the pure core of docs/algorithm.md.
Everything else is reached through the ``gazed`` command or its own subpackage;
docs/architecture.md ("The layers") maps them and has an example.
"""

import importlib
from importlib import metadata
from typing import TYPE_CHECKING, Any

try:
    __version__ = metadata.version("gazed")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

if TYPE_CHECKING:  # the names for type checkers, re-exported explicitly
    from gazed.config import Config as Config
    from gazed.config import load_config as load_config
    from gazed.config.builders import gaze_mapper as gaze_mapper
    from gazed.config.builders import offline_scenario as offline_scenario
    from gazed.config.builders import page_sequence as page_sequence
    from gazed.core.aoi import Aoi as Aoi
    from gazed.core.aoi import AoiMap as AoiMap
    from gazed.core.aoi import Rect as Rect
    from gazed.core.detector import DetectorParams as DetectorParams
    from gazed.core.detector import State as State
    from gazed.core.detector import StateDetector as StateDetector
    from gazed.core.detector import Transition as Transition
    from gazed.core.labels import GazeMapper as GazeMapper
    from gazed.core.labels import LabelledSample as LabelledSample
    from gazed.core.pages import Mode as Mode
    from gazed.core.pages import OfflineScenario as OfflineScenario
    from gazed.core.pages import PageAdvanced as PageAdvanced
    from gazed.core.pages import PageSequence as PageSequence
    from gazed.core.pages import PageShown as PageShown
    from gazed.core.pages import Reason as Reason
    from gazed.core.pages import StateChanged as StateChanged
    from gazed.errors import GazedError as GazedError

# Imported when first asked for, so that importing one module of gazed (the pure core, a
# robot adapter's caller) does not load the configuration and the whole core with it.
_EXPORTS = {
    "Aoi": "gazed.core.aoi",
    "AoiMap": "gazed.core.aoi",
    "Config": "gazed.config",
    "DetectorParams": "gazed.core.detector",
    "GazeMapper": "gazed.core.labels",
    "GazedError": "gazed.errors",
    "LabelledSample": "gazed.core.labels",
    "Mode": "gazed.core.pages",
    "OfflineScenario": "gazed.core.pages",
    "PageAdvanced": "gazed.core.pages",
    "PageSequence": "gazed.core.pages",
    "PageShown": "gazed.core.pages",
    "Reason": "gazed.core.pages",
    "Rect": "gazed.core.aoi",
    "State": "gazed.core.detector",
    "StateChanged": "gazed.core.pages",
    "StateDetector": "gazed.core.detector",
    "Transition": "gazed.core.detector",
    "gaze_mapper": "gazed.config.builders",
    "load_config": "gazed.config",
    "offline_scenario": "gazed.config.builders",
    "page_sequence": "gazed.config.builders",
}


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'gazed' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})


__all__ = ["__version__", *_EXPORTS]  # noqa: PLE0604 (its keys are the names)
