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


@pytest.mark.parametrize("obs_mode", MODES)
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


def test_sb3_vec_env_follows_single_envs_and_trains():
    from stable_baselines3 import PPO

    from needle_gym.rl.vec_env import Target3DSB3VecEnv

    n, seed, horizon = 2, 21, 9
    venv = Target3DSB3VecEnv(n, scenario="obstacles", obs_mode="state", max_episode_steps=horizon)
    venv.seed(seed)
    obs = venv.reset()
    singles = [NeedleTarget3DEnv(scenario="obstacles", obs_mode="state", max_episode_steps=horizon)
               for _ in range(n)]
    sobs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(sobs))
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(25):
        a = _actions(rng, n)
        obs, r, done, infos = venv.step(a)
        for i, e in enumerate(singles):
            o, ri, te, tr, _ = e.step(a[i])
            assert ri == pytest.approx(r[i], rel=1e-6) and done[i] == (te or tr)
            if te or tr:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (tr and not te)
                o, _ = e.reset()
                ends += 1
            np.testing.assert_array_equal(obs[i], o)
    assert ends >= 2 * n
    PPO("MlpPolicy", venv, n_steps=16, batch_size=16, n_epochs=1, seed=0, device="cpu").learn(32)


def test_manual_has_gymnasium_sections_and_its_example_runs():
    import doctest

    import needle_gym.target3d.single as single

    doc = single.NeedleTarget3DEnv.__doc__
    for section in ["## Description", "## Action Space", "## Observation Space", "## Rewards", "## Starting State",
                    "## Episode End", "## Arguments", "## Vectorized environment", "## Version History"]:
        assert section in doc
    result = doctest.testmod(single, verbose=False)
    assert result.attempted >= 3 and result.failed == 0


def test_observation_names_match_the_spaces():
    from needle_gym.target3d.vector import observation_names

    for mode, n in (("state", 17), ("estimate", 22), ("measurement", 14)):
        env = NeedleTarget3DEnv(obs_mode=mode)
        assert len(observation_names(mode)) == env.observation_space.shape[0] == n
    assert len(observation_names("estimate", True)) == 24


def test_reset_observations_hold_the_prior_and_no_frame():
    """After a reset the estimate is the scenario's prior (the entry, heading +z, sds of start_std) and the
    measurement mode shows no frame yet (the entry point), in every env of a batch and after an autoreset."""
    from needle_gym.target3d.scenarios import get_scenario3d

    sc = get_scenario3d("open")
    venv = NeedleTarget3DVectorEnv(3, obs_mode="estimate", max_episode_steps=2)
    obs, info = venv.reset(seed=0)
    sd = np.array([sc.start_std[0], sc.start_std[1], 1e-4, *sc.start_std[2:]])
    np.testing.assert_allclose(info["estimate_sd"], np.tile(sd, (3, 1)), rtol=1e-12)
    np.testing.assert_array_equal(info["estimate"], 0.0)
    m = NeedleTarget3DVectorEnv(3, obs_mode="measurement", max_episode_steps=2)
    obs, info = m.reset(seed=0)
    for _ in range(3):  # the third step autoresets every env
        obs, *_, info = m.step(np.tile([0.3, 0.2], (3, 1)))
    np.testing.assert_allclose(obs[:, :2], -info["target"][:, :2], rtol=1e-6)
    assert np.all(obs[:, 2] == 0.0)  # no fresh frame
