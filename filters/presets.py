"""Named filters of the study: ``make_filter(name, fx, hx, x0, P0, Q, R, **overrides)``.

=============  ==============================================================================================
``"ukf"``      standard UKF: Cholesky square root, fixed R.
``"svd-ukf"``  UKF with the SVD (eigen) square root and pseudo-inverse gain (paper sec. 3.1).
``"aukf"``     UKF + Sage-Husa estimate of R (the paper's AUKF comparison).
``"asvd-ukf"`` the paper's filter: SVD square root + two-segment adaptive factor (c = 2, paper timing,
               Yang's inflation by default) + Sage-Husa estimate of R.
``"robust-ukf"`` the recommended filter: SVD square root + NIS gate + robust weights + VB estimate of R
               (:mod:`needle_gym.filters.robust`; settings ``ROBUST_UKF`` below, chosen by measurements on needle data).
``"ekf"``      extended Kalman filter (central-difference Jacobians unless ``F_jacobian``/``H_jacobian``;
               ``on_failure`` as for the sigma-point filters).
=============  ==============================================================================================

Sigma-point defaults are the paper's: ``alpha = 1, beta = 1, kappa (eta) = 0`` (``lambda = 0``,
``Wm_0 = 0``, ``Wc_0 = 1``), ``rho = 1`` (consistent spread), ``c = 2.0``. The paper does not give usable
values for the rest; chosen here: Sage-Husa fading factor ``b = 0.97`` (inside the paper's range
0.95 < b < 0.99; its "b = 2" is a misprint), guard ``"clamp"`` to ``[0.01 R0, 100 R0]``, mean ``r`` not
estimated. ``Q``, ``R``, ``x0`` and ``P0`` are always the caller's (the needle defaults are in
:func:`needle_gym.estimation.model.default_filter_setup`). Every option can be overridden by keyword, e.g.
``make_filter("asvd-ukf", ..., timing="yang", adaptive="three-segment")``; switching a preset's extra
features off (``noise=None``, ``adaptive=None``, ``sqrt="cholesky"``) gives the plain UKF.

``"robust-ukf"`` (:mod:`needle_gym.filters.robust`; any state dimension ``n``): SVD square root, no adaptive factor, NIS
gate ``gate = 0.9999`` (NIS > 15.1 for p = 1, i.e. 3.9 sd), Huber weights ``huber_k = 3``, VB noise with
``vb_forgetting = 0.97`` (memory ~ 1 / (1 - rho) = 33 updates) and ``vb_iterations = 2``, prior strength the stationary
``alpha_0 = 1 / (2 (1 - rho))``. Chosen offline on simulated needle data (the needle driven by feedback linearisation on
the true state, validation seeds 5000-; scenarios paper-table3, nominal, outliers-dropouts and a noise jump: nominal
with the true measurement variance x25 from t = 30 s, the filter told the nominal): mean |x error| over 500 runs, UKF ->
robust-ukf: paper-table3 0.0140 -> 0.0140 mm, nominal 0.0140 -> 0.0140 mm, outliers-dropouts 0.0667 -> 0.0348 mm
(0.52x), after the noise jump 0.0628 -> 0.0422 mm (0.67x); mean |gamma error| 0.57, 0.54, 0.72, 0.66 deg. One option at
a time (200 runs): the gate at 0.99 / 0.999 / 0.9999 / off gives 0.0365 / 0.0349 / 0.0347 / 0.0374 mm with outliers and
0.0492 / 0.0427 / 0.0422 / 0.0413 mm after the jump (a tight gate hides the jump from VB); Huber k = 3 equals no
weighting on these scenarios (their outliers are gated) and is kept against moderate outliers the gate passes (k = 2 and
a Student-t with dof = 4 cost 1-10 %); forgetting 0.95 / 0.97 / 0.98 / 0.99 / 0.995: 0.0416 / 0.0423 / 0.0427 / 0.0452 /
0.0518 mm after the jump at an unchanged nominal error; 1, 3 or 5 VB iterations give the same figures to 4 digits (p =
1, P_zz << R), 2 leave a margin for a less certain prior (e.g. the curvature state). At B = 10 000 it costs about the
ASVD-UKF's time per filter-step (0.95-1.07x on the needle model, 0.99x with a 4th state).
"""

from __future__ import annotations

from .ekf import ExtendedKalmanFilter
from .sigma_point_filter import SigmaPointFilter

__all__ = ["PAPER_DEFAULTS", "PRESETS", "make_filter", "list_filters"]

#: Sigma-point and adaptive-factor settings of the paper (sec. 3.4 / 4) and the stated choice of b.
PAPER_DEFAULTS = {"alpha": 1.0, "beta": 1.0, "kappa": 0.0, "rho": None, "spread": "consistent", "c": 2.0, "b": 0.97}

PRESETS: dict[str, dict] = {
    "ukf": {"sqrt": "cholesky", "adaptive": None, "noise": None},
    "svd-ukf": {"sqrt": "svd", "adaptive": None, "noise": None},
    "aukf": {"sqrt": "cholesky", "adaptive": None, "noise": "sage-husa"},
    "asvd-ukf": {
        "sqrt": "svd", "adaptive": "two-segment", "timing": "paper", "inflation": "yang", "noise": "sage-husa",
    },
    "robust-ukf": {"sqrt": "svd", "adaptive": None, "noise": "vb", "gate": 0.9999, "weighting": "huber",
                   "huber_k": 3.0, "vb_forgetting": 0.97, "vb_iterations": 2},
    "ekf": {},
}
ROBUST_UKF = PRESETS["robust-ukf"]

DESCRIPTIONS = {
    "ukf": "standard UKF (Cholesky square root, fixed R)",
    "svd-ukf": "UKF with SVD/eigen square root and pseudo-inverse gain (sec. 3.1)",
    "aukf": "UKF + Sage-Husa measurement-noise estimator (the paper's AUKF)",
    "asvd-ukf": "SVD-UKF + two-segment adaptive factor + Sage-Husa (the paper's ASVD-UKF)",
    "robust-ukf": "SVD-UKF + NIS gate + Huber weights + variational-Bayes R (recommended)",
    "ekf": "extended Kalman filter (finite-difference or analytic Jacobians)",
}


def list_filters() -> list[str]:
    """Names accepted by :func:`make_filter`."""
    return list(PRESETS)


def make_filter(name: str, fx, hx, x0, P0, Q, R, **overrides):
    """Build the named filter (see the module docstring); ``overrides`` are keyword options of the class.

    Returns a :class:`needle_gym.filters.SigmaPointFilter` or, for ``"ekf"``, a
    :class:`needle_gym.filters.ExtendedKalmanFilter`.
    """
    if name not in PRESETS:
        raise ValueError(f"unknown filter name {name!r}; allowed names: {list_filters()}")
    if name == "ekf":
        allowed = {"F_jacobian", "H_jacobian", "fd_step", "on_failure", "gate", "weighting", "huber_k", "dof",
                   "noise", "vb_forgetting", "vb_iterations", "vb_strength"}
        bad = sorted(set(overrides) - allowed)
        if bad:
            raise ValueError(f"options {bad} do not apply to 'ekf'; allowed: {sorted(allowed)}")
        return ExtendedKalmanFilter(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, **overrides)
    options = {**PAPER_DEFAULTS, **PRESETS[name], **overrides}
    return SigmaPointFilter(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, **options)
