"""Every error gazed reports to its user, in one hierarchy.

A :class:`GazedError` is a failure the user can act on: one line that names what was wrong
and what is allowed, and the command line exits with its :attr:`exit_code`; anything else
that escapes is a bug and keeps its traceback. The pure core (:mod:`gazed.core`) raises
plain ``ValueError`` for impossible arguments; its callers check their inputs first.
"""

from __future__ import annotations

from typing import ClassVar

EXIT_OK = 0
EXIT_FAILED = 1
"""The command ran and its answer is no (a robot that does not answer, a refused request)."""
EXIT_BAD_INPUT = 2
"""The command could not run on what it was given (configuration, files, arguments)."""


class GazedError(Exception):
    """A failure to tell the user in one line; the command exits with :attr:`exit_code`."""

    exit_code: ClassVar[int] = EXIT_BAD_INPUT


class UsageError(GazedError):
    """Command-line options that do not go together, or that a command needs."""


class ConfigError(GazedError):
    """A configuration (file, ``--set`` or scenario) that is not valid."""


class MissingFileError(GazedError):
    """A file or folder that was named as input is not there."""


class OverwriteError(GazedError):
    """An output that exists already and is not overwritten."""


class OutputError(GazedError):
    """An output file or folder that cannot be written (no such parent, no permission, a
    full disk)."""


class DependencyError(GazedError):
    """An optional dependency (an extra) that is not installed; names what to install."""


class VideoError(GazedError):
    """A video or a folder of images that cannot be read as frames."""


class TraceError(GazedError):
    """A CSV trace or annotation file that cannot be read; names the line."""


class RecordingError(GazedError):
    """A session recording that cannot be read (docs/recording.md)."""


class ModelError(GazedError):
    """A gaze model file that cannot be loaded or does not have the expected shape."""


class FaceError(GazedError):
    """A face detector model that cannot be loaded."""


class RobotError(GazedError):
    """A robot that cannot be reached or that answers what gazed cannot use."""


class ExportError(GazedError):
    """A checkpoint that cannot be exported to ONNX."""


class KernelError(GazedError):
    """An int8 model whose convolutions cannot be rewritten as asked."""


class FetchError(GazedError):
    """A model download that failed or whose checksum does not match."""


class BenchError(GazedError):
    """A benchmark that cannot run on what it was given."""


class RequestError(GazedError):
    """A control request that is refused; its message goes back to the client."""

    exit_code: ClassVar[int] = EXIT_FAILED


class CommandRefused(RequestError):
    """A command the daemon answered with ``ok: false``; the message is its reason."""


class DaemonUnavailable(GazedError):
    """A daemon's control socket that did not answer in time; names the endpoint and what
    to check (is ``gazed run`` running, is this its ``events.control``, do the keys match)."""

    exit_code: ClassVar[int] = EXIT_FAILED


class WaitTimeout(GazedError, TimeoutError):
    """No event of the topic waited for, as asked, within the time given."""

    exit_code: ClassVar[int] = EXIT_FAILED
