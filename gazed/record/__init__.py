"""The on-disk contracts: the record schema, the recording writer (live, and for a session
made offline) and reader, annotations, CSV traces, and recordings as pandas tables
(docs/recording.md).
"""

from gazed.record.tables import Tables, load_tables

__all__ = ["Tables", "load_tables"]
