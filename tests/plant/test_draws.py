"""The native vector env draws what ``SyncVectorEnv`` and single envs seeded ``s + i`` draw, across every
autoreset (issue 13, item 8): the episode lengths around the 256-draw block (254, 255, 256, 511) in both
autoreset modes, compared bit for bit (observations, rewards, flags, infos), with each of the three holders of the
draws (floats, BatchDraws, LeanBatchDraws). Ours; the upstream test of the
autoreset semantics it extends is Farama-Foundation/Gymnasium ``tests/vector/test_autoreset_mode.py::
test_autoreset_next_step`` / ``::test_autoreset_within_step`` at 95a790e199c1ea7befa2fca03ac9fc42001c908d (v1.4.0)."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

import needle_gym
from needle_gym.plant.draws import BLOCK

# every draw is used (outliers, dropped frames, per-step curvature); from x = beta = gamma = 0 with small actions the
# needle stays near the target plane, so the episodes end by truncation at max_episode_steps, never earlier
SCENARIO = needle_gym.get_scenario("outliers-dropouts").with_(start=(0.0, 0.0, 0.0))
N, SEED = 2, 40


def _compare(native, sync, where):
    for key, value in native.items():
        if key in ("final_obs", "final_info") or key.startswith("_"):
            continue
        np.testing.assert_array_equal(value, sync[key], err_msg=f"info[{key!r}] {where}")


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("length", [BLOCK - 2, BLOCK - 1, BLOCK, 2 * BLOCK - 1])
@pytest.mark.parametrize("path", ["float", "array", "lean-array"], ids=lambda p: f"{p}-path")
def test_draws_equal_sync_and_single_envs_across_autoresets(mode, length, path):
    kw = dict(scenario=SCENARIO, obs_mode="measurement", max_episode_steps=length)
    native = gym.make_vec("NeedleSteering-v0", num_envs=N, autoreset_mode=mode, **kw)
    native.unwrapped._scalar = path == "float"  # small batches step on floats; force the array paths too
    native.unwrapped.lean_draws = path == "lean-array"  # (LeanBatchDraws: by default only for huge batches)
    sync = gym.make_vec("NeedleSteering-v0", num_envs=N, vectorization_mode="sync",
                        vector_kwargs={"autoreset_mode": mode}, **kw)
    singles = [gym.make("NeedleSteering-v0", **kw) for _ in range(N)]
    on, info_n = native.reset(seed=SEED)
    holder = {"float": "RowDraws", "array": "BatchDraws", "lean-array": "LeanBatchDraws"}[path]
    assert type(native.unwrapped._draws).__name__ == holder
    os_, info_s = sync.reset(seed=SEED)
    np.testing.assert_array_equal(on, os_)
    _compare(info_n, info_s, "at reset")
    for i, e in enumerate(singles):
        o, info = e.reset(seed=SEED + i)
        np.testing.assert_array_equal(o, on[i])
        np.testing.assert_array_equal(info["measurement"], info_n["measurement"][i])
    rng = np.random.default_rng(1)
    pending = [False] * N
    ends = 0
    for k in range(length + 100):  # the first episode, its autoreset, and 100 steps of the second
        a = rng.uniform(-0.1, 0.1, (N, 1)).astype(np.float32)
        on, rn, tn, trn, info_n = native.step(a)
        os_, rs, ts, trs, info_s = sync.step(a)
        where = f"at step {k}"
        np.testing.assert_array_equal(on, os_, err_msg=where)
        np.testing.assert_array_equal(rn, rs, err_msg=where)
        np.testing.assert_array_equal(tn, ts, err_msg=where)
        np.testing.assert_array_equal(trn, trs, err_msg=where)
        _compare(info_n, info_s, where)
        assert not tn.any()
        ends += trn.any()
        if mode is AutoresetMode.SAME_STEP and trn.any():
            for i in np.flatnonzero(trn):
                np.testing.assert_array_equal(info_n["final_obs"][i], info_s["final_obs"][i])
        for i, e in enumerate(singles):
            if pending[i]:  # next-step autoreset: this step was the reset
                o, info = e.reset()
                r, te, tr = 0.0, False, False
            else:
                o, r, te, tr, info = e.step(a[i])
            if mode is AutoresetMode.SAME_STEP and (te or tr):
                o, info = e.reset()
            else:
                pending[i] = (te or tr) and mode is AutoresetMode.NEXT_STEP
            np.testing.assert_array_equal(o, on[i], err_msg=f"env {i} {where}")
            assert (r, te, tr) == (rn[i], tn[i], trn[i]), where
            for key in ("state", "measurement", "measurement_fresh", "noise_variance", "curvature", "t"):
                np.testing.assert_array_equal(info[key], info_n[key][i], err_msg=f"env {i} info[{key!r}] {where}")
    assert ends == 1  # one truncation at max_episode_steps, then the second episode ran on
