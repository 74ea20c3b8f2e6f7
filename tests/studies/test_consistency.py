"""NEES / NIS consistency (needle_gym.studies.consistency): consistent on a linear-Gaussian model with the exact
Kalman filter, far outside the band for an overconfident one; the recorder matches a direct computation."""

import numpy as np
import pytest
from scipy import stats

from needle_gym import filters
from needle_gym.controllers import FeedbackLinearization
from needle_gym.studies.consistency import (
    ConsistencyRecorder,
    chi2_band,
    consistency_summary,
    filter_truth,
    mahalanobis,
    run_average,
)
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout
from needle_gym.studies.rollout import filter_offline, rollout


def _linear_gaussian_runs(n_runs=300, steps=300, p_scale=1.0, seed=1):
    """A constant-acceleration model (n = 3, p = 1) with 10 % dropped frames, run with the UKF (exact on a
    linear model: it is the Kalman filter); the recorder gets ``p_scale * P`` and ``p_scale * S``."""
    rng = np.random.default_rng(seed)
    dt = 0.1
    F = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = np.diag([1e-3, 1e-3, 1e-2])
    R = np.array([[0.5]])
    m0, P0 = np.zeros(3), np.diag([1.0, 0.5, 0.2])
    fx = lambda x, u: x @ F.T  # noqa: E731
    hx = lambda x: x[..., :1]  # noqa: E731
    kf = filters.make_filter("ukf", fx, hx, np.tile(m0, (n_runs, 1)), P0, Q, R)
    truth = rng.multivariate_normal(m0, P0, size=n_runs)
    rec = ConsistencyRecorder(n_runs, steps + 1)
    for k in range(1, steps + 1):
        truth = truth @ F.T + rng.multivariate_normal(np.zeros(3), Q, size=n_runs)
        y = truth[:, :1] + rng.normal(0.0, np.sqrt(R[0, 0]), size=(n_runs, 1))
        y[rng.random(n_runs) < 0.1] = np.nan
        kf.step(y)
        rec.record(k, truth, kf.x, p_scale * kf.P, kf.y, p_scale * kf.S)
    return rec


def test_exact_kalman_filter_is_consistent():
    rec = _linear_gaussian_runs()
    assert rec.dim_x == 3 and rec.dim_z == 1
    assert np.isnan(rec.nis).mean() == pytest.approx(0.1 + 1 / 301, abs=0.01)  # dropped frames: no NIS
    s = consistency_summary(rec.nees, rec.nis, dim_x=3, dim_z=1, ok=np.ones(300, bool), dt=0.1, burn_in=0.0)
    assert s["nees_mean"] == pytest.approx(3.0, rel=0.04)
    assert s["nis_mean"] == pytest.approx(1.0, rel=0.04)
    assert 0.88 <= s["nees_in_band"] <= 1.0
    assert 0.88 <= s["nis_in_band"] <= 1.0


def test_overconfident_filter_is_outside_the_band():
    rec = _linear_gaussian_runs(p_scale=0.1)
    s = consistency_summary(rec.nees, rec.nis, dim_x=3, dim_z=1, ok=np.ones(300, bool), dt=0.1, burn_in=0.0)
    assert s["nees_mean"] == pytest.approx(30.0, rel=0.05)
    assert s["nis_mean"] == pytest.approx(10.0, rel=0.05)
    assert s["nees_in_band"] < 0.01 and s["nis_in_band"] < 0.01


def test_band_is_the_chi_square_quantile_of_the_average():
    lo, hi = chi2_band(50, 3)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 150) / 50) and hi == pytest.approx(stats.chi2.ppf(0.975, 150) / 50)
    lo, hi = chi2_band(np.array([10000, 0]), 1)  # large N: about 1 +/- 1.96 sqrt(2 / N); N = 0: no band
    assert lo[0] == pytest.approx(1 - 1.96 * np.sqrt(2e-4), abs=2e-4) and np.isnan(hi[1])


def test_mahalanobis_matches_a_solve_and_marks_indefinite_rows():
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 4, 6):
        A = rng.standard_normal((20, n, n))
        P = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(n)
        e = rng.standard_normal((20, n))
        want = np.einsum("bi,bi->b", e, np.linalg.solve(P, e[..., None])[..., 0])
        np.testing.assert_allclose(mahalanobis(e, P), want, rtol=1e-10)
    P = np.array([np.eye(2), -np.eye(2), np.diag([1.0, 0.0])])
    out = mahalanobis(np.ones((3, 2)), P)
    assert out[0] == 2.0 and np.isnan(out[1:]).all()
    with pytest.raises(ValueError, match="e must be"):
        mahalanobis(np.ones((3, 2)), np.ones((3, 3, 3)))


def test_filter_truth_adds_log_curvature_for_a_curvature_state():
    s = np.arange(6.0).reshape(2, 3)
    assert filter_truth(s, np.array([0.01, 0.02]), 3) is s
    np.testing.assert_array_equal(filter_truth(s, np.array([0.01, 0.02]), 4)[:, 3], np.log([0.01, 0.02]))
    with pytest.raises(ValueError, match="n=5"):
        filter_truth(s, np.ones(2), 5)


def test_summary_leaves_out_failed_runs_and_the_burn_in():
    nees = np.full((3, 201), 3.0)
    nees[2] = 1e6  # a failed run
    nees[:, :100] = 50.0  # the burn-in (t < 5 s at dt = 0.05)
    nis = np.ones((3, 201))
    s = consistency_summary(nees, nis, dim_x=3, dim_z=1, ok=np.array([True, True, False]), dt=0.05)
    assert s["nees_mean"] == 3.0 and s["nis_mean"] == 1.0 and s["nees_in_band"] == 1.0
    mean, count = run_average(np.array([[1.0, np.nan], [3.0, np.nan]]))
    assert mean[0] == 2.0 and np.isnan(mean[1]) and count.tolist() == [2, 0]


def test_recorder_reads_the_env_filter_like_a_direct_computation():
    ro = rollout(FeedbackLinearization(), scenario="outliers-dropouts", n_runs=4, seed=0, filter="ukf", max_time=3.0)
    from needle_gym.estimation.estimator import make_env_estimator

    est = make_env_estimator("ukf", ro.config, 4)
    est.reset_rows(np.arange(4))
    for k in range(20):
        est.step(ro.measurement[:, k + 1], ro.u[:, k])
    e = ro.state[:, 20] - est.x
    want = np.einsum("bi,bi->b", e, np.linalg.solve(est.P, e[..., None])[..., 0])
    np.testing.assert_allclose(ro.nees[:, 20], want, rtol=1e-9)
    y, S = est.filter.y[:, 0], est.filter.S[:, 0, 0]
    np.testing.assert_allclose(ro.nis[:, 20], y * y / S, rtol=1e-12)
    assert np.isnan(ro.nis[:, 20]).sum() == np.isnan(ro.measurement[:, 20]).sum()
    assert ro.nees_dof == 3 and ro.nis_dof == 1 and np.isnan(ro.nees[:, 0]).all()


def test_offline_consistency_equals_the_in_loop_one():
    ro = rollout(FeedbackLinearization(), scenario="paper-table3", n_runs=3, seed=2, filter="asvd-ukf", max_time=4.0)
    rec = ConsistencyRecorder(3, ro.measurement.shape[1])
    filter_offline(ro, "asvd-ukf", recorder=rec)
    np.testing.assert_allclose(rec.nees, ro.nees, rtol=1e-9, equal_nan=True)
    np.testing.assert_allclose(rec.nis, ro.nis, rtol=1e-9, equal_nan=True)


def test_estimation_cell_reports_the_consistency_columns():
    s, _ = estimation_cell(oracle_rollout("nominal", 4, 0, max_time=8.0), "ukf")
    assert 0 < s["nees_mean"] < 30 and 0 < s["nis_mean"] < 10
    assert 0 <= s["nees_in_band"] <= 1 and 0 <= s["nis_in_band"] <= 1


def test_every_measured_frame_has_a_nis_gated_or_not():
    # the NIS test scores every filter on the same frames: robust-ukf's gated outliers count (against S0), only
    # dropped frames (and t = 0) have none
    ro = rollout(FeedbackLinearization(), scenario="outliers-dropouts", n_runs=6, seed=1, max_time=20.0)
    rec = ConsistencyRecorder(6, ro.measurement.shape[1])
    gated = []

    def spy(k, est):
        if k > 1:
            gated.append(np.asarray(est.filter.diagnostics.gated))

    filter_offline(ro, "robust-ukf", recorder=rec, before_step=spy)
    measured = np.isfinite(ro.measurement)
    measured[:, 0] = False
    assert np.array_equal(np.isfinite(rec.nis), measured)
    assert np.concatenate(gated).any()  # some frames were gated, and have their NIS
