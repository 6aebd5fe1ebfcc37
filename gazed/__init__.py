"""gazed: notice, from a robot's RGB camera alone, when a person has finished reading a page."""

from importlib import metadata

try:
    __version__ = metadata.version("gazed")
except metadata.PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
