"""Linear-Gaussian test cases the filter tests share: a stable linear model, its simulation, and a filter of
each kind (UKF, SVD-UKF, EKF) built on it."""

import numpy as np

from needle_gym.filters import ExtendedKalmanFilter, SigmaPointFilter


def linear_model(seed=0, n=2, p=1):
    """A stable linear model ``x' = F x + w``, ``y = H x + v`` and its callables."""
    rng = np.random.default_rng(seed)
    F = np.array([[1.0, 0.1], [0.0, 0.95]]) if n == 2 else np.eye(n) * 0.97
    H = np.array([[1.0, 0.0]]) if p == 1 else rng.normal(size=(p, n))
    Q = np.diag([0.01, 0.02])[:n, :n]
    R = 0.25 * np.eye(p)

    def fx(X, u):
        return X @ F.T

    def hx(X):
        return X @ H.T

    return F, H, Q, R, fx, hx


def simulate(F, H, Q, R, B, T, seed, x0=None):
    """True states ``(T, B, n)`` and measurements ``(T, B, p)`` of the linear model."""
    rng = np.random.default_rng(seed)
    n, p = F.shape[0], H.shape[0]
    x = np.zeros((B, n)) if x0 is None else x0.copy()
    xs, ys = np.empty((T, B, n)), np.empty((T, B, p))
    Lq, Lr = np.linalg.cholesky(Q), np.linalg.cholesky(R)
    for t in range(T):
        x = x @ F.T + rng.normal(size=(B, n)) @ Lq.T
        xs[t] = x
        ys[t] = x @ H.T + rng.normal(size=(B, p)) @ Lr.T
    return xs, ys


def build(kind, fx, hx, x0, P0, Q, R, **opts):
    if kind == "ekf":
        return ExtendedKalmanFilter(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, **opts)
    return SigmaPointFilter(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, **opts)


KINDS = ["ukf", "svd", "ekf"]


def kind_opts(kind):
    return {"sqrt": "svd"} if kind == "svd" else {}
