"""The one timing rule of the benchmarks: a warm-up run, then the median of ``repeats`` timed runs."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

__all__ = ["median_run", "median_rate", "median_rates_in_turn"]


def median_run(once: Callable[[bool], float], repeats: int) -> float:
    """``once(warm)`` times one run and returns its figure; call it once with ``warm=True`` (discarded, it may
    run a shorter warm-up), then ``repeats`` times, and return the median."""
    if int(repeats) < 1:
        raise ValueError(f"repeats must be an integer >= 1, got repeats={repeats!r}")
    once(True)
    return statistics.median(once(False) for _ in range(int(repeats)))


def median_rate(fn: Callable[[int], object], n: int, repeats: int) -> float:
    """Median over ``repeats`` of ``n / seconds`` for ``fn(n)`` (an untimed warm-up ``fn(n // 10)`` first)."""

    def once(warm: bool) -> float:
        k = max(1, n // 10) if warm else n
        t0 = time.perf_counter()
        fn(k)
        return k / (time.perf_counter() - t0)

    return median_run(once, repeats)


def median_rates_in_turn(fns: dict[str, Callable[[int], object]], n: int, repeats: int) -> dict[str, float]:
    """:func:`median_rate` of several ``fns`` (by name) compared with each other: after one warm-up
    ``fn(n // 10)`` each, the ``repeats`` timed runs take turns (run i of every fn, then run i + 1), so that a
    change in the machine's load during the measurement hits all of them alike."""
    if int(repeats) < 1:
        raise ValueError(f"repeats must be an integer >= 1, got repeats={repeats!r}")
    for fn in fns.values():
        fn(max(1, n // 10))
    rates: dict[str, list] = {key: [] for key in fns}
    for _ in range(int(repeats)):
        for key, fn in fns.items():
            t0 = time.perf_counter()
            fn(n)
            rates[key].append(n / (time.perf_counter() - t0))
    return {key: statistics.median(r) for key, r in rates.items()}
