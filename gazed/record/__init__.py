"""The on-disk contracts: the record schema, the recording writer (live, and for a session
made offline) and reader, annotations, CSV traces, and recordings as pandas tables
(docs/recording.md).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from gazed.record.tables import Tables, load_tables

__all__ = ["Tables", "load_tables"]


def __getattr__(name: str) -> Any:
    # Imported when asked for: every module of gazed.record (the schema the daemon and the
    # sidecar write with) would otherwise load the reader and the configuration with it.
    if name in __all__:
        from gazed.record import tables

        return getattr(tables, name)
    raise AttributeError(f"module 'gazed.record' has no attribute {name!r}")
