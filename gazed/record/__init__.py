"""The on-disk contracts: the record schema, the recording writer and reader, annotations and
CSV traces (docs/recording.md).
"""
