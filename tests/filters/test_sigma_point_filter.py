"""The sigma-point filter against exact references: Kalman filter, FilterPy, itself (batch vs single)."""

import numpy as np
import pytest
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from needle_gym import filters
from needle_gym.estimation.compiled_model import needle_compiled_model
from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import SigmaPointFilter, make_filter

SIGMA_PRESETS = ["ukf", "svd-ukf", "aukf", "asvd-ukf"]
CM = needle_compiled_model()


# ----------------------------------------------------------------------------------------- linear model

def linear_model(seed=0, n=3, p=2, m=1):
    rng = np.random.default_rng(seed)
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    F *= 0.97 / max(np.abs(np.linalg.eigvals(F)))  # stable
    G = rng.normal(size=(n, m))
    H = rng.normal(size=(p, n))
    Q = 0.01 * np.eye(n) + 0.001 * np.ones((n, n))
    R = 0.1 * np.eye(p) + 0.02 * np.ones((p, p))

    def fx(X, u):
        out = X @ F.T
        if u is not None:
            out = out + u @ G.T
        return out

    def hx(X):
        return X @ H.T

    return F, G, H, Q, R, fx, hx


def kalman_filter(x, P, u, y, F, G, H, Q, R):
    x = F @ x + G @ u
    P = F @ P @ F.T + Q
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    return x + K @ (y - H @ x), P - K @ S @ K.T


def simulate_linear(F, G, H, Q, R, B, T, seed):
    rng = np.random.default_rng(seed)
    n, p, m = F.shape[0], H.shape[0], G.shape[1]
    xs = rng.normal(size=(B, n))
    us = rng.normal(size=(T, B, m))
    ys = np.empty((T, B, p))
    for t in range(T):
        xs = xs @ F.T + us[t] @ G.T + rng.multivariate_normal(np.zeros(n), Q, size=B)
        ys[t] = xs @ H.T + rng.multivariate_normal(np.zeros(p), R, size=B)
    return us, ys


@pytest.mark.parametrize("name", ["ukf", "svd-ukf"])
@pytest.mark.parametrize("p", [1, 2])
def test_ukf_equals_kalman_filter_on_linear_model(name, p):
    F, G, H, Q, R, fx, hx = linear_model(p=p)
    B, T = 4, 200
    us, ys = simulate_linear(F, G, H, Q, R, B, T, seed=1)
    x0 = np.random.default_rng(2).normal(size=(B, 3))
    P0 = np.diag([1.0, 0.5, 2.0])
    f = make_filter(name, fx, hx, x0, P0, Q, R)
    xk = [x0[b] for b in range(B)]
    Pk = [P0.copy() for _ in range(B)]
    for t in range(T):
        f.step(ys[t], us[t])
        for b in range(B):
            xk[b], Pk[b] = kalman_filter(xk[b], Pk[b], us[t, b], ys[t, b], F, G, H, Q, R)
        np.testing.assert_allclose(f.x, np.array(xk), rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.P, np.array(Pk), rtol=0, atol=1e-9)


# ---------------------------------------------------------------------------------------- needle model

def needle_setup():
    fx, hx = needle_models()
    d = default_filter_setup()
    x0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])
    return fx, hx, x0, d["P0"], d["Q"], d["R"]


def needle_data(T, B=1, seed=0):
    rng = np.random.default_rng(seed)
    from needle_gym.plant.kinematics import step_reduced

    s = np.broadcast_to(np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)]), (B, 3)).copy()
    s[:, 0] += rng.normal(scale=0.1, size=B)
    us = 0.3 * np.sin(0.02 * np.arange(T))[:, None] * np.ones((T, B)) + 0.05 * rng.normal(size=(T, B))
    ys = np.empty((T, B))
    for t in range(T):
        s = step_reduced(s, 1.03 / 122.0, us[t], 0.05)
        ys[t] = s[:, 0] + rng.normal(scale=np.sqrt(0.02), size=B)
    return us, ys


def test_ukf_equals_filterpy_on_needle_model_1000_steps():
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(1000)
    pts = MerweScaledSigmaPoints(3, alpha=1.0, beta=1.0, kappa=0.0)
    ref = UnscentedKalmanFilter(dim_x=3, dim_z=1, dt=0.05, hx=lambda s: hx(s),
                                fx=lambda s, dt, u: fx(s, np.array([u])), points=pts)
    ref.x, ref.P, ref.Q, ref.R = x0.copy(), P0.copy(), Q.copy(), R.copy()
    f = make_filter("ukf", fx, hx, x0, P0, Q, R, alpha=1.0, beta=1.0, kappa=0.0)
    dx = dP = 0.0
    for t in range(1000):
        ref.predict(u=us[t, 0])
        ref.update(np.array([ys[t, 0]]))
        f.step(ys[t], us[t])
        dx = max(dx, np.abs(f.x[0] - ref.x).max())
        dP = max(dP, np.abs(f.P[0] - ref.P).max())
        np.testing.assert_allclose(f.S[0], ref.S, rtol=1e-9)
    assert dx < 1e-9 and dP < 1e-9, (dx, dP)
    np.testing.assert_allclose(f.log_likelihood[0], ref.log_likelihood, rtol=1e-9)


@pytest.mark.parametrize(
    "name, off",
    [
        ("svd-ukf", {"sqrt": "cholesky"}),
        ("aukf", {"noise": None}),
        ("asvd-ukf", {"sqrt": "cholesky", "adaptive": None, "noise": None}),
        ("asvd-ukf", {"sqrt": "cholesky", "noise": None, "c": 1e9}),  # adaptive on, factor always 1
        ("asvd-ukf", {"sqrt": "cholesky", "noise": None, "c": 1e9, "timing": "yang"}),
    ],
)
def test_presets_with_features_off_equal_plain_ukf(name, off):
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(300, B=3, seed=5)
    x0b = x0 + np.array([[0.0, 0, 0], [0.1, 0.01, -0.02], [-0.1, 0.0, 0.05]])
    ref = make_filter("ukf", fx, hx, x0b, P0, Q, R)
    f = make_filter(name, fx, hx, x0b, P0, Q, R, **off)
    for t in range(300):
        ref.step(ys[t], us[t])
        f.step(ys[t], us[t])
        np.testing.assert_allclose(f.x, ref.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.P, ref.P, rtol=0, atol=1e-12)


def test_svd_ukf_equals_ukf_on_linear_model():
    F, G, H, Q, R, fx, hx = linear_model(p=1)
    R = R[:1, :1]
    us, ys = simulate_linear(F, G, H, Q, R, 3, 100, seed=7)
    x0 = np.zeros((3, 3))
    P0 = np.diag([1.0, 0.5, 2.0])
    a = make_filter("ukf", fx, hx, x0, P0, Q, R)
    b = make_filter("svd-ukf", fx, hx, x0, P0, Q, R)
    for t in range(100):
        a.step(ys[t], us[t])
        b.step(ys[t], us[t])
    np.testing.assert_allclose(b.x, a.x, atol=1e-12)
    np.testing.assert_allclose(b.P, a.P, atol=1e-12)


# ------------------------------------------------------------------------------------ batch vs singles

@pytest.mark.parametrize(
    "name, opts, B, T",
    [
        ("ukf", {}, 6, 200),
        ("svd-ukf", {}, 6, 200),
        ("aukf", {}, 6, 200),
        ("asvd-ukf", {}, 6, 200),
        ("asvd-ukf", {"timing": "yang", "inflation": "paper"}, 6, 200),
        ("ekf", {}, 6, 200),
        ("ukf", {}, 300, 20),  # vectorised Cholesky kernel in the batch, LAPACK in the singles
        ("asvd-ukf", {}, 300, 20),  # vectorised Jacobi kernel in the batch
        ("asvd-ukf", {"timing": "yang", "inflation": "paper"}, 300, 20),  # + warm-started redraw in update
    ],
)
def test_batch_equals_single_filters(name, opts, B, T):
    fx, hx, x0, P0, Q, R = needle_setup()
    rng = np.random.default_rng(11)
    x0b = x0 + rng.normal(size=(B, 3)) * [0.2, 0.02, 0.05]
    us, ys = needle_data(T, B=B, seed=3)
    ys[5, ::4] = np.nan  # a few missing measurements
    batch = make_filter(name, fx, hx, x0b, P0, Q, R, **opts)
    singles = [make_filter(name, fx, hx, x0b[b : b + 1], P0, Q, R, **opts) for b in range(B)]
    for t in range(T):
        batch.step(ys[t], us[t])
        for b, s in enumerate(singles):
            s.step(ys[t, b : b + 1], us[t, b : b + 1])
    xs = np.concatenate([s.x for s in singles])
    Ps = np.concatenate([s.P for s in singles])
    # The needle fx evaluates one filter's points in Python floats and a batch's in NumPy (sin/cos through
    # tan of the half angle): they differ by ~1 ulp, which the EKF's finite-difference Jacobians amplify by
    # ~1/h = 1e5; the sigma-point filters stay within 1e-12.
    tol = 1e-9 if name == "ekf" else 1e-12
    np.testing.assert_allclose(batch.x, xs, rtol=0, atol=tol)
    np.testing.assert_allclose(batch.P, Ps, rtol=0, atol=tol)
    if name in ("aukf", "asvd-ukf"):
        np.testing.assert_allclose(batch.R, np.concatenate([s.R for s in singles]), rtol=1e-10)


def test_kernels_give_the_same_filter():
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(100, B=4, seed=9)
    x0b = x0 + np.linspace(-0.1, 0.1, 4)[:, None]
    a = make_filter("asvd-ukf", fx, hx, x0b, P0, Q, R, kernel="lapack")
    b = make_filter("asvd-ukf", fx, hx, x0b, P0, Q, R, kernel="vectorized")
    for t in range(100):
        a.step(ys[t], us[t])
        b.step(ys[t], us[t])
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    np.testing.assert_allclose(a.P, b.P, atol=1e-12)


# --------------------------------------------------------------------------------------------- details

def test_nan_measurement_rows_are_skipped():
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(50, B=3, seed=2)
    f = make_filter("asvd-ukf", fx, hx, np.tile(x0, (3, 1)), P0, Q, R)
    g = make_filter("asvd-ukf", fx, hx, np.tile(x0, (2, 1)), P0, Q, R)  # rows 0 and 2 only
    for t in range(50):
        y = ys[t].copy()
        if t % 3 == 0:
            y[1] = np.nan
        f.predict(us[t])
        x_prior, P_prior, R_before = f.x.copy(), f.P.copy(), f.R.copy()
        f.update(y)
        g.step(y[[0, 2]], us[t, [0, 2]])
        if t % 3 == 0:
            np.testing.assert_array_equal(f.x[1], x_prior[1])
            np.testing.assert_array_equal(f.P[1], P_prior[1])
            np.testing.assert_array_equal(f.R[1], R_before[1])
            assert np.isnan(f.y[1]).all() and np.isnan(f.log_likelihood[1])
        assert np.isfinite(f.log_likelihood[[0, 2]]).all()
        np.testing.assert_allclose(f.x[[0, 2]], g.x, atol=1e-12)


def test_log_likelihood_matches_scipy():
    from scipy.stats import multivariate_normal

    F, G, H, Q, R, fx, hx = linear_model(p=2)
    us, ys = simulate_linear(F, G, H, Q, R, 2, 3, seed=4)
    f = make_filter("ukf", fx, hx, np.zeros((2, 3)), np.eye(3), Q, R)
    f.step(ys[0], us[0])
    for b in range(2):
        ref = multivariate_normal(mean=np.zeros(2), cov=f.S[b]).logpdf(f.y[b])
        np.testing.assert_allclose(f.log_likelihood[b], ref, rtol=1e-12)


def test_literal_spread_carries_rho2_over_n_plus_lambda():
    w = filters.merwe_weights(3, spread="literal")
    assert w.scale == pytest.approx(1.22)
    P = np.array([[[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]]])
    A, _ = filters.linalg.svd_sqrt(P)
    X = filters.sigma_points(np.zeros((1, 3)), A, w.scale)
    carried = (X.swapaxes(-1, -2) * w.Wc) @ X
    np.testing.assert_allclose(carried, 1.22**2 / 3.0 * P, rtol=0, atol=1e-15)
    wc = filters.merwe_weights(3)
    assert wc.scale == pytest.approx(np.sqrt(3.0)) and wc.Wm[0] == 0.0 and wc.Wc[0] == 1.0


def test_u_none_and_shapes_of_u():
    fx, hx, x0, P0, Q, R = needle_setup()
    a = make_filter("ukf", fx, hx, x0, P0, Q, R)
    b = make_filter("ukf", fx, hx, x0, P0, Q, R)
    c = make_filter("ukf", fx, hx, x0, P0, Q, R)
    a.step(-3.0, None)
    b.step(np.array([[-3.0]]), np.zeros((1, 1)))
    c.step(np.array([-3.0]), 0.0)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.x, c.x)
    assert isinstance(a, SigmaPointFilter) and a.x.shape == (1, 3) and a.P.shape == (1, 3, 3)


@pytest.mark.parametrize("name", SIGMA_PRESETS)
def test_single_filter_fast_paths_match_the_general_path(name):
    """B = 1 on the compiled kernel (compiled=) == the generic code (here with kernel='vectorized')."""
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(200, B=1, seed=8)
    ys[::7] = np.nan
    a = make_filter(name, fx, hx, x0, P0, Q, R, compiled=CM)
    assert a.compiled_kernel is not None
    b = make_filter(name, fx, hx, x0, P0, Q, R, kernel="vectorized")
    for t in range(200):
        y = float(ys[t, 0])
        a.step(y, float(us[t, 0]))
        b.step(np.array([[y]]), us[t])
        if np.isnan(y):
            np.testing.assert_array_equal(a.x, a.x_prior)
            assert np.isnan(a.log_likelihood[0])
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.S, b.S, rtol=1e-12)
    np.testing.assert_allclose(a.log_likelihood, b.log_likelihood, rtol=1e-12)
    np.testing.assert_allclose(a.adaptive_factor, b.adaptive_factor, rtol=1e-12)
    np.testing.assert_allclose(a.R, b.R, rtol=1e-12)


@pytest.mark.parametrize("name", ["ukf", "asvd-ukf", "ekf"])
@pytest.mark.parametrize("B", [1, 4, 60])
def test_reset_rows_restarts_only_those_rows(name, B):
    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(40, B=B, seed=12)
    f = make_filter(name, fx, hx, np.tile(x0, (B, 1)), P0, Q, R)
    for t in range(20):
        f.step(ys[t], us[t])
    keep_x, keep_P = f.x.copy(), f.P.copy()
    rows = [0] if B == 1 else [1, B - 1]
    f.reset_rows(rows, x0, P0)
    others = np.setdiff1d(np.arange(B), rows)
    np.testing.assert_array_equal(f.x[others], keep_x[others])
    np.testing.assert_array_equal(f.P[others], keep_P[others])
    np.testing.assert_array_equal(f.x[rows], np.tile(x0, (len(rows), 1)))
    np.testing.assert_array_equal(f.P[rows], np.tile(P0, (len(rows), 1, 1)))
    fresh = make_filter(name, fx, hx, np.tile(x0, (B, 1)), P0, Q, R)
    for t in range(20, 40):
        f.step(ys[t], us[t])
        fresh.step(ys[t], us[t])
    np.testing.assert_allclose(f.x[rows], fresh.x[rows], rtol=0, atol=1e-12)
    np.testing.assert_allclose(f.P[rows], fresh.P[rows], rtol=0, atol=1e-12)
    if name == "asvd-ukf":
        np.testing.assert_allclose(f.R[rows], fresh.R[rows], rtol=1e-12)
    with pytest.raises(ValueError, match="rows must lie"):
        f.reset_rows([B], x0, P0)
    with pytest.raises(ValueError, match="x0 must have shape"):
        f.reset_rows(rows, np.zeros(2), P0)


@pytest.mark.parametrize("rows", [[3, 1], [-1, 1], np.array([2, 0, 3])])
def test_reset_rows_gives_each_named_row_its_own_values(rows):
    # per-row x0/P0 go to the rows in the order the caller names them (negative rows counted from the end)
    fx, hx, x0, P0, Q, R = needle_setup()
    B = 4
    f = make_filter("ukf", fx, hx, np.tile(x0, (B, 1)), P0, Q, R)
    idx = [r % B for r in rows]
    x_new = np.array([x0 + 0.01 * (i + 1) for i in range(len(idx))])
    P_new = np.array([P0 * (i + 2) for i in range(len(idx))])
    f.reset_rows(rows, x_new, P_new)
    np.testing.assert_array_equal(f.x[idx], x_new)
    np.testing.assert_array_equal(f.P[idx], P_new)
    with pytest.raises(ValueError, match="rows must not name a row twice"):
        f.reset_rows([1, 1 - B], x_new[:2], P_new[:2])


def test_reset_rows_clears_diverged():
    fx, hx, x0, P0, Q, R = needle_setup()
    bad = P0.copy()
    bad[1, 2] = bad[2, 1] = 0.01
    f = make_filter("ukf", fx, hx, np.tile(x0, (2, 1)), P0, Q, R, on_failure="mark")
    f.P = np.stack([P0, bad])  # indefinite after construction (the constructor refuses an indefinite P0)
    f.step(np.array([-3.0, -3.0]), np.zeros(2))
    np.testing.assert_array_equal(f.diverged, [False, True])
    f.reset_rows(1, x0, P0)
    np.testing.assert_array_equal(f.diverged, [False, False])
    f.step(np.array([-3.0, -3.0]), np.zeros(2))
    assert not f.diverged.any()


@pytest.mark.parametrize("name", ["svd-ukf", "asvd-ukf"])
def test_vectorised_svd_filter_is_deterministic_and_resets_rows(name):
    """B >= 128: the Jacobi kernel with P- warm-started from the eigenvectors of P (within one predict)."""
    fx, hx, x0, P0, Q, R = needle_setup()
    B = 130
    us, ys = needle_data(60, B=B, seed=13)
    x0b = np.tile(x0, (B, 1)) + np.random.default_rng(3).normal(size=(B, 3)) * [0.1, 0.01, 0.02]
    a = make_filter(name, fx, hx, x0b, P0, Q, R)
    b = make_filter(name, fx, hx, x0b, P0, Q, R)
    assert a._plan.jacobi
    for t in range(30):
        a.step(ys[t], us[t])
        b.step(ys[t], us[t])
    np.testing.assert_array_equal(a.x, b.x)  # same inputs, same bits
    np.testing.assert_array_equal(a.P, b.P)
    rows = [0, 64, B - 1]
    a.reset_rows(rows, x0, P0)
    fresh = make_filter(name, fx, hx, np.tile(x0, (B, 1)), P0, Q, R)
    for t in range(30, 60):
        a.step(ys[t], us[t])
        fresh.step(ys[t], us[t])
    np.testing.assert_allclose(a.x[rows], fresh.x[rows], rtol=0, atol=1e-12)
    np.testing.assert_allclose(a.P[rows], fresh.P[rows], rtol=0, atol=1e-12)
    V = np.linalg.eigh(a.P)[1]
    assert np.all(np.isfinite(a.x)) and np.abs(V.swapaxes(1, 2) @ V - np.eye(3)).max() < 1e-14


def test_compiled_kernel_input_forms_and_failure():
    fx, hx, x0, P0, Q, R = needle_setup()
    a = make_filter("asvd-ukf", fx, hx, x0, P0, Q, R, compiled=CM)
    b = make_filter("asvd-ukf", fx, hx, x0, P0, Q, R, compiled=CM)
    for _ in range(5):
        a.step(-3.0, 0.1)
        b.step(np.array([[-3.0]]), np.array([[0.1]]))  # arrays take the same kernel: the same bits
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    # a factorisation failure falls back to the general path, which raises / marks
    bad = P0.copy()
    bad[1, 2] = bad[2, 1] = 0.01  # not positive definite
    f = make_filter("ukf", fx, hx, x0, P0, Q, R, compiled=CM)
    f.P = bad[None].copy()  # indefinite after construction (the constructor refuses an indefinite P0)
    assert f.compiled_kernel is not None
    with pytest.raises(filters.CholeskyError):
        f.predict(0.0)
    g = make_filter("ukf", fx, hx, x0, P0, Q, R, on_failure="mark", compiled=CM)
    g.P = bad[None].copy()
    g.step(-3.0, 0.0)
    assert g.diverged[0] and np.all(np.isfinite(g.x))


def test_compiled_kernel_uses_replaced_prior():
    """Arrays assigned between predict and update (x_prior, P_prior) are used, as by the generic code."""
    fx, hx, x0, P0, Q, R = needle_setup()
    a = make_filter("asvd-ukf", fx, hx, x0, P0, Q, R, compiled=CM)
    b = make_filter("asvd-ukf", fx, hx, x0, P0, Q, R)
    for f in (a, b):
        f.predict(0.1)
        f.P = f.P_prior = 2.0 * f.P_prior
        f.update(-3.0)
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-13)
    np.testing.assert_allclose(a.P, b.P, rtol=0, atol=1e-13)


@pytest.mark.parametrize("name", SIGMA_PRESETS)
def test_a_kernel_that_fails_every_row_gives_the_generic_bits(name):
    """A compiled model whose every row fails leaves every step to the generic code: the same bits as no kernel."""
    from needle_gym.filters.kernel import CompiledModel

    fx, hx, x0, P0, Q, R = needle_setup()
    us, ys = needle_data(60, B=1, seed=5)

    def fails(mode, inp, Q, uy, prm, theta, out, lo, hi):
        out[:] = np.nan
        return inp.shape[0]

    a = make_filter(name, fx, hx, x0, P0, Q, R, compiled=CompiledModel(fails, fails, np.zeros(3)))
    assert a.compiled_kernel is not None
    b = make_filter(name, fx, hx, x0, P0, Q, R)
    for t in range(60):
        a.step(float(ys[t, 0]), float(us[t, 0]))
        b.step(ys[t], us[t])
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    np.testing.assert_array_equal(a.log_likelihood, b.log_likelihood)


def test_diagnostics_dataclass_backs_the_filterpy_attributes():
    """K, y, S, log_likelihood, adaptive_factor, residual_statistic are the fields of filter.diagnostics, for the
    batched code, the compiled kernel and the EKF (all BatchFilters)."""
    fx, hx, x0, P0, Q, R = needle_setup()
    made = [make_filter("asvd-ukf", fx, hx, np.tile(x0, (3, 1)), P0, Q, R),
            make_filter("asvd-ukf", fx, hx, x0, P0, Q, R, compiled=CM),
            make_filter("ekf", fx, hx, np.tile(x0, (2, 1)), P0, Q, R)]
    for f in made:
        assert isinstance(f, filters.BatchFilter)
        B = f.batch_size
        for y in (-3.0, -3.0, -3.0, -3.0, -1.0):  # then an outlier: the adaptive factor acts
            f.step(np.full(B, y), np.full(B, 0.1))
        d = f.diagnostics
        assert isinstance(d, filters.Diagnostics)
        for name in ("K", "y", "S", "log_likelihood", "adaptive_factor", "residual_statistic"):
            np.testing.assert_array_equal(getattr(f, name), getattr(d, name), err_msg=name)
        assert d.K.shape == (B, 3, 1) and d.y.shape == (B, 1) and d.S.shape == (B, 1, 1)
        ll = -0.5 * (d.y[:, 0] ** 2 / d.S[:, 0, 0] + np.log(2 * np.pi * d.S[:, 0, 0]))
        np.testing.assert_allclose(d.log_likelihood, ll, rtol=1e-12)
        if not isinstance(f, filters.ExtendedKalmanFilter):
            assert (d.adaptive_factor < 1.0).all() and (d.residual_statistic > 2.0).all()
