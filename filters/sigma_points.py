"""Merwe's scaled sigma points and weights (paper eqs. 25-28 as corrected in MODEL.md §5.1, C6-C7).

With ``lambda = alpha^2 (n + eta) - n`` (``eta`` is FilterPy's ``kappa``)::

    Wm_0 = lambda / (n + lambda)
    Wc_0 = lambda / (n + lambda) + (1 - alpha^2 + beta)
    Wm_i = Wc_i = 1 / (2 (n + lambda)),   i = 1..2n

and ``2n + 1`` points ``x``, ``x + scale * A_i``, ``x - scale * A_i`` (``i = 1..n``), where ``A_i`` is the
``i``-th column of a square-root factor ``A A^T = P`` (Cholesky, or ``U_i sqrt(s_i)`` from the SVD, eq. 25).
This is the order FilterPy's ``MerweScaledSigmaPoints`` uses.

``scale`` (the "spread"):

``spread="consistent"`` (default)
    ``scale = rho * sqrt(n + lambda)`` with ``rho = 1``: the points carry exactly ``P`` (with the weights
    above, ``sum_i Wc_i (X_i - x)(X_i - x)^T = rho^2 P``). ``rho`` is then an optional extra spread factor.
``spread="literal"``
    the paper's eq. 25 read literally: ``scale = rho`` (default ``rho = 1.22``) *in place of*
    ``sqrt(n + lambda)``; with the weights above the points then carry ``rho^2 / (n + lambda) P`` (about half
    of ``P`` for ``n = 3``). Offered so that a study can show what that reading does (MODEL.md C6, "Unscented
    transform").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SPREADS", "SigmaPointWeights", "merwe_weights", "offset_matrix", "sigma_points"]

SPREADS = ("consistent", "literal")
#: The paper's value of rho for the literal reading (1 <= rho <= sqrt(2), section 3.4).
PAPER_RHO = 1.22


@dataclass(frozen=True, eq=False)
class SigmaPointWeights:
    """Weights and spread of Merwe's scaled sigma points for an ``n``-dimensional state.

    ``Wm``, ``Wc``: ``(2n + 1,)`` read-only arrays; ``lam`` = lambda; ``scale`` = distance factor of the
    points (``sqrt(n + lambda) * rho`` or ``rho``, see the module docstring).
    """

    n: int
    alpha: float
    beta: float
    kappa: float
    rho: float
    spread: str
    lam: float
    scale: float
    Wm: np.ndarray
    Wc: np.ndarray

    @property
    def num_sigmas(self) -> int:
        return 2 * self.n + 1


def merwe_weights(
    n: int, *, alpha: float = 1.0, beta: float = 1.0, kappa: float = 0.0, rho: float | None = None,
    spread: str = "consistent",
) -> SigmaPointWeights:
    """Weights of eqs. 27-28 (MODEL.md C7) and the point spread of eq. 25. Defaults are the paper's."""
    if int(n) != n or n < 1:
        raise ValueError(f"n (state dimension) must be an integer >= 1, got n={n!r}")
    n = int(n)
    for name, v in (("alpha", alpha), ("beta", beta), ("kappa", kappa)):
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {name}={v!r}")
    if not alpha > 0:
        raise ValueError(f"alpha must be > 0 (sigma-point spread), got alpha={alpha!r}")
    if spread not in SPREADS:
        raise ValueError(f"spread must be one of {SPREADS}, got spread={spread!r}")
    if rho is None:
        rho = 1.0 if spread == "consistent" else PAPER_RHO
    if not (math.isfinite(rho) and rho > 0):
        raise ValueError(f"rho must be a finite spread factor > 0, got rho={rho!r}")
    lam = alpha * alpha * (n + kappa) - n
    if not n + lam > 0:
        raise ValueError(
            f"n + lambda = alpha^2 (n + kappa) must be > 0, got alpha={alpha!r}, kappa={kappa!r} (n={n})"
        )
    c = 0.5 / (n + lam)
    Wm = np.full(2 * n + 1, c)
    Wc = np.full(2 * n + 1, c)
    Wm[0] = lam / (n + lam)
    Wc[0] = lam / (n + lam) + (1.0 - alpha * alpha + beta)
    Wm.flags.writeable = False
    Wc.flags.writeable = False
    scale = math.sqrt(n + lam) * rho if spread == "consistent" else rho
    return SigmaPointWeights(
        n=n, alpha=float(alpha), beta=float(beta), kappa=float(kappa), rho=float(rho), spread=spread,
        lam=float(lam), scale=float(scale), Wm=Wm, Wc=Wc,
    )


def offset_matrix(n: int, scale: float) -> np.ndarray:
    """``E (2n+1, n) = scale [0; I; -I]``: the sigma points are ``x + E A^T`` (one matmul, for small batches)."""
    E = np.zeros((2 * n + 1, n))
    E[1 : n + 1] = scale * np.eye(n)
    E[n + 1 :] = -scale * np.eye(n)
    E.flags.writeable = False
    return E


#: Batches at least this large build the points in batch-last memory (see :mod:`needle_gym.filters.unscented`).
FILL_MIN_BATCH = 48


def sigma_points(x: np.ndarray, A: np.ndarray, scale: float, E: np.ndarray | None = None) -> np.ndarray:
    """Sigma points ``(B, 2n+1, n)``: ``[x, x + scale A_i, x - scale A_i]`` (eq. 25) for ``x (B, n)``, ``A (B, n, n)``.

    ``A`` is a square-root factor with ``A A^T = P`` whose columns ``A_i`` are the directions. ``E``: the
    precomputed :func:`offset_matrix` (used for small batches).
    """
    B, n = x.shape
    if B < FILL_MIN_BATCH:
        if E is None:
            E = offset_matrix(n, scale)
        return x[:, None, :] + E @ A.swapaxes(-1, -2)
    # large batch: batch-last memory, X.T[:, j] = x.T +/- scale A[:, :, j-1].T  (see needle_gym.filters.unscented)
    xt = x.T
    sAt = A.T * scale  # (n, n, B): sAt[i, c] = scale * A[:, c, i] = direction i
    Xt = np.empty((n, 2 * n + 1, B))
    Xt[:, 0, :] = xt
    D = sAt.transpose(1, 0, 2)  # D[c, i] = direction i, component c
    np.add(xt[:, None, :], D, out=Xt[:, 1 : n + 1, :])
    np.subtract(xt[:, None, :], D, out=Xt[:, n + 1 :, :])
    return Xt.T
