"""Reading a session recording (docs/recording.md): the folder ``gazed run`` writes.

A torn last record (a ``kill -9`` mid-write) is skipped with a warning; any other line
that is not a usable record (:func:`gazed.record.schema.check`, :func:`unusable`), or a
format newer than this gazed reads, is one error naming the file, the line and the field
(docs/recording.md, "Safety", "session.jsonl" and "Versions").
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog

from gazed.config import Config, load_config
from gazed.core.geometry import Vec3
from gazed.core.labels import larger_spread
from gazed.core.pages import Mode, Reason
from gazed.errors import ConfigError, MissingFileError, RecordingError
from gazed.record import schema
from gazed.record.schema import FORMAT_VERSION, INT64_MAX, INT64_MIN, Kind
from gazed.record.writer import STREAM
from gazed.text import encodable

log = structlog.get_logger("gazed.recording")

NEVER_US = 10**15
"""A transition no replay reaches (about 30 years)."""
MAX_DEPTH = 32
"""The deepest nesting of arrays and objects read: far beyond what gazed writes (the start
record holds configuration sections, which are at most 8 levels deep)."""


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """One processed frame."""

    t_us: int
    yaw_raw: float | None
    pitch_raw: float | None
    eye_m: Vec3 | None
    late: bool
    """Captured before the last advance but processed after it: it did not count."""
    spread_deg: float | None
    """The larger of the heads' spreads (for ``gaze.max_spread_deg``), None if unknown."""

    @classmethod
    def of(
        cls,
        t_us: int,
        yaw_raw: float | None,
        pitch_raw: float | None,
        eye_m: Vec3 | None,
        *,
        yaw_spread: float | None,
        pitch_spread: float | None,
        late: bool = False,
    ) -> RecordedFrame:
        """A frame with the spreads as its record has them."""
        spread = larger_spread(yaw_spread, pitch_spread)
        return cls(t_us, yaw_raw, pitch_raw, eye_m, late, spread)


@dataclass(frozen=True, slots=True)
class Recording:
    """A session as recorded."""

    folder: Path
    meta: dict[str, Any]
    start: dict[str, Any]
    records: list[dict[str, Any]]
    """Every record, in the order they happened (the file's order)."""
    torn: bool
    """Whether a torn last record was skipped."""
    run_config: Config
    """The configuration the session ran with (its ``config.toml``), read once."""
    condition: Mode
    """The start record's condition (``gaze`` when it has none)."""

    @property
    def session(self) -> str:
        return str(self.start.get("session", self.folder.name))

    @property
    def participant(self) -> str:
        """The participant id; a session started without one is its own participant."""
        return str(self.meta.get("participant") or self.session)

    @property
    def timeouts_us(self) -> list[int]:
        """Each page's timeout as run."""
        return [int(t) for t in self.start["timeouts_us"]]

    @property
    def pages(self) -> int:
        return len(self.start["timeouts_us"])

    def of(self, kind: Kind) -> list[dict[str, Any]]:
        """The records of one type, in order."""
        return [r for r in self.records if r["type"] == kind]

    @property
    def end_us(self) -> int:
        """Where a replay stops: the last frame, advance or page shown (the live run went on
        past its last frame when frames stopped)."""
        ends = {Kind.FRAME, Kind.ADVANCE, Kind.PAGE}
        times = [int(r["t_us"]) for r in self.records if r["type"] in ends]
        return max(times) if times else -1

    def ground_truth(self, annotations: Path | None = None) -> dict[int, int]:
        """Page -> completion time: ``annotations`` (a file) if given, else the recording's
        own ``annotations.csv``, else the experimenter's marks, else (button) the presses."""
        from gazed.record.annotations import read_annotations

        own = self.folder / "annotations.csv"
        if annotations is not None:
            return read_annotations(annotations)
        if own.is_file():
            return read_annotations(own)
        if marks := self.marks():
            return marks
        if self.condition is Mode.BUTTON:
            return self.presses()
        return {}

    def gaps_us(self) -> list[int]:
        """The transition before each page from page 2 on, as run; a page never shown live
        gets one no replay reaches (it stops before it)."""
        gaps = [int(r["transition_us"]) for r in self.of(Kind.PAGE)[1:]]
        return gaps + [NEVER_US] * (self.pages - 1 - len(gaps))

    @property
    def first_shown_us(self) -> int | None:
        """When page 1 was shown, None if no page was."""
        shown = self.of(Kind.PAGE)
        return int(shown[0]["t_us"]) if shown else None

    def presses(self) -> dict[int, int]:
        """Page -> time of the tablet-button press that advanced it, in order."""
        return {
            int(r["page"]): int(r["t_us"])
            for r in self.of(Kind.ADVANCE)
            if r["reason"] == Reason.BUTTON
        }

    def says_us(self) -> list[tuple[int, int]]:
        """When the robot spoke: (start, end) on the frame clock, in order."""
        return [(int(r["start_us"]), int(r["end_us"])) for r in self.of(Kind.SAY)]

    def anchors(self) -> list[tuple[str, float, float, Vec3 | None]]:
        """The calibration check's explicit anchors the session started with: (target,
        raw yaw, raw pitch, eye or None), in order."""
        found: list[tuple[str, float, float, Vec3 | None]] = []
        for r in self.of(Kind.ANCHORS):
            for target in ("face", "tablet"):
                for yaw, pitch, eye in r[target]:
                    found.append((target, float(yaw), float(pitch), _vec3(eye)))
        return found

    def presses_us(self) -> list[int]:
        """The times of the tablet-button presses that advanced pages, in order."""
        return list(self.presses().values())

    def marks(self) -> dict[int, int]:
        """The experimenter's marks during the session: page -> first mark's time."""
        found: dict[int, int] = {}
        for r in self.of(Kind.MARK):
            found.setdefault(int(r["page"]), int(r["t_us"]))
        return found

    def frames(self) -> list[RecordedFrame]:
        """The processed frames, in capture (and processing) order."""
        frames = []
        for r in self.of(Kind.FRAME):
            eye = r.get("eye")
            frames.append(
                RecordedFrame.of(
                    int(r["t_us"]),
                    r.get("yaw_raw"),
                    r.get("pitch_raw"),
                    _vec3(eye),
                    yaw_spread=r.get("yaw_spread"),
                    pitch_spread=r.get("pitch_spread"),
                    late=bool(r.get("late", False)),
                )
            )
        return frames

    def config(self, overrides: Sequence[str] = ()) -> Config:
        """The configuration as run, with ``--set`` overrides."""
        if not overrides:
            return self.run_config
        return load_config(self.folder / "config.toml", overrides)


def _vec3(value: Any) -> Vec3 | None:
    return None if value is None else (float(value[0]), float(value[1]), float(value[2]))


def is_recording(path: Path) -> bool:
    """Whether ``path`` is a recording's folder (or its ``session.jsonl``)."""
    folder = path.parent if path.name == STREAM else path
    return folder.is_dir() and (folder / STREAM).is_file()


def recording_folders(paths: Sequence[Path | str]) -> list[Path]:
    """The recordings' folders: each path given, or found one level inside a given folder
    (as ``gazed report`` takes them)."""
    folders: list[Path] = []
    for given in paths:
        path = Path(given)
        if is_recording(path):
            folders.append(path.parent if path.name == STREAM else path)
        elif path.is_dir() and (found := sorted(p for p in path.iterdir() if is_recording(p))):
            folders.extend(found)
        else:
            kind = RecordingError if path.exists() else MissingFileError
            raise kind(f"{path}: not a recording, nor a folder of recordings")
    return folders


def read_recording(path: Path) -> Recording:
    """Read a recording folder (or its ``session.jsonl``)."""
    if not path.exists():
        raise MissingFileError(f"{path}: not a gazed recording (no such file or folder)")
    folder = path.parent if path.name == STREAM else path
    stream = folder / STREAM
    try:
        meta = json.loads((folder / "meta.json").read_text(encoding="utf-8"))
        lines = stream.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as why:
        raise RecordingError(f"{folder}: not a gazed recording ({why})") from None
    except RecursionError:
        raise RecordingError(f"{folder / 'meta.json'}: {_TOO_DEEP}") from None
    if not isinstance(meta, dict):
        raise RecordingError(f"{folder / 'meta.json'}: not a JSON object")
    if problem := unusable(meta):
        raise RecordingError(f"{folder / 'meta.json'}: {problem}")
    _check_version(folder / "meta.json", meta.get("format"))
    records: list[dict[str, Any]] = []
    torn = False
    shown = 0
    for number, line in enumerate(lines, start=1):
        try:
            record = json.loads(line)
            if not isinstance(record, dict) or "type" not in record:
                raise ValueError("not a record")
        except RecursionError:
            # Never a torn write: the writer nests nothing this deep.
            raise RecordingError(f"{stream}:{number}: {_TOO_DEEP}") from None
        except ValueError:
            if number == len(lines):  # a kill -9 in the middle of a write
                log.warning("torn last record skipped", file=str(stream), line=number)
                torn = True
                break
            raise RecordingError(f"{stream}:{number}: not a JSON record") from None
        try:
            schema.check(record)
        except ValueError as why:
            raise RecordingError(f"{stream}:{number}: {why}") from None
        if problem := unusable(record):
            raise RecordingError(f"{stream}:{number}: {problem}")
        if record["type"] == Kind.PAGE:
            shown += 1
            if shown > 1 and record.get("transition_us") is None:
                # The transition before page 2 on is what a replay waits (gaps_us).
                raise RecordingError(
                    f"{stream}:{number}: the page record of a page after the first has no "
                    "integer transition_us"
                )
        records.append(record)
    if not records or records[0]["type"] != Kind.START:
        raise RecordingError(f"{stream}:1: the first record must be the session's start")
    start = records[0]
    _check_version(stream, start.get("format"))
    condition = start.get("condition", Mode.GAZE)
    if condition not in tuple(Mode):
        allowed = " or ".join(Mode)
        raise RecordingError(f"{stream}:1: condition {condition!r} is not {allowed}")
    try:
        run_config = load_config(folder / "config.toml")
    except (ConfigError, MissingFileError) as why:
        raise RecordingError(f"{folder}: its config.toml cannot be loaded: {why}") from None
    return Recording(folder, meta, start, records, torn, run_config, Mode(condition))


_TOO_DEEP = (
    f"nested deeper than {MAX_DEPTH} levels of arrays and objects (allowed: at most {MAX_DEPTH})"
)
_PLAIN_KEY = re.compile(r"[A-Za-z0-9_]{1,40}")


def unusable(value: dict[str, Any] | list[Any]) -> str | None:
    """What in ``value`` (an object or array as parsed from JSON) breaks the rules of every
    recorded value, said with the field and what is allowed, or None: at most
    :data:`MAX_DEPTH` levels of arrays and objects, integers within int64, finite numbers,
    text (field names too) encodable as UTF-8 (JSON's ``\\ud800`` is a lone surrogate,
    which no file or socket can carry). Iterative, so that no nesting is too deep to
    check.

    Applied to ``meta.json`` and to every record whatever its kind: the rules are what
    gazed writes, so a file that breaks them was edited or crafted, and is refused in one
    line here rather than failing in whichever tool meets the value first."""
    # json.loads makes exact types only; the checks by type() keep a frame's read fast.
    stack: list[tuple[Any, str, int]] = [(value, "", 1)]
    while stack:
        item, name, depth = stack.pop()
        if depth > MAX_DEPTH:
            return _TOO_DEEP
        pairs = item.items() if type(item) is dict else enumerate(item)
        for key, child in pairs:
            if type(key) is str and not encodable(key):
                return f"a field name in {name or 'the record'} {_NOT_UTF8}"
            kind = type(child)
            if kind is dict or kind is list:
                stack.append((child, _field(name, key), depth + 1))
            elif kind is int and not INT64_MIN <= child <= INT64_MAX:
                return (
                    f"{_field(name, key)} is an integer outside int64 (allowed: -2**63 to 2**63-1)"
                )
            elif kind is float and not math.isfinite(child):
                return f"{_field(name, key)} is not a finite number (allowed: finite numbers)"
            elif kind is str and not encodable(child):
                return f"{_field(name, key)} {_NOT_UTF8}"
    return None


_NOT_UTF8 = "is text that UTF-8 cannot encode (a lone surrogate; allowed: UTF-8 text)"


def _field(parent: str, key: str | int) -> str:
    """``parent``'s field ``key`` as the error names it: ``a.b[3]``; a key that is not a
    short plain name is shown escaped, so that the error stays one line."""
    if isinstance(key, int):
        return f"{parent}[{key}]"
    if _PLAIN_KEY.fullmatch(key):
        return f"{parent}.{key}" if parent else key
    return f"{parent}[{key[:40]!a}]"


def _check_version(source: Path, version: Any) -> None:
    if not isinstance(version, int) or version < 1:
        raise RecordingError(f"{source}: no recording format version")
    if version > FORMAT_VERSION:
        raise RecordingError(
            f"{source}: recording format {version} is newer than this gazed reads "
            f"({FORMAT_VERSION}); upgrade gazed"
        )
