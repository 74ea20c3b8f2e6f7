"""The curvature bank (needle_gym.estimation.curvature_bank) against its members run one by one through the env's
estimator.

Each member is built here the way a user would: the env's ``svd-ukf`` with the curvature state, its ``log k'``
moved to one grid point by ``x0_offset`` and held there by a zero variance in ``P0`` and ``Q``; its likelihoods are
summed from its own diagnostics. The bank must give the posterior over those members (weights, mixture mean) and
the env's quantities built on it.
"""

import gymnasium as gym
import numpy as np
import pytest

from needle_gym.controllers import FeedbackLinearization
from needle_gym.estimation.curvature_bank import curvature_bank
from needle_gym.estimation.estimator import filter_prior, make_env_estimator
from needle_gym.studies.rollout import filter_offline, rollout

M, HALF = 5, 2.0
RUNS, STEPS = 3, 120


@pytest.fixture(scope="module")
def drive():
    return rollout(FeedbackLinearization(), scenario="curvature-unknown", n_runs=RUNS, seed=5000, max_time=STEPS * 0.05)


def members(ro):
    """(weights (RUNS, M), mixture mean (RUNS, 4)) of M separately run members over the frames of ``ro``."""
    x0, P0, Q, _, _ = filter_prior(ro.config, None, True)
    sd = np.sqrt(P0[3, 3])
    P0z, Qz = P0.copy(), Q.copy()
    P0z[3, 3] = Qz[3, 3] = 0.0
    offsets = np.linspace(-HALF, HALF, M)
    ll = np.tile(-0.5 * offsets**2, (RUNS, 1))
    xs = np.empty((RUNS, M, 4))
    for m, off in enumerate(offsets):
        est = make_env_estimator("svd-ukf", ro.config, RUNS, {"x0_offset": [0, 0, 0, sd * off], "P0": P0z, "Q": Qz},
                                 estimate_curvature=True)
        est.reset_rows(np.arange(RUNS))
        for k in range(ro.u.shape[1]):
            est.step(ro.measurement[:, k + 1], ro.u[:, k])
            lk = est.filter.diagnostics.log_likelihood
            ll[:, m] += np.where(np.isnan(ro.measurement[:, k + 1]), 0.0, lk)
        xs[:, m] = est.filter.x
    w = np.exp(ll - ll.max(axis=1, keepdims=True))
    w /= w.sum(axis=1, keepdims=True)
    return w, np.einsum("rm,rmi->ri", w, xs)


def test_the_bank_is_the_posterior_over_its_members_run_one_by_one(drive):
    w, x = members(drive)
    est = make_env_estimator(curvature_bank(M, HALF), drive.config, RUNS, estimate_curvature=True)
    est.reset_rows(np.arange(RUNS))
    for k in range(drive.u.shape[1]):
        est.step(drive.measurement[:, k + 1], drive.u[:, k])
    np.testing.assert_allclose(est.filter.weights, w, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(est.filter.x, x, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(est.curvature_estimate, np.exp(x[:, 3]), rtol=1e-9)
    # and filter_offline, the study's path, gives the same k_hat
    *_, k_hat, _ = filter_offline(drive, curvature_bank(M, HALF), estimate_curvature=True)
    np.testing.assert_allclose(k_hat[:, -1], np.exp(x[:, 3]), rtol=1e-9)


def test_a_reset_run_starts_again_from_the_prior_grid_and_the_others_carry_on(drive):
    est = make_env_estimator(curvature_bank(M, HALF), drive.config, RUNS, estimate_curvature=True)
    est.reset_rows(np.arange(RUNS))
    prior_w = est.filter.weights.copy()
    prior_k = est.curvature_estimate.copy()
    for k in range(40):
        est.step(drive.measurement[:, k + 1], drive.u[:, k])
    before = est.filter.weights.copy()
    assert not np.allclose(before, prior_w)
    est.reset_rows([1])
    np.testing.assert_allclose(est.filter.weights[1], prior_w[1], rtol=1e-12)
    np.testing.assert_allclose(est.curvature_estimate[1], prior_k[1], rtol=1e-12)
    np.testing.assert_array_equal(est.filter.weights[[0, 2]], before[[0, 2]])


def test_the_single_env_runs_on_the_bank_and_reports_its_curvature_estimate():
    env = gym.make("NeedleSteering-v0", filter=curvature_bank(M, HALF), estimate_curvature=True)
    _, info = env.reset(seed=5000)
    for _ in range(20):
        _, _, _, _, info = env.step(np.array([0.2], dtype=np.float32))
    k = info["curvature_estimate"]
    assert isinstance(k, float) and np.isfinite(k) and k > 0
    np.testing.assert_allclose(k, np.exp(env.unwrapped.estimator.filter.x[0, 3]), rtol=1e-12)


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="n_models"):
        curvature_bank(1)
    with pytest.raises(ValueError, match="half_width"):
        curvature_bank(5, 0.0)
    with pytest.raises(ValueError, match="half_width"):
        curvature_bank(5, True)
    for name in ("ekf", "aukf", "asvd-ukf", "robust-ukf"):
        with pytest.raises(ValueError, match=f"filter must be a sigma-point preset with a fixed R.*filter='{name}'"):
            curvature_bank(5, 2.0, name)
    with pytest.raises(ValueError, match="noise"):  # an option that adapts R, given to the members, is refused too
        rollout(FeedbackLinearization(), n_runs=2, filter=curvature_bank(5, 2.0), estimate_curvature=True,
                filter_options={"noise": "vb"}, max_time=1.0)
    with pytest.raises(ValueError, match="estimate_curvature=True"):
        rollout(FeedbackLinearization(), n_runs=2, filter=curvature_bank(), max_time=1.0)
