"""The static multiple-model estimator against the exact posterior of a linear-Gaussian model.

The reference is independent of every filter: the stacked Gaussian of all measurements of a run under each
hypothesis gives ``log p(Y | m)`` and ``E[x_T | Y, m]``, ``Cov[x_T | Y, m]`` in closed form (no recursion), and
Bayes' rule over the hypotheses gives the posterior probabilities, mean and covariance.
"""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from needle_gym.filters import MultipleModelEstimator, make_filter

N_STATE, T = 2, 25
H = np.array([[1.0, 0.0]])
R = np.array([[0.3]])
X0 = np.array([0.5, -0.2])
P0 = np.diag([0.4, 0.2])
# hypotheses: a damping a of the second state and a process-noise level q
A = np.array([0.7, 0.9, 1.0])
QS = np.array([0.01, 0.05, 0.2])


def F_of(a):
    return np.array([[1.0, 0.1], [0.0, a]])


def Q_of(q):
    return q * np.array([[0.02, 0.01], [0.01, 0.1]])


def bank_filter(B, **options):
    M = len(A)
    Fs = np.tile(np.stack([F_of(a) for a in A]), (B, 1, 1))  # (B*M, n, n), run-major
    Qs = np.tile(np.stack([Q_of(q) for q in QS]), (B, 1, 1))

    def fx(X, u):
        return np.einsum("bij,bkj->bki", Fs, X)

    def hx(X):
        return X[..., :1]

    return make_filter("ukf", fx, hx, np.tile(X0, (B * M, 1)), P0, Qs, R, **options), Fs


def bank(B, log_prior=None, **options):
    f, Fs = bank_filter(B, **options)
    return MultipleModelEstimator(f, len(A), log_prior), Fs


def simulate(rng, B, m_true):
    F, Q = F_of(A[m_true]), Q_of(QS[m_true])
    x = rng.multivariate_normal(X0, P0, size=B)
    Y = np.empty((B, T))
    for k in range(T):
        x = x @ F.T + rng.multivariate_normal(np.zeros(N_STATE), Q, size=B)
        Y[:, k] = x[:, 0] + rng.normal(0.0, np.sqrt(R[0, 0]), size=B)
    return Y


def exact(y, m):
    """log p(y | m), E[x_T | y, m], Cov[x_T | y, m] from the stacked Gaussian (NaN frames left out)."""
    F, Q = F_of(A[m]), Q_of(QS[m])
    Sig, mu = [P0], [X0]
    for _ in range(T):
        Sig.append(F @ Sig[-1] @ F.T + Q)
        mu.append(F @ mu[-1])

    def cov_x(i, j):  # Cov(x_i, x_j)
        if i >= j:
            return np.linalg.matrix_power(F, i - j) @ Sig[j]
        return cov_x(j, i).T

    ks = [k + 1 for k in range(T) if np.isfinite(y[k])]
    mu_y = np.array([(H @ mu[k])[0] for k in ks])
    C = np.array([[(H @ cov_x(i, j) @ H.T)[0, 0] + (R[0, 0] if i == j else 0.0) for j in ks] for i in ks])
    Cxy = np.stack([(cov_x(T, j) @ H.T)[:, 0] for j in ks], axis=1)  # (n, frames)
    yy = y[np.isfinite(y)]
    gain = Cxy @ np.linalg.inv(C)
    return (multivariate_normal(mu_y, C).logpdf(yy), mu[T] + gain @ (yy - mu_y), Sig[T] - gain @ Cxy.T)


def run(est, Y):
    for k in range(T):
        est.step(Y[:, k])


@pytest.mark.parametrize("m_true", [0, 2])
def test_weights_mean_and_covariance_are_the_exact_posterior_of_a_linear_model(m_true):
    rng = np.random.default_rng(7 + m_true)
    B = 4
    Y = simulate(rng, B, m_true)
    Y[1, [3, 4, 17]] = np.nan  # dropped frames: no update, no reweighing
    Y[2, 0] = np.nan
    log_prior = np.log(rng.dirichlet(np.ones(len(A)), size=B))
    est, _ = bank(B, log_prior)
    run(est, Y)
    for b in range(B):
        refs = [exact(Y[b], m) for m in range(len(A))]
        lp = log_prior[b] + np.array([r[0] for r in refs])
        w = np.exp(lp - lp.max())
        w /= w.sum()
        x = sum(wm * r[1] for wm, r in zip(w, refs))
        P = sum(wm * (r[2] + np.outer(r[1] - x, r[1] - x)) for wm, r in zip(w, refs))
        np.testing.assert_allclose(est.weights[b], w, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(est.x[b], x, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(est.P[b], P, rtol=1e-8, atol=1e-10)
        np.testing.assert_allclose(est.mean_of(A)[b], w @ A, rtol=1e-8)


def test_a_uniform_prior_is_the_default_and_the_weights_stay_normalised():
    rng = np.random.default_rng(3)
    Y = simulate(rng, 3, 1)
    a, _ = bank(3)
    b, _ = bank(3, np.full(len(A), -5.0))  # any constant: the same after normalising
    run(a, Y)
    run(b, Y)
    np.testing.assert_allclose(a.weights, b.weights, rtol=1e-12)
    np.testing.assert_allclose(a.weights.sum(axis=1), 1.0, rtol=1e-12)


def test_a_diverged_hypothesis_gets_weight_zero_and_a_run_without_any_is_diverged():
    rng = np.random.default_rng(5)
    B, M = 2, len(A)
    Y = simulate(rng, B, 1)
    est, Fs = bank(B, on_failure="mark")
    ok, _ = bank(1)
    Y[0, 10] = np.nan  # the failure comes on a frame without a measurement
    for k in range(T):
        if k == 10:
            Fs[2] = np.nan  # run 0, hypothesis 2 diverges from here
            Fs[M:] = np.nan  # every hypothesis of run 1
        est.step(Y[:, k])
        ok.step(Y[:1, k])
        if k == 10:  # at once out of the mixture, measured or not
            assert est.weights[0, 2] == 0.0 and np.isfinite(est.x[0]).all()
    assert est.weights[0, 2] == 0.0
    assert np.isfinite(est.x[0]).all() and np.isfinite(est.P[0]).all()
    np.testing.assert_allclose(est.weights[0].sum(), 1.0)
    # the surviving hypotheses carry on: their weights relative to each other are those of a bank without failure
    np.testing.assert_allclose(est.weights[0, :2] / est.weights[0, :2].sum(),
                               ok.weights[0, :2] / ok.weights[0, :2].sum(), rtol=1e-10)
    assert est.diverged.tolist() == [False, True]
    assert np.isnan(est.x[1]).all() and np.isnan(est.P[1]).all()
    assert ok.weights[0, 2] > 0.0  # without the failure the third hypothesis keeps a weight


def test_bad_arguments_are_refused_with_their_name():
    est, _ = bank(2)
    f = est.filter
    with pytest.raises(ValueError, match="n_models"):
        MultipleModelEstimator(f, 0)
    with pytest.raises(ValueError, match="batch_size"):
        MultipleModelEstimator(f, 4)
    with pytest.raises(ValueError, match="log_prior"):
        MultipleModelEstimator(f, 3, np.zeros(2))
    with pytest.raises(ValueError, match="log_prior"):
        MultipleModelEstimator(f, 3, [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match="log_prior"):
        MultipleModelEstimator(f, 3, [-np.inf] * 3)
    with pytest.raises(ValueError, match="log_prior"):
        est.reset_runs([0], np.zeros((3, 2)), np.eye(2), [np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match="rows"):
        est.reset_runs([5], np.zeros((3, 2)), np.eye(2), np.zeros(3))
    with pytest.raises(ValueError, match="y must have shape"):
        est.update(np.zeros(6))
    with pytest.raises(ValueError, match="values"):
        est.mean_of(np.zeros(2))
    gated, _ = bank_filter(2, gate=0.999)
    with pytest.raises(ValueError, match="gate"):
        MultipleModelEstimator(gated, 3)
    # a filter whose S depends on this frame's residual has no predictive likelihood to weigh by
    for opts, key in (({"weighting": "huber"}, "weighting"), ({"noise": "vb"}, "noise"),
                      ({"noise": "sage-husa"}, "noise"), ({"adaptive": "two-segment"}, "adaptive")):
        adapting, _ = bank_filter(2, **opts)
        with pytest.raises(ValueError, match=f"fixed R and no adaptation.*'{key}'"):
            MultipleModelEstimator(adapting, 3)


def test_reset_runs_restarts_only_those_runs_from_the_given_start():
    rng = np.random.default_rng(11)
    Y = simulate(rng, 3, 0)
    est, _ = bank(3)
    fresh, _ = bank(1, [0.0, -1.0, -2.0])
    for k in range(10):
        est.step(Y[:, k])
    others = est.weights[[0, 2]].copy()
    est.reset_runs([1], np.tile(X0, (len(A), 1)), np.tile(P0, (len(A), 1, 1)), [0.0, -1.0, -2.0])
    np.testing.assert_array_equal(est.weights[[0, 2]], others)
    for k in range(10, T):  # run 1 from here on is a new bank on the frames from here on
        est.step(Y[:, k])
        fresh.step(Y[1:2, k])
    np.testing.assert_allclose(est.weights[1], fresh.weights[0], rtol=1e-12)
    np.testing.assert_allclose(est.x[1], fresh.x[0], rtol=1e-12)


def test_reset_runs_gives_each_named_run_its_own_prior():
    est, _ = bank(3)
    lp = np.log([[0.7, 0.2, 0.1], [0.1, 0.3, 0.6]])
    M = len(A)
    est.reset_runs([2, 0], np.tile(X0, (2 * M, 1)), np.tile(P0, (2 * M, 1, 1)), lp)
    np.testing.assert_allclose(est.weights[[2, 0]], np.exp(lp), rtol=1e-12)
