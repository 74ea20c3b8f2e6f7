"""Speed of the environment, measured against Gymnasium's Pendulum-v1 in the same process.

Each figure is the median of ``repeats`` timed runs after a warm-up; a row compared with a reference (Pendulum-v1,
``SyncVectorEnv``) is timed in turn with it (:func:`~needle_gym.bench.timing.median_rates_in_turn`), each row with
its own reference runs, so the machine's speed cancels out of the ratio. Called by ``needle-gym bench``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from needle_gym.bench.timing import median_rate, median_rates_in_turn

__all__ = ["median_rate", "single_env_loop", "vector_env_rate", "vec_stepper", "native_vs_sync_rows", "run"]


def single_env_loop(env_id: str, **kwargs):
    """``loop(k)``: ``k`` steps of ``gym.make(env_id, **kwargs)`` (its default wrappers included) with a fixed
    action, resetting at an episode's end (after ``reset(seed=0)``)."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.1, dtype=np.float32)

    def loop(k):
        for _ in range(k):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()

    return loop


def vector_env_rate(num_envs: int, n: int, repeats: int, vectorization_mode: str = "vector_entry_point",
                    **kwargs) -> float:
    """Env-steps per second of ``make_vec`` (``n`` batched steps of ``num_envs`` envs): the native vector env, or
    with ``vectorization_mode="sync"`` Gymnasium's ``SyncVectorEnv`` of single envs."""
    return median_rate(vec_stepper(num_envs, vectorization_mode, **kwargs), n, repeats) * num_envs


#: Batch sizes of the native-vs-SyncVectorEnv rows, and env-steps per timed run by obs_mode (full, quick).
NATIVE_VS_SYNC_ENVS = (1, 2, 16, 1024)
_BUDGET = {"state": (40000, 4000), "estimate": (6000, 1200)}


def vec_stepper(num_envs: int, vectorization_mode: str, env_id: str = "NeedleSteering-v0", action=(0.1,), **kwargs):
    """``loop(k)``: ``k`` batched steps of ``make_vec(env_id)`` with the fixed ``action`` (after
    ``reset(seed=0)``)."""
    env = gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=vectorization_mode, **kwargs)
    env.reset(seed=0)
    actions = np.tile(np.asarray(action, dtype=np.float32), (num_envs, 1))

    def loop(k):
        for _ in range(k):
            env.step(actions)

    return loop


def native_vs_sync_rows(repeats: int = 5, quick: bool = False) -> list[dict]:
    """Native vector env against ``SyncVectorEnv`` (both from ``make_vec``) at :data:`NATIVE_VS_SYNC_ENVS` envs in
    ``obs_mode`` state and estimate: env-steps/s, medians of ``repeats`` runs timed in turn
    (:func:`~needle_gym.bench.timing.median_rates_in_turn`); target: at least as fast."""
    rows = []
    for mode, budget in _BUDGET.items():
        for n in NATIVE_VS_SYNC_ENVS:
            steps = max(3, budget[quick] // n)
            loops = {"sync": vec_stepper(n, "sync", obs_mode=mode),
                     "native": vec_stepper(n, "vector_entry_point", obs_mode=mode)}
            rates = median_rates_in_turn(loops, steps, repeats)
            sync, native = rates["sync"] * n, rates["native"] * n
            rows.append(dict(name=f"SyncVectorEnv, {n} envs, obs_mode={mode}, reference", value=sync,
                             unit="env-steps/s", target="-", ok=True))
            rows.append(dict(name=f"native vector env, {n} envs, obs_mode={mode}", value=native, unit="env-steps/s",
                             target=">= 1.0 x SyncVectorEnv", ratio=native / sync, ok=native >= sync))
    return rows


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    """The environment's speed figures, each with its target (``ok`` says whether it was met)."""
    import needle_gym  # noqa: F401  (registers the env)

    n1, nv = (4000, 40) if quick else (20000, 300)
    pendulum = single_env_loop("Pendulum-v1")

    def vs_pendulum(n, **kwargs):  # (the env's steps/s, Pendulum-v1's timed in turn with it)
        r = median_rates_in_turn({"pendulum": pendulum, "env": single_env_loop("NeedleSteering-v0", **kwargs)}, n,
                                 repeats)
        return r["env"], r["pendulum"]

    meas, pend = vs_pendulum(n1, obs_mode="measurement")
    rows = [dict(name="Pendulum-v1 (gym.make), reference (timed in turn with the first row below)", value=pend,
                 unit="steps/s", target="-", ok=True),
            dict(name="single env, obs_mode=measurement", value=meas, unit="steps/s", reference=pend,
                 target=">= 0.5 x Pendulum-v1", ratio=meas / pend, ok=meas >= 0.5 * pend)]
    vec = vector_env_rate(1024, nv, repeats, obs_mode="measurement")
    rows.append(dict(name="vector env, 1024 envs, obs_mode=measurement", value=vec, unit="env-steps/s",
                     target=">= 2,000,000", ok=vec >= 2e6))
    # the in-env filter on the compiled kernel (issue 26): one env against Pendulum-v1, 1,024 and 65,536 envs
    for flt, aug in (("asvd-ukf", False), ("asvd-ukf", True), ("robust-ukf", False), ("robust-ukf", True)):
        label = f"{flt}{' + curvature state' if aug else ''}"
        est, pend = vs_pendulum(n1 // 2, obs_mode="estimate", filter=flt, estimate_curvature=aug)
        rows.append(dict(name=f"single env, obs_mode=estimate ({label})", value=est, unit="steps/s", reference=pend,
                         target=">= 1.0 x Pendulum-v1", ratio=est / pend, ok=est >= pend))
    for n_envs, steps in ((1024, nv // 3), (65536, max(3, nv // 100))):
        for flt, aug in (("asvd-ukf", False), ("robust-ukf", True)):
            label = f"{flt}{' + curvature state' if aug else ''}"
            v = vector_env_rate(n_envs, steps, repeats, obs_mode="estimate", filter=flt, estimate_curvature=aug)
            rows.append(dict(name=f"vector env, {n_envs} envs, obs_mode=estimate ({label})", value=v,
                             unit="env-steps/s", target=">= 500,000" if n_envs == 1024 else "-",
                             ok=v >= 5e5 if n_envs == 1024 else True))
    rows += native_vs_sync_rows(repeats, quick)
    return rows
