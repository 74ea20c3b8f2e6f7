"""Stack the last observations, as a stable-baselines3 ``VecEnvWrapper`` on any ``VecEnv``.

* :class:`VecObservationHistory` (``history=h``, ``stride=s``, ``reduce``): the observation is h frames of the
  inner env's observations, oldest first, by the one rule of :mod:`needle_gym.controllers.history` (the frame of every
  s-th period, the mean of each s periods, or geometric blocks); a new episode fills every slot with its first
  observation; ``terminal_observation`` becomes the stacked frames of the episode's last period.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from needle_gym.controllers.history import HistoryBuffer, check_history_reduce, history_window
from needle_gym.rl.vec_env.base import OwnAttrsWrapper, check_int, stacked_space

__all__ = ["VecObservationHistory"]


class VecObservationHistory(OwnAttrsWrapper):
    """The last ``history`` frames of the inner env's observations (:mod:`needle_gym.controllers.history`), flat, oldest
    first, shape ``(num_envs, history * d)`` float32; see the module docstring."""

    OWN = ("history", "history_stride", "history_reduce")

    def __init__(self, venv, history: int, *, stride: int = 1, reduce: str = "last"):
        self.history = check_int("history", history)
        self.history_stride = check_int("history_stride", stride)
        self.history_reduce = check_history_reduce(reduce)
        space = venv.observation_space
        if not isinstance(space, spaces.Box) or len(space.shape) != 1:
            raise ValueError(f"VecObservationHistory needs a flat Box observation space, got {space!r}")
        window = history_window(self.history, self.history_stride, self.history_reduce)
        super().__init__(venv, observation_space=stacked_space(space, self.history))
        self._buf = HistoryBuffer(venv.num_envs, window, space.shape[0])

    def _stack(self, rows=None) -> np.ndarray:
        return self._buf.stack(self.history, self.history_stride, self.history_reduce, rows)

    def reset(self):
        obs = self.venv.reset()
        self._buf.fill(slice(None), np.asarray(obs))
        return self._stack()

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        """The inner env's ``env_method``; ``"reset"`` of some envs also starts their history anew (every slot
        their first observation) and returns their stacked observations."""
        out = self.venv.env_method(method_name, *method_args, indices=indices, **method_kwargs)
        if method_name != "reset":
            return out
        rows = np.array([int(i) % self.num_envs for i in self._get_indices(indices)], dtype=np.int64)
        first = np.zeros((self.num_envs, self._buf.buf.shape[2]), dtype=self._buf.buf.dtype)
        first[rows] = np.stack([np.asarray(o) for o, _ in out])
        self._buf.fill(rows, first)
        stacked = self._stack(rows)
        return [(stacked[j], info) for j, (_, info) in enumerate(out)]

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        obs = np.asarray(obs)
        if dones.any():
            rows = np.flatnonzero(dones)
            last = obs.copy()
            for i in rows:
                last[i] = infos[i]["terminal_observation"]
            self._buf.push(last)
            final = self._stack(rows)
            for j, i in enumerate(rows):
                infos[i]["terminal_observation"] = final[j]
            self._buf.fill(rows, obs)
        else:
            self._buf.push(obs)
        return self._stack(), rewards, dones, infos
