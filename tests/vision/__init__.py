"""Per-frame inference (gazed.vision)."""
