"""The configuration (gazed.config)."""
