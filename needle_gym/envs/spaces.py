"""What a policy sees: the observation modes as Gymnasium spaces (the layout itself:
:mod:`needle_gym.controllers.observation`)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from needle_gym.controllers.observation import OBS_MODES, check_obs_mode, observation_bounds, observation_names

__all__ = ["OBS_MODES", "observation_names", "observation_space", "check_obs_mode"]


def observation_space(obs_mode: str, include_cov: bool = False, estimate_curvature: bool = False) -> spaces.Box:
    """The float32 Box of the mode, bounded per component (:data:`needle_gym.controllers.observation.BOUNDS`)."""
    low, high = observation_bounds(observation_names(obs_mode, include_cov, estimate_curvature))
    return spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
