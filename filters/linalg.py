"""Small dense linear algebra over a batch: ``(B, n, n)`` stacks of symmetric matrices with small ``n``.

NumPy's batched ``linalg`` calls LAPACK once per matrix; for a 3x3 matrix that costs about 0.1 us (Cholesky)
and 0.9 us (``eigh``) per matrix here, plus a fixed ~3-5 us per call for the Python wrapper. For a large batch
of tiny matrices it is cheaper to run the algorithm itself over the batch, one NumPy operation on a ``(B,)``
array per scalar operation of the algorithm:

* :func:`cholesky_batched` - the Cholesky-Banachiewicz recursion, looping over ``n`` (O(n^2) array ops on
  ``(B,)`` arrays), reporting the rows whose pivot is not positive;
* :func:`jacobi_eigh` - the cyclic Jacobi eigenvalue algorithm with rotations vectorised over the batch, run
  until the off-diagonal mass of every matrix is below ``(eps * ||A||_F)^2`` (or ``max_sweeps``); it is
  accurate to a few ulps of ``||A||`` (about 1e-15 relative for 3x3). Optionally warm-started from a nearby
  orthogonal basis (fewer rotations); :func:`svd_sqrt_jacobi` is the SVD square-root factor through it.
  At ``B = 1024``, 3x3 its cost is about 25 NumPy calls on ``(B,)`` arrays per rotation (~7 rotations from the
  identity, ~5 from a warm start), i.e. NumPy's per-call overhead, not arithmetic, sets its speed.

For a batch of one (the single filter inside an environment) the fastest route is the LAPACK routine called
directly through ``scipy.linalg.lapack`` (about 0.6-0.9 us); for small batches NumPy's gufuncs. The public
functions dispatch on ``method``:

``"auto"``
    ``B == 1``: SciPy's LAPACK wrappers; ``B < VECTOR_MIN_BATCH[kernel]`` or ``n > VECTOR_MAX_N``: NumPy's gufuncs;
    otherwise the vectorised kernels.
``"lapack"``
    always LAPACK (SciPy for ``B == 1``, NumPy's gufuncs otherwise).
``"vectorized"``
    always the vectorised kernels (any ``n``, but slow for large ``n``).

All functions take and return float64 arrays with one leading batch axis.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import lapack as _lapack

from .jacobi import jacobi_eigh

try:  # the raw gufuncs behind np.linalg: same LAPACK, without ~3 us of Python wrapper per call
    from numpy.linalg import _umath_linalg as _ul

    _gu_cholesky = _ul.cholesky_lo
    _gu_eigh = _ul.eigh_lo
except (ImportError, AttributeError):  # pragma: no cover - fallback for other NumPy versions
    _gu_cholesky = None
    _gu_eigh = None

__all__ = [
    "VECTOR_MIN_BATCH",
    "VECTOR_MAX_N",
    "symmetrize",
    "cholesky_lower",
    "cholesky_batched",
    "eigh",
    "jacobi_eigh",
    "svd_sqrt",
    "sqrt_factor",
    "svd_sqrt_jacobi",
    "uses_vectorized",
    "sym_pinv",
    "inverse",
    "check_method",
]

#: Smallest batch for which ``method="auto"`` uses the vectorised kernels, per kernel (measured crossovers
#: for 3x3 on the development machine: Jacobi beats LAPACK's ``syevd`` from ~150 matrices on, the looped
#: Cholesky beats ``potrf`` from ~200 on).
VECTOR_MIN_BATCH = {"cholesky": 256, "eigh": 128}
#: Largest matrix size for which ``method="auto"`` uses the vectorised kernels.
VECTOR_MAX_N = 6

_METHODS = ("auto", "lapack", "vectorized")
_EPS = np.finfo(np.float64).eps
_HALF = np.array(0.5)


def check_method(method: str) -> str:
    if method not in _METHODS:
        raise ValueError(f"method must be one of {_METHODS}, got method={method!r}")
    return method


def uses_vectorized(method: str, B: int, n: int, kernel: str) -> bool:
    """Whether ``method`` runs the vectorised ``kernel`` (``"cholesky"`` or ``"eigh"``) for ``B`` matrices ``n x n``."""
    if method == "auto":
        return B >= VECTOR_MIN_BATCH[kernel] and n <= VECTOR_MAX_N
    return method == "vectorized"


_use_vectorized = uses_vectorized


def symmetrize(P: np.ndarray) -> np.ndarray:
    """``(P + P^T) / 2`` over the last two axes."""
    S = P + P.swapaxes(-1, -2)
    S *= _HALF
    return S


# ----------------------------------------------------------------------------------------------- Cholesky


def cholesky_batched(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Lower Cholesky factors of a stack ``P (B, n, n)`` (lower triangle read), vectorised over ``B``.

    Returns ``(L, failed)``: ``failed (B,)`` is True where a pivot was not positive (or not finite), i.e.
    where ``P`` is not numerically positive definite - the same criterion as LAPACK's ``potrf``. Failed rows
    of ``L`` are set to zero. ``L`` is a batch-last view (``L.T`` is C-contiguous, see
    :mod:`needle_gym.filters.unscented`).
    """
    P = np.asarray(P, dtype=np.float64)
    B, n = P.shape[0], P.shape[-1]
    cols: list[list[np.ndarray]] = [[None] * n for _ in range(n)]  # cols[i][j] = L[:, i, j], j <= i
    failed = np.zeros(B, dtype=bool)
    for j in range(n):
        d = P[:, j, j].copy()
        for k in range(j):
            d -= cols[j][k] * cols[j][k]
        bad = ~(d > 0.0)  # catches NaN too
        failed |= bad
        d[bad] = 1.0
        ljj = np.sqrt(d)
        cols[j][j] = ljj
        inv = 1.0 / ljj
        for i in range(j + 1, n):
            s = P[:, i, j].copy()
            for k in range(j):
                s -= cols[i][k] * cols[j][k]
            s *= inv
            cols[i][j] = s
    Lt = np.zeros((n, n, B))  # batch-last: L = Lt.T, Lt[j, i] = L[:, i, j]
    for i in range(n):
        for j in range(i + 1):
            Lt[j, i] = cols[i][j]
    if failed.any():
        Lt[:, :, failed] = 0.0
    return Lt.T, failed


def cholesky_lower(P: np.ndarray, method: str = "auto") -> tuple[np.ndarray, np.ndarray | None]:
    """Lower Cholesky factors ``L`` with ``L L^T = P`` for ``P (B, n, n)``; reads the lower triangle.

    Returns ``(L, failed)`` where ``failed`` is ``None`` when every matrix was positive definite, else a
    boolean ``(B,)`` array marking the rows that were not (their ``L`` is zero). Never raises for a failed
    factorisation: the caller decides (see :class:`needle_gym.filters.errors.CholeskyError`). A NaN anywhere in the
    lower triangle of ``P`` also marks its row as failed.
    """
    B, n = P.shape[0], P.shape[-1]
    if _use_vectorized(method, B, n, "cholesky"):
        L, failed = cholesky_batched(P)
        return L, (failed if failed.any() else None)
    if B == 1:
        c, info = _lapack.dpotrf(P[0], lower=1, clean=1)
        if info == 0 and c[n - 1, n - 1] == c[n - 1, n - 1]:  # potrf lets NaN through: it reaches L[n-1, n-1]
            return c[None], None
        return np.zeros((1, n, n)), np.ones(1, dtype=bool)
    if _gu_cholesky is None:  # pragma: no cover
        return _cholesky_rows(P)
    with np.errstate(invalid="ignore"):  # failed matrices come back as NaN
        L = _gu_cholesky(P)
    bad = np.isnan(L[:, -1, -1])
    if bad.any():
        L[bad] = 0.0
        return L, bad
    return L, None


def _cholesky_rows(P):  # pragma: no cover - only without numpy's private gufuncs
    B, n = P.shape[0], P.shape[-1]
    L = np.zeros((B, n, n))
    bad = np.zeros(B, dtype=bool)
    for b in range(B):
        c, info = _lapack.dpotrf(P[b], lower=1, clean=1)
        if info == 0:
            L[b] = c
        else:
            bad[b] = True
    return L, (bad if bad.any() else None)


def eigh(P: np.ndarray, method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """``(w, V)`` with ``P = V diag(w) V^T`` for symmetric finite ``P (B, n, n)`` (lower triangle read).

    Order of the eigenvalues depends on the method (LAPACK: ascending; Jacobi: unsorted).
    """
    B, n = P.shape[0], P.shape[-1]
    if _use_vectorized(method, B, n, "eigh"):
        return jacobi_eigh(P)
    if B == 1:
        w, V, info = _lapack.dsyevd(P[0], lower=1)
        if info != 0:  # pragma: no cover - only for non-finite input
            raise np.linalg.LinAlgError(f"eigh: LAPACK dsyevd failed (info={info})")
        return w[None], V[None]
    if _gu_eigh is None:  # pragma: no cover
        return np.linalg.eigh(P)
    return _gu_eigh(P)


def svd_sqrt(P: np.ndarray, method: str = "auto") -> tuple[np.ndarray, np.ndarray]:
    """Square-root factor from the SVD of a symmetric matrix (paper sec. 3.1, eqs. 15, 24).

    For symmetric ``P`` the SVD is the eigen-decomposition with ``|eigenvalues|``: ``P = U diag(s) V^T`` with
    ``U = V`` up to signs and ``s = |w|``. Returns ``(A, s)`` with ``A = U diag(sqrt(s))`` (columns
    ``U_i sqrt(s_i)``), so ``A A^T = U diag(|w|) U^T`` - which is ``P`` when ``P`` is positive semidefinite,
    and the "absolute value" of ``P`` when it is indefinite (this is how the SVD suppresses negative
    definiteness). Never fails for finite ``P``.
    """
    w, V = eigh(P, method)
    s = np.abs(w)
    r = np.sqrt(s)
    return V * r[:, None, :], s


def _svd_sqrt_one(P: np.ndarray) -> np.ndarray | None:
    """:func:`svd_sqrt` factor ``U diag(sqrt|w|)`` of one ``(n, n)`` matrix (LAPACK ``syevd``), ``None`` for NaN."""
    w, V, info = _lapack.dsyevd(P, lower=1)
    return None if info else V * np.sqrt(np.abs(w))


def sqrt_factor(P: np.ndarray, kind: str, method: str = "auto") -> tuple[np.ndarray, np.ndarray | None]:
    """Square-root factor for sigma points and the rows where it failed (``None`` if none).

    ``kind="cholesky"``: ``L L^T = P``, fails where ``P`` is not positive definite or contains NaN.
    ``kind="svd"``: ``A = U diag(sqrt(s))`` of :func:`svd_sqrt` (``A A^T = |P|``), fails only where ``P``
    contains NaN (the vectorised kernel: NaN or infinity). Failed rows of the factor are zero.
    """
    if kind == "cholesky":
        return cholesky_lower(P, method)
    B, n = P.shape[0], P.shape[-1]
    if B == 1 and not _use_vectorized(method, B, n, "eigh"):
        A = _svd_sqrt_one(P[0])
        if A is None:
            return np.zeros((1, n, n)), np.ones(1, dtype=bool)
        return A[None], None
    if _use_vectorized(method, B, n, "eigh"):
        A, bad, _ = svd_sqrt_jacobi(P)
        return A, bad
    if _gu_eigh is None:  # pragma: no cover
        w, V = np.linalg.eigh(P)
    else:
        with np.errstate(invalid="ignore"):
            w, V = _gu_eigh(P)
    A = V * np.sqrt(np.abs(w))[:, None, :]
    bad = np.isnan(w).any(axis=1)
    if bad.any():
        A[bad] = 0.0
        return A, bad
    return A, None


def svd_sqrt_jacobi(
    P: np.ndarray, V0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """:func:`sqrt_factor` ``kind="svd"`` through the vectorised Jacobi kernel, optionally warm-started from
    the orthogonal basis ``V0 (B, n, n)`` (see :func:`jacobi_eigh`). Returns ``(A, failed, V)``: ``V`` are the
    eigenvectors (a warm start for a nearby matrix). Failed rows (NaN or infinity in ``P``) have a zero factor
    and the identity as ``V``.
    """
    with np.errstate(invalid="ignore", over="ignore"):  # non-finite rows are reported, not warned about
        w, V = jacobi_eigh(P, V0=V0)
        A = V * np.sqrt(np.abs(w))[:, None, :]
    bad = ~np.isfinite(w).all(axis=1)
    if bad.any():
        A[bad] = 0.0
        V[bad] = np.eye(P.shape[-1])
        return A, bad, V
    return A, None, V


def sym_pinv(S: np.ndarray, method: str = "auto", rtol: float | None = None) -> np.ndarray:
    """Pseudo-inverse of symmetric ``S (B, p, p)`` through its eigen-decomposition (MODEL.md C16, eq. 44).

    Eigenvalues with ``|w| <= rtol * max|w|`` (default ``rtol = p * eps``, NumPy's ``pinv`` default) are
    treated as zero. For ``p == 1`` this is ``1/S`` where ``S != 0`` and ``0`` elsewhere.
    """
    p = S.shape[-1]
    if rtol is None:
        rtol = p * _EPS
    if p == 1:
        out = np.zeros_like(S)
        np.divide(1.0, S, out=out, where=np.abs(S) > 0.0)
        return out
    w, V = eigh(S, method)
    aw = np.abs(w)
    keep = aw > rtol * aw.max(axis=-1, keepdims=True)
    winv = np.zeros_like(w)
    np.divide(1.0, w, out=winv, where=keep)
    return (V * winv[:, None, :]) @ V.swapaxes(-1, -2)


def inverse(S: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(S^-1, bad)`` of a stack ``(B, p, p)``: LAPACK's inverse, and ``bad (B,)`` the rows it cannot invert (an
    exact zero pivot, e.g. of entries near the float minimum, which a Cholesky factorisation may still pass),
    NaN there (None: every row inverted)."""
    try:
        return np.linalg.inv(S), None
    except np.linalg.LinAlgError:  # (rare) row by row
        out = np.full_like(S, np.nan)
        bad = np.zeros(S.shape[0], dtype=bool)
        for i in range(S.shape[0]):
            try:
                out[i] = np.linalg.inv(S[i])
            except np.linalg.LinAlgError:
                bad[i] = True
        return out, bad
