"""needle_gym.studies.mpc_tuning: the rule ranks as its docstring says, the recorded winner is the MPC's default, the
tuning never touches a test seed."""

import json

import pytest

from needle_gym.controllers import MPC
from needle_gym.controllers.mpc import MPC_DEFAULTS
from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS
from needle_gym.studies import mpc_tuning


def _m(rmse, terminated=0, n_runs=2):
    return {"rmse_mm": rmse, "terminated": terminated, "n_runs": n_runs}


def test_rank_puts_fewer_terminations_first_then_the_lower_mean_relative_rmse():
    # at "lost" every candidate ends both runs: it ranks nobody (its ratio is 1 for all), though its RMSEs differ
    scores = {"a": {"p": _m(1.0), "q": _m(4.0), "lost": _m(9.0, 2)},
              "b": {"p": _m(1.2), "q": _m(2.0), "lost": _m(12.0, 2)},
              "c": {"p": _m(0.5, 1), "q": _m(2.0), "lost": _m(9.0, 2)}}  # best RMSE at p, but one more terminated run
    rows = mpc_tuning.rank(scores)
    assert [r["label"] for r in rows] == ["b", "a", "c"]
    # the best at p is c's 0.5, at q 2.0: b's mean ratio is (1.2 / 0.5 + 2.0 / 2.0 + 1) / 3, a's (2 + 2 + 1) / 3
    assert rows[0]["relative_rmse"] == pytest.approx((1.2 / 0.5 + 1.0 + 1.0) / 3)
    assert rows[1]["relative_rmse"] == pytest.approx(5.0 / 3)
    assert [r["terminated"] for r in rows] == [2, 2, 3]


def test_the_recorded_winner_is_the_mpc_default_on_validation_seeds_only():
    with open(mpc_tuning.RECORD) as f:
        rec = json.load(f)
    lo, hi = rec["seeds"]
    assert lo in VALIDATION_SEEDS and hi in VALIDATION_SEEDS and not set(range(lo, hi + 1)) & set(TEST_SEEDS)
    assert hi - lo + 1 == rec["n_runs"] and rec["places"] == list(mpc_tuning.PLACES)
    assert set(rec["scores"]) == set(mpc_tuning.candidates())  # the whole grid was scored
    # the rule re-applied by hand to the stored scores: fewest terminations, then the mean RMSE over each place's best
    scores = rec["scores"].values()
    best = {p: min(s[p]["rmse_mm"] for s in scores) for p in rec["places"]}
    lost = [p for p in best if all(s[p]["terminated"] == s[p]["n_runs"] == rec["n_runs"] for s in scores)]
    assert lost == ["outliers-dropouts"]  # where the MPC on the ASVD-UKF fails every run, whatever its weights

    def key(label):
        s = rec["scores"][label]
        return (sum(s[p]["terminated"] for p in best), sum(s[p]["rmse_mm"] / best[p] for p in best if p not in lost))

    winner = min(rec["scores"], key=key)
    assert rec["ranking"][0]["label"] == winner and rec["winner"] == mpc_tuning.candidates()[winner]
    assert MPC().solver == rec["winner"]["solver"] == "ipopt"
    assert MPC_DEFAULTS["gamma_max_deg"] == rec["winner"]["gamma_max_deg"]
    assert MPC_DEFAULTS["r_u"] == rec["winner"]["r_u"]


@pytest.mark.parametrize("seed, n", [(0, 10), (4999, 2), (5495, 10)])
def test_the_tuning_refuses_seeds_outside_the_validation_range(seed, n):
    with pytest.raises(ValueError, match="validation seeds"):
        mpc_tuning.evaluate_candidate({}, "paper-table3", n, seed)


def test_bad_places_and_labels_are_named():
    with pytest.raises(ValueError, match="place must be one of"):
        mpc_tuning.place_env("the moon")
    with pytest.raises(ValueError, match="labels must be among"):
        mpc_tuning.run_mpc_tuning(2, labels=["r_u 7"], record=None)
