"""``NeedleSB3VecEnv`` meets the VecEnv contract stable-baselines3's own tests check (issue 13, item 9).

Upstream: DLR-RM/stable-baselines3, ``tests/test_vec_envs.py`` (and two other files named below) at commit
e05d2dbe6eda0acd0ef2e316e3e4065677add3eb (the mirror's newest, version.txt 2.9.0a4; the mirror has no tag for the
installed 2.9.2, whose ``stable_baselines3/common/vec_env/`` equals this commit's but for one type annotation). Our
own code after:

=====================================================================  ==============================================
ours                                                                   upstream ``tests/test_vec_envs.py::``
                                                                       (or another ``tests/`` file)
=====================================================================  ==============================================
test_render_and_images_as_sb3_expects                                  test_vecenv_custom_calls (render, its warning)
test_env_method_reset_resets_only_those_envs                           test_vecenv_custom_calls (env_method indices)
test_env_method_reset_through_the_history_wrapper_restarts_the_stack   (ours: the history VecEnvWrapper)
test_reset_with_a_seed_for_some_envs_names_the_alternative             (ours: the deliberate difference below)
test_wrapper_attr_calls_and_per_index_set_attr                         test_vecenv_custom_calls (set_wrapper_attr,
                                                                       get_attr / set_attr per index)
test_get_attr_gives_the_per_env_spaces                                 test_vecenv_single_space
test_set_attr_then_get_attr_round_trips_or_says_why_not                test_vecenv_custom_calls (set_attr, get_attr)
test_reset_infos_per_env                                               (DummyVecEnv.reset_infos, SB3 >= 2.0)
test_set_options_apply_at_the_next_reset_only                          test_vecenv_custom_calls (set_options)
test_terminal_observation                                              test_vecenv_terminal_obs
test_vec_deterministic                                                 test_vec_deterministic
test_vec_seeding                                                       test_vec_seeding
test_check_nan                                                         test_vec_check_nan.py::test_check_nan
test_vec_env_is_wrapped_and_vec_monitor                                test_vec_env_is_wrapped, test_vec_monitor.py::
                                                                       test_vec_monitor
=====================================================================  ==============================================

Every check runs on the batched adapter and, as the control, on a ``DummyVecEnv`` of single envs, and the two
must give the same answers (the same numbers, to float32 rounding). The one deliberate difference: a per-index
``set_attr`` of an arbitrary attribute, or ``env_method("reset", seed=...)`` on a subset, cannot change one row of
one batch, so the adapter raises a ``ValueError`` naming the alternative where ``DummyVecEnv`` sets it.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.common.vec_env.base_vec_env import tile_images

import needle_gym  # noqa: F401  (registers the env)
from needle_gym.rl.vec_env import NeedleSB3VecEnv, make_sb3_vec_env

N = 3
KW = dict(scenario="wide-start", obs_mode="state", render_mode="rgb_array", max_time=0.5)  # 10 periods per episode
KINDS = ("adapter", "dummy")
ACTIONS = np.array([[0.8], [-0.5], [0.1]], dtype=np.float32)


def make(kind: str, **wrap):
    if kind == "adapter":
        base = NeedleSB3VecEnv(N, **KW)
    else:
        base = DummyVecEnv([lambda: gym.make("NeedleSteering-v0", **KW) for _ in range(N)])
    return make_sb3_vec_env(venv=base, **wrap) if wrap else base


def both(**wrap):
    return {kind: make(kind, **wrap) for kind in KINDS}


def test_render_and_images_as_sb3_expects():
    out = {}
    for kind, v in both().items():
        v.seed(0)
        v.reset()
        for _ in range(4):
            v.step(ACTIONS)
        explicit = v.render(mode="rgb_array")
        implicit = v.render()
        assert np.array_equal(explicit, implicit), kind
        with pytest.warns(UserWarning):
            assert v.render(mode="something_else") is None
        images = v.get_images()
        assert len(images) == N and all(isinstance(im, np.ndarray) and im.shape[2] == 3 for im in images), kind
        assert not np.array_equal(images[0], images[2])  # each env's own path
        assert np.array_equal(implicit, tile_images(images))
        per_index = v.env_method("render", indices=[2, 0])
        assert np.array_equal(per_index[0], images[2]) and np.array_equal(per_index[1], images[0])
        for _ in range(8):  # past the autoreset at the 10th period: each image is the new episode's path
            v.step(ACTIONS)
        out[kind] = images + v.get_images()
    for a, b in zip(out["adapter"], out["dummy"]):
        assert np.array_equal(a, b)


def test_env_method_reset_resets_only_those_envs():
    res = {}
    for kind, v in both().items():
        v.seed(4)
        v.reset()
        for _ in range(3):
            v.step(ACTIONS)
        (obs1, info1), = v.env_method("reset", indices=[1])
        assert info1["t"] == 0.0
        for _ in range(2):
            obs, _, _, infos = v.step(ACTIONS)
        assert [d["t"] for d in infos] == pytest.approx([0.25, 0.1, 0.25]), kind
        res[kind] = obs1, obs
    np.testing.assert_allclose(res["adapter"][0], res["dummy"][0], rtol=1e-6)
    np.testing.assert_allclose(res["adapter"][1], res["dummy"][1], rtol=1e-5, atol=1e-6)


def test_env_method_reset_through_the_history_wrapper_restarts_the_stack():
    """An env restarted by env_method("reset") starts a new history: all frames its first observation, so the
    oldest frame one period later is still that observation (not the previous episode's)."""
    res = {}
    for kind, v in both(history=2).items():
        v.seed(1)
        v.reset()
        for _ in range(3):
            v.step(ACTIONS)
        (stacked, _), = v.env_method("reset", indices=[1])
        np.testing.assert_array_equal(stacked[:6], stacked[6:])
        obs = v.step(ACTIONS)[0]
        np.testing.assert_array_equal(obs[1, :6], stacked[6:])
        res[kind] = obs
    np.testing.assert_allclose(res["adapter"], res["dummy"], rtol=1e-5, atol=1e-6)


def test_reset_with_a_seed_for_some_envs_names_the_alternative():
    v = make("adapter")
    v.reset()
    with pytest.raises(ValueError, match=r"seed\(s\).*reset\(\)"):
        v.env_method("reset", indices=[1], seed=3)


def test_wrapper_attr_calls_and_per_index_set_attr():
    for kind, v in both().items():
        assert v.env_method("get_wrapper_attr", "u_max") == [0.5] * N
        assert v.env_method("get_wrapper_attr", "obs_mode", indices=[0, -1]) == ["state"] * 2
        v.env_method("set_wrapper_attr", "note", "x")
        assert v.get_attr("note") == ["x"] * N and v.env_method("get_wrapper_attr", "note") == ["x"] * N
        v.set_attr("note", 7)
        assert v.get_attr("note", indices=[0, 2]) == [7, 7]
        if kind == "dummy":
            v.set_attr("note", 12, indices=[0, -1])
            assert v.get_attr("note") == [12, 7, 12]
        else:  # one batch: the deliberate difference
            with pytest.raises(ValueError, match="all 3 envs.*DummyVecEnv"):
                v.set_attr("note", 12, indices=[0, -1])


def test_get_attr_gives_the_per_env_spaces():
    single = gym.make("NeedleSteering-v0", **KW)
    for kind, v in both(history=3, action_repeat=2).items():
        assert v.observation_space.shape == (18,)  # the chain's stacked space ...
        assert v.get_attr("observation_space") == [single.observation_space] * N, kind  # ... each env's own
        assert v.get_attr("action_space", indices=[1]) == [single.action_space], kind


def test_set_attr_then_get_attr_round_trips_or_says_why_not():
    for v in both(history=2, action_repeat=2).values():
        v.seed(0)
        v.reset()
        v.set_attr("action_repeat", 3)
        assert v.get_attr("action_repeat") == [3] * N
        assert [d["periods"] for d in v.step(ACTIONS)[3]] == [3] * N  # and it acts
        with pytest.raises(ValueError, match="all 3 envs"):
            v.set_attr("action_repeat", 4, indices=[0])
        for name, value in (("history", 4), ("history_stride", 2), ("history_reduce", "mean")):
            with pytest.raises(ValueError, match=f"{name}.*make_sb3_vec_env"):
                v.set_attr(name, value)
            assert v.get_attr(name) == [dict(history=2, history_stride=1, history_reduce="last")[name]] * N
    v = make("adapter")
    kw = v.get_attr("env_kwargs")
    assert kw == [KW] * N
    kw[0]["u_max"] = 9.0  # copies: the env's settings stay
    assert v.get_attr("env_kwargs", indices=[0]) == [KW]
    with pytest.raises(ValueError, match=r"env_kwargs.*NeedleSB3VecEnv\(3, "):
        v.set_attr("env_kwargs", dict(KW, u_max=0.1))
    with pytest.raises(ValueError, match=r"u_max.*fixed.*NeedleSB3VecEnv\(3, u_max="):
        v.set_attr("u_max", 0.1)
    for name in ("action_repeat", "history"):
        with pytest.raises(AttributeError, match=f"{name}.*make_sb3_vec_env"):
            v.get_attr(name)
        with pytest.raises(ValueError, match=f"{name}.*make_sb3_vec_env"):
            v.set_attr(name, 2)


def test_reset_infos_per_env():
    res = {}
    for kind, v in both().items():
        v.seed(7)
        obs = v.reset()
        assert len(v.reset_infos) == N
        for i in range(N):
            assert v.reset_infos[i]["t"] == 0.0
            np.testing.assert_allclose(v.reset_infos[i]["state"], obs[i, :3], rtol=1e-6)
        first = [d["state"].copy() for d in v.reset_infos]
        for _ in range(10):  # the episodes end at the 10th period: SB3 restarts them and records the reset info
            obs, _, dones, _ = v.step(ACTIONS)
        assert dones.all()
        for i in range(N):
            np.testing.assert_allclose(v.reset_infos[i]["state"], obs[i, :3], rtol=1e-6)
            assert not np.allclose(v.reset_infos[i]["state"], first[i])  # wide-start: a new start
        res[kind] = np.array([d["state"] for d in v.reset_infos])
    np.testing.assert_allclose(res["adapter"], res["dummy"], rtol=1e-9)


def test_set_options_apply_at_the_next_reset_only():
    """test_vecenv_custom_calls (options): set_options acts at the next reset, then the options are cleared."""
    start = [[1.0, 0.0, 0.1], [2.0, 0.0, 0.2], [3.0, 0.0, 0.3]]
    for kind, v in both().items():
        v.seed(0)
        v.reset()
        v.set_options([{"start_state": s} for s in start])
        obs = v.reset()
        np.testing.assert_allclose(obs[:, [0, 1, 2]], start, rtol=1e-6, err_msg=kind)
        obs = v.reset()
        assert not np.allclose(obs[:, 0], [1.0, 2.0, 3.0]), kind  # cleared: the scenario's starts again


def test_terminal_observation():
    """test_vecenv_terminal_obs: at done, info['terminal_observation'] is the episode's last observation and the
    returned one the new episode's first."""
    res = {}
    for kind, v in both().items():
        v.seed(2)
        prev = v.reset()
        for k in range(1, 11):  # 10 periods per episode
            obs, _, dones, infos = v.step(ACTIONS)
            assert dones.all() == (k == 10) and dones.any() == (k == 10), kind
            if k < 10:
                assert all("terminal_observation" not in d for d in infos)
                prev = obs
        term = np.array([d["terminal_observation"] for d in infos])
        assert [d["t"] for d in infos] == pytest.approx([0.5] * N)  # the finished episode's info ...
        assert [d["t"] for d in v.reset_infos] == [0.0] * N  # ... the new one's in reset_infos
        assert not np.allclose(term, prev) and not np.allclose(term, obs)
        res[kind] = term, obs
    for a, b in zip(res["adapter"], res["dummy"]):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_vec_deterministic():
    """test_vec_deterministic: seed(3) then reset twice gives the same observations, also through VecNormalize."""
    from stable_baselines3.common.vec_env import VecNormalize

    for kind, v in both().items():
        v.seed(3)
        obs = v.reset()
        v.seed(3)
        np.testing.assert_array_equal(v.reset(), obs, err_msg=kind)
        norm = VecNormalize(v)
        norm.seed(3)
        obs = v.reset()
        norm.seed(3)
        np.testing.assert_array_equal(v.reset(), obs, err_msg=kind)


def test_vec_seeding():
    """test_vec_seeding: seed() with no argument still gives every env its own draws."""
    for kind, v in both().items():
        v.seed()
        obs = v.reset()
        _, rewards, _, _ = v.step(np.zeros((N, 1), np.float32))
        for i in range(N - 1):
            assert not np.allclose(obs[i], obs[i + 1]), kind
            assert not np.allclose(rewards[i], rewards[i + 1]), kind


def test_check_nan():
    """tests/test_vec_check_nan.py::test_check_nan: VecCheckNan(raise_exception=True) refuses non-finite actions
    (a ValueError, before the env sees them) and never finds a non-finite observation or reward, even with
    actions far outside [-1, 1] (clipped) over autoresets."""
    from stable_baselines3.common.vec_env import VecCheckNan

    for v in both().values():
        checked = VecCheckNan(v, raise_exception=True)
        checked.seed(0)
        checked.reset()
        for bad in (np.nan, np.inf, -np.inf):
            with pytest.raises(ValueError):
                checked.step(np.full((N, 1), bad, np.float32))
        for k in range(25):  # 10 periods per episode: two autoresets
            checked.step(np.full((N, 1), (-1) ** k * 1e30, np.float32))


def test_vec_env_is_wrapped_and_vec_monitor():
    """test_vec_envs.py::test_vec_env_is_wrapped and tests/test_vec_monitor.py::test_vec_monitor: no Monitor
    inside; VecMonitor's episode return and length equal the summed rewards and the step count."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import VecMonitor

    res = {}
    for kind, v in both().items():
        assert v.env_is_wrapped(Monitor) == [False] * N, kind
        mon = VecMonitor(v)
        mon.seed(0)
        mon.reset()
        ret, length, episodes = np.zeros(N), 0, []
        for _ in range(20):
            _, rewards, dones, infos = mon.step(ACTIONS)
            ret, length = ret + rewards, length + 1
            if dones.any():
                assert dones.all()
                for i in range(N):
                    assert infos[i]["episode"]["r"] == pytest.approx(ret[i], rel=1e-6)
                    assert infos[i]["episode"]["l"] == length == 10
                episodes.append(ret.copy())
                ret, length = np.zeros(N), 0
        assert len(episodes) == 2
        res[kind] = np.array(episodes)
    np.testing.assert_allclose(res["adapter"], res["dummy"], rtol=1e-5)
