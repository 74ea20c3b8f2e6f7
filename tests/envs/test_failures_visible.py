"""A failure inside the env is seen (info["filter_diverged"], one FilterDivergedWarning, the frozen estimate), and
a copy of an env keeps the model a user's filter factory brought (pickle and deepcopy)."""

import copy
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest

import needle_gym  # noqa: F401
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.estimation.estimator import FilterDivergedWarning
from needle_gym.estimation.model import needle_models

BAD = dict(obs_mode="estimate", filter="ukf", filter_options={"Q_scale": 1e300})


@pytest.mark.parametrize("n", [3, 64])  # a few rows (one float kernel per row) and one batched filter
def test_a_diverged_vector_env_says_so_warns_once_and_holds_the_last_estimate(n):
    env = NeedleSteeringVectorEnv(n, max_time=1.0, **BAD)
    _, info = env.reset(seed=0)
    assert info["filter_diverged"].tolist() == [False] * n
    with pytest.warns(FilterDivergedWarning, match=r"diverged in env\(s\) \[0, 1, 2"):
        for _ in range(2):  # Q x 1e300: the first update is still finite, the next prediction is not
            obs1, *_, info = env.step(np.zeros((n, 1), np.float32))
    assert info["filter_diverged"].dtype == bool and info["filter_diverged"].all()
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterDivergedWarning)  # once per env, not every step
        obs2, *_, info2 = env.step(np.zeros((n, 1), np.float32))
    np.testing.assert_array_equal(obs1[:, :3], obs2[:, :3])  # the documented choice: frozen at its last estimate
    assert info2["filter_diverged"].all()


def test_a_diverged_single_env_says_so_and_a_healthy_one_does_not():
    env = gym.make("NeedleSteering-v0", max_time=1.0, **BAD)
    env.reset(seed=0)
    with pytest.warns(FilterDivergedWarning):
        for _ in range(2):
            *_, info = env.step(np.zeros(1, np.float32))
    assert info["filter_diverged"] is True
    ok = gym.make("NeedleSteering-v0", max_time=1.0, obs_mode="estimate", filter="ukf")
    ok.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FilterDivergedWarning)
        for _ in range(5):
            *_, info = ok.step(np.zeros(1, np.float32))
    assert info["filter_diverged"] is False


def _fx2(x, u):
    """A user's model: the needle model at twice the nominal curvature (a module-level function: it pickles)."""
    return needle_models(kappa=2 / 122)[0](x, u)


def _hx2(x):
    return x[..., :1]


class _OwnModel:
    """A user's filter factory that brings its own model."""

    def __call__(self, *, fx, hx, x0, P0, Q, R, **options):
        return needle_gym.filters.make_filter("ukf", _fx2, _hx2, x0, P0, Q, R, **options)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copy_keeps_the_model_the_users_factory_brought(how):
    env = NeedleSteeringVectorEnv(2, obs_mode="estimate", filter=_OwnModel(), max_time=20.0)
    env.reset(seed=1)
    a = np.full((2, 1), 0.2, np.float32)
    for _ in range(5):
        env.step(a)
    twin = copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))
    for _ in range(200):
        o1, *_ = env.step(a)
        o2, *_ = twin.step(a)
    np.testing.assert_array_equal(o1, o2)


def test_a_copy_of_a_preset_env_still_runs_the_package_model():
    env = NeedleSteeringVectorEnv(2, obs_mode="estimate", filter="asvd-ukf", max_time=20.0)
    env.reset(seed=1)
    twin = pickle.loads(pickle.dumps(env))
    a = np.full((2, 1), 0.2, np.float32)
    for _ in range(50):
        o1, *_ = env.step(a)
        o2, *_ = twin.step(a)
    np.testing.assert_array_equal(o1, o2)
