"""Throughput of the SB3 adapter (:class:`~needle_gym.rl.vec_env.NeedleSB3VecEnv`, one batched env, with the
action-repeat wrapper :class:`~needle_gym.rl.vec_env.VecActionRepeat` as training uses it:
:func:`~needle_gym.rl.vec_env.make_sb3_vec_env`) against SB3's own ``make_vec_env`` with ``DummyVecEnv`` (N single
envs in a loop, each holding its action in the single-env :class:`~needle_gym.rl.env_wrappers.ActionRepeat`),
measured in the same process.

Figures (medians of ``repeats`` timed runs after a warm-up, the adapter's and DummyVecEnv's runs taking turns,
:func:`~needle_gym.bench.timing.medians_in_turn`; ratios are adapter / DummyVecEnv):

* VecEnv stepping with random actions, 16 envs, on the ASVD-UKF estimate (the env's default observation and
  the shipped policies' training setting: the adapter batches the 16 filters, DummyVecEnv runs 16 single
  filters): env-steps/s, without and with the training's 0.5 s action holds (action_repeat=10, the single envs
  wrapped in the equivalent :class:`~needle_gym.rl.env_wrappers.ActionRepeat`);
* the same on true-state observations (no filter), for reference, without a target: there each single env is
  a written-out float step, so batching 16 envs gains less;
* PPO training throughput on the estimate (``learn``, 16 envs, 64 steps per env per rollout, 4 epochs, 64x64
  MLP, one torch thread): SB3 timesteps/s, wall time including the gradient updates.

Called by ``needle-gym bench`` (section "rl", :mod:`needle_gym.cli`) as ``run(repeats=3)``.
"""

from __future__ import annotations

import time

import numpy as np

from needle_gym.bench.timing import medians_in_turn

__all__ = ["run", "step_once", "ppo_once"]

N_ENVS = 16


def _adapter(n, action_repeat=1, **kw):
    from stable_baselines3.common.vec_env import VecMonitor

    from needle_gym.rl.vec_env import make_sb3_vec_env

    return VecMonitor(make_sb3_vec_env(n, action_repeat=action_repeat, **kw))


def _dummy(n, action_repeat=1, **kw):
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv

    import needle_gym  # noqa: F401
    from needle_gym.rl.env_wrappers import ActionRepeat

    if action_repeat == 1:
        return make_vec_env("NeedleSteering-v0", n_envs=n, env_kwargs=kw, vec_env_cls=DummyVecEnv)
    return make_vec_env("NeedleSteering-v0", n_envs=n, env_kwargs=kw, vec_env_cls=DummyVecEnv,
                        wrapper_class=ActionRepeat, wrapper_kwargs={"k": action_repeat})


def step_once(make, n_decisions: int, action_repeat: int = 1, **kw):
    """``(once, venv)``: ``once(warm)`` gives env-steps/s (control periods) of ``make(N_ENVS, ...)`` stepped with
    random actions for ``n_decisions`` decisions (a tenth to warm up)."""
    venv = make(N_ENVS, action_repeat=action_repeat, **kw)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    acts = rng.uniform(-1, 1, (64, N_ENVS, 1)).astype(np.float32)

    def once(warm=False):
        m = max(1, n_decisions // 10) if warm else n_decisions
        t0 = time.perf_counter()
        for i in range(m):
            venv.step(acts[i % 64])
        return m * N_ENVS * action_repeat / (time.perf_counter() - t0)

    return once, venv


def ppo_once(make, timesteps: int, action_repeat: int = 10, **kw):
    """``(once, venv)``: ``once(warm)`` gives SB3 timesteps/s of PPO ``learn`` for ``timesteps`` on ``make(N_ENVS,
    ...)`` (VecNormalize on, one torch thread; one rollout to warm up)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    venv = VecNormalize(make(N_ENVS, action_repeat=action_repeat, **kw))
    venv.seed(0)
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=256, n_epochs=4, seed=0, device="cpu",
                policy_kwargs={"net_arch": [64, 64]})

    def once(warm=False):
        m = N_ENVS * 64 if warm else timesteps
        t0 = time.perf_counter()
        model.learn(m, reset_num_timesteps=False)
        return m / (time.perf_counter() - t0)

    return once, venv


def _in_turn(pairs: dict, repeats: int) -> dict[str, float]:
    """:func:`~needle_gym.bench.timing.medians_in_turn` of ``{name: (once, venv)}``, the venvs closed after."""
    try:
        return medians_in_turn({key: once for key, (once, _) in pairs.items()}, repeats)
    finally:
        for _, venv in pairs.values():
            venv.close()


def run(repeats: int = 3, quick: bool = False) -> list[dict]:
    """The adapter's throughput figures against ``make_vec_env`` + ``DummyVecEnv`` (``ok``: target met)."""
    nd = 200 if quick else 1000
    rows = []
    for mode, targeted in (("estimate", True), ("state", False)):
        kw = {"obs_mode": mode}
        for k, label in ((1, "no action repeat"), (10, "action_repeat=10")):
            n = nd // k * 2 if k > 1 else nd
            if mode == "estimate":
                n //= 4
            r = _in_turn({"dummy": step_once(_dummy, n, k, **kw), "ours": step_once(_adapter, n, k, **kw)}, repeats)
            dummy, ours = r["dummy"], r["ours"]
            what = f"{N_ENVS} envs, obs_mode={mode}, {label}"
            rows.append(dict(name=f"make_vec_env DummyVecEnv, {what}, reference", value=dummy, unit="env-steps/s",
                             target="-", ok=True))
            target = ">= 1.5 x DummyVecEnv" if targeted else "-"
            rows.append(dict(name=f"NeedleSB3VecEnv, {what}", value=ours, unit="env-steps/s", target=target,
                             ratio=ours / dummy, ok=ours >= 1.5 * dummy if targeted else True))
    kw = {"obs_mode": "estimate"}
    ts = N_ENVS * 64 * (2 if quick else 4)
    r = _in_turn({"dummy": ppo_once(_dummy, ts, 10, **kw), "ours": ppo_once(_adapter, ts, 10, **kw)}, repeats)
    dummy, ours = r["dummy"], r["ours"]
    what = f"{N_ENVS} envs, obs_mode=estimate, action_repeat=10"
    rows.append(dict(name=f"PPO learn on DummyVecEnv, {what}, reference", value=dummy, unit="timesteps/s",
                     target="-", ok=True))
    rows.append(dict(name=f"PPO learn on NeedleSB3VecEnv, {what}", value=ours, unit="timesteps/s",
                     target=">= 1.2 x DummyVecEnv", ratio=ours / dummy, ok=ours >= 1.2 * dummy))
    return rows


if __name__ == "__main__":  # pragma: no cover
    for row in run():
        print(row)
