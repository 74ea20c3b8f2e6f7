"""The 2-D curvature-unknown table's verdict (needle_gym.rl.table2d): the best model-based row is the one with the
fewest terminated runs, then the lowest RMSE; a policy beats it only by >= 10 % on the RMSE with no more
terminated runs, on the mean over its training seeds (never its best seed)."""

import pytest

from needle_gym.rl.table2d import verdict2d, write_table2d

MODEL = [dict(controller="recommended", rmse_mm=1.0, terminated=0, n_runs=1000),
         dict(controller="FL, tuned", rmse_mm=0.5, terminated=3, n_runs=1000)]


def _seeds(rmse, term):
    rows = [dict(seed=s, test_rmse_mm=r, test_terminated=t) for s, (r, t) in enumerate(zip(rmse, term))]
    mean = sum(rmse) / len(rmse)
    return dict(rows=rows, test_mean_mm=mean, test_sd_mm=0.0)


@pytest.mark.parametrize("rmse,term,beats", [
    ((0.85, 0.85, 0.85), (0, 0, 0), True),
    ((0.95, 0.95, 0.95), (0, 0, 0), False),   # better, but by less than 10 %
    ((0.5, 1.4, 0.6), (0, 0, 0), True),       # the mean over seeds (0.833) counts
    ((0.2, 1.4, 1.4), (0, 0, 0), False),      # its best seed alone would beat it: the mean (1.0) does not
    ((0.5, 0.5, 0.5), (1, 0, 0), False),      # more terminated runs than the reference (0)
])
def test_the_verdict_takes_the_safest_best_row_and_the_mean_over_seeds(rmse, term, beats):
    v = verdict2d("p", _seeds(rmse, term), MODEL)
    assert "(recommended)" in v  # 0 terminated beats a lower RMSE with 3
    assert ("does NOT beat" not in v) == beats


def test_the_table_runs_on_test_seeds_only():
    with pytest.raises(ValueError, match="test seeds"):
        write_table2d([], n_runs=10, seed=5000)
