"""The single env NeedleSteering-v0: API checks, determinism, errors, rendering, pickling."""

import doctest
import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import needle_gym
import needle_gym.envs.single
from needle_gym.plant.curvature import TissueLayers
from needle_gym.plant.ultrasound import Ultrasound

OBS_MODES = ["estimate", "measurement", "state"]


def rollout(env, seed, n=300, actions=None):
    obs, info = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(123)
    for _ in range(n):
        a = rng.uniform(-1, 1, 1).astype(np.float32) if actions is None else actions
        obs, r, term, trunc, info = env.step(a)
        out.append(np.concatenate([obs, [r], info["state"], [info["curvature"], info["noise_variance"]]]))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("scenario", needle_gym.list_scenarios())
@pytest.mark.parametrize("obs_mode", OBS_MODES)
def test_checkers_pass_without_warnings(scenario, obs_mode):
    env = gym.make("NeedleSteering-v0", scenario=scenario, obs_mode=obs_mode, max_time=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gym_check_env(env.unwrapped, skip_render_check=True)
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)


def test_same_seed_same_trajectory_bit_for_bit():
    for scenario in ["paper-table3", "outliers-dropouts", "breathing"]:
        a = rollout(gym.make("NeedleSteering-v0", scenario=scenario), seed=7)
        b = rollout(gym.make("NeedleSteering-v0", scenario=scenario), seed=7)
        c = rollout(gym.make("NeedleSteering-v0", scenario=scenario), seed=8)
        assert len(a) == len(b)
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
        assert not all(np.array_equal(x, y) for x, y in zip(a[1:], c[1:]))


def test_info_contents_and_units():
    env = gym.make("NeedleSteering-v0", scenario="paper-table1-5pct", obs_mode="state")
    obs, info = env.reset(seed=0)
    for key in ["state", "full_state", "curvature", "measurement", "noise_variance", "t", "x_ref"]:
        assert key in info
    assert info["state"].dtype == np.float64 and info["state"].shape == (3,)
    np.testing.assert_allclose(info["state"], needle_gym.plant.scenarios.PAPER_START)
    k = info["curvature"]
    obs, r, *_, info = env.step(np.zeros(1, np.float32))
    assert abs(info["curvature"] / needle_gym.K_NOMINAL - 1) <= 0.05 and info["curvature"] != k
    np.testing.assert_allclose(obs[:3], info["state"], rtol=1e-6)
    assert info["t"] == pytest.approx(0.05)
    assert r == pytest.approx(-info["state"][0] ** 2, rel=1e-12)


def test_actions_are_clipped_and_scaled():
    e1 = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state").unwrapped
    e2 = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state").unwrapped
    e1.reset(seed=0)
    e2.reset(seed=0)
    for _ in range(20):
        o1 = e1.step(np.array([7.0], np.float32))[0]
        o2 = e2.step(np.array([1.0], np.float32))[0]
    np.testing.assert_array_equal(o1, o2)
    # gamma moves by about u_max * t
    assert o1[2] - np.radians(15) == pytest.approx(0.5 * 1.0, rel=0.02)


@pytest.mark.parametrize("bad", [np.array([np.nan], np.float32), np.array([np.inf], np.float32), [0.1, 0.2]])
def test_bad_action_raises(bad):
    env = gym.make("NeedleSteering-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(bad)


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"scenario": "no-such"}, "scenario"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -1.0}, "dt"),
        ({"u_max": -1.0}, "u_max"),
        ({"obs_mode": "pixels"}, "obs_mode"),
        ({"reference": "zigzag"}, "reference"),
        ({"substeps": 0}, "substeps"),
        ({"render_mode": "rgb"}, "render_mode"),
    ],
)
def test_bad_arguments_raise_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make("NeedleSteering-v0", **kwargs)


def test_bad_uncertainty_values_raise():
    for k in (0.0, -0.01, np.nan):
        with pytest.raises(ValueError, match="kappa"):
            needle_gym.get_scenario("nominal").with_(kappa=k)
    with pytest.raises(ValueError, match="variance"):
        Ultrasound(-0.02)
    with pytest.raises(ValueError, match="variance"):
        Ultrasound(0.0)
    with pytest.raises(ValueError, match="dropout_prob"):
        Ultrasound(0.02, dropout_prob=1.5)
    with pytest.raises(ValueError, match="factors"):
        TissueLayers((0.0, 10.0), (1.0, -0.5))


def test_termination_is_charged_for_the_remaining_steps():
    env = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state").unwrapped
    env.reset(seed=0)
    k = 0
    term = False
    while not term:
        obs, r, term, trunc, info = env.step(np.ones(1, np.float32))
        k += 1
    assert abs(info["state"][2]) > np.radians(80)
    cfg = env.config
    assert r <= cfg.worst_reward * (cfg.max_steps - k) + 1e-9
    assert not trunc


def test_truncation_at_horizon():
    env = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state", max_time=2.0)
    env.reset(seed=0)
    flags = [env.step(np.zeros(1, np.float32))[3] for _ in range(40)]
    assert flags == [False] * 39 + [True]


def test_start_state_option():
    env = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state")
    obs, info = env.reset(seed=0, options={"start_state": [1.0, 0.0, 0.1]})
    np.testing.assert_allclose(info["state"], [1.0, 0.0, 0.1])
    with pytest.raises(ValueError, match="start_state"):
        env.reset(options={"start_state": [1.0, np.nan, 0.0]})
    # the option moves the truth only; a scenario's start moves the filter's prior too
    sc = needle_gym.get_scenario("nominal")
    _, info = gym.make("NeedleSteering-v0", scenario=sc).reset(seed=0, options={"start_state": [-5.0, 0.07, 0.26]})
    assert info["state"][0] == -5.0 and info["estimate"][0] == sc.start[0]
    _, info = gym.make("NeedleSteering-v0", scenario=sc.with_(start=(-5.0, 0.07, 0.26))).reset(seed=0)
    assert info["state"][0] == -5.0 and info["estimate"][0] == -5.0


def test_measurement_statistics_follow_the_scenario():
    env = gym.make("NeedleSteering-v0", scenario="outliers-dropouts", max_time=1000.0).unwrapped
    env.reset(seed=1)
    ys, xs = [], []
    for _ in range(20000):
        obs, r, term, trunc, info = env.step(np.zeros(1, np.float32))
        ys.append(info["measurement"] if info["measurement_fresh"] else np.nan)  # a dropped frame: the last held
        xs.append(info["state"][0])
        if term or trunc:
            env.reset()
    ys, xs = np.array(ys), np.array(xs)
    dropped = np.isnan(ys)
    assert abs(dropped.mean() - 0.10) < 0.01
    e = (ys - xs)[~dropped]
    outlier = np.abs(e) > 1.8
    assert abs(outlier.mean() - 0.05) < 0.01
    assert np.var(e[~outlier]) == pytest.approx(0.16, rel=0.05)


def test_layers_change_curvature_at_depth():
    env = gym.make("NeedleSteering-v0", scenario="tissue-layers", obs_mode="state").unwrapped
    env.reset(seed=0)
    seen = {}
    for _ in range(1800):
        *_, info = env.step(np.zeros(1, np.float32))
        seen[round(info["curvature"] / needle_gym.K_NOMINAL, 6)] = info["full_state"][2]
    assert set(seen) == {1.0, 1.5, 0.8}


def test_render_rgb_array():
    env = gym.make("NeedleSteering-v0", scenario="nominal", render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(100):
        env.step(np.full(1, 0.2, np.float32))
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    blue = (img[..., 2] > 150) & (img[..., 0] < 80)
    assert blue.sum() > 50


def test_env_pickles_mid_episode():
    env = gym.make("NeedleSteering-v0", scenario="outliers-dropouts").unwrapped
    env.reset(seed=3)
    for _ in range(10):
        env.step(np.full(1, 0.1, np.float32))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(300):  # crosses a draw block
        a = env.step(np.full(1, 0.1, np.float32))
        b = clone.step(np.full(1, 0.1, np.float32))
        np.testing.assert_array_equal(a[0], b[0])
        assert a[1] == b[1]


def test_async_vector_env_of_single_envs_runs():
    envs = gym.make_vec("NeedleSteering-v0", num_envs=2, vectorization_mode="async", scenario="nominal",
                        obs_mode="state")
    obs, _ = envs.reset(seed=0)
    obs2, *_ = envs.step(np.zeros((2, 1), np.float32))
    envs.close()
    assert obs2.shape == (2, 6)


def test_docstring_sections_and_example():
    doc = needle_gym.envs.single.NeedleSteeringEnv.__doc__
    for section in ["## Description", "## Action Space", "## Observation Space", "## Rewards", "## Starting State",
                    "## Episode End", "## Arguments", "## Vectorized environment", "## Version History"]:
        assert section in doc
    result = doctest.testmod(needle_gym.envs.single, verbose=False)
    assert result.attempted >= 4 and result.failed == 0


def test_list_scenarios_and_describe():
    names = needle_gym.list_scenarios()
    for n in ["nominal", "paper-table1-2pct", "paper-table1-5pct", "paper-table2-5pct", "paper-table2-10pct",
              "paper-table3", "paper-table4", "breathing", "tissue-layers", "outliers-dropouts"]:
        assert n in names
    text = needle_gym.get_scenario("paper-table3").describe()
    assert "[assumed]" in text and "[paper]" in text


@pytest.mark.parametrize("name", ["regulate", "step", "sinusoid"])
def test_reference_fast_path_matches_array_path(name):
    from needle_gym.controllers.references import make_reference

    ref = make_reference(name)
    for t in [0.0, 3.3, 39.99, 40.0, 77.7, 1e6]:
        full = ref(np.array([t]))[0]
        np.testing.assert_allclose(ref.at(t), full[:2], atol=1e-9)


def test_estimate_mode_is_the_default_and_matches_info():
    env = gym.make("NeedleSteering-v0")
    obs, info = env.reset(seed=0)
    assert env.unwrapped.obs_mode == "estimate"
    for _ in range(50):
        obs, r, term, trunc, info = env.step(np.full(1, 0.1, np.float32))
    np.testing.assert_allclose(obs[:3], info["estimate"], rtol=1e-6)
    assert info["estimate_cov"].shape == (3, 3)
    assert abs(info["estimate"][0] - info["state"][0]) < 0.2  # the filter tracks x (measurement sd 0.14 mm)
    errs = []
    for _ in range(300):
        obs, r, term, trunc, info = env.step(np.full(1, 0.1, np.float32))
        errs.append(abs(info["estimate"][0] - info["state"][0]))
    # it filters: about 0.011 mm against the raw frames' 0.115 mm (a "filter" passing the frame on would fail)
    assert np.mean(errs) < 0.04


def test_single_env_estimate_row_clips_like_the_array_observation():
    est = gym.make("NeedleSteering-v0").unwrapped.estimator
    for x in ([-2.0, 0.1, 0.2], [2e3, -4.0, 3.5], [-5e3, 4.0, -3.5], [np.nan, 0.0, 0.0]):
        est.filter.x = np.array([x])
        np.testing.assert_array_equal(est.observation_row(False), est.observation(False)[0])


@pytest.mark.parametrize("filter_name", ["ukf", "svd-ukf", "aukf", "asvd-ukf", "ekf"])
def test_estimate_mode_with_every_preset_and_cov(filter_name):
    env = gym.make("NeedleSteering-v0", filter=filter_name, include_cov=True, max_time=5.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(env, warn=True)
    obs, info = env.reset(seed=1)
    assert obs.shape == (9,)
    np.testing.assert_allclose(obs[3:6], np.sqrt(np.diag(info["estimate_cov"])), rtol=1e-6)


def test_filter_is_told_only_nominal_curvature_and_variance():
    """Two scenarios that differ only in the TRUE curvature and noise give the same filter: fed the same
    frames and inputs, their estimates agree exactly."""
    from needle_gym.estimation.estimator import make_env_estimator
    from needle_gym.plant.step import PlantConfig

    a = make_env_estimator("asvd-ukf", PlantConfig(scenario="paper-table3"), 4)
    b = make_env_estimator("asvd-ukf", PlantConfig(scenario="nominal"), 4)
    rng = np.random.default_rng(0)
    for est in (a, b):
        est.reset_rows(np.arange(4))
    for _ in range(100):
        y, u = rng.normal(-3, 0.2, 4), rng.uniform(-0.5, 0.5, 4)
        a.step(y, u)
        b.step(y, u)
    np.testing.assert_array_equal(a.x, b.x)
    c = make_env_estimator("asvd-ukf", PlantConfig(scenario="breathing"), 4)  # nominal R = 0.16, not 0.02
    assert c.filter.R[0, 0, 0] == pytest.approx(0.16) and a.filter.R[0, 0, 0] != c.filter.R[0, 0, 0]


def test_bad_filter_name_raises():
    with pytest.raises(ValueError, match="filter"):
        gym.make("NeedleSteering-v0", filter="kalman9000")


def test_bias_and_variance_deviation_and_breathing():
    sc = needle_gym.get_scenario("nominal").with_(
        name="biased", noise=Ultrasound(0.04, bias=0.5, variance_deviation=0.5, breathing_amplitude=0.5))
    env = gym.make("NeedleSteering-v0", scenario=sc, obs_mode="measurement", max_time=500.0).unwrapped
    env.reset(seed=2)
    e, var = [], []
    for _ in range(8000):
        *_, term, trunc, info = env.step(np.zeros(1, np.float32))
        e.append(info["measurement"] - info["state"][0])
        var.append(info["noise_variance"])
        if term or trunc:
            env.reset()
    e, var = np.array(e), np.array(var)
    assert np.mean(e) == pytest.approx(0.5, abs=0.01)
    assert np.mean(var) == pytest.approx(0.04, rel=0.02)  # zero-mean deviations: the mean variance is R
    assert var.min() >= 0.04 * 0.5 * 0.5 - 1e-12 and var.max() <= 0.04 * 1.5 * 1.5 + 1e-12
    assert np.var(e) == pytest.approx(np.mean(var), rel=0.06)
