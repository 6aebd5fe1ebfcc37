"""`python -m gazed.cli`, the same as the `gazed` command."""

from gazed.cli import entry

entry()
