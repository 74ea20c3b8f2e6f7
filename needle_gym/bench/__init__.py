"""Benchmarks (timings, not tests): each module offers ``run(repeats=5) -> list[dict]`` with
``name, value, unit, reference, ratio`` entries. :mod:`needle_gym.bench.filters` times the filters."""
