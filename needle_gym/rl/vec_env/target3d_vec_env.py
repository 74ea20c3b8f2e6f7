"""The 3-D task as a stable-baselines3 ``VecEnv``: :class:`~needle_gym.target3d.vector.NeedleTarget3DVectorEnv`, all
envs and their filters in one batch, with SB3's conventions.

SB3 resets a finished env at once: ``step_wait`` returns the new episode's first observation for it and puts the
last one in ``infos[i]["terminal_observation"]`` (``"TimeLimit.truncated"``: truncated, not terminated). The reset
draws from that env's own generator where the native env's next-step autoreset would, so env i still follows a
single env seeded ``seed + i`` (tested). ``infos[i]`` also holds ``success``, ``obstacle_hit``,
``out_of_workspace`` and, on the step that reaches the target's depth, ``targeting_error``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from needle_gym.rl.vec_env.base import check_int
from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

__all__ = ["Target3DSB3VecEnv"]

_INFO = ("success", "obstacle_hit", "out_of_workspace")


class Target3DSB3VecEnv(VecEnv):
    """``num_envs`` 3-D needle envs as one SB3 ``VecEnv`` (module docstring); every other keyword goes to
    :class:`~needle_gym.target3d.vector.NeedleTarget3DVectorEnv`. ``get_attr`` answers the batch's attribute for
    every env; ``set_attr`` and ``env_method`` are refused (one batch holds one value; rebuild the env)."""

    def __init__(self, num_envs: int = 8, **env_kwargs):
        n = check_int("num_envs", num_envs)
        self.env_kwargs = dict(env_kwargs)
        self.venv = NeedleTarget3DVectorEnv(n, **env_kwargs)
        super().__init__(n, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions = np.zeros((n, 2))
        self._started = False

    def reset(self):
        seeds = self._seeds
        seed = None
        if any(s is not None for s in seeds):
            if any(s is None or int(s) != int(seeds[0]) + i for i, s in enumerate(seeds)):
                raise ValueError(f"the batch seeds env i with seed + i; seed() all envs, got seeds {seeds!r}")
            seed = int(seeds[0])
        obs, _ = self.venv.reset(seed=seed)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        self._reset_seeds()
        self._started = True
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)

    def step_wait(self):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        obs, reward, te, tr, info = self.venv.step(self._actions)
        done = te | tr
        infos = []
        for i in range(self.num_envs):
            d = {k: bool(info[k][i]) for k in _INFO}
            if info["reached"][i]:
                d["targeting_error"] = float(info["targeting_error"][i])
            d["TimeLimit.truncated"] = bool(tr[i] and not te[i])
            infos.append(d)
        if done.any():
            idx = np.flatnonzero(done)
            for i in idx.tolist():
                infos[i]["terminal_observation"] = obs[i].copy()
            self.venv._reset_rows(idx)  # SB3's reset now: the draws the native next-step autoreset would take
            obs = self.venv._observation()
        return obs, np.asarray(reward, dtype=np.float32), done, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self.venv, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise ValueError(f"set_attr({attr_name!r}): one batch holds one setting for all envs; build a new "
                         "Target3DSB3VecEnv with it")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        raise ValueError(f"env_method({method_name!r}): the envs are rows of one batch; call the batch "
                         "(.venv) instead")

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))
