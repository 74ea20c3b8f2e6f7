"""What a policy sees: the observation modes and their layout (shared by the single and the vector env)."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

__all__ = ["OBS_MODES", "observation_names", "observation_space", "check_obs_mode"]

#: ``measurement``: the latest ultrasound x (held over dropped frames), whether this frame arrived, the
#: reference and its rate, and the last action. ``state``: the true reduced state (an oracle). ``estimate``:
#: a filter's estimate of the reduced state (and optionally the square roots of its covariance diagonal).
OBS_MODES = ("estimate", "measurement", "state")


def check_obs_mode(obs_mode: str) -> str:
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {list(OBS_MODES)}, got obs_mode={obs_mode!r}")
    return obs_mode


def observation_names(obs_mode: str, include_cov: bool = False) -> tuple[str, ...]:
    """Names of the observation components, in order (units: mm, rad, mm/s; ``a_prev`` normalised)."""
    check_obs_mode(obs_mode)
    tail = ("x_ref", "x_ref_rate", "a_prev")
    if obs_mode == "measurement":
        return ("y", "y_fresh") + tail
    if obs_mode == "state":
        return ("x", "beta", "gamma") + tail
    head = ("x_hat", "beta_hat", "gamma_hat")
    if include_cov:
        head += ("sd_x", "sd_beta", "sd_gamma")
    return head + tail


def observation_space(obs_mode: str, include_cov: bool = False) -> spaces.Box:
    """An unbounded float32 Box of the mode's length (measurements with outliers have no hard bound)."""
    n = len(observation_names(obs_mode, include_cov))
    return spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
