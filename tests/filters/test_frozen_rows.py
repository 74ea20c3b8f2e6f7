"""Rows a sigma-point filter marked diverged (``on_failure="mark"``) stay frozen: their sigma points collapse onto
their last good state, after the predict and after the adaptive factor's redraw (Yang's timing); an R estimate
that overflows (VB noise without a gate) fails its row by name, or marks it and leaves the other rows alone."""

import numpy as np
import pytest

from needle_gym.filters import NonFiniteError, make_filter


def _nan_once_in_row_1():
    calls = []

    def fx(X, u):
        out = 0.99 * X
        if not calls:
            out = out.copy()
            out[1] = np.nan  # row 1's model fails once: marked diverged
        calls.append(1)
        return out

    return fx


@pytest.mark.parametrize("name, options", [("ukf", {}), ("asvd-ukf", {"timing": "yang"})])
def test_the_points_of_a_frozen_row_collapse_onto_its_state(name, options):
    f = make_filter(name, _nan_once_in_row_1(), lambda X: X[..., :1], np.zeros((2, 3)), np.eye(3),
                    0.01 * np.eye(3), 0.02 * np.eye(1), on_failure="mark", **options)
    with np.errstate(all="ignore"):
        f.predict()
        f.update(np.array([[0.1], [0.1]]))
    assert f.diverged.tolist() == [False, True]
    x1 = f.x[1].copy()
    for y0 in (0.2, 5.0):  # 5 mm: a residual that makes the adaptive factor inflate row 0 (redrawn points)
        f.predict()
        np.testing.assert_array_equal(f.sigmas_f[1], np.broadcast_to(x1, f.sigmas_f[1].shape))
        f.update(np.array([[y0], [y0]]))
        np.testing.assert_array_equal(f.sigmas_f[1], np.broadcast_to(x1, f.sigmas_f[1].shape))
        np.testing.assert_array_equal(f.x[1], x1)
    assert np.all(np.isfinite(f.x[0])) and f.x[0, 0] != 0.0


def _vb(mode):
    return make_filter("robust-ukf", lambda X, u: X, lambda X: X[..., :1], np.zeros((2, 3)), np.eye(3),
                       0.01 * np.eye(3), 0.02 * np.eye(1), on_failure=mode, gate=None)


def test_an_overflowing_r_estimate_fails_its_row_by_name():
    y = np.array([[0.1], [1e200]])  # row 1: a residual whose Huber weight makes R / w overflow
    f = _vb("raise")
    f.predict()
    with np.errstate(all="ignore"), pytest.raises(NonFiniteError, match=r"R estimate overflowed.*rows \[1\]"):
        f.update(y)  # (its arithmetic overflows on the way: the row fails by name)
    g, alone = _vb("mark"), make_filter("robust-ukf", lambda X, u: X, lambda X: X[..., :1], np.zeros((1, 3)),
                                        np.eye(3), 0.01 * np.eye(3), 0.02 * np.eye(1), gate=None)
    g.predict()
    prior = g.x.copy()
    with np.errstate(all="ignore"):
        g.update(y)
    alone.predict()
    alone.update(y[:1])
    assert g.diverged.tolist() == [False, True]
    np.testing.assert_array_equal(g.x[1], prior[1])
    np.testing.assert_allclose(g.x[0], alone.x[0], rtol=0, atol=1e-12)
    assert np.isfinite(g.P).all()
