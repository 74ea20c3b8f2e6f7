"""``PolicyController.from_sb3``: an SB3 model trained elsewhere, without the project's ``.json`` (issue 13, item 7).

The reference is independent of the controller: the env's own observation, normalised by hand with the
VecNormalize statistics, fed to ``model.predict``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

import needle_gym  # noqa: F401  (registers the env)
from needle_gym.controllers.policy import PolicyController

KW = dict(scenario="paper-table3", obs_mode="state", u_max=0.3, max_time=3.0)


@pytest.fixture(scope="module")
def model_and_stats():
    env = gym.make("NeedleSteering-v0", **KW)
    model = PPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=64, device="cpu")
    vn = VecNormalize(DummyVecEnv([lambda: gym.make("NeedleSteering-v0", **KW)]), clip_obs=3.0)
    vn.obs_rms.mean = np.array([-2.0, 0.05, 0.2, 0.0, 0.0, 0.1])
    vn.obs_rms.var = np.array([4.0, 0.01, 0.04, 1.0, 1.0, 0.25])
    return model, vn


@pytest.mark.parametrize("k", [1, 3])
@pytest.mark.parametrize("stats_as", ["object", "path"])
def test_it_acts_as_the_model_on_the_envs_own_observations(model_and_stats, tmp_path, k, stats_as):
    model, vn = model_and_stats
    stats = vn
    if stats_as == "path":
        stats = str(tmp_path / "vecnormalize.pkl")
        vn.save(stats)
    ctrl = PolicyController.from_sb3(model, obs_mode="state", u_max=0.3, action_repeat=k, vecnormalize=stats)
    assert ctrl.u_max == 0.3 and ctrl.action_repeat == k and not ctrl.uses_observations
    env = gym.make("NeedleSteering-v0", **KW)
    obs, info = env.reset(seed=2)
    ctrl.reset(1)
    a_held = None
    for step in range(12):
        u = ctrl(info["state"][None], np.array([info["t"]]))
        if step % k == 0:  # a decision: the model on the hand-normalised env observation
            x = np.clip((obs - vn.obs_rms.mean) / np.sqrt(vn.obs_rms.var + vn.epsilon), -3.0, 3.0)
            a_held = float(np.clip(model.predict(x.astype(np.float32)[None], deterministic=True)[0], -1, 1).ravel()[0])
        assert u.shape == (1,) and u[0] == pytest.approx(0.3 * a_held, rel=1e-5, abs=1e-7)
        obs, _, _, _, info = env.step(np.array([u[0] / 0.3], dtype=np.float32))


def test_settings_that_disagree_with_the_model_are_named(model_and_stats):
    model, _ = model_and_stats
    cases = [
        (dict(obs_mode="measurement", u_max=0.3), "observation shape"),
        (dict(obs_mode="state", u_max=0.3, history=2), "history=2"),
        (dict(obs_mode="pixels", u_max=0.3), "obs_mode"),
        (dict(obs_mode="state", u_max=0.0), "u_max must be the rotation speed > 0"),
        (dict(obs_mode="state", u_max=0.3, action_repeat=0), "action_repeat"),
        (dict(obs_mode="state", u_max=0.3, include_cov=True), "include_cov"),
        (dict(obs_mode="state", u_max=0.3, vecnormalize="/no/such.pkl"), "no such file"),
        (dict(obs_mode="state", u_max=0.3, vecnormalize=3), "VecNormalize"),
    ]
    for kwargs, words in cases:
        with pytest.raises(ValueError, match=words):
            PolicyController.from_sb3(model, **kwargs)
    with pytest.raises(ValueError, match="stable-baselines3 model"):
        PolicyController.from_sb3(object(), obs_mode="state", u_max=0.3)


def test_load_without_the_json_names_it_and_points_to_from_sb3(model_and_stats, tmp_path):
    model, _ = model_and_stats
    model.save(tmp_path / "zoo_model.zip")
    with pytest.raises(ValueError) as e:
        PolicyController.load(str(tmp_path / "zoo_model.zip"))
    assert str(tmp_path / "zoo_model.json") in str(e.value) and "PolicyController.from_sb3" in str(e.value)


def test_by_default_the_model_decides_every_control_period(model_and_stats):
    """Without ``action_repeat`` (SB3's own default: one action per env step) each call is a decision."""
    model, _ = model_and_stats
    ctrl = PolicyController.from_sb3(model, obs_mode="state", u_max=0.3)
    env = gym.make("NeedleSteering-v0", **KW)
    obs, info = env.reset(seed=5)
    ctrl.reset(1)
    for _ in range(3):
        u = ctrl(info["state"][None], np.array([info["t"]]))
        a = float(np.clip(model.predict(obs.astype(np.float32)[None], deterministic=True)[0], -1, 1).ravel()[0])
        assert u[0] == pytest.approx(0.3 * a, rel=1e-5, abs=1e-7)
        obs, _, _, _, info = env.step(np.array([u[0] / 0.3], dtype=np.float32))


def test_a_model_without_torch_weights_has_no_digest_and_its_repr_says_none():
    class Gain:
        """A duck-typed model: a fixed linear law, no ``policy.state_dict``."""
        observation_space = gym.spaces.Box(-np.inf, np.inf, (6,), dtype=np.float32)

        def predict(self, obs, deterministic=True):
            return np.clip(-0.5 * obs[:, :1], -1, 1), None

    meta = dict(algo="PPO", env_kwargs=dict(obs_mode="state", u_max=0.3))
    ctrl = PolicyController(Gain(), meta)
    assert ctrl.weights_digest() is None and ctrl.weights_digest() is None  # computed once, then kept
    assert "weights=" not in repr(ctrl)
    u = ctrl(np.array([[-2.0, 0.0, 0.0]]), np.array([0.0]))
    assert u[0] == pytest.approx(0.3 * 1.0)  # -0.5 x (-2 mm), at the bound


def test_a_model_whose_policy_is_not_a_named_policy_is_refused_by_the_data_format(model_and_stats, tmp_path):
    from needle_gym.controllers.policy_data import save_network

    model, _ = model_and_stats
    named = type(model.policy)
    model.policy.__class__ = type("Custom", (named,), {})  # a user's subclass: the data format cannot rebuild it
    try:
        with pytest.raises(ValueError, match="policy Custom is not one of PPO's named policies"):
            save_network(str(tmp_path / "p"), model)
    finally:
        model.policy.__class__ = named
    assert save_network(str(tmp_path / "p"), model)["policy"] == "MlpPolicy"


@pytest.mark.parametrize("include_cov", [False, True])
def test_a_policy_on_the_curvature_state_acts_on_the_envs_kappa_hat(include_cov):
    """A policy trained on a filter with the curvature as a state (the recommended stack's estimate) sees kappa_hat
    (and its sd): it acts on the env's observations, whose layout it takes from the env settings, and refuses
    states (B, 3), which cannot carry kappa_hat."""
    kw = dict(obs_mode="estimate", filter="robust-ukf", estimate_curvature=True, include_cov=include_cov)
    env = gym.make("NeedleSteering-v0", scenario="curvature-unknown", max_time=2.0, **kw)
    model = PPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=64, device="cpu")
    pol = PolicyController.from_sb3(model, obs_mode="estimate", u_max=0.5, include_cov=include_cov,
                                    env_kwargs=dict(filter="robust-ukf", estimate_curvature=True))
    assert pol.uses_observations and pol.names[3] == "kappa_hat"
    assert pol.names == tuple(env.unwrapped.observation_names)
    obs, info = env.reset(seed=3)
    assert obs[3] == pytest.approx(info["curvature_estimate"], rel=1e-6)
    want, _ = model.predict(obs[None], deterministic=True)
    np.testing.assert_allclose(pol.act(obs[None]), np.clip(want.reshape(1), -1, 1), rtol=1e-6)
    with pytest.raises(ValueError, match="estimate_curvature cannot act on states"):
        pol(np.zeros((1, 3)), 0.0)
