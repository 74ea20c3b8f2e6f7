"""NeedleTarget3D-v0: the Gymnasium and SB3 checkers on every scenario and observation mode, the vector env
against single envs bit for bit across autoresets, and the errors of bad input."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import needle_gym  # noqa: F401  (registers the envs)
from needle_gym.target3d.scenarios import list_scenarios3d
from needle_gym.target3d.single import NeedleTarget3DEnv
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

MODES = ("state", "estimate", "measurement")


@pytest.mark.parametrize("scenario", list_scenarios3d())
@pytest.mark.parametrize("obs_mode", MODES)
def test_checkers_pass(scenario, obs_mode):
    env = NeedleTarget3DEnv(scenario=scenario, obs_mode=obs_mode)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker's warning is a failure here
        gym_check_env(env, skip_render_check=True)
    sb3_check_env(NeedleTarget3DEnv(scenario=scenario, obs_mode=obs_mode), warn=False)


def test_curvature_state_observation_and_make():
    env = gym.make("NeedleTarget3D-v0", obs_mode="estimate", estimate_curvature=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == (24,) and info["estimate"].shape == (7,) and env.observation_space.contains(obs)
    venv = gym.make_vec("NeedleTarget3D-v0", num_envs=3)
    assert isinstance(venv.unwrapped, NeedleTarget3DVectorEnv) and venv.num_envs == 3


def _actions(rng, n):
    return np.stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n)], axis=1).astype(np.float32)


@pytest.mark.parametrize("obs_mode", ["state", "estimate"])
def test_vector_env_equals_single_envs_across_autoresets(obs_mode):
    n, seed, steps, horizon = 3, 11, 70, 25
    kw = dict(scenario="outliers-dropouts", obs_mode=obs_mode, max_episode_steps=horizon)
    venv = NeedleTarget3DVectorEnv(n, **kw)
    rng = np.random.default_rng(0)
    acts = [_actions(rng, n) for _ in range(steps)]
    vobs, vinfo = venv.reset(seed=seed)
    singles = [NeedleTarget3DEnv(**kw) for _ in range(n)]
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(vobs, np.stack(sobs))
    done = np.zeros(n, dtype=bool)
    resets = 0
    for a in acts:
        vobs, vr, vte, vtr, vinfo = venv.step(a)
        for i, e in enumerate(singles):
            if done[i]:  # next-step autoreset: the vector env resets env i now, reward 0
                o, _ = e.reset()
                r, te, tr, state = 0.0, False, False, None
                resets += 1
            else:
                o, r, te, tr, info = e.step(a[i])
                state = info["state"]
            np.testing.assert_array_equal(vobs[i], o)
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr)
            if state is not None:
                np.testing.assert_array_equal(vinfo["state"][i], state)
        done = vte | vtr
    assert resets >= 2 * n


@pytest.mark.parametrize("kwargs, match", [
    (dict(scenario="nope"), "scenario must be"),
    (dict(obs_mode="pixels"), "obs_mode must be one of"),
    (dict(filter="kalman"), "filter must be one of"),
    (dict(u_max=-1.0), "u_max must be"),
    (dict(dt=True), "dt must be"),
    (dict(obs_mode="state", estimate_curvature=True), "estimate_curvature=True needs"),
    (dict(max_episode_steps=0), "max_episode_steps must be"),
])
def test_bad_arguments_are_named(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        NeedleTarget3DEnv(**kwargs)


def test_bad_actions_are_named():
    env = NeedleTarget3DEnv(obs_mode="state")
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))
    env.reset(seed=0)
    for bad in (np.zeros(3), np.array([np.nan, 0.0])):
        with pytest.raises(ValueError, match="action must be 2 finite numbers"):
            env.step(bad)
    venv = NeedleTarget3DVectorEnv(2, obs_mode="state")
    venv.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2, 2\)"):
        venv.step(np.zeros((3, 2)))


def test_a_diverged_filter_is_visible():
    from needle_gym.filters import make_filter

    def nan_model(fx, hx, x0, P0, Q, R):  # a model that fails: every predicted point NaN
        return make_filter("ukf", lambda X, u: fx(X, u) * np.nan, hx, x0, P0, Q, R, on_failure="mark")

    env = NeedleTarget3DEnv(obs_mode="estimate", filter=nan_model)
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="diverged"):
        obs, *_, info = env.step(np.array([0.0, 1.0]))
    assert info["filter_diverged"] is True and env.observation_space.contains(obs)
