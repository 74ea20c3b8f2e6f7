"""Soak runs and the vector env's memory per env: long runs with the resident set size (RSS) sampled as they go.

* :func:`soak_single`: ``n_steps`` steps of ``gym.make("NeedleSteering-v0")`` with seeded random actions, reset by
  hand at the end of each episode;
* :func:`soak_vector`: a native vector env (``gym.make_vec``, autoreset) stepped until ``n_episodes`` episodes
  have ended, with a short ``max_time`` so that many episodes fit;
* :func:`memory_per_env`: RSS growth of building, resetting and stepping a vector env of ``num_envs`` envs, per env,
  its throughput, and where the bytes go (the NumPy arrays the env holds, by attribute, plus its generators);
* :func:`size_table`: those results as a Markdown table.

RSS is read from ``/proc/self/statm`` (Linux; no psutil needed). Each run goes into a fresh spawned process, so
that one run's freed memory does not hide the next one's growth. Memory is called flat when the least-squares
slope of RSS over the samples after a warm-up (:data:`WARMUP`, the first 10 % of the run: caches and NumPy's
allocator settle) projects a growth over that window of at most :data:`FLAT_TOLERANCE` bytes (or 0.5 % of the
RSS at the end of the warm-up, the larger). Every observation and reward is also checked for NaN/inf.
Called by ``scripts/soak.py``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context

import numpy as np

__all__ = ["rss_bytes", "peak_rss_bytes", "flatness", "soak_single", "soak_vector", "memory_per_env", "array_bytes",
           "size_table", "in_fresh_process"]

ENV_ID = "NeedleSteering-v0"
WARMUP = 0.1
FLAT_TOLERANCE = 2 * 2**20  # bytes
_PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_bytes() -> int:
    """Resident set size of this process in bytes (second field of ``/proc/self/statm``, in pages)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * _PAGE


def peak_rss_bytes() -> int:
    """The largest resident set size of this process so far (``VmHWM`` of ``/proc/self/status``), bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    raise RuntimeError("no VmHWM line in /proc/self/status")


def flatness(x, rss) -> dict:
    """Start / end / max RSS of the samples ``rss`` taken at ``x`` (steps or episodes), the slope after the warm-up
    (bytes per unit of ``x``) and ``flat`` (see the module docstring)."""
    x, rss = np.asarray(x, dtype=np.float64), np.asarray(rss, dtype=np.float64)
    w = x >= x[0] + WARMUP * (x[-1] - x[0])
    xs, ys = x[w], rss[w]
    slope = float(np.polyfit(xs, ys, 1)[0]) if xs.size >= 3 and np.ptp(xs) > 0 else 0.0
    growth = slope * float(np.ptp(xs)) if xs.size else 0.0
    tol = max(FLAT_TOLERANCE, 0.005 * float(ys[0]))
    return dict(rss_start=int(rss[0]), rss_after_warmup=int(ys[0]), rss_end=int(rss[-1]), rss_max=int(rss.max()),
                slope_bytes_per_unit=slope, projected_growth_bytes=growth, tolerance_bytes=tol,
                flat=bool(growth <= tol), samples=int(rss.size))


def _actions(rng: np.random.Generator, shape) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, size=shape).astype(np.float32)


def soak_single(n_steps: int = 10**6, obs_mode: str = "estimate", sample_every: int = 10_000, seed: int = 0,
                **env_kwargs) -> dict:
    """``n_steps`` steps of one env with random actions, reset by hand; RSS every ``sample_every`` steps."""
    import gymnasium as gym

    import needle_gym  # noqa: F401  (registers the env)

    env = gym.make(ENV_ID, obs_mode=obs_mode, **env_kwargs)
    env.reset(seed=seed)
    actions = _actions(np.random.default_rng(seed), (4096,) + env.action_space.shape)
    xs, rss = [0], [rss_bytes()]
    episodes = nonfinite = 0
    t0 = time.perf_counter()
    for i in range(1, n_steps + 1):
        obs, r, term, trunc, _ = env.step(actions[i % 4096])
        if not (np.isfinite(obs).all() and np.isfinite(r)):
            nonfinite += 1
        if term or trunc:
            episodes += 1
            env.reset()
        if i % sample_every == 0:
            xs.append(i)
            rss.append(rss_bytes())
    dt = time.perf_counter() - t0
    env.close()
    return dict(kind="single", obs_mode=obs_mode, steps=n_steps, episodes=episodes, nonfinite_steps=nonfinite,
                seconds=dt, steps_per_s=n_steps / dt, env_kwargs=env_kwargs, **flatness(xs, rss))


def soak_vector(num_envs: int = 1024, n_episodes: int = 10**4, obs_mode: str = "estimate", max_time: float = 5.0,
                sample_every: int = 10, seed: int = 0, **env_kwargs) -> dict:
    """A native vector env of ``num_envs`` envs (episodes of at most ``max_time`` s) stepped with random actions
    until ``n_episodes`` episodes have ended; RSS every ``sample_every`` vector steps (the x axis: episodes)."""
    import gymnasium as gym

    import needle_gym  # noqa: F401

    env = gym.make_vec(ENV_ID, num_envs=num_envs, obs_mode=obs_mode, max_time=max_time, **env_kwargs)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    xs, rss = [0], [rss_bytes()]
    episodes = steps = nonfinite = 0
    t0 = time.perf_counter()
    while episodes < n_episodes:
        obs, r, term, trunc, _ = env.step(_actions(rng, env.action_space.shape))
        steps += 1
        nonfinite += int((~np.isfinite(obs).all(axis=1) | ~np.isfinite(r)).sum())
        episodes += int((term | trunc).sum())
        if steps % sample_every == 0:
            xs.append(episodes)
            rss.append(rss_bytes())
    dt = time.perf_counter() - t0
    xs.append(episodes)
    rss.append(rss_bytes())
    env.close()
    return dict(kind="vector", obs_mode=obs_mode, num_envs=num_envs, max_time=max_time, vector_steps=steps,
                episodes=episodes, nonfinite_env_steps=nonfinite, seconds=dt, env_steps_per_s=steps * num_envs / dt,
                **flatness(xs, rss))


def array_bytes(obj, prefix: str = "env", depth: int = 5, _seen=None) -> dict[str, int]:
    """Bytes of the NumPy arrays reachable from ``obj`` through attributes, dicts, lists and tuples of the
    project's objects (``needle_gym``, ``needle_gym.filters``, ``needle_gym.controllers``), by path; a list of
    generators counts as
    ``<path> (N x Generator)`` with the size of a new generator measured by tracemalloc."""
    seen = set() if _seen is None else _seen
    out: dict[str, int] = {}
    if id(obj) in seen or depth < 0:
        return out
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        if obj.base is None or not isinstance(obj.base, np.ndarray):
            out[prefix] = obj.nbytes
        return out
    if isinstance(obj, (list, tuple)):
        if obj and isinstance(obj, list) and all(type(v) is int for v in obj):  # e.g. LeanBatchDraws' states
            out[f"{prefix} ({len(obj)} x int)"] = sum(map(sys.getsizeof, obj)) + 8 * len(obj)
            return out
        if obj and all(isinstance(g, np.random.Generator) for g in obj):
            new = [g for g in obj if id(g) not in seen]  # (one generator held in two lists counts once)
            seen.update(id(g) for g in new)
            if new:
                out[f"{prefix} ({len(new)} x Generator)"] = len(new) * _generator_bytes()
            return out
        for i, v in enumerate(obj):
            out.update(array_bytes(v, f"{prefix}[{i}]", depth - 1, seen))
        return out
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(array_bytes(v, f"{prefix}[{k!r}]", depth - 1, seen))
        return out
    mod = type(obj).__module__.split(".")[0]
    if mod in ("needle_gym", "filters", "controllers") and hasattr(obj, "__dict__"):
        for k, v in vars(obj).items():
            out.update(array_bytes(v, f"{prefix}.{k}", depth - 1, seen))
    return out


def _generator_bytes(n: int = 2000) -> int:
    """Bytes of one ``np.random.default_rng(seed)`` (PCG64 and its Generator), measured by tracemalloc."""
    import tracemalloc

    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    keep = [np.random.default_rng(i) for i in range(n)]
    size = (tracemalloc.get_traced_memory()[0] - before) / n
    tracemalloc.stop()
    del keep
    return int(size)


def memory_per_env(num_envs: int, obs_mode: str = "estimate", steps: int = 10, repeats: int = 3, seed: int = 0,
                   block_steps: int = 0, lean_draws: bool | None = None) -> dict:
    """RSS growth per env of ``make_vec`` + ``reset`` + the runs below (at the end, ``bytes_per_env``, and at its
    highest, ``peak_bytes_per_env``: the process's peak RSS less its RSS before ``make_vec``), the bytes per env
    of the env's arrays by path (largest first), and two throughputs (env-steps/s):

    * ``env_steps_per_s``: the fastest of ``repeats`` runs of ``steps`` steps after one warm-up step, one action
      for all steps: the cost of a step when no env refills its draws and (so soon after the reset) none ends;
    * ``block_env_steps_per_s`` (if ``block_steps``): one run of ``block_steps`` steps right after those, a new
      random action each step: with the envs' episode ends, autoresets and draw refills (``BLOCK`` = 256 steps
      holds one refill of every env; :class:`~needle_gym.plant.lean_draws.LeanBatchDraws` refills every ``CHUNK``).

    ``lean_draws``: the vector env's keyword (``None``: its automatic choice)."""
    import gymnasium as gym

    import needle_gym  # noqa: F401

    rng = np.random.default_rng(seed)
    r0 = rss_bytes()
    env = gym.make_vec(ENV_ID, num_envs=num_envs, obs_mode=obs_mode, lean_draws=lean_draws)
    t0 = time.perf_counter()
    env.reset(seed=seed)
    reset_s = time.perf_counter() - t0
    a = _actions(rng, env.action_space.shape)
    env.step(a)
    dt = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            env.step(a)
        dt = min(dt, time.perf_counter() - t0)
    out = dict(num_envs=num_envs, obs_mode=obs_mode, lean_draws=bool(env.unwrapped.lean_draws), reset_s=reset_s,
               env_steps_per_s=steps * num_envs / dt)
    if block_steps:
        pool = [_actions(rng, env.action_space.shape) for _ in range(8)]
        t0 = time.perf_counter()
        for k in range(block_steps):
            env.step(pool[k % 8])
        out["block_env_steps_per_s"] = block_steps * num_envs / (time.perf_counter() - t0)
    r1, peak = rss_bytes(), peak_rss_bytes()
    parts = array_bytes(env.unwrapped if hasattr(env, "unwrapped") else env)
    top = sorted(parts.items(), key=lambda kv: -kv[1])[:8]
    return dict(out, rss_delta_bytes=r1 - r0, bytes_per_env=(r1 - r0) / num_envs,
                peak_rss_bytes=peak, peak_bytes_per_env=(peak - r0) / num_envs,
                arrays_bytes_per_env=sum(parts.values()) / num_envs, largest=[(k, v / num_envs) for k, v in top])


def size_table(results) -> str:
    """A Markdown table of :func:`memory_per_env` results (other results are skipped), in their order: envs, obs
    mode, draws layout, RSS per env at the end and at the peak, the total at the peak (GB = 10^9 B), and both
    throughputs (M env-steps/s), each relative to the best of its obs mode in ``results``."""
    rows = [r for r in results if "bytes_per_env" in r]
    best = {}
    for r in rows:
        for key in ("env_steps_per_s", "block_env_steps_per_s"):
            best[r["obs_mode"], key] = max(best.get((r["obs_mode"], key), 0.0), r.get(key, 0.0))
    lines = ["| envs | obs_mode | draws | RSS per env, end / peak (KB) | peak RSS (GB) | steps (M/s, x best) | "
             "256-step runs (M/s, x best) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        rates = []
        for key in ("env_steps_per_s", "block_env_steps_per_s"):
            v = r.get(key)
            rates.append("-" if v is None else f"{v / 1e6:.2f} ({v / best[r['obs_mode'], key]:.2f}x)")
        lines.append(f"| {r['num_envs']:,} | {r['obs_mode']} | {'lean' if r['lean_draws'] else 'blocks'} | "
                     f"{r['bytes_per_env'] / 1e3:.1f} / {r['peak_bytes_per_env'] / 1e3:.1f} | "
                     f"{r['peak_bytes_per_env'] * r['num_envs'] / 1e9:.2f} | {rates[0]} | {rates[1]} |")
    return "\n".join(lines)


def in_fresh_process(fn, **kwargs) -> dict:
    """``fn(**kwargs)`` in a new spawned process (a clean RSS baseline); returns its result."""
    with ProcessPoolExecutor(max_workers=1, mp_context=get_context("spawn")) as pool:
        return pool.submit(fn, **kwargs).result()


def run(single_steps: int = 10**6, vector_episodes: int = 10**4, vector_envs: int = 1024, max_time: float = 5.0,
        sizes=(4096, 65536), modes=("state", "estimate"), out=print, block_steps: int = 256,
        lean_draws=(None,)) -> list[dict]:
    """Every soak run (skipped when its count is 0) and memory measurement (for each of ``lean_draws``, the vector
    env's keyword), each in a fresh process; ``out`` gets one JSON line per result."""
    results = []
    for mode in modes if single_steps or vector_episodes else ():
        every = max(1, single_steps // 100)
        for fn, kw in ((soak_single, dict(n_steps=single_steps, obs_mode=mode, sample_every=every)),
                       (soak_vector, dict(num_envs=vector_envs, n_episodes=vector_episodes, obs_mode=mode,
                                          max_time=max_time))):
            if not (kw.get("n_steps") or kw.get("n_episodes")):
                continue
            res = in_fresh_process(fn, **kw)
            results.append(res)
            out(json.dumps(res))
    for n in sizes:
        for mode in modes:
            for lean in lean_draws:
                res = in_fresh_process(memory_per_env, num_envs=n, obs_mode=mode, block_steps=block_steps,
                                       lean_draws=lean)
                results.append(res)
                out(json.dumps(res))
    return results
