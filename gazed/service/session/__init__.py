"""The session room: the session manager, one live session, the calibration check, the
stage they act through and how their recordings start (docs/architecture.md)."""
