"""Timing helper shared by the benchmarks."""

import time


def best_of(fn, repeats: int = 5) -> float:
    """The shortest of ``repeats`` wall-clock runs of ``fn()`` (s): the least disturbed one."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)
