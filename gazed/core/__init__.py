"""The pure detection core of docs/algorithm.md: no I/O, no clocks, no asyncio, no configuration.

Times are integer microseconds passed in by the caller; every module here imports only the
standard library, numpy and other modules of this package.
"""
