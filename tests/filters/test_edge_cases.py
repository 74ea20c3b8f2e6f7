"""Edge properties of the filters that the mutation run (scripts/mutation.py) found unguarded, each checked
against a value written out here: NaN-row bookkeeping, the checks of reset and spread arguments, the exact-zero
pivot, the gate's boundary, the paper's default sigma-point parameters (against FilterPy)."""

import math

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from robust_cases import build, linear_model

from needle_gym import filters
from needle_gym.filters import CholeskyError, ExtendedKalmanFilter, SigmaPointFilter, linalg
from needle_gym.filters.base import BatchFilter
from needle_gym.filters.robust import RobustUpdate, gate_threshold
from needle_gym.filters.sigma_points import merwe_weights


def test_the_nonfinite_rows_of_a_wide_batch_are_its_own_rows():
    a = np.array([[0.0, 1.0, 2.0], [0.0, np.nan, 0.0]])  # B = 2 rows of 3: not square
    b = np.zeros((2, 3, 3))
    assert BatchFilter._nonfinite_rows(a, b).tolist() == [False, True]


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_reset_rows_checks_its_values_and_names_them(kind):
    F, H, Q, R, fx, hx = linear_model()
    f = build(kind, fx, hx, np.zeros((3, 2)), np.eye(2), Q, R)
    f.step(np.array([[0.1], [0.2], [0.3]]))
    with pytest.raises(ValueError, match="x0 must be finite"):
        f.reset_rows([0, 2], np.array([0.0, np.inf]), np.eye(2))
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\) or \(2, 2\)"):
        f.reset_rows([0, 2], np.zeros(3), np.eye(2))
    f.reset_rows([0, 2], np.array([1.0, 2.0]), 2 * np.eye(2))
    np.testing.assert_array_equal(f.x[[0, 2]], [[1.0, 2.0], [1.0, 2.0]])


@pytest.mark.parametrize("kind", ["ukf", "ekf"])
def test_the_filter_reads_its_innovation_as_an_attribute(kind):
    F, H, Q, R, fx, hx = linear_model()
    f = build(kind, fx, hx, np.zeros((2, 2)), np.eye(2), Q, R)
    f.step(np.array([[0.3], [np.nan]]))
    np.testing.assert_array_equal(f.y, f.diagnostics.y)
    assert np.isfinite(f.y[0, 0]) and np.isnan(f.y[1, 0])


def test_an_ekf_row_marked_diverged_stays_frozen_through_an_update():
    F, H, Q, R, fx, hx = linear_model()

    def fx_bad(X, u):
        out = X @ F.T
        out[1] = np.nan  # row 1's model fails
        return out

    f = ExtendedKalmanFilter(fx=fx_bad, hx=hx, x0=np.ones((2, 2)), P0=np.eye(2), Q=Q, R=R, on_failure="mark")
    f.predict()
    assert f.diverged.tolist() == [False, True]
    x1 = f.x[1].copy()
    f.update(np.array([[0.5], [0.5]]))
    np.testing.assert_array_equal(f.x[1], x1)
    assert np.isnan(f.diagnostics.y[1, 0]) and np.isfinite(f.diagnostics.y[0, 0])


def test_a_cholesky_failure_says_what_to_do():
    err = CholeskyError(step="predict", rows=[3])
    text = str(err)
    assert "Use sqrt='svd'" in text and "on_failure='mark'" in text and "3" in text and err.rows == (3,)


@pytest.mark.parametrize("method", ["vectorized", "numpy"])
def test_an_exact_zero_pivot_is_not_positive_definite(method):
    P = np.array([[[1.0, 1.0], [1.0, 1.0]], [[2.0, 0.0], [0.0, 1.0]]])  # row 0 singular: second pivot exactly 0
    _, bad = linalg.cholesky_lower(P, method)
    assert bad is not None and bad.tolist() == [True, False]


def test_one_vb_iteration_is_allowed_and_zero_is_not():
    F, H, Q, R, fx, hx = linear_model()
    f = SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((1, 2)), P0=np.eye(2), Q=Q, R=R, noise="vb", vb_iterations=1)
    f.step(np.array([[0.2]]))
    with pytest.raises(ValueError, match="vb_iterations"):
        SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((1, 2)), P0=np.eye(2), Q=Q, R=R, noise="vb", vb_iterations=0)


def test_a_residual_exactly_at_the_gate_passes():
    thr = gate_threshold(0.999, 1)
    e = math.sqrt(thr)
    while e * e < thr:  # the residual whose NIS (S = 1) is the threshold itself, or just above it in floats
        e = math.nextafter(e, math.inf)
    rob = RobustUpdate(R0=np.ones((1, 1, 1)), B=1, gate=0.999, weighting=None, huber_k=1.345, dof=4.0, vb=False)
    skip = rob.screen(np.array([[e]]), np.zeros((1, 1, 1)), np.ones((1, 1, 1)), None)
    gated = rob.extras["gated"]
    assert (e * e == thr) == (not gated[0])  # NIS > threshold is gated; NIS == threshold is not
    assert skip is None or skip.tolist() == gated.tolist()


def test_a_spread_with_n_plus_lambda_zero_is_refused():
    with pytest.raises(ValueError, match="n \\+ lambda"):
        merwe_weights(3, alpha=1.0, beta=2.0, kappa=-3.0)  # lambda = -3: n + lambda = 0
    merwe_weights(3, alpha=1.0, beta=2.0, kappa=-2.5)  # n + lambda = 0.5 > 0


def test_a_scalar_covariance_is_taken_for_one_state_only():
    fx = lambda X, u: 0.9 * X  # noqa: E731
    hx = lambda X: X  # noqa: E731
    f = SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((1, 1)), P0=0.5, Q=0.01, R=0.1)
    np.testing.assert_array_equal(f.P, [[[0.5]]])
    with pytest.raises(ValueError, match="P0 must have shape"):
        SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((1, 2)), P0=0.5, Q=0.01 * np.eye(2), R=0.1)


def test_the_ukf_preset_is_filterpys_ukf_with_the_papers_parameters():
    """The preset's sigma points are the paper's (alpha = 1, beta = 1, kappa = 0): the same filter as FilterPy's
    UKF with those parameters, on a nonlinear model."""
    dt = 0.1

    def f1(x, dt_=dt):
        return np.array([x[0] + dt * np.sin(x[1]), 0.98 * x[1]])

    def h1(x):
        return np.array([x[0] + 0.1 * x[0] ** 2])

    fx = lambda X, u: np.stack([X[..., 0] + dt * np.sin(X[..., 1]), 0.98 * X[..., 1]], axis=-1)  # noqa: E731
    hx = lambda X: (X[..., 0] + 0.1 * X[..., 0] ** 2)[..., None]  # noqa: E731
    Q, R, P0, x0 = np.diag([1e-3, 1e-3]), np.array([[0.05]]), np.diag([0.5, 0.2]), np.array([0.3, 0.4])
    ours = filters.make_filter("ukf", fx, hx, x0[None], P0, Q, R)
    ref = UnscentedKalmanFilter(2, 1, dt, h1, f1, MerweScaledSigmaPoints(2, alpha=1.0, beta=1.0, kappa=0.0))
    ref.x, ref.P, ref.Q, ref.R = x0.copy(), P0.copy(), Q, R
    rng = np.random.default_rng(3)
    for _ in range(20):
        y = rng.normal(0.3, 0.2)
        ours.step(np.array([[y]]))
        ref.predict()
        ref.update(np.array([y]))
        np.testing.assert_allclose(ours.x[0], ref.x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ours.P[0], ref.P, rtol=1e-9, atol=1e-12)


def test_a_skipped_row_has_no_predictive_nis_under_sage_husa():
    F, H, Q, R, fx, hx = linear_model()
    f = SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((2, 2)), P0=np.eye(2), Q=Q, R=R, noise="sage-husa")
    f.step(np.array([[0.2], [np.nan]]))
    nis = f.diagnostics.nis
    assert np.isfinite(nis[0]) and np.isnan(nis[1])


def test_symmetrize_is_the_mean_of_a_matrix_and_its_transpose():
    P = np.array([[[1.0, 2.0], [0.0, 3.0]], [[4.0, -1.0], [5.0, 6.0]]])
    np.testing.assert_array_equal(linalg.symmetrize(P), 0.5 * (P + np.transpose(P, (0, 2, 1))))


def test_a_failed_row_of_the_svd_square_root_is_zero():
    P = np.array([np.eye(2), [[np.nan, 0.0], [0.0, 1.0]]])
    A, bad = linalg.sqrt_factor(P, "svd", "numpy")
    assert bad.tolist() == [False, True]
    np.testing.assert_array_equal(A[1], np.zeros((2, 2)))
    np.testing.assert_allclose(A[0] @ A[0].T, np.eye(2), atol=1e-15)


@pytest.mark.parametrize("dV", [0.5, 1.2, 2.0, 3.5, 6.0, -2.5])
def test_the_three_segment_factor_of_a_float_is_the_formula_and_the_array_value(dV):
    from needle_gym.filters.adaptive import three_segment_factor

    c0, c1 = 1.0, 4.0
    a = abs(dV)
    want = 1.0 if a <= c0 else 0.0 if a >= c1 else (c0 / a) * ((c1 - a) / (c1 - c0)) ** 2
    assert three_segment_factor(dV, c0, c1) == pytest.approx(want, rel=1e-15, abs=0.0)
    assert three_segment_factor(dV, c0, c1) == three_segment_factor(np.array([dV]), c0, c1)[0]


def test_reset_rows_hands_out_new_vb_statistics_and_noise_mean():
    F, H, Q, R, fx, hx = linear_model()
    f = SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((2, 2)), P0=np.eye(2), Q=Q, R=R, noise="vb")
    for _ in range(3):
        f.step(np.array([[0.4], [0.1]]))
    alpha, beta = f.robust.alpha, f.robust.beta
    kept = alpha.copy(), beta.copy()
    f.reset_rows([0], np.zeros(2), np.eye(2))
    np.testing.assert_array_equal(alpha, kept[0])  # the arrays handed out before are not modified
    np.testing.assert_array_equal(beta, kept[1])
    g = SigmaPointFilter(fx=fx, hx=hx, x0=np.zeros((2, 2)), P0=np.eye(2), Q=Q, R=R, noise="sage-husa",
                         estimate_mean=True)
    for _ in range(3):
        g.step(np.array([[0.4], [0.1]]))
    r = g.r
    r_kept = r.copy()
    g.reset_rows([0], np.zeros(2), np.eye(2))
    np.testing.assert_array_equal(r, r_kept)
    assert g.r[0, 0] == 0.0 and g.r[1, 0] == r_kept[1, 0]


def test_the_ekf_names_the_shape_fx_must_return():
    F, H, Q, R, fx, hx = linear_model()
    f = ExtendedKalmanFilter(fx=lambda X, u: X[:, 0, :], hx=hx, x0=np.zeros((2, 2)), P0=np.eye(2), Q=Q, R=R,
                             F_jacobian=lambda x, u: np.broadcast_to(F, (2, 2, 2)))
    with pytest.raises(ValueError, match=r"fx must return shape \(2, 1, 2\) for points of shape \(2, 1, 2\)"):
        f.predict()


def test_a_bank_refuses_an_ekf_whose_noise_adapts():
    from needle_gym.filters import MultipleModelEstimator

    F, H, Q, R, fx, hx = linear_model()
    ekf = ExtendedKalmanFilter(fx=fx, hx=hx, x0=np.zeros((4, 2)), P0=np.eye(2), Q=Q, R=R, noise="vb")
    with pytest.raises(ValueError, match="noise"):
        MultipleModelEstimator(ekf, 2)
    MultipleModelEstimator(ExtendedKalmanFilter(fx=fx, hx=hx, x0=np.zeros((4, 2)), P0=np.eye(2), Q=Q, R=R), 2)


def test_the_most_vb_iterations_are_allowed_and_one_more_is_not():
    from needle_gym.filters.robust import MAX_VB_ITERATIONS

    F, H, Q, R, fx, hx = linear_model()
    kw = dict(fx=fx, hx=hx, x0=np.zeros((1, 2)), P0=np.eye(2), Q=Q, R=R, noise="vb")
    SigmaPointFilter(**kw, vb_iterations=MAX_VB_ITERATIONS)
    with pytest.raises(ValueError, match="vb_iterations"):
        SigmaPointFilter(**kw, vb_iterations=MAX_VB_ITERATIONS + 1)


def test_the_adaptive_presets_use_the_papers_c_and_the_stated_b():
    """The paper's threshold c = 2.0 of the two-segment factor (eq. 48) and the fading factor b = 0.97 (MODEL.md
    C15): an AUKF's factor at |dV| = 3 is c / 3."""
    F, H, Q, R, fx, hx = linear_model()
    f = filters.make_filter("asvd-ukf", fx, hx, np.zeros((1, 2)), np.eye(2), Q, R)
    assert f.config.c == 2.0 and f.config.b == 0.97
    from needle_gym.filters.adaptive import adaptive_factor

    assert adaptive_factor(3.0, f.config.adaptive, f.config.c, f.config.c1, f.config.factor_min) == pytest.approx(2 / 3)
