"""The session room: the session manager, one live session, the calibration check and the
stage they act through (docs/architecture.md)."""
