"""LeanBatchDraws (the vector env's draws in a tenth of the memory, issue 13) makes the numbers of BatchDraws
bit for bit, on every schedule of steps, skipped steps, episode starts and reseeds, and holds a chunk per env
instead of a block; the vector env with ``lean_draws=True`` equals the one without."""

import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode

import needle_gym
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.plant.draws import BLOCK, STEP_NORMALS, STEP_UNIFORMS, BatchDraws
from needle_gym.plant.lean_draws import CHUNK, LeanBatchDraws


def _pair(seeds):
    return (BatchDraws([seeding.np_random(s)[0] for s in seeds]),
            LeanBatchDraws([seeding.np_random(s)[0] for s in seeds]))


def _equal(a, b, keep=slice(None)):
    for name, x, y in zip(a._fields, a, b):
        np.testing.assert_array_equal(np.asarray(x)[keep], np.asarray(y)[keep], err_msg=name)


@pytest.mark.parametrize("schedule_seed", range(6))
def test_lean_draws_equal_batch_draws_on_random_schedules(schedule_seed):
    n = 5
    full, lean = _pair(range(10 * schedule_seed, 10 * schedule_seed + n))
    all_envs = np.arange(n)
    _equal(full.episode(all_envs), lean.episode(all_envs))
    rng = np.random.default_rng(schedule_seed)
    for _ in range(3 * BLOCK):  # several blocks, chunks and episode starts at every offset
        r = rng.random()
        if r < 0.02:  # some envs start a new episode (their next draws start a fresh block)
            idx = np.flatnonzero(rng.random(n) < 0.5)
            if idx.size:
                _equal(full.episode(idx), lean.episode(idx))
                _equal(full.step(idx), lean.step(idx))
        elif r < 0.03:  # one env reseeded, then restarted
            i, s = int(rng.integers(n)), int(rng.integers(1000))
            full.reseed(i, seeding.np_random(s)[0])
            lean.reseed(i, seeding.np_random(s)[0])
            _equal(full.episode([i]), lean.episode([i]))
        elif r < 0.08:  # next-step autoreset: some envs take no draw
            skip = np.flatnonzero(rng.random(n) < 0.4)
            keep = np.setdiff1d(all_envs, skip)
            _equal(full.step(skip=skip), lean.step(skip=skip), keep)
        else:
            _equal(full.step(), lean.step())
    np.testing.assert_array_equal(full._pos, lean._pos)
    for i in range(n):  # and the generators stand at the same place for the next episode
        assert lean.rng(i).bit_generator.state == full.rng(i).bit_generator.state


def test_lean_draws_equal_batch_draws_in_lockstep_over_blocks():
    full, lean = _pair([3, 4])
    _equal(full.episode([0, 1]), lean.episode([0, 1]))
    for _ in range(2 * BLOCK + CHUNK + 1):
        _equal(full.step(), lean.step())


def _bytes_per_env(cls, n=2000):
    rngs = [seeding.np_random(s)[0] for s in range(n)]
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    draws = cls(rngs)
    draws.episode(np.arange(n))
    draws.step()
    used = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    del rngs, draws
    return used / n


def test_lean_draws_hold_a_chunk_per_env_not_a_block():
    fields = STEP_NORMALS + STEP_UNIFORMS
    full, lean = _bytes_per_env(BatchDraws), _bytes_per_env(LeanBatchDraws)
    assert full >= fields * BLOCK * 8  # the whole block of every env (the generators are the caller's)
    # the chunk, a spare column and four 128-bit PCG64 states and increments as Python ints, with room for list slots
    assert lean <= fields * (CHUNK + 1) * 8 + 4 * 60 + 64, lean


def test_lean_draws_refuse_a_generator_that_is_not_pcg64():
    with pytest.raises(ValueError, match="PCG64"):
        LeanBatchDraws([np.random.Generator(np.random.MT19937(1))])


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_with_lean_draws_equals_the_default(mode):
    scenario = needle_gym.get_scenario("outliers-dropouts").with_(start=(0.0, 0.0, 0.0))
    kw = dict(num_envs=9, scenario=scenario, obs_mode="estimate", autoreset_mode=mode, max_episode_steps=CHUNK + 3)
    default, lean = NeedleSteeringVectorEnv(lean_draws=False, **kw), NeedleSteeringVectorEnv(lean_draws=True, **kw)
    assert isinstance(lean._draws, type(None)) and lean.lean_draws and not default.lean_draws
    for env in (default, lean):
        env.reset(seed=7)
    assert isinstance(lean._draws, LeanBatchDraws) and isinstance(default._draws, BatchDraws)
    rng = np.random.default_rng(2)
    for k in range(BLOCK + 2 * CHUNK):
        a = rng.uniform(-0.1, 0.1, (9, 1)).astype(np.float32)
        if k == 100:  # a partial reset with new seeds
            mask = np.arange(9) % 3 == 0
            out = [env.reset(seed=11, options={"reset_mask": mask}) for env in (default, lean)]
        else:
            out = [env.step(a) for env in (default, lean)]
        for x, y in zip(*out):
            if isinstance(x, dict):
                for key in x:
                    if not key.startswith("final"):
                        np.testing.assert_array_equal(x[key], y[key], err_msg=f"{key} at step {k}")
            else:
                np.testing.assert_array_equal(x, y, err_msg=f"step {k}")


def test_lean_draws_is_chosen_by_size_and_checked():
    assert NeedleSteeringVectorEnv.LEAN_MIN_ENVS > 65_536  # below it the faster BatchDraws (the benchmark's sizes)
    assert not NeedleSteeringVectorEnv(9).lean_draws
    assert not NeedleSteeringVectorEnv(4, lean_draws=True).lean_draws  # a few envs step on floats (RowDraws)
    with pytest.raises(TypeError, match=r"lean_draws must be None \(automatic\), True or False, got lean_draws='yes'"):
        NeedleSteeringVectorEnv(9, lean_draws="yes")
    env = gym.make_vec("NeedleSteering-v0", num_envs=9, lean_draws=True)
    assert env.unwrapped.lean_draws
