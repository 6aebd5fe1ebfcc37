"""Replay traces: CSV with a header, ``t,yaw,pitch`` (raw model degrees) or ``t,aoi``.

Columns are found by name and extra columns are ignored; when a trace has both angle and
AOI columns the angles are used. Optional ``eye_x,eye_y,eye_z`` columns (metres, camera
frame) give a per-frame eye position for ``geometry.eye = "face"``. Every bad row is an
error that names its line (algorithm.md, 10).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from gazed.core.aoi import Aoi
from gazed.core.geometry import Vec3
from gazed.core.timebase import to_s, to_us
from gazed.errors import MissingFileError, TraceError

MAX_ANGLE_DEG = 180.0
EYE_COLUMNS = ("eye_x", "eye_y", "eye_z")
_AOIS = {a.value: a for a in Aoi}


@dataclass(frozen=True, slots=True)
class AngleRow:
    """A frame of a ``t,yaw,pitch`` trace; both angles None when the frame has no face."""

    t_us: int
    yaw_deg: float | None
    pitch_deg: float | None
    eye_m: Vec3 | None = None


@dataclass(frozen=True, slots=True)
class AoiRow:
    """A frame of a ``t,aoi`` trace."""

    t_us: int
    aoi: Aoi


@dataclass(frozen=True, slots=True)
class Trace:
    """A parsed, validated trace."""

    kind: Literal["angles", "aoi"]
    rows: Sequence[AngleRow] | Sequence[AoiRow]
    has_eye: bool = False


def _number(text: str, column: str) -> float:
    try:
        if "_" in text:  # Python's float() reads 1_0 as 10; a CSV number has no underscores
            raise ValueError(text)
        value = float(text)
    except ValueError:
        raise ValueError(f"{column} = {text!r} is not a number") from None
    if not math.isfinite(value):
        raise ValueError(f"{column} = {text}: nan and inf are not allowed")
    return value


def _angle(text: str, column: str) -> float:
    value = _number(text, column)
    if abs(value) > MAX_ANGLE_DEG:
        raise ValueError(f"{column} = {text}: must be within [-180, 180] degrees")
    return value


def parse_trace(lines: Iterable[str], source: str) -> Trace:
    """Parse and validate the lines of a trace; ``source`` names it in errors."""
    reader = csv.reader(lines)
    try:
        header = [name.strip() for name in next(reader)]
    except StopIteration:
        raise TraceError(
            f"{source}: empty file: a trace needs a header t,yaw,pitch or t,aoi"
        ) from None
    except csv.Error as why:
        raise TraceError(f"{source}:1: not CSV: {why}") from None
    index = {name: i for i, name in enumerate(header)}
    repeated = sorted({name for name in header if header.count(name) > 1 and name})
    if repeated:
        raise TraceError(f"{source}:1: column {repeated[0]!r} appears more than once")
    if "t" not in index:
        raise TraceError(f"{source}:1: no 't' column; a trace needs t,yaw,pitch or t,aoi")
    angles = "yaw" in index or "pitch" in index
    if angles and not ("yaw" in index and "pitch" in index):
        missing = "pitch" if "yaw" in index else "yaw"
        raise TraceError(f"{source}:1: a 'yaw' and a 'pitch' column go together; no {missing!r}")
    if not angles and "aoi" not in index:
        raise TraceError(f"{source}:1: no yaw,pitch or aoi columns; header is {','.join(header)}")
    eye_given = [c for c in EYE_COLUMNS if c in index]
    if eye_given and len(eye_given) != 3:
        raise TraceError(f"{source}:1: eye columns need all of eye_x,eye_y,eye_z")

    def cell(row: list[str], column: str) -> str:
        i = index[column]
        if i >= len(row):
            raise ValueError(
                f"no {column} column: the row has {len(row)} fields, the header {len(header)}"
            )
        return row[i].strip()

    angle_rows: list[AngleRow] = []
    aoi_rows: list[AoiRow] = []
    previous_t: float | None = None
    previous_text = ""
    line = 1
    try:
        for row in reader:
            line = reader.line_num
            if not row or all(not c.strip() for c in row):
                continue
            t_text = cell(row, "t")
            if not t_text:
                raise ValueError("t is empty")
            t = _number(t_text, "t")
            if previous_t is not None and t < previous_t:
                raise ValueError(f"t goes backwards: {t_text} after {previous_text}")
            previous_t, previous_text = t, t_text
            if angles:
                angle_rows.append(_angle_row(to_us(t), row, cell, eye=bool(eye_given)))
            else:
                label = cell(row, "aoi")
                if label not in _AOIS:
                    raise ValueError(
                        f"aoi = {label!r} is not an AOI; allowed: tablet, face, elsewhere, none"
                    )
                aoi_rows.append(AoiRow(to_us(t), _AOIS[label]))
    except ValueError as why:
        raise TraceError(f"{source}:{line}: {why}") from None
    except csv.Error as why:
        raise TraceError(f"{source}:{reader.line_num}: not CSV: {why}") from None
    if angles and angle_rows:
        return Trace("angles", angle_rows, has_eye=bool(eye_given))
    if aoi_rows:
        return Trace("aoi", aoi_rows)
    raise TraceError(f"{source}: no rows after the header")


def _angle_row(
    t_us: int, row: list[str], cell: Callable[[list[str], str], str], *, eye: bool
) -> AngleRow:
    yaw_text, pitch_text = cell(row, "yaw"), cell(row, "pitch")
    if not yaw_text and not pitch_text:
        return AngleRow(t_us, None, None)
    if not yaw_text or not pitch_text:
        empty = "yaw" if not yaw_text else "pitch"
        raise ValueError(f"{empty} is empty but the other angle is not: give both or neither")
    eye_m: Vec3 | None = None
    if eye:
        texts = [cell(row, c) for c in EYE_COLUMNS]
        if not all(texts):
            raise ValueError("a frame with gaze needs eye_x, eye_y and eye_z")
        x, y, z = (_number(text, c) for text, c in zip(texts, EYE_COLUMNS, strict=True))
        eye_m = (x, y, z)
    return AngleRow(t_us, _angle(yaw_text, "yaw"), _angle(pitch_text, "pitch"), eye_m)


def read_trace(path: Path) -> Trace:
    """Read and validate a trace file; MissingFileError when there is none."""
    try:
        # utf-8-sig: spreadsheets save CSV with a byte-order mark.
        with path.open(encoding="utf-8-sig", newline="") as handle:
            return parse_trace(handle, str(path))
    except FileNotFoundError as why:
        raise MissingFileError(f"{path}: cannot read the trace: {why.strerror}") from None
    except OSError as why:
        raise TraceError(f"{path}: cannot read the trace: {why.strerror}") from None
    except UnicodeDecodeError:
        raise TraceError(f"{path}: not a UTF-8 text file") from None


def format_angle_rows(rows: Iterable[AngleRow]) -> Iterable[str]:
    """The CSV lines of a ``t,yaw,pitch`` trace (microsecond times, 1e-4 degree angles)."""
    yield "t,yaw,pitch\n"
    for row in rows:
        if row.yaw_deg is None or row.pitch_deg is None:
            yield f"{to_s(row.t_us):.6f},,\n"
        else:
            yield f"{to_s(row.t_us):.6f},{row.yaw_deg:.4f},{row.pitch_deg:.4f}\n"
