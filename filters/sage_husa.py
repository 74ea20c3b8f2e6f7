"""Sub-optimal Sage-Husa estimator of the measurement noise (paper sec. 3.3, eqs. 20-21, 38-41; MODEL.md §5.4, C12-C14).

With fading factor ``b`` (``0.95 < b < 0.99``; default 0.97 - the paper's simulation value "b = 2" is outside
its own range, MODEL.md C15) and the update counter ``k = 0, 1, ...`` of each batch row::

    d_k = (1 - b) / (1 - b^(k+1))                                   (eq. 40, corrected)
    r_k = (1 - d_k) r_(k-1) + d_k (y_k - y-_k)                       (eq. 38 / 20; optional)
    e_k = y_k - y-_k - r_k
    R_k = (1 - d_k) R_(k-1) + d_k (e_k e_k^T - P_zz)                 (eq. 39 / 21, corrected)

``P_zz`` is the sigma-point spread of the predicted measurement WITHOUT R (the print subtracts ``P_yy``,
which by eq. 41 contains ``R_k`` itself). ``R_k`` then enters ``P_yy = P_zz + R_k`` of the same step.
``d_0 = 1``: the first update replaces ``R_0`` by the first residual's estimate, which is often negative.

Guards (``R`` must stay positive definite):

``guard="clamp"`` (default)
    clamp ``R_k`` to ``[R_min, R_max]`` (defaults ``0.01 R_0`` and ``100 R_0``); for ``p > 1`` the
    eigenvalues of ``R_k`` are clamped to ``[min eig R_min, max eig R_max]``.
``guard="fallback"``
    ``R_k = (1 - d_k) R_(k-1)`` where the bracket ``e e^T - P_zz`` is negative, i.e. the data term is kept only
    where it is positive: ``R_k = (1 - d_k) R_(k-1) + d_k [e e^T - P_zz]_+``; then floored at ``R_min`` (the
    fallback alone gives ``R_0 = 0`` at ``k = 0``). For ``p > 1``, ``[M]_+`` is the positive semidefinite part
    of ``M`` (its negative eigenvalues set to 0), which is the scalar rule for ``p = 1``. Dropping the whole
    bracket whenever it has a negative eigenvalue would drop it always: ``e e^T`` has rank one, so ``e e^T -
    P_zz`` has ``p - 1`` negative eigenvalues for every residual, and ``R`` would decay to the floor.

Estimating the mean ``r`` is nearly unobservable here (``y = x + r``: a constant ``r`` looks like an offset
in ``x``), so it is off by default (``estimate_mean=False``, ``r = 0``).
"""

from __future__ import annotations

import numpy as np

from .validation import as_bound

__all__ = ["GUARDS", "DEFAULT_B", "SageHusaNoise", "fading_weight", "sage_husa_update"]

GUARDS = ("clamp", "fallback")
#: Default fading factor, inside the paper's range 0.95 < b < 0.99.
DEFAULT_B = 0.97


def fading_weight(b: float, b_pow: np.ndarray) -> np.ndarray:
    """``d_k = (1 - b) / (1 - b^(k+1))`` given ``b_pow = b^(k+1)`` per row (eq. 40 corrected)."""
    return (1.0 - b) / (1.0 - b_pow)


def _eig_clip(R: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None) -> np.ndarray:
    w, V = np.linalg.eigh(R)
    w = np.clip(w, None if lo is None else lo[:, None], None if hi is None else hi[:, None])
    return (V * w[:, None, :]) @ V.swapaxes(-1, -2)


def _psd_part(M: np.ndarray) -> np.ndarray:
    """The positive semidefinite part of the symmetric ``(B, p, p)`` ``M`` (its negative eigenvalues set to 0);
    rows with NaN/inf stay as they are, for the caller to report."""
    ok = np.isfinite(M).all(axis=(1, 2))
    out = M.copy()
    lo = np.zeros((int(ok.sum()),))
    out[ok] = _eig_clip(0.5 * (M[ok] + M[ok].swapaxes(-1, -2)), lo, None)
    return out


def _clip(R, lo, hi):
    """``R`` bounded below by ``lo`` and (unless None) above by ``hi``, elementwise; floats or arrays."""
    if type(R) is float:
        R = max(R, lo)
        return R if hi is None else min(R, hi)
    np.maximum(R, lo, out=R)
    if hi is not None:
        np.minimum(R, hi, out=R)
    return R


def sage_husa_update(
    R,
    r,
    resid,
    Pzz,
    d,
    *,
    guard: str,
    R_lo,
    R_hi,
    R_lo_eig: np.ndarray | None = None,
    R_hi_eig: np.ndarray | None = None,
):
    """One Sage-Husa step for all rows. Returns ``(R_k, r_k, e_k)``.

    ``R (B, p, p)`` previous estimate, ``r (B, p)`` previous mean estimate or ``None`` (not estimated, zero),
    ``resid = y - y- (B, p)``, ``Pzz (B, p, p)`` spread without R, ``d (B,)`` fading weights.
    ``R_lo``/``R_hi`` broadcast to ``(B, p, p)`` (used directly for ``p = 1``); ``R_lo_eig``/``R_hi_eig``
    ``(B,)`` or ``(1,)`` eigenvalue bounds for ``p > 1``. One filter with a scalar measurement may pass Python
    floats for ``R, r, resid, Pzz, d, R_lo, R_hi``: the same formulas, the results are floats.
    """
    if guard not in GUARDS:
        raise ValueError(f"guard must be one of {GUARDS}, got guard={guard!r}")
    one = type(resid) is float
    d2, d3 = (d, d) if one else (d[:, None], d[:, None, None])
    if r is not None:
        r = r + d2 * (resid - r)  # (1 - d) r + d resid
        e = resid - r
    else:
        e = resid
    bracket = e * e - Pzz if one else e[:, :, None] * e[:, None, :] - Pzz
    scalar = one or resid.shape[-1] == 1
    step = d3 * bracket
    if guard == "fallback":
        if one:
            neg = bracket < 0.0
            step = 0.0 if neg else step
        elif scalar:
            step = np.where(bracket < 0.0, 0.0, step)
        else:
            step = d3 * _psd_part(bracket)
    Rn = R * (1.0 - d3) + step
    hi = R_hi if guard == "clamp" else None
    if scalar:
        return _clip(Rn, R_lo, hi), r, e
    hi_eig = R_hi_eig if guard == "clamp" else None
    Rn = 0.5 * (Rn + Rn.swapaxes(-1, -2))
    bad = ~np.isfinite(Rn).all(axis=(1, 2))
    if not bad.any():
        return _eig_clip(Rn, R_lo_eig, hi_eig), r, e
    # (rows with NaN/inf, e.g. an overflowed residual: NaN, for the filter to report; NumPy's eigh raises on them)
    good = np.flatnonzero(~bad)
    out = np.full_like(Rn, np.nan)
    lo, hi = (None if b is None else np.broadcast_to(b, bad.shape)[good] for b in (R_lo_eig, hi_eig))
    out[good] = _eig_clip(Rn[good], lo, hi)
    return out, r, e


class SageHusaNoise:
    """The Sage-Husa estimate's state for a batch of ``B`` filters (eqs. 38-40 corrected): ``R_0``, the guard's
    bounds (``R_min``, ``R_max``; defaults ``0.01 R_0`` and ``100 R_0``) and each row's fading counter ``b^k``.

    ``estimate(R, r_prev, resid, Pzz, one)`` is :func:`sage_husa_update` with this state (``one``: the scalars of
    a single filter as Python floats); ``advance(skip)`` counts an update (``skip``: rows that were not updated);
    ``reset(rows)`` restarts rows at ``R_0``, counter 0.
    """

    def __init__(self, R: np.ndarray, *, b: float, guard: str, R_min, R_max, B: int, p: int):
        self.R0 = np.broadcast_to(R, (B, p, p)).copy()
        self.b, self.guard = b, guard
        self.lo = as_bound("R_min", R_min, 0.01 * self.R0, B, p)
        self.hi = as_bound("R_max", R_max, 100.0 * self.R0, B, p)
        w_lo = np.linalg.eigvalsh(np.broadcast_to(self.lo, (B, p, p)))
        w_hi = np.linalg.eigvalsh(np.broadcast_to(self.hi, (B, p, p)))
        if (w_lo.max(axis=-1) > w_hi.min(axis=-1)).any():
            raise ValueError(f"R_min must not exceed R_max, got R_min={R_min!r:.200}, R_max={R_max!r:.200} "
                             f"(defaults 0.01 R0 and 100 R0)")
        self.lo_eig, self.hi_eig = (w_lo.min(axis=-1), w_hi.max(axis=-1)) if p > 1 else (None, None)
        self.b_pow = np.full(B, b)
        self.lo_f = float(np.broadcast_to(self.lo, (B, p, p))[0, 0, 0])  # the bounds as floats (one filter)
        self.hi_f = float(np.broadcast_to(self.hi, (B, p, p))[0, 0, 0])

    def estimate(self, R, r_prev, resid, Pzz, one: bool):
        """``(R_k, r_k, e_k)`` of this update (eqs. 38-40) from the current ``R`` and ``r_prev`` (None: no mean)."""
        if one:
            R, d, lo, hi = R.item(), fading_weight(self.b, self.b_pow.item()), self.lo_f, self.hi_f
        else:
            d, lo, hi = fading_weight(self.b, self.b_pow), self.lo, self.hi
        return sage_husa_update(R, r_prev, resid, Pzz, d, guard=self.guard, R_lo=lo, R_hi=hi,
                                R_lo_eig=self.lo_eig, R_hi_eig=self.hi_eig)

    def advance(self, skip: np.ndarray | None = None) -> None:
        """One more update of every row not in ``skip``: ``b^k -> b^(k+1)``."""
        nxt = self.b_pow * self.b
        self.b_pow = nxt if skip is None else np.where(skip, self.b_pow, nxt)

    def advance_one(self) -> None:
        """:meth:`advance` of a single filter, in place (its own array: :meth:`reset` and :meth:`advance` copy)."""
        self.b_pow[0] *= self.b

    def reset(self, rows: np.ndarray) -> None:
        """Rows ``rows`` restart their counter (``R`` itself is the filter's: it restarts at :attr:`R0`)."""
        self.b_pow = np.array(self.b_pow)
        self.b_pow[rows] = self.b
