"""Build-time model tools: the L2CS exporter, model downloads, int8 rewrites and the benchmark."""
