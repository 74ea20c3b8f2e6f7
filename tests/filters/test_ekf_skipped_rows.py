"""The EKF's update with ``on_failure="mark"``: a row whose measurement model is not finite, or whose innovation
covariance S is not positive definite (p = 1 and p = 2) or not invertible, is marked diverged AND skipped: its
posterior is its prior, its innovation NaN, while the other rows are updated as a filter of their own would."""

import numpy as np
import pytest

import needle_gym.filters.linalg as linalg
from needle_gym.filters import make_filter

F = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.95]])


def _ekf(p, B, R, hx=None):
    H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])[:p]
    return make_filter("ekf", lambda X, u: X @ F.T, hx or (lambda X: X @ H.T), np.zeros((B, 3)),
                       np.eye(3), 0.01 * np.eye(3), R, on_failure="mark")


def _check(f, alone, y, bad=1):
    f.predict()
    x_prior, P_prior = f.x.copy(), f.P.copy()
    with np.errstate(all="ignore"):
        f.update(y)
    alone.predict()
    alone.update(y[:bad])
    assert f.diverged.tolist() == [False, True]
    np.testing.assert_array_equal(f.x[bad], x_prior[bad])  # skipped: the prior stands
    np.testing.assert_array_equal(f.P[bad], P_prior[bad])
    assert np.isnan(f.y[bad]).all()
    np.testing.assert_allclose(f.x[:bad], alone.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P[:bad], alone.P, rtol=0, atol=1e-12)


@pytest.mark.parametrize("p", [1, 2])
def test_a_row_whose_S_is_not_positive_definite_is_skipped(p):
    R = 0.1 * np.eye(p)
    f, alone = _ekf(p, 2, R), _ekf(p, 1, R)
    f.R = np.stack([R, -10.0 * np.eye(p)])  # row 1: an R that turned negative after construction
    _check(f, alone, np.ones((2, p)))


def test_a_row_whose_measurement_model_is_not_finite_is_skipped():
    def hx(X):
        out = X[..., :1].copy()
        out[1] = np.nan  # row 1's h(x) is NaN
        return out

    R = 0.1 * np.eye(1)
    f, alone = _ekf(1, 2, R, hx=hx), _ekf(1, 1, R)
    _check(f, alone, np.ones((2, 1)))


def test_a_row_whose_S_factorises_but_cannot_be_inverted_is_skipped(monkeypatch):
    """LAPACK's inverse can hit an exact zero pivot where Cholesky passed (entries near the float minimum); here
    it reports row 1 so."""
    real = linalg.inverse

    def row_1_singular(S):
        inv, bad = real(S)
        if S.shape[0] == 1:  # the one-row reference filter
            return inv, bad
        inv[1] = np.nan
        return inv, np.array([False, True])

    monkeypatch.setattr(linalg, "inverse", row_1_singular)
    R = 0.1 * np.eye(2)
    f, alone = _ekf(2, 2, R), _ekf(2, 1, R)
    _check(f, alone, np.ones((2, 2)))
