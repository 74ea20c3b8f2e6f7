"""Named filters of the study: ``make_filter(name, fx, hx, x0, P0, Q, R, **overrides)``.

=============  ==============================================================================================
``"ukf"``      standard UKF: Cholesky square root, fixed R.
``"svd-ukf"``  UKF with the SVD (eigen) square root and pseudo-inverse gain (paper sec. 3.1).
``"aukf"``     UKF + Sage-Husa estimate of R (the paper's AUKF comparison).
``"asvd-ukf"`` the paper's filter: SVD square root + two-segment adaptive factor (c = 2, paper timing,
               Yang's inflation by default) + Sage-Husa estimate of R.
``"robust-ukf"`` the recommended filter: SVD square root + NIS gate + robust weights + VB estimate of R
               (:mod:`filters.robust`; settings ``ROBUST_UKF`` below, chosen by measurements on needle data).
``"ekf"``      extended Kalman filter (central-difference Jacobians unless ``F_jacobian``/``H_jacobian``;
               ``on_failure`` as for the sigma-point filters).
=============  ==============================================================================================

Sigma-point defaults are the paper's: ``alpha = 1, beta = 1, kappa (eta) = 0`` (``lambda = 0``,
``Wm_0 = 0``, ``Wc_0 = 1``), ``rho = 1`` (consistent spread), ``c = 2.0``. The paper does not give usable
values for the rest; chosen here: Sage-Husa fading factor ``b = 0.97`` (inside the paper's range
0.95 < b < 0.99; its "b = 2" is a misprint), guard ``"clamp"`` to ``[0.01 R0, 100 R0]``, mean ``r`` not
estimated. ``Q``, ``R``, ``x0`` and ``P0`` are always the caller's (the needle defaults are in
:func:`needle_gym.filter_model.default_filter_setup`). Every option can be overridden by keyword, e.g.
``make_filter("asvd-ukf", ..., timing="yang", adaptive="three-segment")``; switching a preset's extra
features off (``noise=None``, ``adaptive=None``, ``sqrt="cholesky"``) gives the plain UKF.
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
    "robust-ukf": {"sqrt": "svd", "adaptive": None, "noise": "vb", "gate": 0.999, "weighting": "huber",
                   "huber_k": 2.0, "vb_forgetting": 0.98, "vb_iterations": 3},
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

    Returns a :class:`filters.SigmaPointFilter` or, for ``"ekf"``, a :class:`filters.ExtendedKalmanFilter`.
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
