"""The soak tools (needle_gym/bench/soak.py): the flat-memory criterion, RSS reading and a tiny soak of each kind."""

import numpy as np

from needle_gym.bench import soak


def test_flatness_detects_a_leak_and_accepts_noise_around_a_level():
    x = np.arange(0, 10**6 + 1, 10**4)
    rng = np.random.default_rng(0)
    level = 150e6 + rng.integers(-50_000, 50_000, x.size)  # +-50 kB noise around 150 MB
    flat = soak.flatness(x, level)
    assert flat["flat"] and abs(flat["slope_bytes_per_unit"]) < 0.01
    leak = level + 8.0 * x  # 8 bytes per step: 7.2 MB over the window after the warm-up
    res = soak.flatness(x, leak)
    assert not res["flat"]
    assert abs(res["slope_bytes_per_unit"] - 8.0) < 0.01
    assert abs(res["projected_growth_bytes"] - 8.0 * 0.9e6) < 0.01 * 8.0 * 0.9e6
    assert res["rss_max"] == int(leak.max()) and res["rss_start"] == int(leak[0])


def test_rss_grows_by_an_allocation_that_is_touched():
    before = soak.rss_bytes()
    block = np.ones(64 * 2**20 // 8)  # 64 MiB, written (so resident)
    grown = soak.rss_bytes() - before
    assert 0.9 * block.nbytes <= grown <= 1.2 * block.nbytes


def test_tiny_soaks_count_episodes_and_see_finite_numbers():
    single = soak.soak_single(n_steps=300, obs_mode="state", sample_every=50, max_time=1.0)
    assert single["episodes"] == 15 and single["nonfinite_steps"] == 0  # 20 steps of 0.05 s per episode
    vec = soak.soak_vector(num_envs=4, n_episodes=8, obs_mode="estimate", max_time=0.5, sample_every=2)
    assert vec["episodes"] == 8 and vec["vector_steps"] == 10 + 1 + 10  # 10 steps, the reset step, 10 steps
    assert vec["nonfinite_env_steps"] == 0
    mem = soak.memory_per_env(num_envs=64, obs_mode="state", steps=2, repeats=1)
    draws = mem["largest"][0]
    assert draws[0] == "env._draws._d" and draws[1] > 1000  # the draw blocks dominate
    assert mem["arrays_bytes_per_env"] >= draws[1]


def test_memory_breakdown_of_lean_draws_counts_the_chunk_and_the_states():
    from needle_gym.plant.draws import STEP_NORMALS, STEP_UNIFORMS
    from needle_gym.plant.lean_draws import CHUNK

    mem = soak.memory_per_env(num_envs=64, obs_mode="state", steps=2, repeats=1, block_steps=CHUNK + 1,
                              lean_draws=True)
    assert mem["lean_draws"] and mem["block_env_steps_per_s"] > 0
    assert mem["peak_rss_bytes"] >= soak.rss_bytes() - 2**20 and mem["peak_bytes_per_env"] >= mem["bytes_per_env"]
    parts = dict(mem["largest"])
    assert parts["env._draws._d"] == (STEP_NORMALS + STEP_UNIFORMS) * (CHUNK + 1) * 8
    states = [k for k in parts if k.startswith("env._draws._") and k.endswith("(64 x int)")]
    assert len(states) == 4, parts  # the increments and the three PCG64 states of every env
    assert not any("Generator" in k for k in parts)  # no generator per env


def test_size_table_relates_each_rate_to_the_best_of_its_mode():
    base = dict(lean_draws=False, bytes_per_env=15_000.0, peak_bytes_per_env=16_000.0)
    rows = [dict(base, num_envs=4096, obs_mode="state", env_steps_per_s=2e6, block_env_steps_per_s=1.5e6),
            dict(base, num_envs=10**6, obs_mode="state", env_steps_per_s=1e6, block_env_steps_per_s=1.6e6,
                 lean_draws=True, bytes_per_env=2_500.0, peak_bytes_per_env=3_000.0),
            dict(base, num_envs=4096, obs_mode="estimate", env_steps_per_s=4e5),
            dict(kind="single", steps=10)]  # a soak result: not a row
    lines = soak.size_table(rows).splitlines()
    assert len(lines) == 2 + 3
    assert lines[2] == "| 4,096 | state | blocks | 15.0 / 16.0 | 0.07 | 2.00 (1.00x) | 1.50 (0.94x) |"
    assert lines[3] == "| 1,000,000 | state | lean | 2.5 / 3.0 | 3.00 | 1.00 (0.50x) | 1.60 (1.00x) |"
    assert lines[4] == "| 4,096 | estimate | blocks | 15.0 / 16.0 | 0.07 | 0.40 (1.00x) | - |"
