"""EKF baseline: exact on a linear model; finite-difference Jacobians against analytic ones."""

import numpy as np
import pytest

from needle_gym.estimation.model import default_filter_setup, needle_models
from needle_gym.filters import ExtendedKalmanFilter, central_difference_jacobian, make_filter
from needle_gym.plant.kinematics import K_NOMINAL, reduced_rates


def linear(seed=0, n=3, p=2):
    rng = np.random.default_rng(seed)
    F = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    F *= 0.97 / max(np.abs(np.linalg.eigvals(F)))
    G = rng.normal(size=(n, 1))
    H = rng.normal(size=(p, n))
    Q = 0.01 * np.eye(n)
    R = 0.1 * np.eye(p)
    return F, G, H, Q, R


@pytest.mark.parametrize("analytic", [False, True])
def test_ekf_equals_kalman_filter_on_linear_model(analytic):
    F, G, H, Q, R = linear()
    B, T = 3, 150
    rng = np.random.default_rng(1)
    us = rng.normal(size=(T, B, 1))
    ys = rng.normal(size=(T, B, 2))

    def fx(X, u):
        return X @ F.T + (0.0 if u is None else u @ G.T)

    def hx(X):
        return X @ H.T

    jac = {}
    if analytic:
        jac = {"F_jacobian": lambda x, u: np.broadcast_to(F, (x.shape[0], 3, 3)),
               "H_jacobian": lambda x: np.broadcast_to(H, (x.shape[0], 2, 3))}
    f = make_filter("ekf", fx, hx, np.zeros((B, 3)), np.eye(3), Q, R, **jac)
    assert isinstance(f, ExtendedKalmanFilter)
    x = np.zeros((B, 3))
    P = np.broadcast_to(np.eye(3), (B, 3, 3)).copy()
    for t in range(T):
        f.step(ys[t], us[t])
        for b in range(B):
            xb = F @ x[b] + G @ us[t, b]
            Pb = F @ P[b] @ F.T + Q
            S = H @ Pb @ H.T + R
            K = Pb @ H.T @ np.linalg.inv(S)
            x[b] = xb + K @ (ys[t, b] - H @ xb)
            P[b] = Pb - K @ S @ K.T
        np.testing.assert_allclose(f.x, x, atol=1e-9)
        np.testing.assert_allclose(f.P, P, atol=1e-9)


def test_finite_difference_jacobian_matches_analytic_rates():
    rng = np.random.default_rng(2)
    B = 50
    s = np.column_stack([rng.normal(size=B), rng.uniform(-1, 1, B), rng.uniform(-1.2, 1.2, B)])
    u = rng.normal(size=B)
    k = K_NOMINAL

    def rates(X):
        return np.stack(reduced_rates(tuple(np.moveaxis(X, -1, 0)), k, u[:, None]), axis=-1)

    f0, J = central_difference_jacobian(rates, s)
    _, b, g = s.T
    Ja = np.zeros((B, 3, 3))
    Ja[:, 0, 1] = np.cos(b)
    Ja[:, 1, 2] = k * np.cos(g)
    Ja[:, 2, 1] = -k * np.cos(g) / np.cos(b) ** 2
    Ja[:, 2, 2] = k * np.sin(g) * np.tan(b)
    np.testing.assert_allclose(J, Ja, atol=1e-9)
    np.testing.assert_allclose(f0, rates(s[:, None, :])[:, 0, :], rtol=0, atol=0)


def _euler_needle_model(k=K_NOMINAL, dt=0.05):
    """One Euler step of reduced_rates (the same arithmetic whatever the batch size), its analytic Jacobian, and
    hx = x: ``(fx, F_jacobian, hx)``."""

    def fx(X, u):
        r = reduced_rates(tuple(np.moveaxis(X, -1, 0)), k, 0.0 if u is None else u[..., 0])
        return X + dt * np.stack(np.broadcast_arrays(*r), axis=-1)

    def F_jac(x, u):
        _, b, g = x.T
        J = np.zeros((x.shape[0], 3, 3))
        J[:, 0, 1] = np.cos(b)
        J[:, 1, 2] = k * np.cos(g)
        J[:, 2, 1] = -k * np.cos(g) / np.cos(b) ** 2
        J[:, 2, 2] = k * np.sin(g) * np.tan(b)
        return np.eye(3) + dt * J

    def hx(X):
        return X[..., :1]

    return fx, F_jac, hx


def test_ekf_fd_and_analytic_jacobians_agree_on_euler_needle_model():
    fx, F_jac, hx = _euler_needle_model()

    d = default_filter_setup()
    x0 = np.array([[-3.0, 0.07, 0.26], [-2.0, -0.1, 0.5]])
    a = make_filter("ekf", fx, hx, x0, d["P0"], d["Q"], d["R"])
    b = make_filter("ekf", fx, hx, x0, d["P0"], d["Q"], d["R"], F_jacobian=F_jac,
                    H_jacobian=lambda x: np.broadcast_to([[1.0, 0.0, 0.0]], (x.shape[0], 1, 3)))
    rng = np.random.default_rng(0)
    for _ in range(200):
        u = rng.normal(size=2) * 0.2
        y = rng.normal(size=2) * 0.1 - 3
        a.step(y, u)
        b.step(y, u)
        np.testing.assert_allclose(a.F, b.F, atol=1e-9)
    np.testing.assert_allclose(a.x, b.x, atol=1e-8)
    np.testing.assert_allclose(a.P, b.P, atol=1e-10)


def test_ekf_on_needle_model_runs_and_skips_nan():
    fx, hx = needle_models()
    d = default_filter_setup()
    f = make_filter("ekf", fx, hx, np.array([[-3.0, 0.07, 0.26]] * 2), d["P0"], d["Q"], d["R"])
    f.step(np.array([-3.0, np.nan]), np.array([0.1, 0.1]))
    np.testing.assert_array_equal(f.x[1], f.x_prior[1])
    assert np.isnan(f.log_likelihood[1]) and np.isfinite(f.log_likelihood[0])
    with pytest.raises(ValueError, match="options"):
        make_filter("ekf", fx, hx, [0.0, 0.0, 0.0], d["P0"], d["Q"], d["R"], sqrt="svd")


@pytest.mark.parametrize("analytic", [False, True])
def test_ekf_batch_equals_single_filters(analytic):
    fx, F_jac, hx = _euler_needle_model()

    jac = {"F_jacobian": F_jac, "H_jacobian": lambda x: np.broadcast_to([[1.0, 0.0, 0.0]], (x.shape[0], 1, 3))}
    jac = jac if analytic else {}
    d = default_filter_setup()
    rng = np.random.default_rng(5)
    B, T = 5, 150
    x0 = np.array([-3.0, 0.07, 0.26]) + rng.normal(size=(B, 3)) * [0.1, 0.01, 0.02]
    batch = make_filter("ekf", fx, hx, x0, d["P0"], d["Q"], d["R"], **jac)
    singles = [make_filter("ekf", fx, hx, x0[b : b + 1], d["P0"], d["Q"], d["R"], **jac) for b in range(B)]
    for _ in range(T):
        u = rng.normal(size=B) * 0.2
        y = -3.0 + 0.1 * rng.normal(size=B)
        batch.step(y, u)
        for b, s in enumerate(singles):
            s.step(y[b : b + 1], u[b : b + 1])
    np.testing.assert_allclose(batch.x, np.concatenate([s.x for s in singles]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(batch.P, np.concatenate([s.P for s in singles]), rtol=0, atol=1e-12)


# ------------------------------------------------------------------------------------------- failures

def _ekf_linear(R, B, on_failure, fx=None):
    F, G, H, Q, _ = linear(p=2)

    def fx_lin(X, u):
        return X @ F.T + (0.0 if u is None else u @ G.T)

    def hx(X):
        return X @ H.T

    return make_filter("ekf", fx or fx_lin, hx, np.zeros((B, 3)), np.eye(3), Q, R, on_failure=on_failure)


def test_ekf_innovation_covariance_not_invertible_raises_or_marks():
    from needle_gym.filters import CholeskyError

    R_bad = np.array([[0.02, 0.05], [0.05, 0.02]])  # indefinite: S = H P H^T + R is not positive definite
    R_good = 0.1 * np.eye(2)
    Rs = np.stack([R_good, R_bad, R_good])  # set after construction, which refuses an indefinite R
    f = _ekf_linear(np.stack([R_good] * 3), 3, "raise")
    f.R = Rs
    f.predict(np.zeros(3))
    x_prior = f.x.copy()
    # make row 1's S indefinite for sure: shrink its prior covariance
    f.P = f.P_prior = np.where(np.arange(3)[:, None, None] == 1, 1e-9 * np.eye(3), f.P)
    with pytest.raises(CholeskyError, match=r"innovation covariance.*update.*rows \[1\].*on_failure='mark'") as info:
        f.update(np.ones((3, 2)))
    assert info.value.rows == (1,) and info.value.step == "update"
    np.testing.assert_array_equal(f.x, x_prior)  # nothing changed

    g = _ekf_linear(np.stack([R_good] * 3), 3, "mark")
    g.R = Rs
    ref = _ekf_linear(np.stack([R_good, R_good]), 2, "raise")
    rng = np.random.default_rng(0)
    for t in range(20):
        u = rng.normal(size=(3, 1))
        y = rng.normal(size=(3, 2))
        g.predict(u)
        if t == 0:
            g.P = g.P_prior = np.where(np.arange(3)[:, None, None] == 1, 1e-9 * np.eye(3), g.P)
        g.update(y)
        ref.step(y[[0, 2]], u[[0, 2]])
    np.testing.assert_array_equal(g.diverged, [False, True, False])
    np.testing.assert_allclose(g.x[[0, 2]], ref.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g.P[[0, 2]], ref.P, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(g.x)) and np.all(np.isfinite(g.P))
    assert np.isnan(g.y[1]).all() and np.isnan(g.log_likelihood[1]) and np.isfinite(g.log_likelihood[[0, 2]]).all()
    frozen_x, frozen_P = g.x[1].copy(), g.P[1].copy()
    g.step(np.ones((3, 2)), np.ones((3, 1)))
    np.testing.assert_array_equal(g.x[1], frozen_x)  # frozen
    np.testing.assert_array_equal(g.P[1], frozen_P)
    g.reset_rows(1, np.zeros(3), np.eye(3))
    assert not g.diverged.any()


@pytest.mark.parametrize("analytic", [False, True])
def test_ekf_non_finite_state_raises_or_marks(analytic):
    from needle_gym.filters import NonFiniteError

    fx0, hx = needle_models()
    d = default_filter_setup()

    def fx(X, u):
        out = np.array(fx0(X, u))
        out[1] = np.nan  # the model fails for row 1
        return out

    jac = {}
    if analytic:
        jac = {"F_jacobian": lambda x, u: np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)),
               "H_jacobian": lambda x: np.broadcast_to([[1.0, 0.0, 0.0]], (x.shape[0], 1, 3))}
    x0 = np.tile([-3.0, 0.07, 0.26], (3, 1))
    f = make_filter("ekf", fx, hx, x0, d["P0"], d["Q"], d["R"], **jac)
    with pytest.raises(NonFiniteError, match=r"predict.*rows \[1\]"):
        f.predict(np.zeros(3))
    np.testing.assert_array_equal(f.x, x0)
    g = make_filter("ekf", fx, hx, x0, d["P0"], d["Q"], d["R"], on_failure="mark", **jac)
    ok = make_filter("ekf", fx0, hx, x0[[0, 2]], d["P0"], d["Q"], d["R"], **jac)
    for _ in range(5):
        g.step(np.full(3, -3.0), np.full(3, 0.1))
        ok.step(np.full(2, -3.0), np.full(2, 0.1))
    np.testing.assert_array_equal(g.diverged, [False, True, False])
    np.testing.assert_array_equal(g.x[1], x0[1])
    np.testing.assert_allclose(g.x[[0, 2]], ok.x, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(g.x)) and np.all(np.isfinite(g.P))


def test_ekf_on_failure_option_and_env_estimator():
    from needle_gym.estimation.estimator import make_env_estimator
    from needle_gym.plant.step import PlantConfig

    fx, hx = needle_models()
    d = default_filter_setup()
    with pytest.raises(ValueError, match="on_failure must be one of"):
        make_filter("ekf", fx, hx, [0.0, 0.0, 0.0], d["P0"], d["Q"], d["R"], on_failure="ignore")
    f = make_filter("ekf", fx, hx, [0.0, 0.0, 0.0], d["P0"], d["Q"], d["R"])
    assert f.on_failure == "raise" and not f.diverged.any()
    est = make_env_estimator("ekf", PlantConfig(), 4)
    assert est.filter.on_failure == "mark"
    est.step(np.full(4, 0.1), np.zeros(4))
    assert est.diverged.shape == (4,) and not est.diverged.any()
