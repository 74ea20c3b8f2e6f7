"""The variational-Bayes noise estimator (noise="vb", needle_gym.filters.robust) on both filters."""

import math

import numpy as np
import pytest
from robust_cases import KINDS, build, kind_opts, linear_model, simulate

from needle_gym import filters


def exact_kf(x, P, y, F, H, Q, R):
    x = F @ x
    P = F @ P @ F.T + Q
    if np.isnan(y).any():
        return x, P
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (y - H @ x), P - K @ S @ K.T


def vb_kf_reference(x, P, a, b, y, F, H, Q, rho, iters):
    """One step of the VB-AKF (Särkkä & Nummenmaa 2009, diagonal R) for one row, written out in the package's
    ordering (needle_gym.filters.robust): ``iters`` updates of beta, then the state from the last beta. The paper's own
    ordering (:func:`vb_akf_paper`) returns the state of the last iteration, before its beta update."""
    x = F @ x
    P = F @ P @ F.T + Q
    if np.isnan(y).any():
        return x, P, a, b
    a_pred, b_pred = rho * a, rho * b
    a = a_pred + 0.5
    b = b_pred
    for _ in range(iters):
        Rk = np.diag(b / a)
        S = H @ P @ H.T + Rk
        K = P @ H.T @ np.linalg.inv(S)
        xp, Pp = x + K @ (y - H @ x), P - K @ S @ K.T
        r = y - H @ xp
        b = b_pred + 0.5 * (r * r + np.diag(H @ Pp @ H.T))
    Rk = np.diag(b / a)
    S = H @ P @ H.T + Rk
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (y - H @ x), P - K @ S @ K.T, a, b


def vb_akf_paper(x, P, a, b, y, F, H, Q, rho, iters):
    """One step of Särkkä & Nummenmaa's Algorithm (VB-AKF) as printed: each iteration forms Sigma from the last
    beta, updates m and P, then beta from them; it returns m, P of the last iteration."""
    x, P = F @ x, F @ P @ F.T + Q
    if np.isnan(y).any():
        return x, P, a, b
    b_pred = rho * b
    a = rho * a + 0.5
    b = b_pred
    for _ in range(iters):
        S = H @ P @ H.T + np.diag(b / a)
        K = P @ H.T @ np.linalg.inv(S)
        m, Pn = x + K @ (y - H @ x), P - K @ S @ K.T
        b = b_pred + 0.5 * ((y - H @ m) ** 2 + np.diag(H @ Pn @ H.T))
    return m, Pn, a, b


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_at_convergence_the_vb_update_is_the_papers_fixed_point(kind):
    # the package orders the last half-iteration differently from the print (vb_kf_reference); iterated to its
    # fixed point, the two must agree
    F, H, Q, R, fx, hx = linear_model(p=2)
    B, T, rho, iters = 2, 60, 0.97, 60
    _, ys = simulate(F, H, Q, 3.0 * R, B, T, seed=8)
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb", vb_forgetting=rho, vb_iterations=iters,
              **kind_opts(kind))
    a0 = 1.0 / (2.0 * (1.0 - rho))
    xr, Pr = np.zeros((B, 2)), np.tile(np.eye(2), (B, 1, 1))
    ar, br = np.full((B, 2), a0), np.tile(a0 * np.diag(R), (B, 1))
    for t in range(T):
        f.step(ys[t])
        for i in range(B):
            xr[i], Pr[i], ar[i], br[i] = vb_akf_paper(xr[i], Pr[i], ar[i], br[i], ys[t, i], F, H, Q, rho, iters)
    np.testing.assert_allclose(f.x, xr, rtol=0, atol=1e-10)
    np.testing.assert_allclose(f.P, Pr, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.diagonal(f.R, axis1=1, axis2=2), br / ar, rtol=1e-9)


@pytest.mark.parametrize("p", [1, 2])
def test_ekf_and_sigma_point_filter_equal_the_written_out_vb_kf(p):
    F, H, Q, R, fx, hx = linear_model(p=p)
    B, T, rho, iters = 3, 120, 0.97, 3
    _, ys = simulate(F, H, Q, 3.0 * R, B, T, seed=3)
    ys[30, 1] = np.nan
    fs = [build(k, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb", vb_forgetting=rho, vb_iterations=iters,
                **kind_opts(k)) for k in KINDS]
    a0 = 1.0 / (2.0 * (1.0 - rho))
    xr, Pr = np.zeros((B, 2)), np.tile(np.eye(2), (B, 1, 1))
    ar, br = np.full((B, p), a0), np.tile(a0 * np.diag(R), (B, 1))
    for t in range(T):
        for f in fs:
            f.step(ys[t])
        for i in range(B):
            xr[i], Pr[i], ar[i], br[i] = vb_kf_reference(xr[i], Pr[i], ar[i], br[i], ys[t, i], F, H, Q, rho, iters)
        for f in fs:
            np.testing.assert_allclose(f.x, xr, rtol=0, atol=1e-10)
            np.testing.assert_allclose(f.P, Pr, rtol=0, atol=1e-10)
            np.testing.assert_allclose(np.diagonal(f.R, axis1=1, axis2=2), br / ar, rtol=1e-10)
            assert f.R.shape == (B, p, p) and f.diagnostics.S.shape == (B, p, p)


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
@pytest.mark.parametrize("p", [1, 2])
def test_vb_estimate_converges_to_the_true_R(kind, p):
    F, H, Q, R, fx, hx = linear_model(p=p)
    B, T = 50, 1500
    R_true = 4.0 * R  # the prior is told R, the truth is 4x
    _, ys = simulate(F, H, Q, R_true, B, T, seed=8)
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb", vb_forgetting=1.0, vb_strength=1.0)
    for t in range(T):
        f.step(ys[t])
    est = np.diagonal(f.R, axis1=1, axis2=2)  # (B, p)
    true = np.diag(R_true)
    np.testing.assert_allclose(est.mean(axis=0), true, rtol=0.03)  # the mean over rows within 3 %
    assert np.all(np.abs(est / true - 1) < 0.15)  # every row within 15 % (sd ~ sqrt(2 / T) = 3.7 %)


@pytest.mark.parametrize("kind", KINDS)
def test_vb_with_R_known_and_held_is_the_exact_kalman_filter(kind):
    F, H, Q, R, fx, hx = linear_model()
    B, T = 4, 300
    _, ys = simulate(F, H, Q, R, B, T, seed=9)
    ys[50, 0] = np.nan
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb", vb_forgetting=1.0, vb_strength=1e14,
              **kind_opts(kind))
    xr, Pr = np.zeros((B, 2)), np.tile(np.eye(2), (B, 1, 1))
    for t in range(T):
        f.step(ys[t])
        for i in range(B):
            xr[i], Pr[i] = exact_kf(xr[i], Pr[i], ys[t, i], F, H, Q, R)
        np.testing.assert_allclose(f.x, xr, rtol=0, atol=1e-10)
        np.testing.assert_allclose(f.P, Pr, rtol=0, atol=1e-10)
    np.testing.assert_allclose(f.R, np.tile(R, (B, 1, 1)), rtol=1e-10)


@pytest.mark.parametrize("kind", KINDS)
def test_a_gated_outlier_leaves_the_vb_statistics_unchanged(kind):
    F, H, Q, R, fx, hx = linear_model()
    B, T = 3, 100
    _, ys = simulate(F, H, Q, R, B, T, seed=10)
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb", gate=0.999, **kind_opts(kind))
    for t in range(T):
        f.step(ys[t])
    R_before = f.R.copy()
    rob = f.robust
    a, b = rob.alpha.copy(), rob.beta.copy()
    f.step(np.array([[ys[-1, 0, 0] + 50.0], [ys[-1, 1, 0]], [np.nan]]))  # row 0: outlier; row 2: no measurement
    assert f.diagnostics.gated[0] and not f.diagnostics.gated[1]
    np.testing.assert_array_equal(f.R[[0, 2]], R_before[[0, 2]])
    np.testing.assert_array_equal(rob.alpha[[0, 2]], a[[0, 2]])
    np.testing.assert_array_equal(rob.beta[[0, 2]], b[[0, 2]])
    assert not np.array_equal(rob.beta[1], b[1])  # the ordinary row is updated


@pytest.mark.parametrize("weighting", ["huber", "student-t"])
def test_a_down_weighted_outlier_hardly_moves_the_vb_R(weighting):
    F, H, Q, R, fx, hx = linear_model()
    B, T = 2, 200
    _, ys = simulate(F, H, Q, R, B, T, seed=12)
    ys[-1, 0] += 30.0  # about 50 sigma; no gate, so only the weight protects R
    opts = dict(noise="vb", vb_forgetting=0.98)
    plain = build("ukf", fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, **opts)
    rob = build("ukf", fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, weighting=weighting, **opts)
    for t in range(T - 1):
        plain.step(ys[t])
        rob.step(ys[t])
    R_plain, R_rob = plain.R[0, 0, 0], rob.R[0, 0, 0]
    plain.step(ys[-1])
    rob.step(ys[-1])
    inflation_plain = plain.R[0, 0, 0] / R_plain
    inflation_rob = rob.R[0, 0, 0] / R_rob
    assert inflation_plain > 20.0  # the plain VB is ruined by one outlier
    assert inflation_rob < 1.5  # the weighted one is not
    w, nis = rob.diagnostics.weight, rob.diagnostics.nis
    assert w[0] < 0.1  # the outlier's row
    # the ordinary row: Huber leaves it at 1 (sqrt(NIS) <= 2 here), Student-t weighs it (dof + p) / (dof + NIS)
    assert w[1] == (1.0 if weighting == "huber" else min(1.0, 5.0 / (4.0 + nis[1])))
    assert weighting == "student-t" or nis[1] <= 4.0


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_reset_rows_restarts_the_vb_statistics(kind):
    F, H, Q, R, fx, hx = linear_model()
    B, T = 4, 80
    _, ys = simulate(F, H, Q, 9.0 * R, B, T, seed=13)
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb")
    fresh = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, noise="vb")
    for t in range(T):
        f.step(ys[t])
    assert np.all(f.R[:, 0, 0] > 2 * R[0, 0])
    f.reset_rows([1, 3], np.zeros(2), np.eye(2))
    np.testing.assert_array_equal(f.R[[1, 3]], np.tile(R, (2, 1, 1)))
    assert np.all(f.R[[0, 2], 0, 0] > 2 * R[0, 0])
    f.step(ys[0])
    fresh.step(ys[0])
    np.testing.assert_array_equal(f.R[[1, 3]], fresh.R[[1, 3]])
    np.testing.assert_array_equal(f.x[[1, 3]], fresh.x[[1, 3]])


def test_vb_prior_strength_and_stationary_default():
    F, H, Q, R, fx, hx = linear_model()
    f = build("ukf", fx, hx, np.zeros(2), np.eye(2), Q, R, noise="vb", vb_forgetting=0.98)
    assert f.robust.alpha[0, 0] == pytest.approx(25.0)  # 1 / (2 (1 - rho))
    np.testing.assert_array_equal(f.R, R[None])  # prior mean beta / alpha = R
    g = build("ukf", fx, hx, np.zeros(2), np.eye(2), Q, R, noise="vb", vb_strength=3.0)
    assert g.robust.alpha[0, 0] == 3.0 and g.robust.beta[0, 0] == pytest.approx(3.0 * R[0, 0])


def test_vb_needs_a_diagonal_R():
    F, H, Q, R, fx, hx = linear_model(p=2)
    R2 = np.array([[0.25, 0.05], [0.05, 0.25]])
    for kind in ("ukf", "ekf"):
        with pytest.raises(ValueError, match=r"R must be diagonal for noise='vb'"):
            build(kind, fx, hx, np.zeros(2), np.eye(2), Q, R2, noise="vb")


def test_robust_ukf_preset_works_for_any_state_dimension():
    """The recommended preset on a 4-state model (as the curvature-augmented needle model) and n = 1."""
    for n in (1, 4):
        fx = lambda X, u: 0.97 * X  # noqa: E731
        hx = lambda X: X[..., :1]  # noqa: E731
        f = filters.make_filter("robust-ukf", fx, hx, np.zeros((7, n)), np.eye(n), 0.01 * np.eye(n), [[0.25]])
        rng = np.random.default_rng(n)
        for _ in range(30):
            f.step(rng.normal(size=(7, 1)) * 0.5)
        assert f.x.shape == (7, n) and f.R.shape == (7, 1, 1) and np.isfinite(f.P).all()
        assert math.isfinite(f.diagnostics.nis.sum())
