"""Yang's adaptive factor against dynamic-model error (paper sec. 3.2, eqs. 17-19 = 47-49; MODEL.md §5.5, C10, C11).

The predicted residual ``V = y_k - h(x-_k)`` (eq. 17 writes ``h - y``; only its norm matters) is compared with
its predicted covariance ``Sigma_V = P_yy`` (the sigma-point spread of the predicted measurement *plus* R)::

    dV = sqrt(V^T V / tr(Sigma_V))                                   (eq. 18 / 48)

two-segment factor (eq. 19 / 49; the paper's, ``1 < c < 2.5``, paper ``c = 2``)::

    alpha_k = 1            if |dV| <= c
              c / |dV|     otherwise

three-segment factor (Yang et al. 2001; MODEL.md §5.5), ``c0 < c1``::

    alpha_k = 1                                           if |dV| <= c0
              (c0 / |dV|) ((c1 - |dV|) / (c1 - c0))^2     if c0 < |dV| <= c1
              0                                           if |dV| > c1

A factor of 0 would mean an infinite predicted covariance, so every factor is floored at ``factor_min``
(default 0.01: at most a 100-fold inflation per step). The factor inflates the whole ``P-``, including
states the measurement does not see: on the needle model (``y = x``) the three-segment factor with Yang's
timing, which reaches the floor for any residual beyond ``c1``, was seen to blow the angle covariances up
within a few steps of a bad start; the two-segment factor (``c / |dV|``) is much gentler.

The factor inflates the predicted covariance (eqs. 31-35) in one of two ways:

``inflation="yang"`` (default)
    Yang's adaptively robust filter: ``P- = (sum_i Wc_i dX_i dX_i^T) / alpha_k + Q``.
``inflation="paper"``
    eqs. 31-33 literally: the singular values of the propagated spread are divided by ``sqrt(alpha_k)``
    before the points are redrawn, i.e. ``P- = (sum_i Wc_i dX_i dX_i^T) / sqrt(alpha_k) + Q``.

and at one of two times:

``timing="paper"`` (default)
    the paper's steps 4-5: ``alpha_k`` is computed at the end of step ``k`` (from that step's predicted
    residual and ``P_yy``, which includes that step's ``R_k``) and inflates the prediction of step ``k + 1``.
``timing="yang"``
    Yang's: the residual of step ``k`` is used at step ``k``. The prediction is made with the uninflated
    ``P-``; the update computes ``V`` and ``Sigma_V = P_zz + R_(k-1)`` from it, then inflates ``P-``,
    redraws the sigma points from it and performs the update with them.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "ADAPTIVE_KINDS",
    "TIMINGS",
    "INFLATIONS",
    "residual_statistic",
    "two_segment_factor",
    "three_segment_factor",
    "adaptive_factor",
    "inflation_scale",
]

ADAPTIVE_KINDS = (None, "two-segment", "three-segment")
TIMINGS = ("paper", "yang")
INFLATIONS = ("yang", "paper")


def residual_statistic(V, Pyy):
    """``dV = sqrt(V^T V / tr(Sigma_V))`` (eq. 18 / 48) for ``V (B, p)`` and ``Pyy (B, p, p)``; returns ``(B,)``.

    One filter with a scalar measurement may pass Python floats ``V``, ``Pyy`` (then ``|V| / sqrt(Pyy)``, a float).
    """
    if type(V) is float:
        return abs(V) / math.sqrt(Pyy)
    if V.shape[-1] == 1:
        return np.abs(V[:, 0]) / np.sqrt(Pyy[:, 0, 0])
    vv = np.einsum("bi,bi->b", V, V)
    tr = np.einsum("bii->b", Pyy)
    return np.sqrt(vv / tr)


def two_segment_factor(dV, c: float):
    """Eq. 19 / 49: ``1`` for ``|dV| <= c``, else ``c / |dV|`` (``dV`` an array, or a float: no NumPy call)."""
    return c / (max(abs(dV), c) if type(dV) is float else np.maximum(np.abs(dV), c))


def three_segment_factor(dV, c0: float, c1: float):
    """``1`` / ``(c0/|dV|)((c1-|dV|)/(c1-c0))^2`` / ``0`` below ``c0`` / between / above ``c1``."""
    if type(dV) is float:
        m = max(abs(dV), c0)
        q = min(max((c1 - m) / (c1 - c0), 0.0), 1.0)
    else:
        m = np.maximum(np.abs(dV), c0)
        q = np.minimum(np.maximum((c1 - m) / (c1 - c0), 0.0), 1.0)
    return (c0 / m) * q * q


def adaptive_factor(dV, kind: str, c: float, c1: float, factor_min: float):
    """Adaptive factor ``alpha_k (B,)`` of the given ``kind``, floored at ``factor_min`` (a float for a float
    ``dV``)."""
    if kind == "two-segment":
        f = two_segment_factor(dV, c)
    elif kind == "three-segment":
        f = three_segment_factor(dV, c, c1)
    else:
        raise ValueError(f"adaptive must be one of {ADAPTIVE_KINDS}, got adaptive={kind!r}")
    return max(f, factor_min) if type(f) is float else np.maximum(f, factor_min)


def inflation_scale(factor, inflation: str):
    """Multiplier of the propagated spread: ``1/alpha`` (Yang) or ``1/sqrt(alpha)`` (eqs. 31-33), ``(B,)`` (a
    float for a float ``factor``)."""
    if inflation == "yang":
        return 1.0 / factor
    return 1.0 / (math.sqrt(factor) if type(factor) is float else np.sqrt(factor))
