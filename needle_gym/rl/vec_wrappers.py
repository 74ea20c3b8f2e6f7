"""Action repeat and observation history as stable-baselines3 ``VecEnvWrapper`` s, usable on any ``VecEnv``.

In the style of SB3's ``VecFrameStack``: they wrap the batched adapter
(:class:`~needle_gym.sb3_vec_env.NeedleSB3VecEnv`), a ``DummyVecEnv`` or a ``SubprocVecEnv`` of single envs alike,
and an rl-zoo run can put them in its wrapper chain. Stack them with the history inside the repeat, so that every
control period enters the history::

    venv = VecActionRepeat(VecObservationHistory(NeedleSB3VecEnv(16), 3, stride=4), 10)

(:func:`needle_gym.sb3_vec_env.make_sb3_vec_env` builds exactly that chain; in an rl-baselines3-zoo hyperparameter
file the same chain is ``vec_env_wrapper: [{needle_gym.rl.vec_wrappers.VecObservationHistory: {history: 3,
stride: 4}}, {needle_gym.rl.vec_wrappers.VecActionRepeat: {action_repeat: 10}}]``, applied in that order.)

* :class:`VecActionRepeat` (``k``): hold each action for k steps of the inner env (k control periods); one
  ``step`` is one decision, its reward the sum of the k periods' rewards (summed in float64, returned as
  float32). An env whose episode ends inside a held action ends the decision there: ``dones[i]`` is set, its
  ``infos[i]`` is the info of the period it ended in (``terminal_observation``, ``TimeLimit.truncated``), and
  only its own periods are credited (reward, ``periods``, the summed info keys such as ``sq_err``). The inner
  env has already restarted that env (SB3's auto-reset); the wrapper plays ``a = 0`` there for the remaining
  periods of the decision, whose rewards are not credited, so the new episode's first decision comes up to
  k - 1 periods after its start. ``infos[i]["periods"]``: the periods the decision covered.
* :class:`VecObservationHistory` (``history=h``, ``stride=s``, ``reduce``): the observation is h frames of the
  inner env's observations, oldest first, by the one rule of :mod:`controllers.history` (the frame of every s-th
  period, the mean of each s periods, or geometric blocks); a new episode fills every slot with its first
  observation; ``terminal_observation`` becomes the stacked frames of the episode's last period.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnvWrapper

from controllers.history import HistoryBuffer, check_history_reduce, history_window

__all__ = ["VecActionRepeat", "VecObservationHistory", "stacked_space", "check_int"]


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


class _OwnAttrs(VecEnvWrapper):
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


class VecActionRepeat(_OwnAttrs):
    """Hold each action for ``action_repeat`` inner steps (see the module docstring for the conventions).

    ``sum_info_keys``: per-period info values summed over the credited periods of a decision (default
    ``("sq_err",)``, the squared tracking error the adapter reports; absent keys are skipped).
    """

    OWN = SETTABLE = ("action_repeat",)

    def __init__(self, venv, action_repeat: int, *, sum_info_keys=("sq_err",)):
        self.action_repeat = check_int("action_repeat", action_repeat)
        self.sum_info_keys = tuple(sum_info_keys)
        super().__init__(venv)
        self._actions = None

    def reset(self):
        return self.venv.reset()

    def step_async(self, actions) -> None:
        self._actions = np.array(actions)

    def step_wait(self):
        n = self.num_envs
        actions = self._actions
        rewards = np.zeros(n, dtype=np.float64)
        periods = np.zeros(n, dtype=np.int64)
        sums = {key: [0.0] * n for key in self.sum_info_keys}
        ended = np.zeros(n, dtype=bool)
        end_infos: dict[int, dict] = {}
        for _ in range(self.action_repeat):
            obs, r, dones, infos = self.venv.step(actions)
            live = ~ended
            rewards[live] += r[live]
            periods[live] += 1
            if sums:
                rows = np.flatnonzero(live).tolist()
                for key, acc in sums.items():
                    for i in rows:
                        v = infos[i].get(key)
                        if v is not None:
                            acc[i] += v
            new = dones & live
            if new.any():
                for i in np.flatnonzero(new).tolist():
                    end_infos[i] = infos[i]
                ended |= new
                actions = np.where(ended.reshape((n,) + (1,) * (actions.ndim - 1)), np.zeros_like(actions), actions)
        out = []
        for i in range(n):
            d = end_infos.get(i, infos[i])
            for key, acc in sums.items():
                if key in d:
                    d[key] = acc[i]
            d["periods"] = int(periods[i])
            out.append(d)
        return obs, rewards.astype(np.float32), ended, out


class VecObservationHistory(_OwnAttrs):
    """The last ``history`` frames of the inner env's observations (:mod:`controllers.history`), flat, oldest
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
