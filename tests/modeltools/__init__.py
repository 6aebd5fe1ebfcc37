"""The model tools (gazed.modeltools)."""
