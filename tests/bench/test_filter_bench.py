"""needle_gym.bench.filters: every row carries its target text and whether it was met.

The quick bench runs in a process of its own, started in the background when the tests are collected
(tests/support/background.py): it compiles every variant of the filters' kernel, which then lands in numba's
on-disk cache for the tests that follow, and its timings, which the test does not judge, may share the core."""

import json
import os
import subprocess
import sys

import background
import pytest

from needle_gym.bench import filters as filter_bench

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
QUICK = ("import json, sys; from needle_gym.bench import filters; "
         "json.dump(filters.run(repeats=1, quick=True), open(sys.argv[1], 'w'))")


def _quick_bench(folder):
    out = folder / "rows.json"
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-c", QUICK, str(out)], env=env, capture_output=True, text=True,
                          timeout=600)
    return proc, (json.loads(out.read_text()) if proc.returncode == 0 else None)


background.register("filter-bench", _quick_bench, module=__file__)


@pytest.mark.background
def test_filter_bench_rows_have_target_and_ok():
    proc, rows = background.result("filter-bench")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert len(rows) == 21
    for row in rows:
        assert isinstance(row["ok"], bool) and isinstance(row["target"], str), row
        assert row["value"] > 0 and row["reference"] > 0
        if row["limit"] is None:
            assert row["target"] == "-" and row["ok"]
        else:
            assert row["target"].startswith("<= ") and row["ok"] == (row["ratio"] <= row["limit"])
    assert sum(r["limit"] is not None for r in rows) == 13
    assert all(r["target"] == "<= 0.05 x FilterPy UKF" for r in rows[:6])  # every preset at B = 1 (issue 26)
    assert [r["limit"] for r in rows if "1 thread, vs FilterPy" in r["name"]] == [0.0038, 0.005, 0.005, None]
    assert all(r["target"] == "<= 1 x 1 thread" for r in rows if "threads, vs 1 thread" in r["name"])


def test_entry_fields():
    e = filter_bench._entry("x", 2.0, 4.0, 0.5)
    assert e["ratio"] == 0.5 and e["ok"] is True and e["target"] == "<= 0.5 x FilterPy UKF"
    e = filter_bench._entry("x", 3.0, 4.0, 0.5)
    assert e["ok"] is False
    e = filter_bench._entry("x", 3.0, 4.0, None)
    assert e["ok"] is True and e["target"] == "-" and e["limit"] is None


def test_median_run_discards_the_warm_up_and_takes_the_median():
    import pytest

    from needle_gym.bench.timing import median_run

    calls = []
    figures = iter([100.0, 3.0, 1.0, 2.0])  # the warm-up's figure (100) must not count

    def once(warm):
        calls.append(warm)
        return next(figures)

    assert median_run(once, 3) == 2.0 and calls == [True, False, False, False]
    with pytest.raises(ValueError, match="repeats"):
        median_run(once, 0)
