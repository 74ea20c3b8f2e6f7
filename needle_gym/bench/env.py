"""Speed of the environment, measured against Gymnasium's Pendulum-v1 in the same process.

Each figure is the median of ``repeats`` timed runs after a warm-up; ratios compare medians taken in the same
process, so the machine's speed cancels out. Called by ``needle-gym bench``.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from .timing import median_rate

__all__ = ["median_rate", "single_env_rate", "vector_env_rate", "run"]


def single_env_rate(env_id: str, n: int, repeats: int, **kwargs) -> float:
    """Steps per second of ``gym.make(env_id, **kwargs)`` (its default wrappers included) with a fixed action."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    action = np.full(env.action_space.shape, 0.1, dtype=np.float32)

    def loop(k):
        for _ in range(k):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()

    return median_rate(loop, n, repeats)


def vector_env_rate(num_envs: int, n: int, repeats: int, **kwargs) -> float:
    """Env-steps per second of the native vector env (``n`` batched steps of ``num_envs`` envs)."""
    env = gym.make_vec("NeedleSteering-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", **kwargs)
    env.reset(seed=0)
    actions = np.full((num_envs, 1), 0.1, dtype=np.float32)

    def loop(k):
        for _ in range(k):
            env.step(actions)

    return median_rate(loop, n, repeats) * num_envs


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    """The environment's speed figures, each with its target (``ok`` says whether it was met)."""
    import needle_gym  # noqa: F401  (registers the env)

    n1, nv = (4000, 40) if quick else (20000, 300)
    pend = single_env_rate("Pendulum-v1", n1, repeats)
    rows = [dict(name="Pendulum-v1 (gym.make), reference", value=pend, unit="steps/s", target="-", ok=True)]
    meas = single_env_rate("NeedleSteering-v0", n1, repeats, obs_mode="measurement")
    rows.append(dict(name="single env, obs_mode=measurement", value=meas, unit="steps/s",
                     target=">= 0.5 x Pendulum-v1", ratio=meas / pend, ok=meas >= 0.5 * pend))
    vec = vector_env_rate(1024, nv, repeats, obs_mode="measurement")
    rows.append(dict(name="vector env, 1024 envs, obs_mode=measurement", value=vec, unit="env-steps/s",
                     target=">= 2,000,000", ok=vec >= 2e6))
    try:
        # 0.2x since one implementation per algorithm (issue 9 allows it): the plant and the filter's float kernels
        # lost their written-out copies of the RK4 stages and scalar twins of Sage-Husa / the adaptive factor
        est = single_env_rate("NeedleSteering-v0", n1 // 4, repeats, obs_mode="estimate")
        rows.append(dict(name="single env, obs_mode=estimate (asvd-ukf)", value=est, unit="steps/s",
                         target=">= 0.2 x Pendulum-v1", ratio=est / pend, ok=est >= 0.2 * pend))
        vest = vector_env_rate(1024, nv // 3, repeats, obs_mode="estimate")
        rows.append(dict(name="vector env, 1024 envs, obs_mode=estimate (asvd-ukf)", value=vest,
                         unit="env-steps/s", target=">= 500,000", ok=vest >= 5e5))
    except NotImplementedError:
        pass
    return rows
