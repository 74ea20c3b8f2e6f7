"""The native vector env: it is N single envs in one batch."""

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import needle_gym
from needle_gym.envs.vector import NeedleSteeringVectorEnv


def make_vec(n, **kw):
    return gym.make_vec("NeedleSteering-v0", num_envs=n, vectorization_mode="vector_entry_point", **kw)


def test_make_vec_returns_the_native_vector_env():
    env = make_vec(3)
    assert isinstance(env.unwrapped, NeedleSteeringVectorEnv)
    assert env.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert env.single_action_space.shape == (1,) and env.action_space.shape == (3, 1)


@pytest.mark.parametrize("scenario", needle_gym.list_scenarios())
@pytest.mark.parametrize("obs_mode", ["estimate", "measurement", "state"])
def test_vector_env_equals_single_envs_across_autoresets(scenario, obs_mode):
    n, kw = 3, dict(scenario=scenario, obs_mode=obs_mode, max_time=3.0)
    venv = make_vec(n, **kw)
    singles = [gym.make("NeedleSteering-v0", **kw).unwrapped for _ in range(n)]
    ov, iv = venv.reset(seed=20)
    for i, e in enumerate(singles):
        o, info = e.reset(seed=20 + i)
        np.testing.assert_array_equal(o, ov[i])
    rng = np.random.default_rng(0)
    pending = [False] * n
    for _ in range(200):  # 60 steps per episode: several autoresets, and a draw block boundary
        a = rng.uniform(-1.2, 1.2, (n, 1)).astype(np.float32)
        ov, rv, tv, trv, iv = venv.step(a)
        for i, e in enumerate(singles):
            if pending[i]:
                o, info = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = e.step(a[i])
            pending[i] = te or tr
            np.testing.assert_allclose(o, ov[i], rtol=1e-6, atol=1e-6)
            if obs_mode == "estimate":  # one batched filter == N single filters (scalar fast path vs batch)
                np.testing.assert_allclose(info["estimate"], iv["estimate"][i], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(info["state"], iv["state"][i], rtol=1e-12, atol=1e-12)
            assert r == pytest.approx(rv[i], rel=1e-10, abs=1e-10)
            assert (te, tr) == (tv[i], trv[i])


def test_same_step_autoreset_reports_final_observation():
    venv = NeedleSteeringVectorEnv(2, scenario="nominal", obs_mode="state", max_time=1.0,
                                   autoreset_mode=AutoresetMode.SAME_STEP)
    venv.reset(seed=0)
    for _ in range(20):
        obs, r, term, trunc, info = venv.step(np.zeros((2, 1), np.float32))
    assert trunc.all()
    assert info["_final_obs"].all()
    assert info["final_obs"][0][2] != obs[0][2]  # final gamma moved from the start value
    np.testing.assert_allclose(obs[:, :3], np.tile(needle_gym.plant.scenarios.PAPER_START, (2, 1)), rtol=1e-6)


def test_vector_reproducible_bit_for_bit():
    def run():
        venv = make_vec(5, scenario="outliers-dropouts", max_time=2.0)
        out = [venv.reset(seed=3)[0]]
        for k in range(100):
            o, r, te, tr, info = venv.step(np.full((5, 1), np.sin(k / 7), np.float32))
            out += [o, r, info["state"]]
        return out

    for x, y in zip(run(), run()):
        np.testing.assert_array_equal(x, y)


def test_vector_bad_actions_raise():
    venv = make_vec(2)
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        venv.step(np.array([[0.0], [np.nan]], np.float32))
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 1), np.float32))
    with pytest.raises(ValueError, match="num_envs"):
        NeedleSteeringVectorEnv(0)


def test_vector_env_pickles_and_renders():
    venv = NeedleSteeringVectorEnv(2, scenario="nominal", render_mode="rgb_array")
    venv.reset(seed=0)
    venv.step(np.zeros((2, 1), np.float32))
    clone = pickle.loads(pickle.dumps(venv))
    a = venv.step(np.ones((2, 1), np.float32))[0]
    b = clone.step(np.ones((2, 1), np.float32))[0]
    np.testing.assert_array_equal(a, b)
    frames = venv.render()
    assert len(frames) == 2 and all(f.ndim == 3 and f.shape[2] == 3 for f in frames)


@pytest.mark.parametrize("num_envs", [1, 3, 9], ids=["float-path-1", "float-path-3", "array-path"])
def test_infos_are_snapshots_that_the_caller_may_write(num_envs):
    """An info returned by step() keeps its values after later steps and autoresets, and writing into it changes
    nothing in the env (the float path hands out the state it steps on as arrays: they must be copies)."""
    kw = dict(num_envs=num_envs, scenario="outliers-dropouts", obs_mode="measurement", max_episode_steps=5)
    env, twin = gym.make_vec("NeedleSteering-v0", **kw), gym.make_vec("NeedleSteering-v0", **kw)
    env.reset(seed=3)
    twin.reset(seed=3)
    a = np.full((num_envs, 1), 0.2, dtype=np.float32)
    held, copies = [], []
    for k in range(12):  # across two autoresets
        obs, _, _, _, info = env.step(a)
        obs_twin, _, _, _, twin_info = twin.step(a)
        np.testing.assert_array_equal(obs, obs_twin, err_msg=f"step {k}")
        for key, value in twin_info.items():
            np.testing.assert_array_equal(info[key], value, err_msg=f"{key} at step {k}")
            value_copy = value.copy()
            held.append((key, k, value))
            copies.append(value_copy)
        for value in info.values():  # scribble over everything the caller got from env
            value[...] = 0
    for (key, k, value), value_copy in zip(held, copies):  # twin's infos, untouched, kept their values
        np.testing.assert_array_equal(value, value_copy, err_msg=f"{key} of step {k}")
    for value in env.step(a)[4].values():
        value[...] = 0
    twin.step(a)
    _, info = env.reset(options={"reset_mask": np.arange(num_envs) == 0})  # the others go on from their state
    twin.reset(options={"reset_mask": np.arange(num_envs) == 0})
    for value in info.values():
        value[...] = 0
    for k in range(3):
        np.testing.assert_array_equal(env.step(a)[4]["full_state"], twin.step(a)[4]["full_state"],
                                      err_msg=f"step {k} after a partial reset")
