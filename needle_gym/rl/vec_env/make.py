"""The SB3 VecEnv chain of the needle env: the batched adapter, observation history and action repeat."""

from __future__ import annotations

from needle_gym.controllers.history import check_history_reduce, history_window
from needle_gym.rl.vec_env.base import check_int
from needle_gym.rl.vec_env.needle_vec_env import NeedleSB3VecEnv
from needle_gym.rl.vec_env.vec_action_repeat import VecActionRepeat
from needle_gym.rl.vec_env.vec_observation_history import VecObservationHistory

__all__ = ["make_sb3_vec_env"]


def make_sb3_vec_env(num_envs: int = 8, *, action_repeat: int = 1, history: int = 1, history_stride: int = 1,
                     history_reduce: str = "last", venv=None, **env_kwargs):
    """``VecActionRepeat(VecObservationHistory(NeedleSB3VecEnv(num_envs, **env_kwargs)))``: the batched adapter
    with action repeat and history (the history wrapper only when its window is longer than one period).

    ``venv``: wrap this VecEnv instead of a new adapter (e.g. a ``DummyVecEnv`` or ``SubprocVecEnv`` of single
    envs; ``num_envs`` and ``env_kwargs`` are then unused). The action-repeat wrapper is always there (k = 1 only
    casts the float64 rewards to float32), so the chain's rewards are float32 like ``DummyVecEnv``'s.
    """
    k = check_int("action_repeat", action_repeat)
    h = check_int("history", history)
    s = check_int("history_stride", history_stride)
    window = history_window(h, s, check_history_reduce(history_reduce))
    if venv is None:
        venv = NeedleSB3VecEnv(num_envs, **env_kwargs)
    elif env_kwargs:
        raise TypeError(f"make_sb3_vec_env(venv=...) wraps the given VecEnv; env keywords {sorted(env_kwargs)} "
                        "cannot apply")
    if window > 1:  # also one frame averaged over a stride
        venv = VecObservationHistory(venv, h, stride=s, reduce=history_reduce)
    return VecActionRepeat(venv, k)
