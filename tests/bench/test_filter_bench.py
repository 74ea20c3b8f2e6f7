"""needle_gym.bench.filters: every row carries its target text and whether it was met."""

from needle_gym.bench import filters as filter_bench


def test_filter_bench_rows_have_target_and_ok():
    rows = filter_bench.run(repeats=1, quick=True)
    assert len(rows) == 13
    for row in rows:
        assert isinstance(row["ok"], bool) and isinstance(row["target"], str), row
        assert row["value"] > 0 and row["reference"] > 0
        if row["limit"] is None:
            assert row["target"] == "-" and row["ok"]
        else:
            assert row["target"].startswith("<= ") and row["ok"] == (row["ratio"] <= row["limit"])
    assert sum(r["limit"] is not None for r in rows) == 4
    assert rows[-2]["name"].startswith("robust-ukf + curvature state (n=4) B=10000")
    assert rows[-2]["target"] == "<= 2.5 x ASVD-UKF"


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
