"""Integer-microsecond time: every comparison of time in the core is made on these integers.

Seconds come in from traces, frames and configuration; they are turned into integers once,
with ``round(t * 1e6)`` (Python's round, half to even), so every boundary of the algorithm
(windows, the watchdog, the smoothing gap) is exact.
"""

US_PER_S = 1_000_000


def to_us(t_s: float) -> int:
    """Seconds to integer microseconds, ``round(t_s * 1e6)``."""
    return round(t_s * US_PER_S)


def to_s(t_us: int) -> float:
    """Integer microseconds back to seconds, for output."""
    return t_us / US_PER_S
