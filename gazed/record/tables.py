"""Recordings as pandas DataFrames for analysis: sessions, frames, pages, states, marks and
advances, one row per record, units in the column names (docs/recording.md, "Recordings
as tables"). pandas is the ``analysis`` extra, imported only when a table is built.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gazed.core.timebase import to_s
from gazed.errors import DependencyError, RecordingError
from gazed.record.reader import Recording, read_recording, recording_folders
from gazed.record.schema import Kind
from gazed.record.writer import STREAM

if TYPE_CHECKING:
    import pandas as pd

INSTALL = "gazed's recording tables need pandas: pip install 'gazed[analysis]'"
"""The one line a table asked for without pandas says."""
STAGES = ("face", "preprocess", "model", "postprocess", "core")
"""The vision path's stages a frame's ``timings_ms`` times, each a ``<stage>_ms`` column."""
FACE_COLUMNS = ("face_x_min_px", "face_y_min_px", "face_x_max_px", "face_y_max_px", "face_score")
"""A frame's face box (pixels of the camera image) and the detector's score."""
EYE_COLUMNS = ("eye_x_m", "eye_y_m", "eye_z_m")
SESSION_COLUMNS = {"session": "string", "participant": "string", "condition": "string"}
"""The columns every table starts with: which session a row is of."""

# Each table's own columns and their dtypes: times and measures float64 (NaN where not
# known), page numbers and counts Int64 (pandas' nullable integer), text string, flags bool.
COLUMNS: dict[str, dict[str, str]] = {
    "sessions": {
        "started_utc": "string",
        "pages": "Int64",
        "pages_shown": "Int64",
        "frames": "Int64",
        "end_reason": "string",
        "torn": "bool",
    },
    "frames": {
        "t_s": "float64",
        "seq": "Int64",
        "received_s": "float64",
        "yaw_raw_deg": "float64",
        "pitch_raw_deg": "float64",
        "yaw_spread_deg": "float64",
        "pitch_spread_deg": "float64",
        **dict.fromkeys(FACE_COLUMNS, "float64"),
        **dict.fromkeys(EYE_COLUMNS, "float64"),
        "yaw_deg": "float64",
        "pitch_deg": "float64",
        "x_m": "float64",
        "y_m": "float64",
        "aoi": "string",
        "page": "Int64",
        "late": "bool",
        **{f"{stage}_ms": "float64" for stage in STAGES},
        "latency_ms": "float64",
    },
    "pages": {
        "page": "Int64",
        "t_s": "float64",
        "transition_s": "float64",
        "deadline_t_s": "float64",
        "url": "string",
        "advanced_t_s": "float64",
        "reason": "string",
        "duration_s": "float64",
        "truth_t_s": "float64",
    },
    "states": {"page": "Int64", "t_s": "float64", "from_state": "string", "to_state": "string"},
    "marks": {"page": "Int64", "t_s": "float64", "after_advance": "bool", "label": "string"},
    "advances": {"page": "Int64", "t_s": "float64", "reason": "string", "acted_t_s": "float64"},
}


@dataclass(frozen=True)
class Tables:
    """One DataFrame per kind of record, every session's rows in each (docs/recording.md,
    "Recordings as tables", lists the columns)."""

    sessions: pd.DataFrame
    """One row per recording."""
    frames: pd.DataFrame
    """One row per processed frame."""
    pages: pd.DataFrame
    """One row per page shown, with its advance and its ground truth."""
    states: pd.DataFrame
    """One row per change of the detector's state."""
    marks: pd.DataFrame
    """One row per experimenter's mark."""
    advances: pd.DataFrame
    """One row per page advanced."""


def load_tables(*paths: Path | str) -> Tables:
    """The tables of recordings: each path a recording's folder (or its ``session.jsonl``)
    or a folder of recordings (each one level inside it). A recording the reader refuses
    is its one error line; without pandas a :class:`~gazed.errors.DependencyError`."""
    pandas = _pandas()
    recordings = [read_recording(folder) for folder in recording_folders(paths)]
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name in COLUMNS}
    for recording in recordings:
        for name, build in _BUILDERS.items():
            rows[name] += _of_session(recording, build(recording))
    return Tables(**{name: _frame(pandas, name, rows[name]) for name in COLUMNS})


def _pandas() -> Any:
    try:
        import pandas
    except ImportError:
        raise DependencyError(INSTALL) from None
    return pandas


def _frame(pandas: Any, name: str, rows: list[dict[str, Any]]) -> pd.DataFrame:
    columns = SESSION_COLUMNS | COLUMNS[name]
    return pandas.DataFrame(
        {
            column: pandas.Series([row[column] for row in rows], dtype=dtype)
            for column, dtype in columns.items()
        }
    )


def _of_session(recording: Recording, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    who = {
        "session": recording.session,
        "participant": recording.participant,
        "condition": recording.condition.value,
    }
    return [who | row for row in rows]


def _numbered(recording: Recording, kind: Kind) -> list[tuple[_Where, dict[str, Any]]]:
    """The records of ``kind`` with where each is (the reader keeps every line's record in
    order: the n-th record is line n)."""
    stream = recording.folder / STREAM
    return [
        (_Where(stream, number, kind), r)
        for number, r in enumerate(recording.records, start=1)
        if r["type"] == kind
    ]


@dataclass(frozen=True, slots=True)
class _Where:
    """A record's place, for the error about one of its fields the reader leaves alone."""

    stream: Path
    line: int
    kind: Kind

    def wrong(self, name: str, allowed: str) -> RecordingError:
        where = f"{self.stream}:{self.line}"
        return RecordingError(f"{where}: the {self.kind} record's {name} {allowed}")

    def number(self, record: Mapping[str, Any], name: str) -> float | None:
        """A field that is null, absent or a number (:func:`unusable` made it finite)."""
        value = record.get(name)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.wrong(name, "must be null or a number")
        return float(value)

    def seconds(self, record: Mapping[str, Any], name: str) -> float | None:
        """A time in integer microseconds, or null or absent, in seconds."""
        value = record.get(name)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.wrong(name, "must be null or an integer (microseconds)")
        return to_s(value)

    def text(self, record: Mapping[str, Any], name: str) -> str | None:
        value = record.get(name)
        if value is not None and not isinstance(value, str):
            raise self.wrong(name, "must be null or a string")
        return value

    def flag(self, record: Mapping[str, Any], name: str) -> bool:
        value = record.get(name, False)
        if not isinstance(value, bool):
            raise self.wrong(name, "must be true or false")
        return value

    def numbers(self, record: Mapping[str, Any], name: str, count: int, what: str) -> list[Any]:
        """A list of ``count`` numbers, or ``count`` Nones for null or absent."""
        value = record.get(name)
        if value is None:
            return [None] * count
        if not (
            isinstance(value, list)
            and len(value) == count
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            raise self.wrong(name, f"must be null or {what}")
        return [float(v) for v in value]


def _sessions(recording: Recording) -> list[dict[str, Any]]:
    ends = _numbered(recording, Kind.END)
    reason = ends[-1][0].text(ends[-1][1], "reason") if ends else None
    started = recording.meta.get("started_utc")
    return [
        {
            "started_utc": started if isinstance(started, str) else None,
            "pages": recording.pages,
            "pages_shown": len(recording.of(Kind.PAGE)),
            "frames": len(recording.of(Kind.FRAME)),
            "end_reason": reason,
            "torn": recording.torn,
        }
    ]


def _frames(recording: Recording) -> list[dict[str, Any]]:
    rows = []
    for where, r in _numbered(recording, Kind.FRAME):
        face = where.numbers(r, "face", 5, "[x_min, y_min, x_max, y_max, score], five numbers")
        eye = r.get("eye") or [None] * 3  # the reader checked it: null or three numbers
        timings = r.get("timings_ms")
        if timings is not None and not isinstance(timings, dict):
            raise where.wrong("timings_ms", "must be null or an object of milliseconds per stage")
        rows.append(
            {
                "t_s": to_s(r["t_us"]),
                "seq": r.get("seq"),
                "received_s": where.seconds(r, "received_us"),
                "yaw_raw_deg": r.get("yaw_raw"),
                "pitch_raw_deg": r.get("pitch_raw"),
                "yaw_spread_deg": r.get("yaw_spread"),
                "pitch_spread_deg": r.get("pitch_spread"),
                **dict(zip(FACE_COLUMNS, face, strict=True)),
                **dict(zip(EYE_COLUMNS, eye, strict=True)),
                "yaw_deg": r.get("yaw"),
                "pitch_deg": r.get("pitch"),
                "x_m": r.get("x"),
                "y_m": r.get("y"),
                "aoi": r.get("aoi"),
                "page": r.get("page"),
                "late": bool(r.get("late", False)),
                **{f"{s}_ms": _timing(where, timings or {}, s) for s in STAGES},
                "latency_ms": where.number(r, "latency_ms"),
            }
        )
    return rows


def _timing(where: _Where, timings: Mapping[str, Any], stage: str) -> float | None:
    try:
        return where.number(timings, stage)
    except RecordingError:
        raise where.wrong(f"timings_ms.{stage}", "must be null or a number") from None


def _pages(recording: Recording) -> list[dict[str, Any]]:
    advanced: dict[int, dict[str, Any]] = {}
    for r in recording.of(Kind.ADVANCE):
        advanced.setdefault(int(r["page"]), r)
    truth = recording.ground_truth()
    rows = []
    for where, r in _numbered(recording, Kind.PAGE):
        page, shown_us = int(r["page"]), int(r["t_us"])
        advance = advanced.get(page)
        done_us = None if advance is None else int(advance["t_us"])
        rows.append(
            {
                "page": page,
                "t_s": to_s(shown_us),
                "transition_s": where.seconds(r, "transition_us"),
                "deadline_t_s": where.seconds(r, "deadline_us"),
                "url": where.text(r, "url"),
                "advanced_t_s": None if done_us is None else to_s(done_us),
                "reason": None if advance is None else advance["reason"],
                "duration_s": None if done_us is None else to_s(done_us - shown_us),
                "truth_t_s": to_s(truth[page]) if page in truth else None,
            }
        )
    return rows


def _states(recording: Recording) -> list[dict[str, Any]]:
    return [
        {"page": r["page"], "t_s": to_s(r["t_us"]), "from_state": r["from"], "to_state": r["to"]}
        for r in recording.of(Kind.STATE)
    ]


def _marks(recording: Recording) -> list[dict[str, Any]]:
    return [
        {
            "page": r["page"],
            "t_s": to_s(r["t_us"]),
            "after_advance": where.flag(r, "after_advance"),
            "label": where.text(r, "label"),
        }
        for where, r in _numbered(recording, Kind.MARK)
    ]


def _advances(recording: Recording) -> list[dict[str, Any]]:
    return [
        {
            "page": r["page"],
            "t_s": to_s(r["t_us"]),
            "reason": r["reason"],
            "acted_t_s": where.seconds(r, "acted_us"),
        }
        for where, r in _numbered(recording, Kind.ADVANCE)
    ]


_BUILDERS: dict[str, Callable[[Recording], list[dict[str, Any]]]] = {
    "sessions": _sessions,
    "frames": _frames,
    "pages": _pages,
    "states": _states,
    "marks": _marks,
    "advances": _advances,
}
