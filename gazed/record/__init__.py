"""The on-disk contracts: the record schema, the recording writer (live, and for a session
made offline) and reader, annotations and CSV traces (docs/recording.md).
"""
