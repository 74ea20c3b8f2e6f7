"""An estimation cell (needle_gym.studies.estimation_study.estimation_cell): a run whose filter failed is left out of
the error figures, and its estimate does not enter their arithmetic."""

import warnings

import numpy as np

from needle_gym.studies import estimation_study
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout


def test_a_failed_run_with_a_huge_estimate_is_left_out_without_an_overflow(monkeypatch):
    ro = oracle_rollout("nominal", 3, 0, max_time=1.0)
    real = estimation_study.filter_offline

    def run_0_fails(*args, **kwargs):  # the filter marks run 0 diverged, its estimate frozen at a huge value
        est, var, diverged = real(*args, **kwargs)
        est, diverged = est.copy(), diverged.copy()
        est[0, 1:, 0], diverged[0] = 1e200, True
        return est, var, diverged

    monkeypatch.setattr(estimation_study, "filter_offline", run_0_fails)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # squaring the failed run's error would overflow
        s, est = estimation_cell(ro, "ukf")
    assert est[0, 1, 0] == 1e200 and (s["failed"], s["diverged"]) == (1, 1)
    err = est[1:, 1:, 0] - ro.state[1:, 1:, 0]
    assert s["rmse"] == np.mean(np.sqrt(np.mean(err * err, axis=1)))
    assert s["max"] == np.mean(np.abs(err).max(axis=1))
