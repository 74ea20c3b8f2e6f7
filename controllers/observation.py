"""The env's observation layout: component names per mode and their bounds (one home for the env and policies).

``needle_gym`` builds its observation spaces and clips its estimates from these tables, and
:class:`needle_gym.controllers.policy.PolicyController` rebuilds the same observation from a caller's state, so the two
cannot drift apart.

``measurement``: the latest ultrasound x (held over dropped frames), whether this frame arrived, the reference
and its rate, and the last action. ``state``: the true reduced state (an oracle). ``estimate``: a filter's
estimate of the reduced state (and optionally the square roots of its covariance diagonal); with
``estimate_curvature`` (a filter on ``[x, beta, gamma, log k']``) also the curvature estimate ``kappa_hat`` (1/mm,
``exp`` of the state's ``log k'``) and its sd ``sd_kappa`` (1/mm, ``kappa_hat`` times the sd of ``log k'``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["OBS_MODES", "BOUNDS", "check_obs_mode", "observation_names", "observation_bounds"]

OBS_MODES = ("estimate", "measurement", "state")

_TAIL = ("x_ref", "x_ref_rate", "a_prev")

#: Bounds per component: lengths in mm and rates in mm/s within +/-1000 (far beyond any reachable value),
#: angles within +/-pi, flags and normalised actions in [0, 1] / [-1, 1]. Estimates are clipped to them.
BOUNDS = {
    "y": (-1e3, 1e3), "y_fresh": (0.0, 1.0), "x": (-1e3, 1e3), "x_hat": (-1e3, 1e3),
    "beta": (-np.pi, np.pi), "gamma": (-np.pi, np.pi), "beta_hat": (-np.pi, np.pi), "gamma_hat": (-np.pi, np.pi),
    "sd_x": (0.0, 1e3), "sd_beta": (0.0, np.pi), "sd_gamma": (0.0, np.pi),
    "kappa_hat": (0.0, 1.0), "sd_kappa": (0.0, 1.0),  # 1/mm: a radius of curvature above 1 mm
    "x_ref": (-1e3, 1e3), "x_ref_rate": (-1e3, 1e3), "a_prev": (-1.0, 1.0),
}


def check_obs_mode(obs_mode: str) -> str:
    if obs_mode not in OBS_MODES:
        raise ValueError(f"obs_mode must be one of {list(OBS_MODES)}, got obs_mode={obs_mode!r}")
    return obs_mode


def observation_names(obs_mode: str, include_cov: bool = False, estimate_curvature: bool = False) -> tuple[str, ...]:
    """Names of the observation components, in order (units: mm, rad, 1/mm, mm/s; ``a_prev`` normalised).

    ``estimate_curvature`` (``"estimate"`` only): ``kappa_hat`` after ``gamma_hat`` (and ``sd_kappa`` after
    ``sd_gamma``)."""
    check_obs_mode(obs_mode)
    if estimate_curvature and obs_mode != "estimate":
        raise ValueError(f"estimate_curvature=True needs obs_mode='estimate' (a filter that estimates the "
                         f"curvature), got obs_mode={obs_mode!r}")
    if obs_mode == "measurement":
        return ("y", "y_fresh") + _TAIL
    if obs_mode == "state":
        return ("x", "beta", "gamma") + _TAIL
    head = ("x_hat", "beta_hat", "gamma_hat") + (("kappa_hat",) if estimate_curvature else ())
    if include_cov:
        head += ("sd_x", "sd_beta", "sd_gamma") + (("sd_kappa",) if estimate_curvature else ())
    return head + _TAIL


def observation_bounds(names) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` float64 arrays of the components ``names`` (see :data:`BOUNDS`)."""
    return (np.array([BOUNDS[n][0] for n in names], dtype=np.float64),
            np.array([BOUNDS[n][1] for n in names], dtype=np.float64))
