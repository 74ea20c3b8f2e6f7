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


#: Bounds per component: lengths in mm and rates in mm/s within +/-1000 (far beyond any reachable value),
#: angles within +/-pi, flags and normalised actions in [0, 1] / [-1, 1]. Estimates are clipped to them.
_BOUNDS = {
    "y": (-1e3, 1e3), "y_fresh": (0.0, 1.0), "x": (-1e3, 1e3), "x_hat": (-1e3, 1e3),
    "beta": (-np.pi, np.pi), "gamma": (-np.pi, np.pi), "beta_hat": (-np.pi, np.pi), "gamma_hat": (-np.pi, np.pi),
    "sd_x": (0.0, 1e3), "sd_beta": (0.0, np.pi), "sd_gamma": (0.0, np.pi),
    "x_ref": (-1e3, 1e3), "x_ref_rate": (-1e3, 1e3), "a_prev": (-1.0, 1.0),
}


def observation_space(obs_mode: str, include_cov: bool = False) -> spaces.Box:
    """The float32 Box of the mode, bounded per component (see ``_BOUNDS``)."""
    names = observation_names(obs_mode, include_cov)
    low = np.array([_BOUNDS[n][0] for n in names], dtype=np.float32)
    high = np.array([_BOUNDS[n][1] for n in names], dtype=np.float32)
    return spaces.Box(low, high, dtype=np.float32)
