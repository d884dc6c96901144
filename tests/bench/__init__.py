"""Benchmarks: `make bench` (python -m tests.bench). Not part of the timed test run."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_time(fn: Callable[[], object], repeats: int = 5) -> float:
    """The fastest of `repeats` wall-clock timings of fn(), seconds (the least disturbed by other load)."""
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best
