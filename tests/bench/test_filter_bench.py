"""needle_gym.bench.filters: every row carries its target text and whether it was met."""

from needle_gym.bench import filters as filter_bench


def test_filter_bench_rows_have_target_and_ok():
    rows = filter_bench.run(repeats=1, quick=True)
    assert len(rows) == 25
    for row in rows:
        assert isinstance(row["ok"], bool) and isinstance(row["target"], str), row
        assert row["value"] > 0 and row["reference"] > 0
        if row["limit"] is None:
            assert row["target"] == "-" and row["ok"]
        else:
            assert row["target"].startswith("<= ") and row["ok"] == (row["ratio"] <= row["limit"])
    assert sum(r["limit"] is not None for r in rows) == 13
    assert all(r["target"] == "<= 0.05 x FilterPy UKF" for r in rows[:6])  # every preset at B = 1 (issue 26)
    assert [r["limit"] for r in rows if "default (generic code + compiled model), 1 thread" in r["name"]] == [
        0.0038, 0.005, 0.005, None]  # B = 10,000 as the package runs it (issue 26)
    assert all(r["limit"] is None for r in rows if "past its row cap" in r["name"] or "NumPy model" in r["name"])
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


def test_medians_in_turn_warms_each_up_then_alternates_the_timed_runs():
    import pytest

    from needle_gym.bench.timing import medians_in_turn

    calls = []
    figures = {"a": iter([100.0, 1.0, 5.0, 3.0]), "b": iter([200.0, 7.0, 6.0, 8.0])}

    def maker(key):
        def once(warm):
            calls.append((key, warm))
            return next(figures[key])
        return once

    assert medians_in_turn({"a": maker("a"), "b": maker("b")}, 3) == {"a": 3.0, "b": 7.0}
    assert calls == [("a", True), ("b", True)] + [("a", False), ("b", False)] * 3  # the timed runs take turns
    with pytest.raises(ValueError, match="repeats"):
        medians_in_turn({"a": maker("a")}, 0)
