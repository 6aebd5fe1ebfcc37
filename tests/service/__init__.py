"""The daemon and its parts (gazed.service)."""
