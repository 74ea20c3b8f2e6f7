"""Single-env twins of the VecEnv wrappers: Gymnasium wrappers for one env (``check_env``, Gymnasium users,
``make_vec_env`` references), with the conventions of :mod:`needle_gym.rl.vec_env`."""

from __future__ import annotations

import gymnasium as gym

from needle_gym.controllers.history import HistoryBuffer, check_history_reduce, history_window
from needle_gym.rl.vec_env.base import check_int, stacked_space

__all__ = ["ActionRepeat", "ObservationHistory", "make_single_env"]


# -- single-env twins: Gymnasium wrappers for one env (check_env, gym users, make_vec_env references) ----------
class ActionRepeat(gym.Wrapper):
    """Hold each action for ``k`` control periods; the reward is their sum; the episode ends where it ends (a
    single env has no other rows to keep stepping, unlike :class:`~needle_gym.rl.vec_env.VecActionRepeat`).

    Adds ``sq_err`` (summed over the periods) and ``periods`` to ``info``, as the adapter chain does
    (k = 1: each period's own ``sq_err``).
    """

    def __init__(self, env: gym.Env, k: int):
        super().__init__(env)
        self.k = check_int("k", k)

    def step(self, action):
        total, sq, p = 0.0, 0.0, 0
        for _ in range(self.k):
            obs, r, te, tr, info = self.env.step(action)
            total += r
            sq += (info["state"][0] - info["x_ref"]) ** 2
            p += 1
            if te or tr:
                break
        info["sq_err"], info["periods"] = sq, p
        return obs, total, te, tr, info


class ObservationHistory(gym.Wrapper):
    """Stack the last ``h`` control-period observations (oldest first; the rule and ring of
    :mod:`needle_gym.controllers.history`, as :class:`~needle_gym.rl.vec_env.VecObservationHistory`); put it inside
    :class:`ActionRepeat`, i.e. ``ActionRepeat(ObservationHistory(env, h), k)``, so every period enters the
    history."""

    def __init__(self, env: gym.Env, h: int, stride: int = 1, reduce: str = "last"):
        super().__init__(env)
        self.h = check_int("h", h)
        self.stride = check_int("stride", stride)
        self.reduce = check_history_reduce(reduce)
        self.observation_space = stacked_space(env.observation_space, self.h)
        self._buf: HistoryBuffer | None = None

    def _out(self):
        return self._buf.stack(self.h, self.stride, self.reduce)[0]

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._buf = HistoryBuffer(1, history_window(self.h, self.stride, self.reduce), obs.shape[-1])
        self._buf.fill(slice(None), obs[None])
        return self._out(), info

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        self._buf.push(obs[None])
        return self._out(), r, te, tr, info


def make_single_env(*, action_repeat: int = 1, history: int = 1, history_stride: int = 1, history_reduce: str = "last",
                    **env_kwargs) -> gym.Env:
    """``gym.make("NeedleSteering-v0", **env_kwargs)`` with the same history / action-repeat options, as one env
    (the twins above; for a VecEnv of such envs with the adapter's conventions, wrap a ``DummyVecEnv`` of plain
    single envs with :func:`make_sb3_vec_env` ``(venv=...)``)."""
    import needle_gym  # noqa: F401  (registers the env)

    env = gym.make("NeedleSteering-v0", **env_kwargs)
    if history_window(history, history_stride, history_reduce) > 1:  # also one frame averaged over a stride
        env = ObservationHistory(env, history, history_stride, history_reduce)
    if action_repeat > 1:
        env = ActionRepeat(env, action_repeat)
    return env
