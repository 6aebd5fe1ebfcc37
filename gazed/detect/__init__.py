"""``gazed detect``: the detection core as a sidecar of another robot stack, no daemon
(docs/detect.md)."""
