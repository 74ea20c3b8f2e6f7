"""Adaptive factor (eqs. 17-19 / 47-49) and Sage-Husa noise estimator (eqs. 20-21 / 38-41, MODEL.md §5.4-5.5)."""

import numpy as np
import pytest

from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import (
    fading_weight,
    make_filter,
    residual_statistic,
    sage_husa_update,
    three_segment_factor,
    two_segment_factor,
)
from needle_gym.plant.kinematics import step_reduced

S0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])


def needle_run(B, T, R_true, seed, kappa_true=1.0 / 122.0):
    """Plant trajectories and measurements: (u (T, B), y (T, B), states (T, B, 3))."""
    rng = np.random.default_rng(seed)
    s = np.tile(S0, (B, 1))
    us = 0.2 * np.sin(0.01 * np.arange(T))[:, None] + 0.05 * rng.normal(size=(T, B))
    ys = np.empty((T, B))
    states = np.empty((T, B, 3))
    for t in range(T):
        s = step_reduced(s, kappa_true, us[t], 0.05)
        states[t] = s
        ys[t] = s[:, 0] + rng.normal(scale=np.sqrt(R_true), size=B)
    return us, ys, states


# ------------------------------------------------------------------------------------- adaptive factor

def test_two_and_three_segment_values():
    dV = np.array([0.0, 1.0, 2.0, 2.0 + 1e-12, 4.0, 10.0])
    np.testing.assert_array_equal(two_segment_factor(dV, 2.0)[:3], 1.0)
    np.testing.assert_allclose(two_segment_factor(dV, 2.0)[3:], 2.0 / dV[3:])
    f3 = three_segment_factor(np.array([1.0, 2.0, 3.0, 4.5, 6.0]), 2.0, 4.5)
    np.testing.assert_allclose(f3, [1.0, 1.0, (2 / 3) * (1.5 / 2.5) ** 2, 0.0, 0.0])
    V = np.array([[3.0, 4.0]])
    Pyy = np.array([[[2.0, 0.5], [0.5, 3.0]]])
    np.testing.assert_allclose(residual_statistic(V, Pyy), [np.sqrt(25.0 / 5.0)])


def test_factor_is_one_when_consistent_and_below_one_on_outlier():
    fx, hx = needle_models()
    d = default_filter_setup()
    B, T = 20, 400
    us, ys, _ = needle_run(B, T, 0.02, seed=1)
    f = make_filter("asvd-ukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"], noise=None)
    ones = total = 0
    for t in range(T):
        f.step(ys[t], us[t])
        consistent = f.residual_statistic <= 2.0
        assert np.all(f.adaptive_factor[consistent] == 1.0)
        np.testing.assert_allclose(f.adaptive_factor[~consistent], 2.0 / f.residual_statistic[~consistent])
        ones += int(consistent.sum())
        total += B
    assert ones / total > 0.9  # |N(0,1)| <= 2 in ~95 % of steps
    # gross outlier in row 3: factor < 1, and (paper timing) the next prediction is inflated by 1/alpha
    y = f.x[:, 0].copy()
    y[3] += 50 * np.sqrt(f.S[3, 0, 0])
    f.predict(us[-1])
    f.update(y)
    assert f.adaptive_factor[3] < 0.1 and np.all(f.adaptive_factor[np.arange(B) != 3] == 1.0)
    alpha = f.adaptive_factor.copy()
    g = make_filter("asvd-ukf", fx, hx, f.x, f.P, d["Q"], d["R"], noise=None, adaptive=None)
    f.predict(us[-1])
    g.predict(us[-1])
    # same sigma points / spread; f inflates row 3 only (Yang: spread / alpha + Q)
    spread = g.P - d["Q"]
    np.testing.assert_allclose(f.P[3], spread[3] / alpha[3] + d["Q"], rtol=1e-12)
    np.testing.assert_allclose(f.P[:3], g.P[:3], rtol=1e-14)


@pytest.mark.parametrize("inflation, power", [("yang", 1.0), ("paper", 0.5)])
def test_yang_timing_inflates_in_the_same_step(inflation, power):
    fx, hx = needle_models()
    d = default_filter_setup()
    x0 = np.tile(S0, (2, 1))
    f = make_filter("asvd-ukf", fx, hx, x0, d["P0"], d["Q"], d["R"], noise=None, timing="yang", inflation=inflation)
    g = make_filter("ukf", fx, hx, x0, d["P0"], d["Q"], d["R"], sqrt="svd")
    f.predict(np.full(2, 0.1))
    g.predict(np.full(2, 0.1))
    y = np.array([S0[0], S0[0] + 3.0])  # row 1: 3 mm off, about 20 sd
    f.update(y)
    dV = abs(y[1] - g.sigmas_f[1, :, 0] @ g.Wm) / np.sqrt((g.sigmas_f[1, :, 0] - g.x[1, 0]) ** 2 @ g.Wc + 0.02)
    alpha = 2.0 / dV
    np.testing.assert_allclose(f.adaptive_factor, [1.0, alpha], rtol=1e-10)
    np.testing.assert_allclose(f.P_prior[1], (g.P[1] - d["Q"]) / alpha**power + d["Q"], rtol=1e-10)
    np.testing.assert_allclose(f.P_prior[0], g.P[0], rtol=1e-14)


# ------------------------------------------------------------------------------------------ Sage-Husa

def test_fading_weight():
    b = 0.97
    k = np.arange(200)
    d = fading_weight(b, b ** (k + 1))
    assert d[0] == pytest.approx(1.0)
    assert d[-1] == pytest.approx(1 - b, rel=1e-2)
    assert np.all(np.diff(d) < 0)


@pytest.mark.parametrize("factor", [0.2, 5.0])
@pytest.mark.parametrize("name", ["aukf", "asvd-ukf"])
def test_sage_husa_converges_to_true_R(name, factor):
    R_true = 0.02
    fx, hx = needle_models()
    d = default_filter_setup(R0=factor * R_true)
    B, T = 40, 1500
    us, ys, _ = needle_run(B, T, R_true, seed=2)
    f = make_filter(name, fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"], R_min=1e-6, R_max=10.0)
    Rs = np.empty((T, B))
    for t in range(T):
        f.step(ys[t], us[t])
        Rs[t] = f.R[:, 0, 0]
    assert np.all(Rs > 0)
    tail = Rs[T // 2 :]
    assert abs(tail.mean() / R_true - 1) < 0.1  # batch and time average
    assert np.all(np.abs(tail.mean(axis=0) / R_true - 1) < 0.25)  # every run (b = 0.97: ~17 % sd per step)
    assert abs(Rs[-1].mean() / R_true - 1) < 0.1  # batch average at the end


@pytest.mark.parametrize("guard", ["clamp", "fallback"])
def test_sage_husa_R_stays_positive_under_the_guard(guard):
    R_true = 0.02
    fx, hx = needle_models()
    d = default_filter_setup(R0=R_true)
    B, T = 50, 300
    us, ys, states = needle_run(B, T, R_true, seed=3)
    # the true start state as the initial estimate and a small P0: the bracket goes negative (MODEL.md C13)
    f = make_filter("aukf", fx, hx, np.tile(S0, (B, 1)), d["P0"] * 1e-3, d["Q"], d["R"], guard=guard)
    negative_bracket = False
    for t in range(T):
        f.predict(us[t])
        Rprev = f.R.copy()
        f.update(ys[t])
        assert np.all(f.R > 0)
        assert np.all(f.R >= 0.01 * R_true * (1 - 1e-12))
        if guard == "clamp":
            assert np.all(f.R <= 100 * R_true * (1 + 1e-12))
        # would the unguarded estimate have gone <= 0?
        b_pow = 0.97 ** (t + 1)
        dk = (1 - 0.97) / (1 - b_pow)
        Pzz = f.S - f.R
        e = f.y[:, :, None]
        raw = (1 - dk) * Rprev + dk * (e * e - Pzz)
        negative_bracket |= bool(np.any(raw <= 0))
    assert negative_bracket  # the guard was needed


def test_sage_husa_mean_estimate_optional():
    R_true = 0.02
    fx, hx = needle_models()
    d = default_filter_setup(R0=R_true)
    B, T = 10, 400
    us, ys, xs = needle_run(B, T, R_true, seed=4)
    ys = ys + 0.3  # a constant measurement bias
    off = make_filter("aukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"])
    on = make_filter("aukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"], estimate_mean=True)
    for t in range(T):
        off.step(ys[t], us[t])
        on.step(ys[t], us[t])
    assert np.all(off.r == 0.0)
    assert np.all(on.r != 0.0) and np.all(np.isfinite(on.r))
    # it finds the planted 0.3 mm bias (mean 0.31 over the rows) and so removes it from the estimate of x
    assert abs(np.mean(on.r) - 0.3) < 0.05 and np.all(np.abs(on.r - 0.3) < 0.15)
    x_true = xs[-1][:, 0]
    assert np.mean(np.abs(on.x[:, 0] - x_true)) < 0.5 * np.mean(np.abs(off.x[:, 0] - x_true))
    # single-row scalar path = batched path
    one = make_filter("aukf", fx, hx, S0, d["P0"], d["Q"], d["R"], estimate_mean=True)
    for t in range(T):
        one.step(ys[t, :1], us[t, :1])
    np.testing.assert_allclose(one.r, on.r[:1], rtol=1e-10)
    np.testing.assert_allclose(one.x, on.x[:1], atol=1e-10)


def test_sage_husa_update_matrix_form():
    rng = np.random.default_rng(0)
    B, p = 5, 2
    R = np.broadcast_to(np.eye(p) * 0.5, (B, p, p)).copy()
    resid = rng.normal(size=(B, p))
    Pzz = np.broadcast_to(np.eye(p) * 0.1, (B, p, p)).copy()
    d = np.full(B, 0.1)
    lo = np.eye(p) * 0.005
    hi = np.eye(p) * 50.0
    Rn, r, e = sage_husa_update(R, None, resid, Pzz, d, guard="clamp", R_lo=lo, R_hi=hi,
                                R_lo_eig=np.full(B, 0.005), R_hi_eig=np.full(B, 50.0))
    expect = 0.9 * R + 0.1 * (resid[:, :, None] * resid[:, None, :] - Pzz)
    w = np.linalg.eigvalsh(expect)
    if np.all(w > 0.005):
        np.testing.assert_allclose(Rn, expect, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(Rn) >= 0.005 - 1e-15)
    assert r is None and np.array_equal(e, resid)


@pytest.mark.parametrize("guard", ["clamp", "fallback"])
def test_sage_husa_with_two_measurements_converges_to_the_true_R(guard):
    # p = 2 on a linear model with a known R (4 x R0): e e^T - P_zz has rank-one data and so a negative eigenvalue
    # at every step; a fallback that dropped the bracket for it would decay R to its floor 0.01 R0
    rng = np.random.default_rng(0)
    B, T, n = 200, 300, 2
    R0, R_true = 0.25 * np.eye(n), np.eye(n)
    f = make_filter("aukf", lambda X, u: 0.95 * X, lambda X: X, np.zeros((B, n)), np.eye(n), 0.01 * np.eye(n), R0,
                    guard=guard)
    x = np.zeros((B, n))
    for _ in range(T):
        x = 0.95 * x + rng.normal(size=(B, n)) * 0.1
        f.step(x + rng.normal(size=(B, n)) @ np.linalg.cholesky(R_true).T)
    R = f.R.mean(axis=0)
    assert np.all(np.abs(np.diag(R) - 1.0) < 0.1) and abs(R[0, 1]) < 0.05


def test_sage_husa_fallback_keeps_the_positive_part_of_the_bracket():
    # the fallback's step for p > 1 is d [e e^T - P_zz]_+, built here from its eigen-decomposition by hand
    rng = np.random.default_rng(1)
    B, p = 6, 3
    R = np.broadcast_to(np.eye(p) * 0.5, (B, p, p)).copy()
    resid = rng.normal(size=(B, p))
    A = rng.normal(size=(B, p, p))
    Pzz = A @ A.swapaxes(1, 2) * 0.1 + 0.01 * np.eye(p)
    d = np.full(B, 0.2)
    Rn, _, _ = sage_husa_update(R, None, resid, Pzz, d, guard="fallback", R_lo=np.eye(p) * 1e-9, R_hi=None,
                                R_lo_eig=np.full(B, 1e-9))
    for i in range(B):
        w, V = np.linalg.eigh(np.outer(resid[i], resid[i]) - Pzz[i])
        assert (w < 0).sum() >= p - 1
        expect = 0.8 * R[i] + 0.2 * (V * np.maximum(w, 0.0)) @ V.T
        np.testing.assert_allclose(Rn[i], expect, rtol=1e-12, atol=1e-14)


def test_the_nis_of_an_adapting_filter_is_against_the_covariance_predicted_before_the_frame():
    # Sage-Husa puts this frame's residual into R_k and so into S = P_zz + R_k; the NIS test needs the S predicted
    # before the frame, P_zz + R_(k-1) (needle_gym.filters.base.Diagnostics.nis). Checked by hand at every step, batched
    # and on the compiled kernel, and at the first frame against the plain UKF from the same prior (R_(k-1) = R0)
    from needle_gym.estimation.compiled_model import needle_compiled_model

    fx, hx = needle_models()
    d = default_filter_setup(R0=0.02)
    B, T = 6, 60
    us, ys, _ = needle_run(B, T, 0.02 * 9.0, seed=7)  # the filter told a variance 9 times too small
    bat = make_filter("aukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"])
    one = make_filter("aukf", fx, hx, S0, d["P0"], d["Q"], d["R"], compiled=needle_compiled_model())
    plain = make_filter("ukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"])
    assert one.compiled_kernel is not None
    differs = 0
    for t in range(T):
        R_prev = bat.R.copy()
        bat.step(ys[t], us[t])
        one.step(float(ys[t, 0]), float(us[t, 0]))
        g = bat.diagnostics
        Pzz = g.S[:, 0, 0] - bat.R[:, 0, 0]
        expect = g.y[:, 0] ** 2 / (Pzz + R_prev[:, 0, 0])
        np.testing.assert_allclose(g.nis, expect, rtol=1e-12)
        np.testing.assert_allclose(one.diagnostics.nis, g.nis[:1], rtol=1e-12)
        differs += int(np.any(np.abs(g.nis / (g.y[:, 0] ** 2 / g.S[:, 0, 0]) - 1.0) > 1e-6))
        if t == 0:
            plain.step(ys[t], us[t])
            np.testing.assert_allclose(g.nis, plain.diagnostics.nis, rtol=1e-12)
    assert differs > T // 2  # the posterior S would have given other numbers


def test_with_yangs_timing_the_nis_is_taken_before_the_inflation():
    # the first update from the same prior: the adaptive filter's predictive NIS is the plain filter's
    fx, hx = needle_models()
    d = default_filter_setup(R0=0.02)
    B = 8
    us, ys, _ = needle_run(B, 1, 0.02 * 25.0, seed=9)
    ada = make_filter("asvd-ukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"], noise=None, timing="yang")
    plain = make_filter("svd-ukf", fx, hx, np.tile(S0, (B, 1)), d["P0"], d["Q"], d["R"])
    ada.step(ys[0], us[0])
    plain.step(ys[0], us[0])
    assert (ada.adaptive_factor < 1.0).any()  # some rows were inflated
    np.testing.assert_allclose(ada.diagnostics.nis, plain.diagnostics.nis, rtol=1e-10)
