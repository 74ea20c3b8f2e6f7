"""Training-only reward shaping for SB3 (the env's own reward is untouched; evaluation uses the env's reward).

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

__all__ = ["TrainingReward"]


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
