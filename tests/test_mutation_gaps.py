"""Tests for what a mutation run found unguarded (scripts/mutation.py): the curvature-limit-aware FL's saturated
branch against a moving reference, the consistency recorder's NIS for p > 1, the chi-square band of one run and the
run average of one run. Each compares with an independent computation written out here."""

import numpy as np
import pytest
from scipy import stats

from needle_gym.controllers import K_NOMINAL, BoundedFeedbackLinearization, SinusoidReference
from needle_gym.controllers.references import evaluate_reference
from needle_gym.studies.consistency import ConsistencyRecorder, chi2_band, run_average


def _bounded_law(ctrl, s, t, k):
    """The cascaded saturated law of controllers/bounded_fl.py written out for one state."""
    x, beta, gamma = s
    r = evaluate_reference(ctrl.reference, np.atleast_1d(t))[0]  # [r, r', r'', r''']
    z = np.array([x, np.sin(beta), k * np.cos(beta) * np.sin(gamma)])
    e = z - r[:3]
    k0, k1, k2 = ctrl.K[0]
    w_lin = -(k0 * e[0] + k1 * e[1]) / k2
    L = ctrl.rho * k * np.cos(beta)
    z3_star = np.clip(r[2] + w_lin, -L, L)
    v = r[3] - k2 * (z[2] - z3_star)
    u = (k * k * np.sin(beta) + v) / (k * np.cos(beta) * np.cos(gamma))
    return float(np.clip(u, -ctrl.u_max, ctrl.u_max)), abs(r[2] + w_lin) > L


def test_the_saturated_branch_follows_a_moving_reference_as_written():
    ref = SinusoidReference(amplitude=1.5, period=40.0)
    ctrl = BoundedFeedbackLinearization(poles=(-0.3,) * 3, rho=0.6, reference=ref, u_max=5.0)
    rng = np.random.default_rng(3)
    saturated = 0
    for _ in range(60):
        s = np.array([rng.uniform(-8, 8), rng.uniform(-0.4, 0.4), rng.uniform(-0.6, 0.6)])
        t = rng.uniform(0, 80)
        u_ref, sat = _bounded_law(ctrl, s, t, K_NOMINAL)
        saturated += sat
        assert ctrl(s[None], t)[0] == pytest.approx(u_ref, rel=1e-10, abs=1e-12)
    assert saturated > 20  # most draws are in the saturated branch, where r'' and r''' enter through z3*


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


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_a_skipped_row_away_from_the_prior_leaks_nothing_into_the_others(kind):
    """VB statistics moved away from the stationary prior (100 frames), then row 1 has no frame for 20 steps: the
    batch's other rows equal filters run alone on their own frames, and row 1's statistics do not move."""
    from test_filters_robust import build, kind_opts, linear_model, simulate

    F, H, Q, R, fx, hx = linear_model()
    B, T = 3, 120
    _, ys = simulate(F, H, Q, R * 4.0, B, T, seed=21)  # the true R is 4x the told one: VB moves
    ys[100:, 1] = np.nan
    opts = dict(noise="vb", **kind_opts(kind))
    f = build(kind, fx, hx, np.zeros((B, 2)), np.eye(2), Q, R, **opts)
    alone = [build(kind, fx, hx, np.zeros((1, 2)), np.eye(2), Q, R, **opts) for _ in range(B)]
    for t in range(T):
        if t == 100:
            a1, b1 = f.robust.alpha[1].copy(), f.robust.beta[1].copy()
            assert not np.allclose(f.R[1], R)  # away from the prior
        f.step(ys[t])
        for i in range(B):
            alone[i].step(ys[t, i:i + 1])
    for i in (0, 2):
        np.testing.assert_allclose(f.x[i], alone[i].x[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.P[i], alone[i].P[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.R[i], alone[i].R[0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(f.robust.alpha[1], a1)
    np.testing.assert_array_equal(f.robust.beta[1], b1)


@pytest.mark.parametrize("bad", ["yes", 1, None])
def test_uses_curvature_must_be_a_bool(bad):
    with pytest.raises(ValueError, match="uses_curvature must be True or False"):
        BoundedFeedbackLinearization(uses_curvature=bad)
    assert BoundedFeedbackLinearization(uses_curvature=np.bool_(True)).uses_curvature is True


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


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_a_down_weighted_frame_is_updated_with_the_vb_noise_over_its_weight(kind):
    """With Huber weights and VB noise together (the robust-ukf preset), the frame's innovation covariance is
    ``P_zz + R_hat / w`` (needle_gym.filters.robust): P_zz of the linear model is H P- H^T, exact for both filters."""
    from test_filters_robust import build, linear_model

    F, H, Q, R, fx, hx = linear_model()
    f = build(kind, fx, hx, np.zeros((2, 2)), np.eye(2), Q, R, weighting="huber", huber_k=1.0, noise="vb")
    f.predict()
    P_prior = f.P.copy()
    f.update(np.array([[8.0], [0.1]]))  # row 0: a large residual (w < 1); row 1: an ordinary one
    d = f.diagnostics
    assert d.weight[0] < 0.5 and d.weight[1] == 1.0
    Pzz = np.einsum("ij,bjk,lk->bil", H, P_prior, H)
    np.testing.assert_allclose(d.S, Pzz + f.R / d.weight[:, None, None], rtol=1e-10)


def test_a_row_that_fails_after_the_vb_step_gets_its_vb_statistics_back():
    from test_filters_robust import build, linear_model

    F, H, Q, R, fx, hx = linear_model()
    f = build("ukf", fx, hx, np.zeros((2, 2)), np.eye(2), Q, R, noise="vb", on_failure="mark")
    for _ in range(5):
        f.step(np.array([[0.1], [0.2]]))
    a, b = f.robust.alpha.copy(), f.robust.beta.copy()
    with np.errstate(over="ignore", invalid="ignore"):
        f.step(np.array([[0.1], [1e300]]))  # row 1: its update overflows after the VB step
    assert f.diverged.tolist() == [False, True]
    np.testing.assert_array_equal(f.robust.alpha[1], a[1])
    np.testing.assert_array_equal(f.robust.beta[1], b[1])
    assert not np.array_equal(f.robust.beta[0], b[0])


# (resid, Pzz, R, d): an ordinary residual; a negative bracket (e^2 < Pzz); a jump above the clamp's upper bound;
# a collapse below its lower bound
_SH_CASES = [(0.3, 0.05, 0.02, 0.1), (0.01, 0.05, 0.02, 0.1), (5.0, 0.05, 0.02, 0.5), (0.0, 0.5, 1e-4, 0.9)]


@pytest.mark.parametrize("guard", ["clamp", "fallback"])
@pytest.mark.parametrize("case", _SH_CASES)
def test_the_float_path_of_sage_husa_equals_the_array_path_and_the_formula(guard, case):
    """One filter with a scalar measurement runs sage_husa_update on Python floats: the same numbers as on
    (1, 1, 1) arrays, and both as written out (eqs. 38-41 with the guard and the clamp)."""
    from needle_gym.filters.sage_husa import sage_husa_update

    resid, Pzz, R, d = case
    lo, hi = 2e-4, 2.0
    Rf, _, ef = sage_husa_update(R, None, resid, Pzz, d, guard=guard, R_lo=lo, R_hi=hi)
    Ra, _, ea = sage_husa_update(np.full((1, 1, 1), R), None, np.full((1, 1), resid), np.full((1, 1, 1), Pzz),
                                 np.full(1, d), guard=guard, R_lo=np.full((1, 1, 1), lo), R_hi=np.full((1, 1, 1), hi))
    bracket = resid * resid - Pzz
    step = 0.0 if (guard == "fallback" and bracket < 0) else d * bracket
    ref = max((1 - d) * R + step, lo)
    ref = min(ref, hi) if guard == "clamp" else ref
    assert type(Rf) is float and Rf == pytest.approx(ref, rel=1e-12) and Ra[0, 0, 0] == pytest.approx(ref, rel=1e-12)
    assert ef == ea[0, 0] == resid


def test_sage_husa_refuses_an_unknown_guard_and_keeps_good_rows_beside_a_bad_one():
    from needle_gym.filters.sage_husa import sage_husa_update

    with pytest.raises(ValueError, match="guard must be one of"):
        sage_husa_update(0.02, None, 0.1, 0.05, 0.1, guard="none", R_lo=1e-4, R_hi=1.0)
    rng = np.random.default_rng(2)
    R = np.stack([np.eye(2) * 0.02] * 3)
    resid = rng.normal(size=(3, 2)) * 0.3
    Pzz = np.stack([np.eye(2) * 0.01] * 3)
    kw = dict(guard="clamp", R_lo=None, R_hi=None, R_lo_eig=np.full(3, 1e-4), R_hi_eig=np.full(3, 1.0))
    good, _, _ = sage_husa_update(R, None, resid, Pzz, np.full(3, 0.2), **kw)
    resid[1] = np.inf
    mixed, _, _ = sage_husa_update(R, None, resid, Pzz, np.full(3, 0.2), **kw)
    np.testing.assert_allclose(mixed[[0, 2]], good[[0, 2]], rtol=1e-12)
    assert np.isnan(mixed[1]).all()


def test_fl_names_its_design_and_refuses_ragged_poles():
    from needle_gym.controllers import FeedbackLinearization

    with pytest.raises(ValueError, match="poles must be 3 numbers"):
        FeedbackLinearization(poles=[-0.1, [-0.2, -0.3]])
    placed = FeedbackLinearization(poles=(-0.1, -0.2, -0.3))
    np.testing.assert_allclose(placed.requested_poles, [-0.1, -0.2, -0.3])
    assert placed.Q is None and "poles=(" in repr(placed) and "Q=" not in repr(placed)
    lqr = FeedbackLinearization(Q=np.diag([1.0, 0.0, 0.0]))
    assert lqr.requested_poles is None and lqr.R == 1.0
    np.testing.assert_array_equal(lqr.Q, np.diag([1.0, 0.0, 0.0]))
    assert "Q=[[1.0, 0.0, 0.0]" in repr(lqr) and lqr.design_method == "lqr"


def test_fl_compute_defaults_to_t_zero():
    from needle_gym.controllers import FeedbackLinearization

    ctrl = FeedbackLinearization(reference=SinusoidReference(amplitude=1.0, period=40.0))
    s = np.array([[-1.0, 0.05, 0.1]])
    np.testing.assert_array_equal(ctrl.compute(s).u, ctrl.compute(s, 0.0).u)
    assert not np.array_equal(ctrl.compute(s).u, ctrl.compute(s, 10.0).u)
