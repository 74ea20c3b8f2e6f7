"""Training wrappers, in the forms rl-baselines3-zoo applies them (the shipped ``hyperparams/<algo>.yml`` name
them as ``env_wrapper`` / ``vec_env_wrapper`` entries; the project's trainer builds the same chain on the batched
adapter, :func:`needle_gym.rl.train.make_training_env`).

* :func:`repeat_and_history` — the zoo's ``env_wrapper``: a single env's decisions (action repeat) and
  observation history (the single-env twins :class:`~needle_gym.rl.env_wrappers.ActionRepeat` and
  :class:`~needle_gym.rl.env_wrappers.ObservationHistory`), put *inside* the zoo's ``Monitor``.
* :class:`TrainingReward` — the zoo's ``vec_env_wrapper``: training-only reward shaping (the env's own reward is
  untouched; evaluation uses the env's reward).

The env charges a termination the worst per-step reward for every remaining step (up to -225 mm^2 x 2000 steps
= -4.5e5 in one step). Random exploration on this plant terminates often (|gamma| > 80 deg within a few
seconds of full-speed rotation), and those few huge rewards then dominate ``VecNormalize``'s running variance
of returns for the rest of training (it never forgets), shrinking the tracking signal to nothing.
:class:`TrainingReward` scales the reward by a fixed factor and floors it at ``floor``; with the floor well
below any discounted return of a policy that stays inside the region, terminating still never pays in practice.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

from needle_gym.rl.config import history_for

__all__ = ["TrainingReward", "repeat_and_history"]


class TrainingReward(VecEnvWrapper):
    """``r_train = max(scale * r, floor)`` per decision (``scale`` > 0, ``floor`` < 0 or None)."""

    def __init__(self, venv, scale: float = 1.0, floor: float | None = None):
        super().__init__(venv)
        if not (np.isfinite(scale) and scale > 0):
            raise ValueError(f"scale must be > 0, got scale={scale!r}")
        if floor is not None and not (np.isfinite(floor) and floor < 0):
            raise ValueError(f"floor must be None or a finite number < 0, got floor={floor!r}")
        self.scale, self.floor = float(scale), floor

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, r, d, infos = self.venv.step_wait()
        r = r * np.float32(self.scale)
        if self.floor is not None:
            r = np.maximum(r, np.float32(self.floor))
        return obs, r.astype(np.float32), d, infos


def repeat_and_history(env, action_repeat: int = 1, history: int | None = None, measurement_history: int = 10,
                       history_stride: int = 1, history_reduce: str = "last"):
    """``ActionRepeat(ObservationHistory(env, h, history_stride, history_reduce), action_repeat)`` (each only
    where it does something, as :func:`~needle_gym.rl.env_wrappers.make_single_env`), with ``h`` by the rule of
    :func:`~needle_gym.rl.config.history_for` from the env's ``obs_mode`` (``measurement_history`` frames of raw
    measurements, else ``history`` or 1).

    rl-zoo calls its ``env_wrapper`` on ``Monitor(env)`` (SB3's ``make_vec_env`` always puts the ``Monitor``
    first). Wrapped outside it, the ``Monitor`` would count control periods (2000 an episode) where the agent,
    ``evaluate_policy`` with a ``VecMonitor`` and ``rl_zoo3.enjoy`` count decisions (200); so given a
    ``Monitor``, the chain goes inside it (``monitor.env`` is replaced before the first reset) and the
    ``Monitor`` is returned: its episode lengths, returns (the env's reward summed over the periods of each
    decision) and ``monitor.csv`` are in decisions. Put this entry first in an ``env_wrapper`` list.
    """
    from stable_baselines3.common.monitor import Monitor

    from needle_gym.controllers.history import history_window
    from needle_gym.rl.env_wrappers import ActionRepeat, ObservationHistory
    from needle_gym.rl.vec_env.base import check_int

    action_repeat = check_int("action_repeat", action_repeat)
    monitor = env if isinstance(env, Monitor) else None
    inner = env.env if monitor is not None else env
    h = history_for(inner.unwrapped.obs_mode, history, measurement_history)
    if history_window(h, history_stride, history_reduce) > 1:  # also one frame averaged over a stride
        inner = ObservationHistory(inner, h, history_stride, history_reduce)
    if action_repeat != 1:
        inner = ActionRepeat(inner, action_repeat)
    if monitor is None:
        return inner
    monitor.env = inner
    return monitor
