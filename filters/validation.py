"""Argument checks at the points where arrays enter the filters (ValueError naming argument, value, rule)."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "as_real",
    "as_state",
    "as_covariance",
    "as_bound",
    "all_finite",
    "as_input",
    "as_measurement",
    "check_callable",
    "as_rows",
    "reset_values",
]

_SYM_RTOL = 1e-9
#: relative tolerance of the positive-semidefinite check: eigenvalues down to -_PSD_RTOL max|A| are rounding
_PSD_RTOL = 1e-10


def all_finite(a: np.ndarray) -> bool:
    """True when every element is finite (fast for the one-element arrays of a single filter)."""
    if a.size == 1:
        return math.isfinite(a.item())
    return bool(np.isfinite(a).all())


def as_real(name: str, value, *, copy: bool = False) -> np.ndarray:
    """``value`` as a float64 array; ``TypeError`` naming ``name`` unless its elements are real numbers (int or
    float dtypes: no bool, complex - whose imaginary part would be dropped - str, bytes, None or other objects),
    ``ValueError`` for a ragged nesting. ``copy``: always a new array."""
    if type(value) is np.ndarray and value.dtype == np.float64:
        return value.copy() if copy else value
    try:
        a = np.asarray(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a float array, got {name}={value!r:.200} ({exc})") from exc
    if a.dtype.kind not in "fiu":
        raise TypeError(f"{name} must hold real numbers (an int or float array), got dtype {a.dtype} "
                        f"({name}={value!r:.200})")
    return a.astype(np.float64, copy=copy)


def _bad_rows(a: np.ndarray) -> list[int]:
    return [int(i) for i in np.flatnonzero(~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1))][:10]


def check_callable(name: str, f) -> None:
    if not callable(f):
        raise ValueError(f"{name} must be a callable, got {name}={f!r} ({type(f).__name__})")


def as_state(x0) -> np.ndarray:
    """``x0`` as a float64 ``(B, n)`` copy; ``(n,)`` means a batch of one."""
    x = as_real("x0", x0, copy=True)
    if x.ndim == 1:
        x = x[None, :]
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"x0 must have shape (B, n) (or (n,) for one filter) with B, n >= 1, got shape {x.shape}")
    if not all_finite(x):
        raise ValueError(f"x0 must be finite; got NaN/inf in batch rows {_bad_rows(x)}")
    return x


def as_covariance(
    name: str, M, B: int, n: int, *, strict_diag: bool = False, batch: str = "keep", symmetric: bool = True
) -> np.ndarray:
    """Check a covariance argument: ``(n, n)`` (shared by the batch) or ``(B, n, n)``; finite, symmetric,
    diagonal ``>= 0`` and positive semidefinite (with ``strict_diag``: diagonal ``> 0`` and positive definite).
    ``batch="expand"`` returns a ``(B, n, n)`` copy, ``"keep"`` a float64 copy of the shape given.
    """
    A = as_real(name, M, copy=True)
    if A.ndim == 0 and n == 1:
        A = A.reshape(1, 1)
    if A.shape not in ((n, n), (B, n, n)):
        raise ValueError(f"{name} must have shape ({n}, {n}) or ({B}, {n}, {n}) (B={B}, dimension {n}), got shape "
                         f"{A.shape}")
    if not all_finite(A):
        raise ValueError(f"{name} must be finite; got NaN/inf in {name}")
    d = np.diagonal(A, axis1=-2, axis2=-1)
    if strict_diag and not (d > 0).all():
        raise ValueError(f"{name} must have a positive diagonal (variances > 0); got diagonal min {d.min()!r}")
    if not (d >= 0).all():
        raise ValueError(f"{name} must have a non-negative diagonal (variances >= 0); got diagonal min {d.min()!r}")
    if symmetric:
        asym = np.abs(A - np.swapaxes(A, -1, -2)).max()
        if asym > _SYM_RTOL * max(np.abs(A).max(), np.finfo(float).tiny):
            raise ValueError(f"{name} must be symmetric; got max |{name} - {name}^T| = {asym!r}")
    if n > 1:  # not only its diagonal: a covariance is positive semidefinite (a noise covariance: definite)
        w = float(np.linalg.eigvalsh(0.5 * (A + np.swapaxes(A, -1, -2))).min())
        if strict_diag and not w > 0:
            raise ValueError(f"{name} must be positive definite; got its smallest eigenvalue {w!r}")
        if w < -_PSD_RTOL * float(np.abs(A).max()):  # the SVD presets would run on it without a complaint
            raise ValueError(f"{name} must be positive semidefinite (a covariance); got its smallest eigenvalue "
                             f"{w!r}")
    if batch == "expand" and A.ndim == 2:
        A = np.broadcast_to(A, (B, n, n)).copy()
    return A


def as_bound(name: str, value, default: np.ndarray, B: int, p: int) -> np.ndarray:
    """A bound of the Sage-Husa guard: ``default`` for None, a variance (times identity) or a covariance."""
    if value is None:
        return default
    v = as_real(name, value)
    if v.ndim == 0:
        v = v * np.eye(p)
    return as_covariance(name, v, B, p, strict_diag=True)


def as_input(u, B: int, m: int | None) -> np.ndarray:
    """``u`` as ``(B, m)``: accepts ``(B, m)``, ``(B,)`` when ``m = 1`` and a scalar when ``B = m = 1``."""
    u = as_real("u", u)
    if u.ndim == 2 and u.shape[0] == B:
        pass
    elif u.ndim == 1 and u.shape[0] == B and m in (None, 1):
        u = u[:, None]
    elif u.ndim == 0 and B == 1 and m in (None, 1):
        u = u.reshape(1, 1)
    else:
        want = f"({B}, m)" if m is None else f"({B}, {m})"
        raise ValueError(
            f"u must have shape {want}, or ({B},) when m = 1 (a scalar when B = m = 1) or be None; got shape "
            f"{u.shape}"
        )
    if m is not None and u.shape[1] != m:
        raise ValueError(f"u must have {m} columns (the input dimension of the first call), got shape {u.shape}")
    if not all_finite(u):
        raise ValueError(f"u must be finite; got NaN/inf in batch rows {_bad_rows(u)}")
    return u


def as_measurement(y, B: int, p: int) -> tuple[np.ndarray, np.ndarray | None]:
    """``y`` as ``(B, p)`` and the rows to skip (any NaN) or ``None``; infinities raise.

    Accepts ``(B, p)``, ``(B,)`` when ``p = 1`` and a scalar when ``B = p = 1``.
    """
    y = as_real("y", y)
    if y.shape == (B, p):
        pass
    elif y.ndim == 1 and y.shape[0] == B and p == 1:
        y = y[:, None]
    elif y.ndim == 0 and B == 1 and p == 1:
        y = y.reshape(1, 1)
    else:
        raise ValueError(f"y must have shape ({B}, {p}) (or ({B},) when p = 1); got shape {y.shape}")
    if all_finite(y):
        return y, None
    if np.isinf(y).any():
        rows = [int(i) for i in np.flatnonzero(np.isinf(y).any(axis=1))][:10]
        raise ValueError(f"y must be finite or NaN (NaN = no measurement); got inf in batch rows {rows}")
    return y, np.isnan(y).any(axis=1)


def as_rows(idx, B: int) -> np.ndarray:
    """Batch rows as an int array in ``[0, B)``: an int, a sequence of distinct ints in ``[-B, B)`` (kept in the
    order given, so per-row values given with them go to the rows named), or a boolean mask of length B."""
    try:
        a = np.asarray(idx)
    except (TypeError, ValueError):
        raise ValueError(f"rows must be an int, a 1-D sequence of ints or a boolean mask, got {idx!r}") from None
    if a.dtype == bool:
        if a.shape != (B,):
            raise ValueError(f"a boolean row mask must have shape ({B},), got shape {a.shape}")
        return np.flatnonzero(a)
    if a.dtype.kind not in "iu" or a.ndim > 1:
        raise ValueError(f"rows must be an int, a 1-D sequence of ints or a boolean mask, got {idx!r}")
    a = a.reshape(-1).astype(np.int64)
    if a.size and (a.min() < -B or a.max() >= B):
        raise ValueError(f"rows must lie in [-{B}, {B}), got {idx!r}")
    a = a % B
    if np.unique(a).size != a.size:
        raise ValueError(f"rows must not name a row twice, got {idx!r}")
    return a


def reset_values(rows: np.ndarray, x0, P0, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``x0`` ``(n,)``/``(len(rows), n)`` and ``P0`` ``(n, n)``/``(len(rows), n, n)`` for :meth:`reset_rows`."""
    r = rows.size
    x = as_real("x0", x0)
    if x.shape not in ((n,), (r, n)):
        raise ValueError(f"x0 must have shape ({n},) or ({r}, {n}) for {r} rows, got shape {x.shape}")
    if not all_finite(x):
        raise ValueError("x0 must be finite")
    P = as_covariance("P0", P0, r, n)
    return np.broadcast_to(x, (r, n)), np.broadcast_to(P, (r, n, n))
