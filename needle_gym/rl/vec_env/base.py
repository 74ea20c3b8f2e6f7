"""What the VecEnv wrappers share: the bound and check of their counts, the stacked observation space,
and a wrapper base whose own settings ``get_attr`` / ``set_attr`` reach."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnvWrapper

__all__ = ["MAX_COUNT", "check_int", "stacked_space", "OwnAttrsWrapper"]


#: the largest count a wrapper takes (action repeat, history, its stride, envs): beyond it a step would not return
MAX_COUNT = 100_000


def check_int(name: str, value, low: int = 1, high: int = MAX_COUNT) -> int:
    """``value`` as an int in ``low..high`` (``ValueError`` naming ``name`` otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)) or not np.isfinite(value) \
            or int(value) != value or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in {low}..{high}, got {name}={value!r}")
    return int(value)


def stacked_space(space: spaces.Box, history: int) -> spaces.Box:
    """The Box of ``history`` stacked copies of ``space`` (flat, oldest first)."""
    if history == 1:
        return space
    return spaces.Box(np.tile(space.low, history), np.tile(space.high, history), dtype=space.dtype)


class OwnAttrsWrapper(VecEnvWrapper):
    """``get_attr`` / ``set_attr`` answer the wrapper's own settings (:attr:`OWN`), everything else goes to the
    inner env. ``set_attr`` of an own setting changes it for all envs (one wrapper holds one value: a subset of
    indices is a ``ValueError``) if it is in :attr:`SETTABLE`, else it is a ``ValueError`` naming
    ``make_sb3_vec_env`` (the setting fixes the observation space and the history buffer)."""

    OWN: tuple[str, ...] = ()
    SETTABLE: tuple[str, ...] = ()

    def get_attr(self, attr_name: str, indices=None) -> list:
        if attr_name in self.OWN:
            return [getattr(self, attr_name) for _ in self._get_indices(indices)]
        return self.venv.get_attr(attr_name, indices)

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        if attr_name not in self.OWN:
            return self.venv.set_attr(attr_name, value, indices)
        n, cls = self.num_envs, type(self).__name__
        if attr_name not in self.SETTABLE:
            raise ValueError(f"{attr_name} is fixed when {cls} is built (it sets the observation space and the "
                             f"history buffer): build a new chain, make_sb3_vec_env(num_envs, {attr_name}=...)")
        if sorted({int(i) % n for i in self._get_indices(indices)}) != list(range(n)):
            raise ValueError(f"set_attr({attr_name!r}) must target all {n} envs: {cls} holds one {attr_name} for "
                             "the batch (per env: a DummyVecEnv of make_single_env envs)")
        setattr(self, attr_name, check_int(attr_name, value))
