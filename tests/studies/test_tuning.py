"""The tuning (needle_gym/studies/tuning.py) touches only validation seeds and finds known optima; the record it
writes is what tuned_controller reads; the closed-loop study's tuned rows exist and run."""

import math

import numpy as np
import pytest

from needle_gym.controllers import BoundedFeedbackLinearization, FeedbackLinearization
from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS, check_disjoint
from needle_gym.studies import tuning

P_OPT, RHO_OPT = 0.0731, 0.7


def _synthetic(ctrl) -> float:
    """A cheap objective with a known optimum: the poles' log-magnitudes at log(P_OPT), rho at RHO_OPT."""
    lp = np.log(np.abs(ctrl.closed_loop_poles))
    val = 1.0 + float(np.sum((lp - math.log(P_OPT)) ** 2))
    if isinstance(ctrl, BoundedFeedbackLinearization):
        val += (ctrl.rho - RHO_OPT) ** 2
    return val


@pytest.fixture
def watched(monkeypatch):
    """Replace the evaluation by the synthetic objective and record every seed range it is asked for."""
    calls = []

    def fake(ctrl, *, n_runs, seed, **env):
        calls.append((seed, n_runs, env))
        return {"rmse_mm": _synthetic(ctrl), "seed": seed, "n_runs": n_runs}

    monkeypatch.setattr(tuning, "_evaluate", fake)
    return calls


def test_tuning_touches_only_validation_seeds_and_finds_the_optimum(watched):
    e = tuning.tune_setting("u_max = 0.01", n_runs=50, log=lambda *_: None)
    assert watched, "the tuning evaluated nothing"
    for seed, n, env in watched:
        seeds = range(seed, seed + n)
        assert seeds.start in VALIDATION_SEEDS and seeds[-1] in VALIDATION_SEEDS and n == 50
        check_disjoint("tuning", seeds, TEST_SEEDS)  # raises if any is a test seed
        assert env["filter"] == "asvd-ukf" and env["obs_mode"] == "estimate" and env["u_max"] == 0.01
    assert e["triple_pole"]["poles"][0] == pytest.approx(-P_OPT, rel=0.03)
    start = _synthetic(FeedbackLinearization(poles=[-P_OPT * f for f in (0.8, 1.0, 1.25)]))  # NM's first point
    assert e["distinct_poles"]["rmse_mm"] < start - 0.5 * (start - 1.0)  # Nelder-Mead moved towards the optimum
    assert e["fl"]["rmse_mm"] == min(e["distinct_poles"]["rmse_mm"], e["triple_pole"]["rmse_mm"])
    assert e["bounded"]["rho"] == RHO_OPT and e["bounded"]["poles"][0] == pytest.approx(-P_OPT, rel=0.03)
    assert e["default"]["rmse_mm"] > e["fl"]["rmse_mm"]  # the default -0.1 is off the synthetic optimum


def test_validation_seed_guard(monkeypatch):
    assert tuning.validation_seeds(500) == range(5000, 5500)
    for bad in (501, 1, 0, 2.0, True):
        with pytest.raises(ValueError, match="n_runs"):
            tuning.validation_seeds(bad)
    monkeypatch.setattr(tuning, "VALIDATION_SEEDS", range(4900, 5400))  # a range that overlaps the test seeds
    with pytest.raises(ValueError, match="reserved range"):
        tuning.validation_seeds(200)


def test_search_pole_finds_a_known_minimum():
    r = tuning.search_pole(lambda p: (math.log(p) - math.log(0.211)) ** 2)
    assert r["p"] == pytest.approx(0.211, rel=0.03) and r["evaluations"] < 25
    edge = tuning.search_pole(lambda p: p)  # monotone: the lower bound
    assert edge["p"] == pytest.approx(tuning.POLE_BOUNDS[0], rel=0.05)


def test_record_round_trip(tmp_path, watched):
    rec, md = tmp_path / "g.json", tmp_path / "g.md"
    tuning.run_tuning(20, ["u_max = 0.01"], record=str(rec), table=str(md), log=lambda *_: None)
    entry = tuning.load_record(str(rec))["settings"]["u_max = 0.01"]
    assert entry["n_runs"] == 20 and entry["git_commit"]
    fl = tuning.tuned_controller("u_max = 0.01", "fl", record=str(rec))
    assert type(fl) is FeedbackLinearization and fl.u_max == 0.01
    np.testing.assert_array_equal(fl.K, FeedbackLinearization(poles=entry["fl"]["poles"]).K)
    b = tuning.tuned_controller("u_max = 0.01", "bounded", record=str(rec))
    assert isinstance(b, BoundedFeedbackLinearization) and b.rho == entry["bounded"]["rho"]
    assert "u_max = 0.01" in md.read_text()
    with pytest.raises(ValueError, match="not in the tuning record"):
        tuning.tuned_controller("wide-start", record=str(rec))
    with pytest.raises(ValueError, match="kind"):
        tuning.tuned_controller("u_max = 0.01", "mpc", record=str(rec))


def test_packaged_record_covers_every_setting_on_validation_seeds():
    from needle_gym.studies.settings import list_settings

    rec = tuning.load_record()
    assert set(rec["settings"]) == set(list_settings())
    for e in rec["settings"].values():
        assert 2 <= e["n_runs"] <= len(VALIDATION_SEEDS)
        assert e["fl"]["rmse_mm"] <= e["default"]["rmse_mm"]  # the search includes points near the default


def test_closed_loop_tuned_rows_exist_and_run():
    from needle_gym.studies.closed_loop import TUNED_ROWS, _row_def, closed_loop_cell

    rec = tuning.load_record()["settings"]
    assert set(TUNED_ROWS) == {"asvd-ukf + tuned FL", "asvd-ukf + bounded FL", "asvd-ukf + MPC"}
    mpc, _, _ = _row_def(TUNED_ROWS["asvd-ukf + MPC"], "paper-table3")
    assert type(mpc).__name__ == "MPC" and mpc.n_moves == 30
    ctrl, filt, kw = _row_def(TUNED_ROWS["asvd-ukf + bounded FL"], "wide-start")
    assert filt == "asvd-ukf" and ctrl.rho == rec["wide-start"]["bounded"]["rho"]
    np.testing.assert_array_equal(ctrl.K, FeedbackLinearization(poles=rec["wide-start"]["bounded"]["poles"]).K)
    other, _, _ = _row_def(TUNED_ROWS["asvd-ukf + tuned FL"], "breathing")  # not a setting: paper-table3's gains
    np.testing.assert_array_equal(other.K, FeedbackLinearization(poles=rec["paper-table3"]["fl"]["poles"]).K)
    s, _ = closed_loop_cell(ctrl, "wide-start", filt, 2, 0, max_time=5.0, **kw)
    assert s["runs"] == 2 and np.isfinite(s["track_rmse"])


def test_merge_records(tmp_path, watched):
    a, b, merged = (str(tmp_path / f"{n}.json") for n in ("a", "b", "m"))
    tuning.run_tuning(10, ["wide-start"], record=a, table=a + ".md", log=lambda *_: None)
    tuning.run_tuning(12, ["paper-table3"], record=b, table=b + ".md", log=lambda *_: None)
    rec = tuning.merge_records([a, b], record=merged, table=str(tmp_path / "m.md"))
    assert list(rec["settings"]) == ["paper-table3", "wide-start"]  # in the settings' order
    assert rec["settings"]["wide-start"]["n_runs"] == 10 and tuning.load_record(merged) == rec
