"""The consistency recorder at its edges, each against an independent computation: the NIS of two
measurements, the chi-square band and the run average of one run, a recorder without innovations, a step
without runs."""

import numpy as np
import pytest
from scipy import stats

from needle_gym.studies.consistency import ConsistencyRecorder, chi2_band, run_average


def test_the_recorder_computes_the_nis_for_two_measurements():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(5, 2))
    A = rng.normal(size=(5, 2, 2))
    S = A @ A.transpose(0, 2, 1) + 0.5 * np.eye(2)
    rec = ConsistencyRecorder(5, 2)
    truth = rng.normal(size=(5, 3))
    rec.record(1, truth, truth + 0.1, np.broadcast_to(np.eye(3), (5, 3, 3)), y, S)
    ref = np.array([yi @ np.linalg.solve(Si, yi) for yi, Si in zip(y, S)])
    np.testing.assert_allclose(rec.nis[:, 1], ref, rtol=1e-12)
    assert rec.dim_z == 2 and rec.dim_x == 3
    np.testing.assert_allclose(rec.nees[:, 1], np.full(5, 0.03), rtol=1e-12)


def test_the_band_of_one_run_is_the_chi_square_quantiles():
    lo, hi = chi2_band(1, 4)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 4)) and hi == pytest.approx(stats.chi2.ppf(0.975, 4))
    lo0, hi0 = chi2_band(np.array([0, 2]), 1)
    assert np.isnan(lo0[0]) and np.isnan(hi0[0]) and lo0[1] == pytest.approx(stats.chi2.ppf(0.025, 2) / 2)


def test_the_run_average_of_one_run_is_that_run():
    v = np.array([[1.0, np.nan, 3.0]])
    mean, count = run_average(v)
    np.testing.assert_array_equal(count, [1, 0, 1])
    assert mean[0] == 1.0 and np.isnan(mean[1]) and mean[2] == 3.0
    mean2, count2 = run_average(np.array([[1.0, 2.0], [3.0, np.nan]]), ok=np.array([False, True]))
    np.testing.assert_array_equal(count2, [1, 0])
    assert mean2[0] == 3.0 and np.isnan(mean2[1])


def test_mahalanobis_takes_nested_lists_as_arrays():
    from needle_gym.studies.consistency import mahalanobis

    e = [[1.0, 2.0]]
    P = [[[2.0, 0.5], [0.5, 1.0]]]
    assert mahalanobis(e, P)[0] == pytest.approx(float(np.array(e[0]) @ np.linalg.solve(P[0], e[0])), rel=1e-12)


def test_a_recorder_without_innovations_has_no_nis_dof_and_no_nis():
    rec = ConsistencyRecorder(2, 3)
    assert rec.dim_z is None and rec.dim_x is None
    x = np.zeros((2, 3))
    rec.record(1, x, x, np.broadcast_to(np.eye(3), (2, 3, 3)), y=np.zeros((2, 1)))  # y without S or nis
    assert rec.dim_z is None and np.isnan(rec.nis).all() and rec.dim_x == 3


def test_a_step_without_any_run_is_left_out_of_the_summary():
    from needle_gym.studies.consistency import consistency_summary

    nees = np.array([[np.nan, 3.0, np.nan, 3.0], [np.nan, 3.0, np.nan, 3.0]])
    s = consistency_summary(nees, nees, dim_x=3, dim_z=1, ok=np.array([True, True]), dt=1.0, burn_in=0.0)
    assert s["nees_mean"] == pytest.approx(3.0) and s["nees_in_band"] == 1.0  # steps 1 and 3; step 2 has no run
    first = np.array([[np.nan, 30.0, 3.0], [np.nan, 30.0, 3.0]])
    s = consistency_summary(first, first, dim_x=3, dim_z=1, ok=np.array([True, True]), dt=1.0, burn_in=0.0)
    assert s["nees_mean"] == pytest.approx(16.5)  # without burn-in, step 1 counts too
