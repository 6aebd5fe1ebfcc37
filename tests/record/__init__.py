"""The on-disk contracts (gazed.record)."""
