"""The study tools (gazed.study)."""
