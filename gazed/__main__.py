"""`python -m gazed`, the same as the `gazed` command (`python -m gazed detect` runs the
sidecar where the console script is not on the PATH)."""

from gazed.cli import entry

if __name__ == "__main__":
    entry()
