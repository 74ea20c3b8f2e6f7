"""The one timing rule of the benchmarks: a warm-up run, then the median of ``repeats`` timed runs; figures that are
compared with each other (a row and its reference) take turns (:func:`medians_in_turn`), so that a change in the
machine's speed during the measurement hits both alike (on this shared 2-core machine a reference measured a minute
apart from its row was seen to drift by a third)."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

__all__ = ["median_run", "medians_in_turn", "median_rate", "median_rates_in_turn"]


def median_run(once: Callable[[bool], float], repeats: int) -> float:
    """``once(warm)`` times one run and returns its figure; call it once with ``warm=True`` (discarded, it may
    run a shorter warm-up), then ``repeats`` times, and return the median."""
    if int(repeats) < 1:
        raise ValueError(f"repeats must be an integer >= 1, got repeats={repeats!r}")
    once(True)
    return statistics.median(once(False) for _ in range(int(repeats)))


def median_rate(fn: Callable[[int], object], n: int, repeats: int) -> float:
    """Median over ``repeats`` of ``n / seconds`` for ``fn(n)`` (an untimed warm-up ``fn(n // 10)`` first)."""
    return median_run(_rate_once(fn, n), repeats)


def medians_in_turn(onces: dict[str, Callable[[bool], float]], repeats: int) -> dict[str, float]:
    """:func:`median_run` of several figures compared with each other (by name): each ``once(True)`` (the warm-up,
    discarded), then the ``repeats`` timed runs take turns (run i of every figure, then run i + 1)."""
    if int(repeats) < 1:
        raise ValueError(f"repeats must be an integer >= 1, got repeats={repeats!r}")
    for once in onces.values():
        once(True)
    runs: dict[str, list] = {key: [] for key in onces}
    for _ in range(int(repeats)):
        for key, once in onces.items():
            runs[key].append(once(False))
    return {key: statistics.median(r) for key, r in runs.items()}


def _rate_once(fn: Callable[[int], object], n: int) -> Callable[[bool], float]:
    def once(warm: bool) -> float:
        k = max(1, n // 10) if warm else n
        t0 = time.perf_counter()
        fn(k)
        return k / (time.perf_counter() - t0)

    return once


def median_rates_in_turn(fns: dict[str, Callable[[int], object]], n: int, repeats: int) -> dict[str, float]:
    """:func:`median_rate` of several ``fns`` (by name) compared with each other: after one warm-up
    ``fn(n // 10)`` each, the ``repeats`` timed runs take turns (:func:`medians_in_turn`)."""
    return medians_in_turn({key: _rate_once(fn, n) for key, fn in fns.items()}, repeats)
