"""The command line (gazed.cli)."""
