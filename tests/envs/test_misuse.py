"""Misuse gets an error that names the argument, the value and what is allowed (issue 13, items 5 and 6).

Each case was silently accepted or failed with a message that did not name the problem (an internal function's
name, ``unhashable type: 'dict'``, a numpy broadcast or reshape error, ``AttributeError: _history``)."""

from __future__ import annotations

import dataclasses
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec

import needle_gym
from needle_gym import NeedleSteeringEnv, NeedleSteeringVectorEnv, get_scenario
from needle_gym.plant import scenarios
from needle_gym.rl.vec_env import NeedleSB3VecEnv

_STATE = dict(scenario="nominal", obs_mode="state", max_time=1.0)


# -- item 5: messages that name the problem ---------------------------------------------------------------------
@pytest.mark.parametrize("make", [lambda **kw: gym.make("NeedleSteering-v0", **kw),
                                  lambda **kw: NeedleSteeringVectorEnv(2, **kw),
                                  lambda **kw: NeedleSB3VecEnv(2, **kw)])
def test_unknown_keyword_is_named_with_the_valid_ones(make):
    with pytest.raises(TypeError) as e:
        make(foo=1, obs_mod="state")
    msg = str(e.value)
    assert "'foo'" in msg and "did you mean 'obs_mode'" in msg
    assert "configure_env" not in msg  # not the internal function's name
    for valid in ("scenario", "obs_mode", "u_max", "filter", "estimate_curvature"):
        assert valid in msg


def test_vector_env_lists_its_own_keywords_too():
    with pytest.raises(TypeError, match="num_envs.*autoreset_mode.*max_episode_steps.*render_envs.*scenario"):
        NeedleSteeringVectorEnv(2, foo=1)


def test_scenario_dict_from_the_spec_json_round_trips_every_preset():
    """EnvSpec.to_json() writes a Scenario as a dict of its fields (curvature and noise as dicts of theirs):
    scenario_from_arg gives back the same Scenario, and gym.make of the decoded spec runs the same episode."""
    for name in needle_gym.list_scenarios():
        s = get_scenario(name)
        d = json.loads(json.dumps(dataclasses.asdict(s)))  # what to_json / from_json hand back
        assert scenarios.scenario_from_arg(d) == s, name
    # a changed preset keeps its change (and its curvature model's class from the preset of that name)
    s = get_scenario("outliers-dropouts").with_(horizon=7.0)
    assert scenarios.scenario_from_arg(json.loads(json.dumps(dataclasses.asdict(s)))) == s
    env = gym.make("NeedleSteering-v0", scenario=s, obs_mode="state")
    spec = EnvSpec.from_json(env.spec.to_json())
    assert isinstance(spec.kwargs["scenario"], dict)
    env2 = gym.make(spec)
    assert env2.unwrapped.scenario == s
    a = env.reset(seed=3)[0], env.step(np.full(1, 0.2, np.float32))[0]
    b = env2.reset(seed=3)[0], env2.step(np.full(1, 0.2, np.float32))[0]
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad, exc, words", [
    ({"name": "nominal", "horizn": 5.0}, ValueError, ["'horizn'", "horizon"]),
    ({"name": "mine", "curvature": {"percent": 5.0}, "description": "x"}, ValueError,
     ["ConstantOffset", "PerStep", "'type'"]),
    ({"name": "nominal", "curvature": {"type": "Wobble"}}, ValueError, ["Wobble", "TissueLayers"]),
    ({"name": "nominal", "noise": {"varianse": 0.1}}, ValueError, ["'varianse'", "variance"]),
    ({"kappa": 0.01}, ValueError, ["'name'", "'description'"]),
    (3, TypeError, ["scenario=3", "list_scenarios", "Scenario", "dict"]),
    (["nominal"], TypeError, ["scenario=['nominal']", "dict"]),
])
def test_bad_scenario_values_are_named(bad, exc, words):
    with pytest.raises(exc) as e:
        gym.make("NeedleSteering-v0", scenario=bad)
    for w in words:
        assert w in str(e.value)
    assert "unhashable" not in str(e.value)


def test_a_scenario_dict_may_name_its_curvature_model():
    s = scenarios.scenario_from_arg({"name": "mine", "description": "per-step 3 %", "curvature": {"type": "PerStep",
                                                                                       "percent": 3.0}})
    assert s.curvature == needle_gym.plant.curvature.PerStep(3.0) and s.noise == get_scenario("nominal").noise


def test_wrong_start_state_is_named():
    venv = NeedleSteeringVectorEnv(3, **_STATE)
    for bad in ([1.0, 0.0], np.zeros((2, 3)), np.zeros((3, 2))):
        with pytest.raises(ValueError, match=r"start_state.*\(3, 3\).*got shape"):
            venv.reset(options={"start_state": bad})
    sb3 = NeedleSB3VecEnv(3, **_STATE)
    with pytest.raises(ValueError, match="start_state.*3 finite numbers.*got shape"):
        sb3.set_options({"start_state": [1.0, 0.0]})  # checked when set (it was at the next reset)
    venv.reset(options={"start_state": np.arange(9.0).reshape(3, 3) / 10})  # one per env: allowed
    np.testing.assert_allclose(venv._info()["state"][:, 0], [0.0, 0.3, 0.6])


def test_sb3_step_with_a_wrong_shape_is_named():
    venv = NeedleSB3VecEnv(2, **_STATE)
    venv.reset()
    with pytest.raises(ValueError, match=r"shape \(2, 1\) or \(2,\).*got shape \(2, 2\)"):
        venv.step(np.zeros((2, 2), np.float32))


@pytest.mark.parametrize("make", [lambda: NeedleSteeringEnv(render_mode="rgb_array", **_STATE),
                                  lambda: NeedleSteeringVectorEnv(2, render_mode="rgb_array", **_STATE),
                                  lambda: NeedleSB3VecEnv(2, render_mode="rgb_array", **_STATE)])
def test_render_before_reset_says_so(make):
    with pytest.raises(RuntimeError, match=r"reset\(\) before render\(\)"):
        make().render()


# -- item 6: silently accepted before -------------------------------------------------------------------------
_BAD_ACTIONS = ["0.3", np.array(["0.3"]), 0.3 + 0.1j, np.array([0.3 + 0j]), True, np.array([False]), None]


@pytest.mark.parametrize("action", _BAD_ACTIONS, ids=repr)
def test_single_env_refuses_non_real_actions(action):
    env = gym.make("NeedleSteering-v0", **_STATE)
    env.reset(seed=0)
    with pytest.raises(TypeError, match=r"action must be a real number in \[-1, 1\].*got action="):
        env.step(action)


@pytest.mark.parametrize("action", ["0.3", 0.3 + 0.1j, True], ids=repr)
def test_vector_and_sb3_envs_refuse_non_real_actions(action):
    venv = NeedleSteeringVectorEnv(2, **_STATE)
    venv.reset(seed=0)
    with pytest.raises(TypeError, match="actions must be a real number"):
        venv.step(np.full((2, 1), action))
    sb3 = NeedleSB3VecEnv(2, **_STATE)
    sb3.reset()
    with pytest.raises(TypeError, match="actions must be a real number"):
        sb3.step(np.full((2, 1), action))


def test_real_actions_still_step_alike():
    """ints, Python floats, lists and float32/float64 arrays are the same action."""
    obs = []
    for a in (np.array([1.0], np.float32), 1, 1.0, [1.0], np.array([1.0]), np.int64(1)):
        env = NeedleSteeringEnv(**_STATE)
        env.reset(seed=0)
        obs.append(env.step(a)[0])
    for o in obs[1:]:
        np.testing.assert_array_equal(o, obs[0])


@pytest.mark.parametrize("options, exc, words", [
    ({"start_stat": [0.0, 0.0, 0.0]}, ValueError, ["'start_stat'", "start_state"]),
    ({"seed": 3}, ValueError, ["'seed'", "start_state"]),
    ([("start_state", [0.0, 0.0, 0.0])], TypeError, ["options must be None or a dict", "list"]),
    ("start_state", TypeError, ["options must be None or a dict", "str"]),
])
def test_bad_reset_options_are_named(options, exc, words):
    for env in (NeedleSteeringEnv(**_STATE), NeedleSteeringVectorEnv(2, **_STATE)):
        with pytest.raises(exc) as e:
            env.reset(seed=0, options=options)
        for w in words:
            assert w in str(e.value)


def test_partial_reset_mask_resets_only_those_envs():
    """Gymnasium's reset_mask (a reset option the vector env ignored, resetting every env): only env 1 restarts;
    the others go on, and env 1 then follows what a single env seeded 6 does after a reset() without seed."""
    venv = NeedleSteeringVectorEnv(3, scenario="paper-table3", obs_mode="state")
    single = NeedleSteeringEnv(scenario="paper-table3", obs_mode="state")
    venv.reset(seed=5)
    single.reset(seed=6)
    for _ in range(4):
        venv.step(np.full((3, 1), 0.3))
        single.step(np.full(1, 0.3))
    obs, info = venv.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_allclose(info["t"], [0.2, 0.0, 0.2])
    ref = single.reset()[0]
    np.testing.assert_allclose(obs[1], ref, rtol=1e-6)
    for _ in range(3):
        obs = venv.step(np.full((3, 1), -0.4))[0]
        ref = single.step(np.full(1, -0.4))[0]
    np.testing.assert_allclose(obs[1], ref, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="reset_mask.*bool array of shape"):
        venv.reset(options={"reset_mask": [1, 0, 0]})
    with pytest.raises(ValueError, match="reset_mask.*at least one"):
        venv.reset(options={"reset_mask": np.zeros(3, dtype=bool)})
    # with a seed, as SyncVectorEnv: the reset envs only, env i with seed + i (env 2 goes on)
    obs, info = venv.reset(seed=1, options={"reset_mask": np.array([True, False, False])})
    np.testing.assert_array_equal(obs[0], single.reset(seed=1)[0])
    np.testing.assert_allclose(info["t"], [0.0, 0.15, 0.35])
    info = venv.step(np.full((3, 1), 0.2))[4]
    assert info["curvature"][0] == single.step(np.full(1, 0.2))[4]["curvature"]  # the run's k': from seed 1


@pytest.mark.parametrize("kwargs, words", [
    ({"obs_mode": "state", "filter": "ekf"}, ["filter='ekf'", "obs_mode='estimate'", "obs_mode='state'"]),
    ({"obs_mode": "state", "include_cov": True}, ["include_cov=True", "obs_mode='state'"]),
    ({"obs_mode": "measurement", "filter_options": {"alpha": 1.0}}, ["filter_options=", "obs_mode='measurement'"]),
    ({"include_cov": "yes"}, ["include_cov must be True or False", "'yes'"]),
])
def test_filter_settings_without_the_filter_are_refused(kwargs, words):
    with pytest.raises(ValueError) as e:
        gym.make("NeedleSteering-v0", **kwargs)
    for w in words:
        assert w in str(e.value)
    gym.make("NeedleSteering-v0", obs_mode="state", include_cov=False)  # the default, said out loud: fine


@pytest.mark.parametrize("curv", [False, True])
@pytest.mark.parametrize("name, value, what", [
    ("P0_scale", 0.0, "> 0"), ("P0_scale", -1.0, "> 0"), ("P0_scale", True, "> 0"), ("Q_scale", "x", ">= 0"),
    ("Q_scale", True, ">= 0"), ("Q_scale", np.nan, ">= 0"), ("Q_scale", -0.5, ">= 0"),
])
def test_the_filter_scales_are_checked_by_name(name, value, what, curv):
    # a zero P0 cannot be factored (the filter would freeze at its prior for the whole episode); a bool is no scale
    with pytest.raises(ValueError, match=f"filter option {name} must be a finite number {what}, got {name}="):
        gym.make("NeedleSteering-v0", filter="ukf", filter_options={name: value}, estimate_curvature=curv)
    gym.make("NeedleSteering-v0", filter="ukf", filter_options={"Q_scale": 0, "P0_scale": 2}, estimate_curvature=curv)


@pytest.mark.parametrize("n", [True, False, "2", 2.5, 0])
def test_num_envs_must_be_a_positive_integer(n):
    with pytest.raises(ValueError, match=f"num_envs must be an integer >= 1, got num_envs={n!r}"):
        NeedleSteeringVectorEnv(n, **_STATE)
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec("NeedleSteering-v0", num_envs=n, vectorization_mode="vector_entry_point", **_STATE)
