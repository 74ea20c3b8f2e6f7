"""One compiled (numba) step of :class:`~.sigma_point_filter.SigmaPointFilter` for a scalar measurement: the algebra of
one sigma-point step for any state dimension ``n`` and ``p = 1``, over a range of batch rows.

The functions below are numba-jitted pieces of one row's step; the application's driver calls them around its
model, jitted functions of one point (:mod:`needle_gym.filters.kernel`)::

    fx(x (n,), u: float, theta (m,), out (n,)) -> None       the state one sample later (eq. 29)
    hx(x (n,), theta (m,)) -> float                          the measurement (eq. 36)

``theta`` holds the model's parameters (a float64 array, e.g. the time step). It computes the equations of the
generic code (:mod:`.sigma_point_filter`, paper sec. 3.4) row by row: the square-root factor (Cholesky, or the SVD
of a symmetric matrix by cyclic Jacobi rotations, eqs. 24-25), the sigma points (eq. 25), the weighted mean and
spread of the propagated points (eqs. 30, 35) with the paper-timed inflation (eqs. 31-33), the redrawn points, the
measurement moments (eqs. 36-37, 41-42), the NIS gate, the robust weight and the VB noise estimate
(:mod:`.robust`), the Sage-Husa estimate (eqs. 38-40 corrected, :mod:`.sage_husa`), the gain update (eqs. 44-46)
and the adaptive factor (eqs. 47-49, paper timing). It agrees with the generic code to rounding (the order of the
sums differs; tested to 1e-12 over 1,000 steps).

Rows are packed: ``inp``/``out`` ``(B, width(n))`` hold, in the columns of :func:`~.compiled_steps.columns`, ``x,
P``, the row's state (``alpha_next, b^k, VB alpha, beta, diverged, R, R_min, R_max``), the prior ``x-, P-``, the
factor ``A-`` of ``P-``, the gain and the diagnostics; ``prm`` the options (:func:`~.compiled_steps.options`). A
predict (``mode & 1``) reads ``x, P``, an update (``mode & 2``) the prior columns. A row the kernel cannot take (a
failed factorisation, a non-finite prior or posterior) gets ``status = 1``: the generic code then takes the step
(and raises or marks it); a row already diverged is frozen (the generic rule: ``x- = x``, ``P- = P``, no update).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .compiled_steps import ST

__all__ = ["scratch", "begin_row", "predict_points", "predict_moments", "end_predict", "prior_points",
           "update", "fail_row"]

_NST = len(ST)
_EPS = float(np.finfo(np.float64).eps)
_MAX_SWEEPS = 30
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _cholesky(M, A, n):
    """Lower factor ``A`` of ``M`` (lower triangle read); False where a pivot is not positive and finite."""
    for j in range(n):
        d = M[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not (d > 0.0 and d < math.inf):
            return False
        ljj = math.sqrt(d)
        A[j, j] = ljj
        inv = 1.0 / ljj
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * inv
        for i in range(j):
            A[i, j] = 0.0
    return True


@_jit
def _svd_sqrt(M, A, V, n):
    """``A = V diag(sqrt|w|)`` of symmetric ``M`` (lower triangle read; ``M`` is overwritten) by cyclic Jacobi
    rotations until the off-diagonal mass is below ``(eps ||M||_F)^2``, skipping a rotation whose ``a_pq^2`` is
    below that over the number of pairs (threshold Jacobi, as :func:`~.jacobi.jacobi_eigh`; without the skip,
    rounding keeps the mass near the bound and the sweeps run to their limit); False for a non-finite ``M``."""
    f2 = 0.0
    for i in range(n):
        for j in range(i + 1):
            v = M[i, j]
            M[j, i] = v
            f2 += v * v if i == j else 2.0 * v * v
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    if not f2 < math.inf:
        return False
    tol = _EPS * _EPS * f2
    thr = tol / (n * (n - 1) // 2)  # a rotation this small cannot take the mass past the stopping rule: skipped
    for _ in range(_MAX_SWEEPS):
        off = 0.0
        for p in range(n - 1):
            for q in range(p + 1, n):
                off += M[p, q] * M[p, q]
        if off <= tol:
            break
        for p in range(n - 1):
            for q in range(p + 1, n):
                apq = M[p, q]
                if apq * apq <= thr:
                    continue
                tau = (M[q, q] - M[p, p]) / (2.0 * apq)
                t = (1.0 if tau >= 0.0 else -1.0) / (abs(tau) + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                s = t * c
                for k in range(n):  # M J
                    a, b = M[k, p], M[k, q]
                    M[k, p] = c * a - s * b
                    M[k, q] = s * a + c * b
                for k in range(n):  # J^T (M J)
                    a, b = M[p, k], M[q, k]
                    M[p, k] = c * a - s * b
                    M[q, k] = s * a + c * b
                M[p, q] = M[q, p] = 0.0
                for k in range(n):  # V J
                    a, b = V[k, p], V[k, q]
                    V[k, p] = c * a - s * b
                    V[k, q] = s * a + c * b
    for j in range(n):
        r = math.sqrt(abs(M[j, j]))
        for i in range(n):
            A[i, j] = V[i, j] * r
    return True


@_jit
def _factor(svd, M, A, V, n):
    return _svd_sqrt(M, A, V, n) if svd else _cholesky(M, A, n)


@_jit
def _points(x, A, scale, X, n):
    """``X = [x, x + scale A_j, x - scale A_j]`` (eq. 25)."""
    for c in range(n):
        X[0, c] = x[c]
    for j in range(n):
        for c in range(n):
            d = scale * A[c, j]
            X[1 + j, c] = x[c] + d
            X[1 + n + j, c] = x[c] - d


@_jit
def _factor_of(dv, kind, c, c1, fmin):
    """The adaptive factor (eqs. 48-49 two-segment; three-segment, :mod:`.adaptive`), floored at ``fmin``."""
    if kind == 1:
        f = c / max(abs(dv), c)
    else:
        m = max(abs(dv), c)
        q = min(max((c1 - m) / (c1 - c), 0.0), 1.0)
        f = (c / m) * q * q
    return max(f, fmin)


@_jit
def _finite(v):
    return v - v == 0.0


@_jit
def predict_points(i, inp, prm, out, X, M, A, V, m):
    """Eqs. 24-25 for row ``i``: the sigma points of ``(x, P)`` in ``X``; returns 1 (``fx`` to be applied to them),
    2 (a diverged row, frozen: ``x- = x``, ``P- = P``, ``A- = 0`` written) or 0 (the generic code must take the
    step: the factorisation failed)."""
    n = m.shape[0]
    st = n + n * n
    cxp, cPp, cAp = st + _NST, st + _NST + n, st + _NST + n + n * n
    if inp[i, st + 4] != 0.0:
        for a in range(n):
            out[i, cxp + a] = inp[i, a]
            for b in range(n):
                out[i, cPp + a * n + b] = inp[i, n + a * n + b]
                out[i, cAp + a * n + b] = 0.0
        return 2
    for a in range(n):
        m[a] = inp[i, a]
        for b in range(n):
            M[a, b] = inp[i, n + a * n + b]
    if not _factor(prm[0] != 0.0, M, A, V, n):
        return 0
    _points(m, A, prm[1], X, n)
    return 1


@_jit
def predict_moments(i, inp, Q, prm, out, Xf, M, A, V, m):
    """Eqs. 30-35 for row ``i`` from the propagated points ``Xf``: ``x-``, ``P-`` and the factor ``A-`` of ``P-``
    written to ``out``; False if the generic code must take the step."""
    n = m.shape[0]
    k = 2 * n + 1
    st = n + n * n
    cxp, cPp, cAp = st + _NST, st + _NST + n, st + _NST + n + n * n
    wm0, wc0, w = prm[2], prm[3], prm[4]
    for a in range(n):  # eq. 30: the weighted mean
        s = wm0 * Xf[0, a]
        for j in range(1, k):
            s += w * Xf[j, a]
        m[a] = s
    for j in range(k):
        for a in range(n):
            Xf[j, a] -= m[a]
    alpha = inp[i, st]
    sc = 1.0
    if alpha < 1.0:  # eqs. 31-33: the factor of the previous step inflates the spread
        sc = 1.0 / alpha if prm[9] == 0.0 else 1.0 / math.sqrt(alpha)
    qi = min(i, Q.shape[0] - 1)
    ok = True
    for a in range(n):  # eq. 35 (from i = 0), P- = inflate * spread + Q
        for b in range(a + 1):
            s = (Xf[0, a] * wc0) * Xf[0, b]
            for j in range(1, k):
                s += (Xf[j, a] * w) * Xf[j, b]
            if alpha < 1.0:
                s *= sc
            s += Q[qi, a, b]
            M[a, b] = M[b, a] = s
            ok = ok and _finite(s)
        ok = ok and _finite(m[a])
    if not ok:
        return False
    for a in range(n):
        out[i, cxp + a] = m[a]
        for b in range(n):
            out[i, cPp + a * n + b] = M[a, b]
    if not _factor(prm[0] != 0.0, M, A, V, n):
        return False
    for a in range(n):
        for b in range(n):
            out[i, cAp + a * n + b] = A[a, b]
    return True


@_jit
def prior_points(i, src, prm, X, A, m):
    """The sigma points of the prior ``(x-, A-)`` of row ``i`` of ``src`` in ``X`` (eq. 25; ``hx`` is to be
    applied to them)."""
    n = m.shape[0]
    cxp = n + n * n + _NST
    cAp = cxp + n + n * n
    for a in range(n):
        m[a] = src[i, cxp + a]
        for b in range(n):
            A[a, b] = src[i, cAp + a * n + b]
    _points(m, A, prm[1], X, n)


@_jit
def _moments(prm, A, Y, Pxy, n):
    """``(y-, P_zz, finite)`` of the measured prior points ``Y`` (eqs. 37, 41-42 without R); ``P_xy`` written to
    ``Pxy``; ``Y`` left holding ``Wc_j (Y_j - y-)``."""
    k = 2 * n + 1
    scale, wm0, wc0, w = prm[1], prm[2], prm[3], prm[4]
    yp = wm0 * Y[0]  # eq. 37
    for j in range(1, k):
        yp += w * Y[j]
    d0 = Y[0] - yp
    pzz = d0 * (d0 * wc0)
    for j in range(1, k):
        d = Y[j] - yp
        pzz += d * (d * w)
        Y[j] = d * w
    ok = _finite(yp) and _finite(pzz)
    for a in range(n):  # P_xy = scale A (WdY_(1..n) - WdY_(n+1..2n))
        s = 0.0
        for j in range(n):
            s += A[a, j] * (Y[1 + j] - Y[1 + n + j])
        Pxy[a] = s * scale
        ok = ok and _finite(Pxy[a])
    return yp, pzz, ok


@_jit
def _noise(prm, resid, pzz, skip, R, bpow, lo, hi, va, vb):
    """The NIS gate, the robust weight, Sage-Husa and VB (module docstring): ``(R_k, VB alpha, VB beta, skip,
    gated, w, nis)`` with ``nis`` the predictive NIS against ``S0 = P_zz + R``."""
    nis = math.nan if skip else resid * resid / (pzz + R)
    gated = False
    wt = 1.0
    if prm[13] < math.inf and nis > prm[13]:  # the NIS gate
        gated = skip = True
    if prm[14] != 0.0 and not skip:  # the robust weight, 1 below its threshold
        wt = prm[15] / math.sqrt(nis) if prm[14] == 1.0 else (prm[16] + 1.0) / (prm[16] + nis)
        wt = wt if wt < 1.0 else 1.0
    Rk = R
    if prm[10] != 0.0:  # Sage-Husa (eqs. 38-40 corrected) with its guard
        dk = (1.0 - prm[11]) / (1.0 - bpow)
        br = resid * resid - pzz
        step = dk * br
        if prm[12] != 0.0 and br < 0.0:
            step = 0.0
        Rk = max(R * (1.0 - dk) + step, lo)
        if prm[12] == 0.0:
            Rk = min(Rk, hi)
    if prm[17] != 0.0:  # VB noise: the fixed-point iterations of robust.py, R_hat / w
        cw = wt * wt if prm[14] == 1.0 else wt
        bp = prm[18] * vb
        al = prm[18] * va + 0.5
        be = bp
        for _ in range(int(prm[19])):
            Rd = be / al / wt
            s = pzz + Rd
            be = bp + 0.5 * cw * ((Rd * resid / s) ** 2 + pzz - pzz * pzz / s)
        if not skip:
            va, vb = al, be
        Rk = vb / va / wt
    elif prm[13] < math.inf or prm[14] != 0.0:
        Rk = Rk / wt
    return Rk, va, vb, skip, gated, wt, nis


@_jit
def update(i, src, uy, prm, out, A, m, Y, Pxy):
    """Eqs. 36-49 for row ``i`` from the prior columns of ``src`` and the measured prior points ``Y``; False if the
    generic code must take the step."""
    n = m.shape[0]
    st = n + n * n
    cPp = st + _NST + n
    cK = cPp + 2 * n * n
    ce = cK + n
    yp, pzz, ok = _moments(prm, A, Y, Pxy, n)
    if not ok:
        return False
    y = uy[i, 0]
    skip = y != y or src[i, st + 4] != 0.0
    resid = 0.0 if skip else y - yp
    bpow = src[i, st + 1]
    Rk, va, vb, skip, gated, wt, nis = _noise(prm, resid, pzz, skip, src[i, st + 5], bpow, src[i, st + 6],
                                              src[i, st + 7], src[i, st + 2], src[i, st + 3])
    pyy = pzz + Rk  # eq. 41
    if not (_finite(pyy) and pyy > 0.0):
        return False
    sinv = 1.0 / pyy
    e = resid
    for a in range(n):  # eqs. 44-46: K = P_xy / P_yy, x = x- + K e, P = P- - K P_xy^T symmetrised
        out[i, cK + a] = Pxy[a] * sinv
    for a in range(n):
        ka = out[i, cK + a]
        if skip:
            out[i, a] = m[a]
            for b in range(n):
                out[i, n + a * n + b] = src[i, cPp + a * n + b]
            continue
        out[i, a] = m[a] + ka * e
        ok = ok and _finite(out[i, a])
        for b in range(a + 1):
            pab = ((src[i, cPp + a * n + b] - ka * Pxy[b]) + (src[i, cPp + b * n + a] - out[i, cK + b] * Pxy[a])) * 0.5
            out[i, n + a * n + b] = out[i, n + b * n + a] = pab
            ok = ok and _finite(pab)
    if not ok:
        return False
    af, dv = 1.0, 0.0
    if prm[5] != 0.0:  # eqs. 47-49, used at the next predict
        dv = abs(e) / math.sqrt(pyy)
        af = 1.0 if skip else _factor_of(dv, int(prm[5]), prm[6], prm[7], prm[8])
    out[i, st] = af
    if not skip and prm[10] != 0.0:
        out[i, st + 1] = bpow * prm[11]
        out[i, st + 5] = Rk
    if prm[17] != 0.0:
        out[i, st + 2], out[i, st + 3], out[i, st + 5] = va, vb, vb / va
    out[i, ce] = math.nan if skip else e
    out[i, ce + 1], out[i, ce + 2], out[i, ce + 3], out[i, ce + 4] = pyy, sinv, af, dv
    out[i, ce + 5], out[i, ce + 6], out[i, ce + 7] = nis, 1.0 if gated else 0.0, wt
    return True


@_jit
def scratch(n):
    """Work arrays of one row: ``X, Xf (2n + 1, n)``, ``M, A, V (n, n)``, ``m (n,)``, ``Y (2n + 1,)``, ``Pxy (n,)``."""
    k, nn = 2 * n + 1, n * n
    w = np.empty(2 * k * n + 3 * nn + 2 * n + k)  # one allocation, eight views
    a, b = k * n, 2 * k * n
    return (w[:a].reshape((k, n)), w[a:b].reshape((k, n)), w[b:b + nn].reshape((n, n)),
            w[b + nn:b + 2 * nn].reshape((n, n)), w[b + 2 * nn:b + 3 * nn].reshape((n, n)),
            w[b + 3 * nn:b + 3 * nn + n], w[b + 3 * nn + n:b + 3 * nn + n + k], w[b + 3 * nn + n + k:])


@_jit
def begin_row(i, inp, out, n):
    """``out``'s row ``i`` starts as ``inp``'s: ``x, P``, the row state and the prior carried over, status 0."""
    for j in range(n + n * n + _NST + n + 2 * n * n):
        out[i, j] = inp[i, j]
    out[i, n + n * n + _NST + 2 * n + 2 * n * n + 8] = 0.0


@_jit
def end_predict(i, out, mode, n):
    """After a predict of row ``i``: the pending factor used; a predict alone leaves ``x = x-``, ``P = P-``."""
    st = n + n * n
    out[i, st] = 1.0
    if mode == 1:
        for j in range(n + n * n):
            out[i, j] = out[i, st + _NST + j]


@_jit
def fail_row(i, out, n):
    """Row ``i`` for the generic code (status 1)."""
    out[i, n + n * n + _NST + 2 * n + 2 * n * n + 8] = 1.0
