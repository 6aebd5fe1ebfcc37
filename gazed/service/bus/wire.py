"""The wire form of the events' payloads (docs/events.md): a :class:`Part` is a frozen
dataclass whose fields are a msgpack map's, in their order; :func:`read_fields` reads such
a map back, checking each field's type, with one ValueError naming the field that is
missing or wrong. The payloads themselves are :mod:`gazed.service.bus.payloads`.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, NamedTuple


class Part:
    """A payload, or a map inside one: its fields on the wire, in their order."""

    __slots__ = ()

    def fields(self) -> dict[str, Any]:
        """Its fields as the wire carries them: a part as a map, a pair as a list."""
        wire: dict[str, Any] = {}
        for spec in specs(type(self)):
            value = getattr(self, spec.attr)
            if not (spec.omitted and (value is False or value is None)):
                wire[spec.wire] = _wire(value)
        return wire


class Spec(NamedTuple):
    """One field of a part as the wire has it."""

    attr: str
    wire: str
    hint: Any
    """Its type (``int``, ``float | None``, a part, a pair, a kind's ``Literal``)."""
    init: bool
    """False for ``event``: a kind's constant."""
    omitted: bool
    """Left off the wire when false or None (``after_advance``, a mark's ``label``), read
    as its default when absent."""


_SPECS: dict[type[Part], tuple[Spec, ...]] = {}


def specs(cls: type[Part]) -> tuple[Spec, ...]:
    """A part's fields in their order on the wire (docs/events.md's rows)."""
    known = _SPECS.get(cls)
    if known is not None:
        return known
    hints = typing.get_type_hints(cls)
    _SPECS[cls] = tuple(
        Spec(
            f.name,
            f.metadata.get("wire", f.name),
            hints[f.name],
            f.init,
            bool(f.metadata.get("omitted")),
        )
        for f in dataclasses.fields(cls)  # type: ignore[arg-type]
    )
    return _SPECS[cls]


def _wire(value: Any) -> Any:
    if isinstance(value, Part):
        return value.fields()
    return list(value) if isinstance(value, tuple) else value


def read_fields(
    specs: tuple[Spec, ...], payload: Mapping[str, Any], where: str, prefix: str
) -> dict[str, Any]:
    """The constructor's arguments of ``specs`` from ``payload``, each checked."""
    given: dict[str, Any] = {}
    for spec in specs:
        name = prefix + spec.wire
        if spec.wire not in payload:
            if spec.omitted:
                continue
            raise ValueError(f"{where}: field {name!r} is missing")
        value = _typed(payload[spec.wire], spec.hint, where, name)
        if spec.init:
            given[spec.attr] = value
    return given


class _Miss:
    """What :func:`_match` returns for a value that is not of its type."""


_MISS = _Miss()


def _typed(value: Any, hint: Any, where: str, name: str) -> Any:
    """``value`` as ``hint`` says (an int where a float is due as a float)."""
    matched = _match(value, hint, where, name)
    if matched is _MISS:
        raise ValueError(f"{where}: field {name!r} is {shown(value)}, expected {describe(hint)}")
    return matched


def _match(value: Any, hint: Any, where: str, name: str) -> Any:
    if isinstance(hint, type) and issubclass(hint, Part):
        if isinstance(value, Mapping):
            return hint(**read_fields(specs(hint), value, where, name + "."))
    elif isinstance(hint, types.UnionType):  # X | None
        if value is None:
            return None
        (arm,) = (arm for arm in typing.get_args(hint) if arm is not type(None))
        return _match(value, arm, where, name)
    elif typing.get_origin(hint) is tuple:
        arms = typing.get_args(hint)
        if isinstance(value, list | tuple) and len(value) == len(arms):
            items = [_match(v, a, where, name) for v, a in zip(value, arms, strict=True)]
            return _MISS if any(i is _MISS for i in items) else tuple(items)
    elif typing.get_origin(hint) is Literal:
        if value in typing.get_args(hint):
            return value
    elif hint is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    elif isinstance(value, hint) and not (hint is int and isinstance(value, bool)):
        return value
    return _MISS


def describe(hint: Any) -> str:
    """A field's type in words, as docs/events.md's table says it."""
    if isinstance(hint, type) and issubclass(hint, Part):
        return "map"
    if isinstance(hint, types.UnionType):
        (arm,) = (arm for arm in typing.get_args(hint) if arm is not type(None))
        return f"{describe(arm)} or null"
    if typing.get_origin(hint) is tuple:
        return "[" + ", ".join(describe(arm) for arm in typing.get_args(hint)) + "]"
    if typing.get_origin(hint) is Literal:  # a kind's ``event``: its value is its row's
        return "str"
    return str(hint.__name__)


def shown(value: Any) -> str:
    """A received value in an error: its repr, cut at 40 characters (it may be anything)."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
