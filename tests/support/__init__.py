"""Helpers shared by the tests: paths, the in-process CLI, traces, and the models,
recordings, live daemon and oracle the tests build."""
