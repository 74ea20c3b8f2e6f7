"""Gymnasium's generic env, registration, vector and wrapper tests, adapted to ``NeedleSteering-v0`` (issue 13, item 8).

Upstream: Farama-Foundation/Gymnasium at commit 95a790e199c1ea7befa2fca03ac9fc42001c908d ("Update to v1.4.0", the
release commit of the installed gymnasium 1.4.0; the mirror has no v1.4.0 tag). The wheel ships no tests, so each
test here is our own code after the upstream test named in its docstring, run with Gymnasium's own checkers
(``gymnasium.utils.env_checker``, ``gymnasium.utils.env_match``, ``gymnasium.vector.utils``):

=============================================  =================================================================
ours                                           upstream (``tests/...::function``)
=============================================  =================================================================
test_check_env                                 envs/test_envs.py::test_all_env_api (+ utils/test_env_checker.py::
                                               test_no_error_warnings)
test_env_determinism_rollout                   envs/test_envs.py::test_env_determinism_rollout
test_pickle_env                                envs/test_envs.py::test_pickle_env
test_box_actions_out_of_bound                  envs/test_action_dim_check.py::test_box_actions_out_of_bound
test_make_vec_modes                            envs/registration/test_make_vec.py::test_make_vec_vectorization_mode,
                                               ::test_make_vec_num_envs
test_vector_spaces_and_utils                   vector/test_vector_env.py::test_vector_obs_action_spaces,
                                               vector/utils/test_space_utils.py
test_native_equals_sync_vector_env             vector/test_vector_env.py::test_vector_env_equal
test_vector_wrappers_run_on_the_native_env     wrappers/vector/test_vector_wrappers.py::test_vector_wrapper_equivalence
                                               (each wrapper runs; not compared with SyncVectorEnv)
test_autoreset_mode_is_declared_and_honoured   vector/test_autoreset_mode.py::test_autoreset_metadata,
                                               ::test_autoreset_within_step, ::test_autoreset_disabled
test_random_seeding_basics                     vector/test_vector_env.py::test_random_seeding_basics
test_partial_reset                             vector/test_vector_env.py::test_partial_reset
test_partial_reset_failure                     vector/test_vector_env.py::test_partial_reset_failure
test_action_count_compatibility                vector/test_vector_env.py::test_action_count_compatibility
test_vector_wrapper_equivalence                wrappers/vector/test_vector_wrappers.py::test_vector_wrapper_equivalence
                                               (against SyncVectorEnv of single-env wrappers)
test_autoreset_metadata_takes_the_mode_value   vector/test_autoreset_mode.py::test_autoreset_metadata,
                                               ::test_make_vec_autoreset
test_same_step_final_obs                       vector/test_autoreset_mode.py::test_same_step_final_obs,
                                               vector/test_vector_env.py::test_final_obs_info
=============================================  =================================================================

Elsewhere: test_vector_draws.py (vector/test_autoreset_mode.py::test_autoreset_next_step, the draws across
autoresets), test_vector_api.py (envs/registration/test_env_spec.py::test_env_spec_to_from_json, utils/env_match).
Deliberate differences: ``np_random_seed`` of the native env is Gymnasium ``VectorEnv``'s one int (env 0's seed),
where ``SyncVectorEnv`` gives a tuple of every env's; a ``reset_mask`` of the wrong dtype or shape is a
``ValueError`` (upstream: ``TypeError`` for the dtype), and a first reset must reset every env (upstream leaves
that check commented out).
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
from needle_gym.envs.vector import NeedleSteeringVectorEnv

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


@pytest.mark.parametrize("vector", [False, True])
def test_box_actions_out_of_bound(vector):
    """envs/test_action_dim_check.py::test_box_actions_out_of_bound: an action beyond a bound acts as the bound."""
    kw = dict(scenario="outliers-dropouts", obs_mode="estimate")
    make = (lambda: gym.make_vec("NeedleSteering-v0", num_envs=2, **kw)) if vector else \
        (lambda: gym.make("NeedleSteering-v0", disable_env_checker=True, **kw))
    env, oob = make(), make()
    env.reset(seed=42)
    oob.reset(seed=42)
    high, low = env.action_space.high, env.action_space.low
    for bound, beyond in ((high, high + 1.0), (low, low - 1e6), (high, high + 1e30)):
        assert data_equivalence(env.step(bound)[:4], oob.step(beyond.astype(np.float32))[:4])


def test_random_seeding_basics():
    """vector/test_vector_env.py::test_random_seeding_basics: reset(seed=s) seeds env i with s + i, a later reset
    without a seed keeps the generators (continues them). The native env reports env 0's seed (VectorEnv's int)."""
    native = gym.make_vec("NeedleSteering-v0", num_envs=3, scenario="wide-start", obs_mode="state")
    sync = gym.make_vec("NeedleSteering-v0", num_envs=3, scenario="wide-start", obs_mode="state",
                        vectorization_mode="sync")
    a, b = native.reset(seed=42)[0], sync.reset(seed=42)[0]
    assert native.np_random_seed == 42 and sync.np_random_seed == (42, 43, 44)
    np.testing.assert_array_equal(a, b)
    a2, b2 = native.reset(seed=None)[0], sync.reset(seed=None)[0]
    assert native.np_random_seed == 42 and sync.np_random_seed == (42, 43, 44)
    np.testing.assert_array_equal(a2, b2)
    assert not np.array_equal(a, a2)  # wide-start: the continued generators draw new starts


def test_partial_reset():
    """vector/test_vector_env.py::test_partial_reset: with reset_mask, only the masked envs restart (reseeded from
    their seed entry); the others keep their state."""
    envs = gym.make_vec("NeedleSteering-v0", num_envs=3, scenario="wide-start", obs_mode="state",
                        autoreset_mode=AutoresetMode.DISABLED)
    reset_obs, _ = envs.reset(seed=[0, 1, 2])
    envs.action_space.seed(123)
    for _ in range(3):
        step_obs, *_ = envs.step(envs.action_space.sample())
    mask_obs, info = envs.reset(seed=[0, 1, 0], options={"reset_mask": np.array([True, True, False])})
    np.testing.assert_array_equal(mask_obs[:2], reset_obs[:2])
    np.testing.assert_array_equal(mask_obs[2], step_obs[2])
    assert info["t"].tolist() == [0.0, 0.0, pytest.approx(0.15)]


def test_partial_reset_failure():
    """vector/test_vector_env.py::test_partial_reset_failure: a reset_mask of the wrong shape or dtype, or with no
    True, is refused (here all ValueError, naming reset_mask)."""
    envs = gym.make_vec("NeedleSteering-v0", num_envs=3, obs_mode="state", autoreset_mode=AutoresetMode.DISABLED)
    envs.reset(options={"reset_mask": np.array([True, True, True])})
    for bad in (np.array([True]), np.array([True, True, False, False]), np.array([[True, True, True]]),
                np.array([False, False, False]), np.array([1, 1, 0]), np.array([1.0, 1.0, 0.0])):
        with pytest.raises(ValueError, match="reset_mask"):
            envs.reset(options={"reset_mask": bad})


def test_action_count_compatibility():
    """vector/test_vector_env.py::test_action_count_compatibility: one action per env, else ValueError."""
    envs = gym.make_vec("NeedleSteering-v0", num_envs=4, obs_mode="state")
    envs.reset()
    act = envs.action_space.sample()
    out = envs.step(act)
    assert all(len(x) == 4 for x in out[:4])
    for bad in (act[:3], np.concatenate([act, act[:1]]), np.float32(0.1)):
        with pytest.raises(ValueError, match="actions must have shape"):
            envs.step(bad)


WRAPPERS = [  # (wrapper name, kwargs): the wrappers of upstream's list that apply to a Box observation and action
    ("FlattenObservation", {}),
    ("RescaleObservation", {"min_obs": np.full(6, -1.0, np.float32), "max_obs": np.full(6, 1.0, np.float32)}),
    ("DtypeObservation", {"dtype": np.float64}),
    ("ClipAction", {}),
    ("RescaleAction", {"min_action": 1.0, "max_action": 2.0}),
    ("ClipReward", {"min_reward": -0.25, "max_reward": 0.0}),
]


# Gymnasium's vector observation wrappers refuse SAME_STEP (upstream's test parametrizes the mode but does not pass
# it to make_vec): they run in NEXT_STEP mode only
WRAPPER_CASES = [(name, kw, mode) for name, kw in WRAPPERS
                 for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)
                 if not (name.endswith("Observation") and mode is AutoresetMode.SAME_STEP)]


@pytest.mark.parametrize("num_envs", [1, 3])
@pytest.mark.parametrize("name, kwargs, autoreset_mode", WRAPPER_CASES,
                         ids=[f"{c[0]}-{c[2].name}" for c in WRAPPER_CASES])
def test_vector_wrapper_equivalence(name, kwargs, autoreset_mode, num_envs):
    """wrappers/vector/test_vector_wrappers.py::test_vector_wrapper_equivalence: the vector wrapper on the native
    env equals SyncVectorEnv of single envs each in the single-env wrapper (spaces and every step's output; the
    infos on the native env's keys, SyncVectorEnv adds ``_key`` masks). RescaleObservation needs finite bounds, so
    the state mode's observation is first clipped to [-1, 1] on both sides."""
    from gymnasium import wrappers
    from gymnasium.wrappers import vector as vw

    kw = dict(scenario="wide-start", obs_mode="state", max_episode_steps=7)
    pre_single, pre_vec = (lambda e: e), (lambda e: e)
    if name == "RescaleObservation":
        box = gym.spaces.Box(-1.0, 1.0, (6,), np.float32)
        pre_single = lambda e: wrappers.TransformObservation(e, lambda o: np.clip(o, -1, 1), box)  # noqa: E731
        pre_vec = lambda e: vw.TransformObservation(  # noqa: E731
            e, lambda o: np.clip(o, -1, 1), batch_space(box, num_envs), single_observation_space=box)
    native = getattr(vw, name)(pre_vec(gym.make_vec("NeedleSteering-v0", num_envs=num_envs,
                                                    autoreset_mode=autoreset_mode, **kw)), **kwargs)
    sync = gym.make_vec("NeedleSteering-v0", num_envs=num_envs, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": autoreset_mode},
                        wrappers=(lambda e: getattr(wrappers, name)(pre_single(e), **kwargs),), **kw)
    assert native.action_space == sync.action_space and native.observation_space == sync.observation_space
    assert native.single_action_space == sync.single_action_space
    assert native.single_observation_space == sync.single_observation_space
    a, b = native.reset(seed=123), sync.reset(seed=123)
    assert data_equivalence(a[0], b[0])
    native.action_space.seed(5)
    for _ in range(16):  # two autoresets of each env
        act = native.action_space.sample()
        a, b = native.step(act), sync.step(act)
        assert data_equivalence(a[:4], b[:4])
        assert all(data_equivalence(a[4][k], b[4][k]) for k in a[4] if k in ("t", "state", "measurement"))


def test_autoreset_metadata_takes_the_mode_value():
    """vector/test_autoreset_mode.py::test_autoreset_metadata, ::test_make_vec_autoreset: the mode or its string
    value, in make_vec's kwargs (the native env) or vector_kwargs (SyncVectorEnv)."""
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED):
        for given in (mode, mode.value):
            assert gym.make_vec("NeedleSteering-v0", num_envs=2, autoreset_mode=given).metadata[
                "autoreset_mode"] is mode
            assert gym.make_vec("NeedleSteering-v0", num_envs=2, vectorization_mode="sync",
                                vector_kwargs={"autoreset_mode": given}).metadata["autoreset_mode"] == mode
    with pytest.raises(ValueError, match="autoreset_mode"):
        gym.make_vec("NeedleSteering-v0", num_envs=2, autoreset_mode="Sometimes")


def test_same_step_final_obs():
    """vector/test_autoreset_mode.py::test_same_step_final_obs and vector/test_vector_env.py::test_final_obs_info:
    in SAME_STEP mode the step that ends an episode returns the reset observation and puts the last one (in the
    single space) and its info in info['final_obs'] / ['final_info'], as SyncVectorEnv does."""
    kw = dict(scenario="wide-start", obs_mode="measurement", max_episode_steps=3)
    native = gym.make_vec("NeedleSteering-v0", num_envs=3, autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    sync = gym.make_vec("NeedleSteering-v0", num_envs=3, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}, **kw)
    reset_a, reset_b = native.reset(seed=9)[0], sync.reset(seed=9)[0]
    np.testing.assert_array_equal(reset_a, reset_b)
    act = np.full((3, 1), 0.4, np.float32)
    for k in range(1, 7):
        (oa, _, _, ta, ia), (ob, _, _, tb, ib) = native.step(act), sync.step(act)
        np.testing.assert_array_equal(oa, ob)
        assert ta.all() == (k % 3 == 0) and np.array_equal(ta, tb)
        if k % 3 == 0:
            assert ia["_final_obs"].all() and ib["_final_obs"].all()
            for i in range(3):
                assert ia["final_obs"][i] in native.single_observation_space
                np.testing.assert_array_equal(ia["final_obs"][i], ib["final_obs"][i])
                assert ia["final_info"]["t"][i] == pytest.approx(ib["final_info"]["t"][i]) == pytest.approx(0.15)
            assert (ia["t"] == 0.0).all()  # the returned step is the reset's
