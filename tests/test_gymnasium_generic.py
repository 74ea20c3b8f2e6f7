"""Gymnasium's generic env, registration, vector and wrapper checks, run on ``NeedleSteering-v0`` (issue 13, item 8).

The installed gymnasium 1.4 wheel ships no tests, so these are written anew with Gymnasium's own checkers
(``gymnasium.utils.env_checker.check_env``, ``gymnasium.utils.env_match``, ``gymnasium.utils.env_checker.
data_equivalence``, ``gymnasium.vector.utils``) after the upstream files they mirror (Farama-Foundation/Gymnasium,
``tests/``): ``envs/test_envs.py`` (check_env, ``test_env_determinism_rollout``, ``test_pickle_env``),
``envs/registration/test_make_vec.py`` (each vectorization mode, spec kwargs), ``vector/test_vector_env.py``
(vector env against SyncVectorEnv), ``vector/test_autoreset.py`` (next-step / same-step semantics: see
test_vector_draws.py) and ``wrappers/vector/`` (the vector wrappers on the native env).
"""

import pickle
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env, data_equivalence
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array, iterate

import needle_gym  # noqa: F401
from needle_gym.vector_env import NeedleSteeringVectorEnv

MODES = ["estimate", "measurement", "state"]


@pytest.mark.parametrize("obs_mode", MODES)
def test_check_env(obs_mode):
    """envs/test_envs.py::test_all_env_api: Gymnasium's env checker passes without a warning."""
    env = gym.make("NeedleSteering-v0", obs_mode=obs_mode, scenario="outliers-dropouts", render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=False)
    assert not [str(w.message) for w in caught]


@pytest.mark.parametrize("obs_mode", MODES)
def test_env_determinism_rollout(obs_mode):
    """envs/test_envs.py::test_env_determinism_rollout: two envs, one seed, the same actions: equal data."""
    kw = dict(obs_mode=obs_mode, scenario="outliers-dropouts", max_time=1.5)
    a, b = gym.make("NeedleSteering-v0", **kw), gym.make("NeedleSteering-v0", **kw)
    a.action_space.seed(0)
    out_a, out_b = a.reset(seed=7), b.reset(seed=7)
    assert data_equivalence(out_a, out_b)
    for _ in range(40):
        act = a.action_space.sample()
        out_a, out_b = a.step(act), b.step(act)
        assert data_equivalence(out_a, out_b)
        if out_a[2] or out_a[3]:
            assert data_equivalence(a.reset(), b.reset())


@pytest.mark.parametrize("vector", [False, True])
def test_pickle_env(vector):
    """envs/test_envs.py::test_pickle_env: a pickled copy steps on exactly as the original."""
    env = (gym.make_vec("NeedleSteering-v0", num_envs=2, scenario="breathing") if vector
           else gym.make("NeedleSteering-v0", scenario="breathing"))
    env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    act = np.full(env.action_space.shape, 0.2, np.float32)
    for _ in range(5):
        assert data_equivalence(env.step(act), clone.step(act))


@pytest.mark.parametrize("mode", ["sync", "async", "vector_entry_point", None])
def test_make_vec_modes(mode):
    """envs/registration/test_make_vec.py: every vectorization mode, with env kwargs and max_episode_steps."""
    env = gym.make_vec("NeedleSteering-v0", num_envs=2, vectorization_mode=mode, obs_mode="state",
                       max_episode_steps=4)
    try:
        assert env.num_envs == 2 and env.spec.id == "NeedleSteering-v0"
        want = NeedleSteeringVectorEnv if mode in ("vector_entry_point", None) else type(env.unwrapped)
        assert isinstance(env.unwrapped, want)
        env.reset(seed=0)
        trunc = [env.step(np.zeros((2, 1), np.float32))[3] for _ in range(4)]
        assert trunc[-1].all() and not any(t.any() for t in trunc[:-1])
    finally:
        env.close()


def test_vector_spaces_and_utils():
    """vector/test_vector_env.py + vector/utils: batched spaces, iterate / concatenate / create_empty_array."""
    env = gym.make_vec("NeedleSteering-v0", num_envs=3, obs_mode="measurement")
    assert env.observation_space == batch_space(env.single_observation_space, 3)
    assert env.action_space == batch_space(env.single_action_space, 3)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space
    rows = list(iterate(env.observation_space, obs))
    assert len(rows) == 3 and all(r in env.single_observation_space for r in rows)
    out = create_empty_array(env.single_observation_space, 3)
    np.testing.assert_array_equal(concatenate(env.single_observation_space, rows, out), obs)
    for _ in range(20):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert obs in env.observation_space and r.shape == term.shape == trunc.shape == (3,)
        assert r.dtype == np.float64 and term.dtype == trunc.dtype == np.bool_
        assert all(v.shape[0] == 3 for v in info.values())


def test_native_equals_sync_vector_env():
    """vector/test_vector_env.py::test_vector_env_equal: the native env against SyncVectorEnv of single envs."""
    kw = dict(scenario="outliers-dropouts", obs_mode="estimate", max_time=1.0)
    native = gym.make_vec("NeedleSteering-v0", num_envs=3, **kw)
    sync = SyncVectorEnv([lambda: gym.make("NeedleSteering-v0", **kw)] * 3)
    assert data_equivalence(native.reset(seed=11)[0], sync.reset(seed=11)[0])
    native.action_space.seed(1)
    for _ in range(45):  # 20 steps per episode: next-step autoresets included
        act = native.action_space.sample()
        a, b = native.step(act), sync.step(act)
        assert data_equivalence(a[:4], b[:4])
        assert all(data_equivalence(a[4][k], b[4][k]) for k in a[4])


@pytest.mark.parametrize("wrapper", ["RecordEpisodeStatistics", "NormalizeObservation", "NormalizeReward",
                                     "ClipReward", "ClipAction", "RescaleAction", "DictInfoToList",
                                     "DtypeObservation", "FlattenObservation"])
def test_vector_wrappers_run_on_the_native_env(wrapper):
    """wrappers/vector/: each numpy vector wrapper runs on the native env and keeps its spaces consistent."""
    from gymnasium.wrappers import vector as vw

    make = {
        "ClipReward": lambda e: vw.ClipReward(e, -1.0, 0.0),
        "RescaleAction": lambda e: vw.RescaleAction(e, -2.0, 2.0),
        "DtypeObservation": lambda e: vw.DtypeObservation(e, np.float64),
    }.get(wrapper, getattr(vw, wrapper))
    env = make(gym.make_vec("NeedleSteering-v0", num_envs=2, obs_mode="state", max_episode_steps=6))
    obs, info = env.reset(seed=0)
    done = 0
    for _ in range(14):
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert obs in env.observation_space
        done += int(np.sum(trunc))
    assert done == 4  # two episodes per env of 6 steps (next-step autoreset)
    if wrapper == "RecordEpisodeStatistics":
        assert len(env.return_queue) == 4 and list(env.length_queue) == [6] * 4


def test_autoreset_mode_is_declared_and_honoured():
    """vector/test_vector_env.py: metadata['autoreset_mode'] says what the env does."""
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
        env = gym.make_vec("NeedleSteering-v0", num_envs=2, autoreset_mode=mode, max_episode_steps=2)
        assert env.metadata["autoreset_mode"] is mode
        obs0, _ = env.reset(seed=0)
        env.step(np.zeros((2, 1), np.float32))
        obs, *_, trunc, info = env.step(np.zeros((2, 1), np.float32))
        assert trunc.all()
        if mode is AutoresetMode.SAME_STEP:
            np.testing.assert_array_equal(obs, obs0)  # reset at once (the paper start is deterministic)
            assert info["_final_obs"].all()
        if mode is AutoresetMode.DISABLED:
            with pytest.raises(RuntimeError):
                env.step(np.zeros((2, 1), np.float32))
