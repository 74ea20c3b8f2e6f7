"""The unscented transform and the Kalman update on stacked arrays, in two memory layouts.

Shapes are always batch-first: ``x (B, n)``, ``P (B, n, n)``, sigma points ``(B, k, n)``. How the numbers
sit in memory is chosen by batch size:

* small batches (``B < BATCH_LAST_MIN``, e.g. the single filter of an environment): ordinary C-order arrays
  and ``matmul`` - the fewest NumPy calls;
* large batches: *batch-last* memory, i.e. the arrays handed around are transposed views ``a.T`` of
  C-contiguous ``(..., B)`` buffers, and every formula is written elementwise over the batch (each NumPy
  call runs one long contiguous loop over ``B`` instead of ``B`` tiny matrix products). NumPy's ufuncs keep
  that layout (``order="K"``), so the filter code between the kernels is the same for both.

For a batch-first array ``a`` of shape ``(B, r, c)``, ``a.T`` has shape ``(c, r, B)`` with
``a.T[j, i, b] = a[b, i, j]``; the kernels below work on those transposes.

Equations (paper sec. 3.4, MODEL.md §5.2-5.3, C8, C9, C16): mean ``sum Wm_i X_i`` (eqs. 30, 37), spread
``sum Wc_i (X_i - mean)(X_i - mean)^T`` (eqs. 35, 41 without the noise term), cross-covariance (eq. 42),
gain and update (eqs. 44-46).
"""

from __future__ import annotations

import numpy as np

from . import linalg

__all__ = ["BATCH_LAST_MIN", "batch_last", "expand_weights", "moments", "measurement_moments", "gain_update"]

#: From this batch size on the kernels use batch-last memory (measured crossover ~30-60 for n = 3).
BATCH_LAST_MIN = 48


def batch_last(a: np.ndarray) -> np.ndarray:
    """``a.T`` as a C-contiguous array (no copy when ``a`` is already a batch-last view)."""
    t = a.T
    return t if t.flags.c_contiguous else np.ascontiguousarray(t)


def expand_weights(W: np.ndarray, B: int) -> np.ndarray:
    """``W (k,)`` repeated over a batch as a C-contiguous ``(k, B)`` array: the ``Wc_b`` argument below (NumPy
    multiplies a batch-last ``(d, k, B)`` array by it faster than by the broadcast ``W[:, None]``)."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(W, dtype=np.float64)[:, None], (W.shape[0], B)))


def moments(
    X: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, Wc_b: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted mean ``(B, d)`` and spread ``(B, d, d)`` of the points ``X (B, k, d)``. ``Wc_b``: optionally
    :func:`expand_weights` of ``Wc`` (large batches)."""
    if X.shape[0] < BATCH_LAST_MIN:
        mean = Wm @ X
        D = X - mean[:, None, :]
        return mean, (D.swapaxes(1, 2) * Wc) @ D
    Xt = batch_last(X)  # (d, k, B)
    mt = Wm @ Xt  # (d, B)
    Dt = Xt - mt[:, None, :]
    St = np.einsum("akb,ckb->acb", Dt * (Wc[:, None] if Wc_b is None else Wc_b), Dt)  # (d, d, B), symmetric
    return mt.T, St.T


def measurement_moments(
    Y: np.ndarray, A: np.ndarray, Wm: np.ndarray, Wc: np.ndarray, scale: float, Wc_b: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``y- (B, p)``, ``P_zz (B, p, p)`` and ``P_xy (B, n, p)`` for measured prior points ``Y (B, k, p)``.

    The points were drawn as ``[x-, x- + scale A_i, x- - scale A_i]`` from the factor ``A (B, n, n)``, so
    ``X_i - x-`` is ``0`` or ``+/- scale A_i`` and ``P_xy = scale A (WdY_(1..n) - WdY_(n+1..2n))`` with
    ``WdY = Wc * (Y - y-)`` (eq. 42). ``Wc_b``: optionally :func:`expand_weights` of ``Wc`` (large batches).
    """
    n = A.shape[-1]
    if Y.shape[0] < BATCH_LAST_MIN:
        y_pred = Wm @ Y
        dY = Y - y_pred[:, None, :]
        WdY = dY * Wc[:, None]
        Pzz = dY.swapaxes(1, 2) @ WdY
        Pxy = A @ (WdY[:, 1 : n + 1, :] - WdY[:, n + 1 :, :])
        Pxy *= scale
        return y_pred, Pzz, Pxy
    Yt = batch_last(Y)  # (p, k, B)
    yt = Wm @ Yt  # (p, B)
    dYt = Yt - yt[:, None, :]
    WdYt = dYt * (Wc[:, None] if Wc_b is None else Wc_b)
    Pzzt = np.einsum("akb,ckb->acb", WdYt, dYt)
    Mt = WdYt[:, 1 : n + 1, :] - WdYt[:, n + 1 :, :]  # (p, n, B): Mt[q, j] = M[:, j, q]
    At = batch_last(A)  # (n, n, B): At[j, i] = A[:, i, j]
    Pxyt = np.einsum("jib,qjb->qib", At, Mt)  # Pxy.T[q, i] = sum_j A[:, i, j] M[:, j, q]
    Pxyt *= scale
    return yt.T, Pzzt.T, Pxyt.T


def gain_update(
    x_prior: np.ndarray, P_prior: np.ndarray, Pxy: np.ndarray, Sinv: np.ndarray, e: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``K = P_xy S^-1`` (eq. 44), ``x = x- + K e`` (eq. 45), ``P = P- - K P_xy^T`` (eq. 46), symmetrised."""
    if x_prior.shape[0] < BATCH_LAST_MIN:
        K = Pxy @ Sinv
        x = x_prior + (K @ e[:, :, None])[:, :, 0]
        P = P_prior - K @ Pxy.swapaxes(1, 2)
        return K, x, linalg.symmetrize(P)
    Pxyt = batch_last(Pxy)  # (p, n, B)
    et = batch_last(e)  # (p, B)
    if Pxy.shape[-1] == 1:
        Kt = Pxyt * batch_last(Sinv)[0, 0]
        xt = batch_last(x_prior) + Kt[0] * et[0]
        Pt = batch_last(P_prior) - Pxyt[0][:, None, :] * Kt[0][None, :, :]  # P.T[j, i] -= Pxy_j K_i
    else:
        Kt = np.einsum("rib,qrb->qib", Pxyt, batch_last(Sinv))  # K.T[q, i] = sum_r Pxy[:, i, r] Sinv[:, r, q]
        xt = batch_last(x_prior) + np.einsum("qib,qb->ib", Kt, et)
        Pt = batch_last(P_prior) - np.einsum("qib,qjb->jib", Kt, Pxyt)
    return Kt.T, xt.T, linalg.symmetrize(Pt.T)
