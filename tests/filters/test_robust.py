"""The outlier-robust update (needle_gym.filters.robust): NIS gate, Huber / Student-t weights, on both filters."""

import math

import numpy as np
import pytest
from robust_cases import KINDS, build, kind_opts, linear_model, simulate
from scipy.stats import chi2

from needle_gym import filters
from needle_gym.filters import ExtendedKalmanFilter, SigmaPointFilter
from needle_gym.filters.robust import robust_weight

# ---------------------------------------------------------------------------------------------- gating

@pytest.mark.parametrize("kind", KINDS)
def test_gate_rejects_a_planted_outlier(kind):
    F, H, Q, R, fx, hx = linear_model()
    B = 4
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, gate=0.999, **kind_opts(kind))
    f.predict()
    x_prior, P_prior = f.x.copy(), f.P.copy()
    y = np.array([[0.1], [100.0], [-0.2], [np.nan]])  # row 1: an outlier; row 3: no measurement
    f.update(y)
    d = f.diagnostics
    np.testing.assert_array_equal(d.gated, [False, True, False, False])
    np.testing.assert_array_equal(f.x[1], x_prior[1])  # not updated
    np.testing.assert_array_equal(f.P[1], P_prior[1])
    assert not np.array_equal(f.x[0], x_prior[0])
    S0 = (H @ P_prior[1] @ H.T + R)[0, 0]
    assert d.nis[1] == pytest.approx(100.0**2 / S0, rel=1e-12)  # recorded for the gated row too
    assert d.nis[1] > chi2.ppf(0.999, 1)
    assert math.isnan(d.nis[3]) and np.isnan(d.y[1]).all() and np.isnan(d.y[3]).all()
    assert np.isfinite(d.nis[[0, 2]]).all()


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_gate_passes_ordinary_residuals_at_the_stated_rate(kind):
    """First update of many independent rows drawn from the filter's own model: NIS ~ chi2(1) exactly, so the
    gated fraction is binomial with q = 1 - gate. (Later steps are not independent: a gated row keeps its large
    error, so gated rows cluster and the long-run fraction is a little above q.)"""
    F, H, Q, R, fx, hx = linear_model()
    B, gate = 60_000, 0.99
    P0 = np.diag([1.0, 0.1])
    rng = np.random.default_rng(4)
    x0 = rng.normal(size=(B, 2)) @ np.linalg.cholesky(P0).T  # the truth drawn from the filter's prior
    _, ys = simulate(F, H, Q, R, B, 1, seed=5, x0=x0)
    f = build(kind, fx, hx, np.zeros((B, 2)), P0, Q, R, gate=gate)
    f.step(ys[0])
    d = f.diagnostics
    q = 1.0 - gate
    assert abs(d.gated.mean() - q) <= 4.0 * math.sqrt(q * (1 - q) / B)  # 4 sigma binomial bound
    assert d.nis.mean() == pytest.approx(1.0, abs=4 * math.sqrt(2 / B))  # E[NIS] = p, Var = 2p
    np.testing.assert_array_equal(d.gated, d.nis > chi2.ppf(gate, 1))
    # the gated rows are exactly the ones not updated
    np.testing.assert_array_equal(np.all(f.x == f.x_prior, axis=1), d.gated)


# ------------------------------------------------------------------------------------------- weighting

def test_robust_weight_values():
    nis = np.array([0.0, 0.5, 1.0, 4.0, 16.0, 100.0, np.nan])
    w = robust_weight(nis, 1, "huber", 2.0, 4.0)
    np.testing.assert_array_equal(w[:4], 1.0)  # sqrt(NIS) <= k
    np.testing.assert_allclose(w[4:6], [2.0 / 4.0, 2.0 / 10.0])
    assert w[6] == 1.0
    w = robust_weight(nis, 1, "student-t", 2.0, 4.0)
    np.testing.assert_array_equal(w[:3], 1.0)  # NIS <= p
    np.testing.assert_allclose(w[3:6], [5.0 / 8.0, 5.0 / 20.0, 5.0 / 104.0])
    np.testing.assert_array_equal(robust_weight(nis, 1, None, 2.0, 4.0), 1.0)


@pytest.mark.parametrize("p", [1, 2, 4])
def test_the_huber_threshold_weighs_the_stated_share_of_ordinary_residuals(p):
    # needle_gym.filters.robust: with huber_k = sqrt(chi2.ppf(q, p)) a share 1 - q of chi-square(p) NIS values is
    # weighted
    k = math.sqrt(chi2.ppf(0.9973, p))
    nis = np.random.default_rng(p).chisquare(p, 400_000)
    share = np.mean(robust_weight(nis, p, "huber", k, 4.0) < 1.0)
    assert abs(share - 0.0027) < 0.0004  # binomial sd 8e-5
    assert abs(np.mean(robust_weight(nis, p, "huber", 2.0, 4.0) < 1.0) - chi2.sf(4.0, p)) < 0.003


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("weighting", ["huber"])
def test_weighting_without_outliers_is_the_plain_update_bit_for_bit(kind, weighting):
    F, H, Q, R, fx, hx = linear_model()
    B, T = 8, 300
    _, ys = simulate(F, H, Q, R, B, T, seed=1)
    ys[10, ::3] = np.nan
    opts = kind_opts(kind)
    big = {"huber_k": 50.0}  # no residual is an outlier
    plain = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, **opts)
    rob = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, weighting=weighting, **big, **opts)
    for t in range(T):
        plain.step(ys[t])
        rob.step(ys[t])
        assert (rob.diagnostics.weight == 1.0).all()
        np.testing.assert_array_equal(rob.x, plain.x)
        np.testing.assert_array_equal(rob.P, plain.P)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("weighting", ["huber", "student-t"])
def test_weighted_rows_use_R_over_w_and_ordinary_rows_are_plain(kind, weighting):
    """From the same prior: rows with an ordinary residual (Huber: sqrt(NIS) <= k; Student-t: NIS <= p) get
    the plain update bit for bit, an outlier row the plain update with R / w."""
    F, H, Q, R, fx, hx = linear_model()
    B = 3
    P0 = np.eye(2)
    rob = build(kind, fx, hx, np.zeros((B, 2)), P0, Q, R, weighting=weighting, huber_k=2.0, dof=4.0,
                **kind_opts(kind))
    plain = build(kind, fx, hx, np.zeros((B, 2)), P0, Q, R, **kind_opts(kind))
    y = np.array([[0.3], [8.0], [-0.1]])
    rob.step(y)
    plain.step(y)
    w = rob.diagnostics.weight
    assert w[0] == 1.0 and w[2] == 1.0 and 0 < w[1] < 1
    S0 = (H @ plain.P_prior[1] @ H.T + R)[0, 0]
    nis = 8.0**2 / S0
    assert rob.diagnostics.nis[0] <= 1.0 and rob.diagnostics.nis[2] <= 1.0
    expected = 2.0 / math.sqrt(nis) if weighting == "huber" else 5.0 / (4.0 + nis)
    assert w[1] == pytest.approx(expected, rel=1e-12)
    np.testing.assert_array_equal(rob.x[[0, 2]], plain.x[[0, 2]])
    np.testing.assert_array_equal(rob.P[[0, 2]], plain.P[[0, 2]])
    # row 1 equals the plain update with R / w
    ref = build(kind, fx, hx, np.zeros((1, 2)), P0, Q, R / w[1], **kind_opts(kind))
    ref.step(y[1:2])
    np.testing.assert_allclose(rob.x[1], ref.x[0], rtol=1e-12)
    np.testing.assert_allclose(rob.P[1], ref.P[0], rtol=1e-12)
    assert abs(rob.x[1, 0]) < abs(plain.x[1, 0])  # pulled less towards the outlier


# ------------------------------------------------------------------------------------ both filters agree

def robust_kf_reference(x, P, y, F, H, Q, R, thr, k):
    """One step of the linear KF with the NIS gate and Huber weights, written out for one row."""
    x = F @ x
    P = F @ P @ F.T + Q
    if np.isnan(y).any():
        return x, P
    e = y - H @ x
    S0 = H @ P @ H.T + R
    nis = float(e @ np.linalg.solve(S0, e))
    if nis > thr:
        return x, P
    w = min(1.0, k / math.sqrt(nis)) if nis > 0 else 1.0
    S = H @ P @ H.T + R / w
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ e, P - K @ S @ K.T


@pytest.mark.parametrize("p", [1, 2])
def test_ekf_and_sigma_point_filter_give_the_exact_robust_kf_on_a_linear_model(p):
    F, H, Q, R, fx, hx = linear_model(p=p)
    B, T = 3, 150
    _, ys = simulate(F, H, Q, R, B, T, seed=7)
    ys[::17, 0] += 6.0  # outliers, some gated, some down-weighted
    ys[::23, 1] += 2.0
    ys[40, 2] = np.nan
    opts = {"gate": 0.999, "weighting": "huber", "huber_k": 1.5}
    fs = [build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, **kind_opts(kind), **opts) for kind in KINDS]
    xr, Pr = np.zeros((B, 2)), np.tile(np.eye(2), (B, 1, 1))
    thr = chi2.ppf(0.999, p)
    n_gated = n_weighted = 0
    for t in range(T):
        for f in fs:
            f.step(ys[t])
        for b in range(B):
            xr[b], Pr[b] = robust_kf_reference(xr[b], Pr[b], ys[t, b], F, H, Q, R, thr, 1.5)
        for f in fs:
            np.testing.assert_allclose(f.x, xr, rtol=0, atol=1e-10)
            np.testing.assert_allclose(f.P, Pr, rtol=0, atol=1e-10)
        n_gated += int(fs[0].diagnostics.gated.sum())
        n_weighted += int((fs[0].diagnostics.weight < 1).sum())
    assert n_gated > 0 and n_weighted > 0


# ----------------------------------------------------------------------------------- batch and options

@pytest.mark.parametrize("name, B", [("robust-ukf", 5), ("robust-ukf", 300), ("ekf", 5)])
def test_batch_equals_single_filters(name, B):
    F, H, Q, R, fx, hx = linear_model()
    T = 40
    _, ys = simulate(F, H, Q, R, B, T, seed=2)
    ys[::7, ::2] += 5.0
    ys[5, ::4] = np.nan
    opts = {} if name == "robust-ukf" else {"gate": 0.999, "weighting": "student-t", "noise": "vb"}
    x0 = np.random.default_rng(0).normal(size=(B, 2))
    batch = filters.make_filter(name, fx, hx, x0, np.eye(2), Q, R, **opts)
    singles = [filters.make_filter(name, fx, hx, x0[b : b + 1], np.eye(2), Q, R, **opts) for b in range(B)]
    for t in range(T):
        batch.step(ys[t])
        for b, s in enumerate(singles):
            s.step(ys[t, b : b + 1])
        np.testing.assert_allclose(batch.diagnostics.nis, np.concatenate([s.diagnostics.nis for s in singles]),
                                   rtol=1e-10)
    np.testing.assert_allclose(batch.x, np.concatenate([s.x for s in singles]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.P, np.concatenate([s.P for s in singles]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.R, np.concatenate([s.R for s in singles]), rtol=1e-12)


def test_plain_filters_have_no_robust_diagnostics():
    F, H, Q, R, fx, hx = linear_model()
    for f in (SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros(2), P0=np.eye(2), Q=Q, R=R),
              ExtendedKalmanFilter(fx=fx, hx=hx, x0=np.zeros(2), P0=np.eye(2), Q=Q, R=R)):
        f.step(np.array([0.5]))
        d = f.diagnostics
        assert d.gated is None and d.weight is None
        S = (H @ f.P_prior[0] @ H.T + R)[0, 0]
        assert d.nis[0] == pytest.approx((0.5 - (H @ f.x_prior[0])[0]) ** 2 / S, rel=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"gate": 1.0}, r"gate must be a finite number in \(0, 1\).*gate=1.0"),
        ({"gate": 0.0}, r"gate=0.0"),
        ({"gate": "0.99"}, r"gate="),
        ({"weighting": "cauchy"}, r"weighting must be one of .*weighting='cauchy'"),
        ({"huber_k": -1.0}, r"huber_k must be .*> 0, got huber_k=-1.0"),
        ({"dof": 0.0}, r"dof must be .*dof=0.0"),
        ({"noise": "vb", "vb_forgetting": 0.0}, r"vb_forgetting must be .*\(0, 1\].*vb_forgetting=0.0"),
        ({"noise": "vb", "vb_forgetting": 1.5}, r"vb_forgetting=1.5"),
        ({"noise": "vb", "vb_iterations": 0}, r"vb_iterations must be an int in 1..1000, got vb_iterations=0"),
        ({"noise": "vb", "vb_iterations": 2.5}, r"vb_iterations=2.5"),
        ({"noise": "vb", "vb_strength": -2.0}, r"vb_strength must be .*vb_strength=-2.0"),
        ({"noise": "vb", "vb_forgetting": 1.0}, r"vb_strength must be given .* vb_forgetting=1.0"),
        ({"noise": "kalman"}, r"noise must be one of .*noise='kalman'"),
    ],
)
@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_bad_option_values_raise_naming_the_option(kind, kwargs, match):
    F, H, Q, R, fx, hx = linear_model()
    if kind == "ekf" and kwargs.get("noise") == "kalman":
        match = r"noise must be None or 'vb' for the EKF, got noise='kalman'"
    with pytest.raises(ValueError, match=match):
        build(kind, fx, hx, np.zeros(2), np.eye(2), Q, R, **kwargs)


def test_ekf_rejects_unknown_and_sage_husa_options():
    F, H, Q, R, fx, hx = linear_model()
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['gating'\] of the EKF"):
        build("ekf", fx, hx, np.zeros(2), np.eye(2), Q, R, gating=0.99)
    with pytest.raises(ValueError, match=r"noise must be None or 'vb' for the EKF, got noise='sage-husa'"):
        build("ekf", fx, hx, np.zeros(2), np.eye(2), Q, R, noise="sage-husa")


@pytest.mark.parametrize("name", ["ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf", "ekf"])
def test_every_preset_takes_the_gate_and_a_gated_row_keeps_its_noise_state(name):
    F, H, Q, R, fx, hx = linear_model()
    B = 3
    f = filters.make_filter(name, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, gate=0.999)
    _, ys = simulate(F, H, Q, R, B, 30, seed=6)
    for t in range(30):
        f.step(ys[t])
    R_before = np.array(np.broadcast_to(f.R, (B, 1, 1)))
    sh = getattr(f, "sage_husa", None)  # (the EKF has none)
    b_pow = None if sh is None else sh.b_pow.copy()
    f.predict()
    x_prior = f.x.copy()
    f.update(np.array([[40.0], [ys[-1, 1, 0]], [ys[-1, 2, 0]]]))
    assert f.diagnostics.gated.tolist() == [True, False, False]
    np.testing.assert_array_equal(f.x[0], x_prior[0])
    np.testing.assert_array_equal(np.broadcast_to(f.R, (B, 1, 1))[0], R_before[0])
    if b_pow is not None:  # the Sage-Husa counter of the gated row did not advance
        assert f.sage_husa.b_pow[0] == b_pow[0] and f.sage_husa.b_pow[1] != b_pow[1]


@pytest.mark.parametrize("timing", ["paper", "yang"])
def test_a_gated_frame_inflates_nothing_under_either_timing_of_the_adaptive_factor(timing):
    # Yang's timing inflates P- before the update; a frame the gate rejects must leave the row at P- with factor 1
    # (as the paper's timing does) and its NIS taken against the uninflated S0 = P_zz + R
    F, H, Q, R, fx, hx = linear_model()
    B = 2
    f = filters.make_filter("asvd-ukf", fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, gate=0.999, noise=None,
                            timing=timing)
    f.predict()
    x_prior, P_prior = f.x.copy(), f.P.copy()
    f.update(np.array([[40.0], [0.05]]))
    assert f.diagnostics.gated.tolist() == [True, False]
    np.testing.assert_array_equal(f.x[0], x_prior[0])
    np.testing.assert_array_equal(f.P[0], P_prior[0])
    assert f.adaptive_factor[0] == 1.0
    assert f.nis[0] == pytest.approx(40.0**2 / (H @ P_prior[0] @ H.T + R)[0, 0], rel=1e-9)
