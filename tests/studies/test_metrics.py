"""Metrics on cases with known answers; result files that resume after an interruption."""

import json
import math
import os

import numpy as np
import pytest
from scipy import stats

from needle_gym.studies.metrics import mean_ci, per_run_errors, settling_time, summarize_runs, wilson_ci
from needle_gym.studies.store import CellStore, atomic_write, markdown_table, write_csv


def test_per_run_errors_known_values():
    err = np.array([[3.0, -4.0, 0.0, 0.0], [1.0, 1.0, -1.0, -1.0]])
    m = per_run_errors(err)
    np.testing.assert_allclose(m["max"], [4.0, 1.0])
    np.testing.assert_allclose(m["mean_abs"], [7 / 4, 1.0])
    np.testing.assert_allclose(m["rmse"], [math.sqrt(25 / 4), 1.0])
    assert np.all(m["rmse"] >= m["mean_abs"])  # the property the paper's Table 1 violates (MODEL.md C17)


def test_settling_time_known_values():
    e = np.array([[5.0, 0.5, 0.05, 0.01, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0],
                  [1.0, 0.01, 0.2, 0.01, 0.01]])
    np.testing.assert_allclose(settling_time(e, dt=0.5, band=0.1), [1.0, 0.0, np.inf, 1.5])


def test_mean_ci_matches_scipy_t_interval():
    rng = np.random.default_rng(0)
    v = rng.normal(2.0, 0.5, 40)
    m, lo, hi = mean_ci(v)
    ref = stats.t.interval(0.95, len(v) - 1, loc=v.mean(), scale=stats.sem(v))
    assert m == pytest.approx(v.mean()) and lo == pytest.approx(ref[0]) and hi == pytest.approx(ref[1])
    with pytest.raises(ValueError, match="NaN"):
        mean_ci(np.array([1.0, np.nan]))


def test_mean_ci_covers_the_true_mean_about_95_percent():
    rng = np.random.default_rng(1)
    hits = sum(lo <= 1.0 <= hi for _, lo, hi in (mean_ci(rng.exponential(1.0, 30)) for _ in range(2000)))
    assert 0.92 < hits / 2000 < 0.97


def test_wilson_interval_known_value():
    # Wilson interval for 8/10 at 95 %: (0.4902, 0.9433)
    p, lo, hi = wilson_ci(8, 10)
    assert p == 0.8 and lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_ci(0, 100)[1] == pytest.approx(0.0, abs=1e-15)


def test_summarize_drops_failed_runs():
    per_run = {"rmse": np.array([1.0, 2.0, 3.0, np.nan])}
    s = summarize_runs(per_run, failed=np.array([False, False, False, True]))
    assert s["rmse"] == pytest.approx(2.0) and s["failed"] == 1 and s["failure_rate"] == 0.25


def test_cell_store_resumes_after_interruption(tmp_path):
    calls = []

    def compute(i):
        def f():
            if i == 2 and not calls.count("crashed"):
                calls.append("crashed")
                raise KeyboardInterrupt
            calls.append(i)
            return {"value": i * 1.5}
        return f

    store = CellStore(str(tmp_path))
    with pytest.raises(KeyboardInterrupt):
        for i in range(4):
            store.get_or_compute({"cell": i, "runs": 10}, compute(i))
    assert calls == [0, 1, "crashed"]
    # no partial file of the interrupted cell
    assert len(os.listdir(tmp_path / "cells")) == 2
    store2 = CellStore(str(tmp_path))
    out = [store2.get_or_compute({"cell": i, "runs": 10}, compute(i)) for i in range(4)]
    assert [o["value"] for o in out] == [0.0, 1.5, 3.0, 4.5]
    assert calls == [0, 1, "crashed", 2, 3] and store2.reused == 2 and store2.computed == 2
    # changed settings do not reuse a stale result
    store2.get_or_compute({"cell": 0, "runs": 20}, compute(0))
    assert calls[-1] == 0


def test_atomic_write_and_tables(tmp_path):
    p = str(tmp_path / "sub" / "t.csv")
    write_csv(p, [{"a": 1, "b": 2.5}, {"a": 3, "c": "x"}])
    assert open(p).read().splitlines() == ["a,b,c", "1,2.5,", "3,,x"]
    assert not [f for f in os.listdir(tmp_path / "sub") if ".tmp" in f]
    md = markdown_table([{"f": "ukf", "v": 0.123456}], ["f", "v"])
    assert "| ukf | 0.1235 |" in md
    atomic_write(str(tmp_path / "j.json"), json.dumps({"k": 1}))
    assert json.load(open(tmp_path / "j.json")) == {"k": 1}
