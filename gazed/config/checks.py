"""The value checkers of configuration keys, and :func:`key`, which attaches one to a field.

A checker takes a value as TOML gives it and returns it in its configured type, or raises
:class:`Invalid` with the description of what is allowed, which becomes the end of the
one-line error.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Mapping
from enum import StrEnum
from typing import Any, TypeVar

from gazed.core.aoi import Rect
from gazed.core.geometry import Matrix3, Vec3, rotation_problem
from gazed.core.timebase import to_us


class Invalid(ValueError):
    """Raised by a checker with the description of what is allowed."""


Check = Callable[[Any], Any]
_E = TypeVar("_E", bound=StrEnum)


def key(default: Any, check: Check, doc: str) -> Any:
    """A section's field: its default, its checker and its one-line meaning."""
    return dataclasses.field(default=default, metadata={"check": check, "doc": doc})


def _number(value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise Invalid("must be a finite number")
    return float(value)


def _number_where(value: Any, ok: Callable[[float], bool], allowed: str) -> float:
    """A finite number for which ``ok`` holds, or the description of what is allowed."""
    try:
        number = _number(value)
    except Invalid:
        raise Invalid(allowed) from None
    if not ok(number):
        raise Invalid(allowed)
    return number


def number_in(lo: float, hi: float | None = None) -> Check:
    """A number >= ``lo`` (and <= ``hi``)."""
    allowed = (
        f"must be a number >= {lo:g}" if hi is None else f"must be a number in [{lo:g}, {hi:g}]"
    )

    def check(value: Any) -> float:
        return _number_where(value, lambda v: v >= lo and (hi is None or v <= hi), allowed)

    return check


def number_above(lo: float) -> Check:
    """A number > ``lo``."""

    def check(value: Any) -> float:
        return _number_where(value, lambda v: v > lo, f"must be a number > {lo:g}")

    return check


def duration(value: Any) -> float:
    """Seconds that are at least one microsecond: the core compares integer microseconds."""
    allowed = "must be a duration in seconds >= 1e-06 (one microsecond)"
    return _number_where(value, lambda s: to_us(s) >= 1, allowed)


def integer(lo: int) -> Check:
    """An integer >= ``lo``."""

    def check(value: Any) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise Invalid(f"must be an integer >= {lo}")
        return value

    return check


def sign(value: Any) -> int:
    """+1 or -1."""
    if isinstance(value, bool) or value not in (1, -1) or not isinstance(value, int):
        raise Invalid("must be +1 or -1")
    return int(value)


def boolean(value: Any) -> bool:
    """True or false."""
    if not isinstance(value, bool):
        raise Invalid("must be true or false")
    return value


def choice(*options: str) -> Check:
    """One of ``options``."""

    def check(value: Any) -> str:
        if value not in options:
            raise Invalid("must be one of " + " | ".join(json.dumps(o) for o in options))
        return str(value)

    return check


def named(table: Mapping[str, str]) -> Check:
    """One of ``table``'s names, as the table is when the value is checked (a registry of
    :mod:`gazed.registry`, which may have gained a name since)."""

    def check(value: Any) -> str:
        named_now: str = choice(*table)(value)
        return named_now

    return check


def member(kind: type[_E]) -> Check:
    """One of a string enumeration's values, as its member."""
    named = choice(*kind)

    def check(value: Any) -> _E:
        return kind(named(value))

    return check


def text(value: Any) -> str:
    """Any string."""
    if not isinstance(value, str):
        raise Invalid("must be a string")
    return value


def file_path(value: Any) -> str:
    """A non-empty path."""
    if not isinstance(value, str) or not value.strip():
        raise Invalid("must be a non-empty file path")
    return value


def sha256(value: Any) -> str:
    """Empty, or a sha256 digest in hexadecimal (lower-cased)."""
    allowed = 'must be "" (not checked) or 64 hexadecimal digits'
    if not isinstance(value, str):
        raise Invalid(allowed)
    digest = value.strip().lower()
    if digest and (len(digest) != 64 or any(c not in "0123456789abcdef" for c in digest)):
        raise Invalid(allowed)
    return digest


def providers(value: Any) -> tuple[str, ...]:
    """ONNX Runtime provider names, each once."""
    allowed = (
        "must be a non-empty list of ONNX Runtime provider names, e.g. "
        '["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]'
    )
    if not isinstance(value, list) or not value:
        raise Invalid(allowed)
    if not all(isinstance(v, str) and v.endswith("ExecutionProvider") for v in value):
        raise Invalid(allowed)
    if len(set(value)) != len(value):
        raise Invalid(allowed + ", each once")
    return tuple(value)


def scale(value: Any) -> float:
    """A number in (0, 1]."""
    return _number_where(value, lambda v: 0 < v <= 1, "must be a number in (0, 1]")


def pixel_rect(value: Any) -> tuple[float, ...]:
    """A rectangle in pixels, or ``[]`` for the whole frame."""
    what = "[] (the whole frame) or [x_min, y_min, x_max, y_max] in pixels, 0 <= min < max"
    if value == []:
        return ()
    x0, y0, x1, y1 = _numbers(value, 4, what)
    if not (0 <= x0 < x1 and 0 <= y0 < y1):
        raise Invalid(f"must be {what}")
    return (x0, y0, x1, y1)


def _numbers(value: Any, count: int, what: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != count:
        raise Invalid(f"must be {what}")
    try:
        return tuple(_number(v) for v in value)
    except Invalid:
        raise Invalid(f"must be {what}") from None


def vec3(value: Any) -> Vec3:
    """A point in metres."""
    x, y, z = _numbers(value, 3, "[x, y, z]: three finite numbers, metres")
    return (x, y, z)


def rect(value: Any) -> Rect:
    """A rectangle on the robot plane, metres."""
    what = "[x_min, y_min, x_max, y_max] in metres with x_min < x_max and y_min < y_max"
    try:
        return Rect(*_numbers(value, 4, what))
    except ValueError:
        raise Invalid(f"must be {what}") from None


def rotation(value: Any) -> Matrix3:
    """A 3x3 rotation matrix, row by row."""
    what = "a 3x3 rotation written row by row, e.g. [[1, 0, 0], [0, 1, 0], [0, 0, 1]]"
    if not isinstance(value, list) or len(value) != 3:
        raise Invalid(f"must be {what}")
    rows = tuple(_numbers(row, 3, what) for row in value)
    problem = rotation_problem(rows)
    if problem is not None:
        raise Invalid(f"{problem}, tolerance 1e-6")
    r0, r1, r2 = rows
    return ((r0[0], r0[1], r0[2]), (r1[0], r1[1], r1[2]), (r2[0], r2[1], r2[2]))


def endpoint(value: Any) -> str:
    """A ZeroMQ endpoint."""
    allowed = "must be a ZeroMQ endpoint such as tcp://127.0.0.1:5570 or ipc:///run/gazed/events"
    if not isinstance(value, str) or "://" not in value or value.startswith("://"):
        raise Invalid(allowed)
    return value


def listen_address(value: Any) -> str:
    """``host:port`` to bind."""
    allowed = "must be host:port, e.g. 127.0.0.1:8080 (port 0: any free port)"
    if not isinstance(value, str):
        raise Invalid(allowed)
    host, sep, port = value.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise Invalid(allowed)
    return value


def base_url(value: Any) -> str:
    """Empty, or an http(s) URL (without its trailing slash)."""
    allowed = 'must be "" (from pages.listen) or an http:// URL the tablet can reach'
    if not isinstance(value, str) or (value and not value.startswith(("http://", "https://"))):
        raise Invalid(allowed)
    return value.rstrip("/")


def check_of(field: dataclasses.Field[Any]) -> Check:
    """A key's checker: its own (:func:`key`), or, for a robot adapter's setting
    (``robot_adapters.settings.setting``), one made from the limits it declares."""
    if "check" in field.metadata:
        own: Check = field.metadata["check"]
        return own
    limits = field.metadata
    default: Any = field.default  # its type is the setting's
    if limits["choices"]:
        return choice(*limits["choices"])
    if isinstance(default, bool):
        return boolean
    if isinstance(default, int):
        return integer(limits["low"])
    if isinstance(default, float):
        if limits["above"] is not None:
            return number_above(limits["above"])
        return number_in(limits["low"], limits["high"])
    return text
