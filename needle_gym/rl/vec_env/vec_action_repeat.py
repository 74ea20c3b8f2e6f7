"""Hold each action for k control periods, as a stable-baselines3 ``VecEnvWrapper`` on any ``VecEnv``.

* :class:`VecActionRepeat` (``k``): hold each action for k steps of the inner env (k control periods); one
  ``step`` is one decision, its reward the sum of the k periods' rewards (summed in float64, returned as
  float32). An env whose episode ends inside a held action ends the decision there: ``dones[i]`` is set, its
  ``infos[i]`` is the info of the period it ended in (``terminal_observation``, ``TimeLimit.truncated``), and
  only its own periods are credited (reward, ``periods``, the summed info keys such as ``sq_err``). The inner
  env has already restarted that env (SB3's auto-reset); the wrapper plays ``a = 0`` there for the remaining
  periods of the decision, whose rewards are not credited, so the new episode's first decision comes up to
  k - 1 periods after its start. ``infos[i]["periods"]``: the periods the decision covered.
"""

from __future__ import annotations

import numpy as np

from needle_gym.rl.vec_env.base import OwnAttrsWrapper, check_int

__all__ = ["VecActionRepeat"]


class VecActionRepeat(OwnAttrsWrapper):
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
