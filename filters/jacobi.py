"""The cyclic Jacobi eigenvalue algorithm vectorised over a batch of small symmetric matrices (see
:mod:`needle_gym.filters.linalg`, which dispatches to it for large batches)."""

from __future__ import annotations

import numpy as np

__all__ = ["jacobi_eigh"]

_EPS = np.finfo(np.float64).eps
_TINY = np.array(np.finfo(np.float64).tiny)
#: Range of ||A||_F^2 in which the Jacobi stopping rule needs no scaling (eps^2 ||A||^2 and the squares of the
#: entries that matter stay normal numbers, ||A||^2 does not overflow); outside it, rows are scaled by 2^k.
_NORM2_LO, _NORM2_HI = 1e-250, 1e300
_HALF = np.array(0.5)
_ONE = np.array(1.0)


def _batch_last(a: np.ndarray) -> np.ndarray:
    t = a.T
    return t if t.flags.c_contiguous else np.ascontiguousarray(t)


def _rotate(c, s, ap, aq, zp: bool, zq: bool, t1, t2) -> None:
    """``(ap, aq) <- (c ap - s aq, s ap + c aq)`` in place on ``(B,)`` rows; ``zp``/``zq``: that row is known to
    be exactly zero (its products are not formed); ``t1``, ``t2`` scratch rows."""
    mul = np.multiply
    if zq:
        mul(s, ap, aq)
        mul(ap, c, ap)
    elif zp:
        mul(s, aq, ap)
        np.negative(ap, ap)
        mul(aq, c, aq)
    else:
        mul(s, aq, t1)
        mul(s, ap, t2)
        mul(ap, c, ap)
        np.subtract(ap, t1, ap)
        mul(aq, c, aq)
        np.add(aq, t2, aq)


def jacobi_eigh(
    P: np.ndarray, *, max_sweeps: int = 12, V0: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Eigen-decomposition ``P = V diag(w) V^T`` of symmetric ``P (B, n, n)`` by cyclic Jacobi rotations.

    Reads the lower triangle. Every rotation is applied to the whole batch at once (rows that are already
    diagonal get the identity rotation). Sweeps stop when every matrix has off-diagonal mass
    ``sum_{i<j} a_ij^2 <= (eps ||A||_F)^2`` or after ``max_sweeps`` (3x3: 2-3 sweeps). From the second sweep
    on, a rotation is skipped when ``a_pq^2 <= (eps ||A||_F)^2 / (n (n - 1) / 2)`` in every matrix (threshold
    Jacobi: it could not take the result past the stopping rule). Eigenvalues are NOT sorted; ``V`` is
    orthogonal to rounding. Works for indefinite and singular ``P``. ``w`` and ``V`` are batch-last views (see
    :mod:`needle_gym.filters.unscented`).

    ``V0 (B, n, n)``: optional warm start, an orthogonal basis per matrix (e.g. the eigenvectors of a nearby
    matrix): the rotations then start from ``V0^T P V0`` and accumulate onto ``V0`` (``V = V0 J_1 J_2 ...``), the
    same algorithm and stopping rule on a nearly diagonal matrix. Its non-orthogonality is passed on to ``V``:
    ``V0`` should be fresh from a factorisation, not the end of a long chain of warm starts (each link adds a
    few ulps).

    Bookkeeping that saves NumPy calls without changing a bit: entries known to be exactly zero (an annihilated
    ``a_pq``, the zeros of the identity start) are not multiplied.
    """
    P = np.asarray(P, dtype=np.float64)
    B, n = P.shape[0], P.shape[-1]
    Pt = P.T  # (n, n, B): Pt[j, i] = P[:, i, j]; the lower triangle of P is Pt[i, j] with i <= j
    At = np.empty((n, n, B))  # the matrix being diagonalised: entry (i, j), i <= j, is the (B,) row At[i, j]
    Vt = np.empty((n, n, B))  # Vt[c, r] = V[:, r, c]: column c of V is the (n, B) block Vt[c]
    iu = [(i, j) for i in range(n) for j in range(i, n)]

    def frobenius2(entries):  # ||A||_F^2 from the upper-triangle rows (inf on overflow: caught below)
        f2 = np.zeros(B)
        sq = np.empty(B)
        with np.errstate(over="ignore"):
            for (i, j), a in zip(iu, entries):
                np.multiply(a, a, out=sq)
                if i != j:
                    sq += sq
                f2 += sq
        return f2

    unscale = None
    if V0 is None:
        for i, j in iu:
            At[i, j] = Pt[i, j]
        Vt[...] = 0.0
        for c in range(n):
            Vt[c, c] = 1.0
        vnz = [[r == c for r in range(n)] for c in range(n)]  # vnz[c][r]: V[r, c] may be nonzero
        thresh = frobenius2([At[k] for k in iu])
    else:
        S = np.array(Pt, order="C")  # symmetric from the lower triangle
        for i in range(n):
            for j in range(i + 1, n):
                S[j, i] = Pt[i, j]
        thresh = frobenius2([S[k] for k in iu])
        vnz = None  # dense
    if not (thresh.min() >= _NORM2_LO and thresh.max() <= _NORM2_HI):
        # ||A||^2 (or the squares of entries that matter) would under- or overflow: scale those rows by a power
        # of two, an exact change that every rotation is invariant to, and scale the eigenvalues back at the end
        amax = np.zeros(B)
        for k in iu:
            np.maximum(amax, np.abs((At if V0 is None else S)[k]), out=amax)
        _, ex = np.frexp(amax)  # amax = m 2^ex, 0.5 <= m < 1 (ex = 0 for 0, inf and NaN)
        ex = np.clip(np.where(np.isfinite(amax), ex, 0), -1000, 1000)  # 2^+-1000: finite and normal
        factor = np.ldexp(1.0, -ex)
        unscale = np.ldexp(1.0, ex)
        if V0 is None:
            for k in iu:  # (the lower triangle of At is not initialised)
                At[k] *= factor
            thresh = frobenius2([At[k] for k in iu])
        else:
            S *= factor
            thresh = frobenius2([S[k] for k in iu])
    if V0 is not None:
        V0t = _batch_last(np.asarray(V0, dtype=np.float64))
        W = np.einsum("jrb,cjb->crb", S, V0t)  # P V0: W[c] is its column c
        np.einsum("irb,crb->icb", V0t, W, out=At)  # At[i, c] = (V0^T P V0)[c, i]
        Vt[...] = V0t
    thresh *= _EPS * _EPS
    pairs = [(p, q) for p in range(n - 1) for q in range(p + 1, n)]
    thresh_pair = thresh * (1.0 / max(len(pairs), 1))
    plan = []  # per pair: key, views of a_pp, a_qq, a_pq, the entries (r, p), (r, q) of the other rows, p, q
    for p, q in pairs:
        others = []
        for r in range(n):
            if r != p and r != q:
                kp = (r, p) if r < p else (p, r)
                kq = (r, q) if r < q else (q, r)
                others.append((kp, kq, At[kp], At[kq]))
        plan.append(((p, q), At[p, p], At[q, q], At[p, q], others, p, q))
    half, den, t, c, s, a2, off = (np.empty(B) for _ in range(7))
    flag = np.empty(B, dtype=bool)
    T1 = np.empty((n, B))
    T2 = np.empty((n, B))
    mul, add, sub, div, sqrt, gt = np.multiply, np.add, np.subtract, np.divide, np.sqrt, np.greater  # (positional `out`
    # and local names: a few % of the time of these ~(B,)-sized calls)
    # skip tests pay from the sweep in which some rotations are typically not needed: the second from a warm start,
    # the third from the identity
    first_skip = 1 if V0 is not None else 2
    zeros: set = set()  # keys of the entries that are exactly zero (annihilated by the last rotation of their pair)
    for sweep in range(max_sweeps):
        live = [At[key] for key in pairs if key not in zeros]
        if not live:
            break
        mul(live[0], live[0], off)
        for x in live[1:]:
            mul(x, x, a2)
            add(off, a2, off)
        gt(off, thresh, flag)
        if not flag.any():
            break
        for key, app, aqq, apq, others, p, q in plan:
            if key in zeros:
                continue
            mul(apq, apq, a2)
            if sweep >= first_skip:
                gt(a2, thresh_pair, flag)
                if not flag.any():
                    continue
            # t = tan of the rotation angle = a_pq / (h + sign(h) sqrt(h^2 + a_pq^2)), h = (a_qq - a_pp) / 2,
            # sign(+0) = +1; |t| <= 1. (The same numbers as 2 a_pq / (tau + sign(tau) sqrt(tau^2 + 4 a_pq^2)).)
            sub(aqq, app, half)
            mul(half, _HALF, half)
            mul(half, half, den)
            add(den, a2, den)
            sqrt(den, den)
            np.maximum(den, _TINY, out=den)  # 0 only where a_pq == 0 == h: then t = 0
            np.copysign(den, half, den)
            add(den, half, den)
            div(apq, den, t)
            mul(t, t, c)
            add(c, _ONE, c)
            sqrt(c, c)
            np.reciprocal(c, c)  # cos
            mul(t, c, s)  # sin
            mul(t, apq, t)
            sub(app, t, app)
            add(aqq, t, aqq)  # a_pq is now 0 (not stored: tracked in `zeros`)
            for kp, kq, arp, arq in others:  # a_rp <- c a_rp - s a_rq, a_rq <- s a_rp + c a_rq
                zp, zq = kp in zeros, kq in zeros
                if zp and zq:
                    continue
                _rotate(c, s, arp, arq, zp, zq, a2, half)
                zeros.discard(kp)
                zeros.discard(kq)
            zeros.add(key)
            Vp = Vt[p]  # V <- V J: columns p and q
            Vq = Vt[q]
            if vnz is not None and not all(vnz[p][r] and vnz[q][r] for r in range(n)):
                for r in range(n):  # sparse columns (identity start): only the possibly nonzero entries
                    zp, zq = not vnz[p][r], not vnz[q][r]
                    if zp and zq:
                        continue
                    _rotate(c, s, Vp[r], Vq[r], zp, zq, a2, half)
                    vnz[p][r] = vnz[q][r] = True
                if all(all(col) for col in vnz):
                    vnz = None
            else:
                mul(Vq, s, T1)
                mul(Vp, s, T2)
                mul(Vp, c, Vp)
                sub(Vp, T1, Vp)
                mul(Vq, c, Vq)
                add(Vq, T2, Vq)
    wt = np.empty((n, B))  # batch-last results: w = wt.T, V = Vt.T
    for i in range(n):
        wt[i] = At[i, i]
    if unscale is not None:
        wt *= unscale
    return wt.T, Vt.T
