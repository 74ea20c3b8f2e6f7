"""The single-filter kernel of the env: one sigma-point filter of the reduced needle model in Python floats.

One env runs one filter (``B = 1``) with ``n = 3`` states and ``p = 1`` measurement, where NumPy's cost per
call on tiny arrays outweighs the arithmetic. :func:`needle_float_kernel` is the factory to pass as
``single_kernel=`` to :class:`needle_gym.filters.SigmaPointFilter` (or :func:`needle_gym.filters.make_filter`); the
filter calls it once at construction, and it returns a :class:`NeedleFloatKernel` when it applies (``B = 1``, ``n = 3``,
``p = 1``, Merwe weights with ``Wm_i = Wc_i >= 0`` for ``i >= 1``, no Yang timing of the adaptive factor, not
``kernel="vectorized"``) and None otherwise (then the batched code runs).

The kernel computes the same equations as the batched code (paper sec. 3.4, ``needle_gym.filters.sigma_point_filter``)
with the factorisations by the same LAPACK routines, written out for three states: the sigma points (eq. 25),
the weighted mean and spread of the propagated points (eqs. 30, 35), the predicted measurement, ``P_zz`` and
``P_xy`` (eqs. 37, 41-42) and the gain update (eqs. 44-46). The filter does the rest (the Sage-Husa step, the
adaptive factor, eqs. 38-40 and 47-49) with the same functions as for a batch. It agrees with the batched code to
about 1e-12 (the order of the sums differs). ``fx``/``hx`` of :func:`needle_gym.estimation.model.needle_models`
carry ``float_points`` (the model on a flat point-major list of floats), which the kernel uses when present.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import lapack

__all__ = ["NeedleFloatKernel", "needle_float_kernel", "FloatPrior"]

_dsyevd = lapack.dsyevd
_dpotrf = lapack.dpotrf


def needle_float_kernel(f) -> NeedleFloatKernel | None:
    """The kernel for the :class:`needle_gym.filters.SigmaPointFilter` ``f``, or None if it does not apply (module
    docstring)."""
    cfg, w = f.config, f.weights
    if f.batch_size != 1 or f.dim_x != 3 or f.dim_z != 1 or cfg.kernel == "vectorized":
        return None
    if cfg.adaptive is not None and cfg.timing == "yang":
        return None
    wm, wc = w.Wm.tolist(), w.Wc.tolist()
    if min(wc) < 0.0 or any(v != wm[1] for v in wm[1:] + wc[1:]):
        return None
    return NeedleFloatKernel(sqrt=cfg.sqrt, scale=w.scale, Wm=wm, Wc=wc)


class FloatPrior:
    """The kernel's prior: ``x (1, 3)``, ``P (1, 3, 3)`` arrays, the mean and ``P-`` as floats, the factor of
    ``P-`` (row-major 9-tuple) and the 7 prior sigma points (flat, point-major)."""

    __slots__ = ("x", "P", "mean", "Pf", "A", "points")

    def __init__(self, x, P, mean, Pf, A, points):
        self.x, self.P, self.mean, self.Pf, self.A, self.points = x, P, mean, Pf, A, points

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(sigmas (1, 7, 3), A (1, 3, 3))`` for the batched code."""
        return np.array(self.points).reshape(1, 7, 3), np.array(self.A).reshape(1, 3, 3)


class NeedleFloatKernel:
    """Predict and update pieces of one filter with ``n = 3``, ``p = 1`` in Python floats (see the module
    docstring); the interface of ``single_kernel`` of :class:`needle_gym.filters.SigmaPointFilter`."""

    def __init__(self, *, sqrt: str, scale: float, Wm: list, Wc: list):
        self._svd = sqrt == "svd"
        self._scale = scale
        self._wm, self._wc = Wm, Wc
        self._w1 = Wm[1]  # Wm_i = Wc_i for i >= 1
        self._h1 = [scale * Wc[j] for j in (1, 2, 3)]  # scale Wc_j
        self._h2 = [-scale * Wc[j] for j in (4, 5, 6)]  # -scale Wc_(n+j)

    def _sqrt3(self, P: np.ndarray) -> tuple | None:
        """Square-root factor of one 3x3 ``P`` by LAPACK as a row-major 9-tuple, ``None`` if it failed."""
        if self._svd:
            w, V, info = _dsyevd(P, lower=1)
            if info:
                return None
            w0, w1, w2 = w.tolist()
            if not math.isfinite(w0 + w1 + w2):
                return None
            r0, r1, r2 = math.sqrt(abs(w0)), math.sqrt(abs(w1)), math.sqrt(abs(w2))
            (a, b, c), (d, e, f), (g, h, i) = V.tolist()
            return (a * r0, b * r1, c * r2, d * r0, e * r1, f * r2, g * r0, h * r1, i * r2)
        L, info = _dpotrf(P, lower=1, clean=1)
        if info:
            return None
        (a, _, _), (d, e, _), (g, h, i) = L.tolist()
        if not math.isfinite(a + d + e + g + h + i):
            return None
        return (a, 0.0, 0.0, d, e, 0.0, g, h, i)

    def _points3(self, x0: float, x1: float, x2: float, A: tuple) -> list:
        """The 7 sigma points ``[x, x + scale A_j, x - scale A_j]`` (eq. 25) flat (point-major)."""
        s = self._scale
        a, b, c, d, e, f, g, h, i = A
        a, b, c, d, e, f, g, h, i = s * a, s * b, s * c, s * d, s * e, s * f, s * g, s * h, s * i
        return [
            x0, x1, x2,
            x0 + a, x1 + d, x2 + g, x0 + b, x1 + e, x2 + h, x0 + c, x1 + f, x2 + i,
            x0 - a, x1 - d, x2 - g, x0 - b, x1 - e, x2 - h, x0 - c, x1 - f, x2 - i,
        ]  # fmt: skip

    @staticmethod
    def _model(name: str, f, pts: list, shape: tuple, *args) -> list:
        """``f`` (without ``float_points``) on the points as an array, returning a flat list."""
        X = np.array(pts).reshape(1, 7, 3)
        out = f(X, *[None if a is None else np.array(a).reshape(1, 1, 1) for a in args])
        if type(out) is not np.ndarray or out.dtype != np.float64:
            out = np.asarray(out, dtype=np.float64)
        if out.shape != shape:
            raise ValueError(f"{name} must return shape {shape} for points of shape {X.shape}, got shape {out.shape}")
        return out.ravel().tolist()

    def predict(self, fx, x: np.ndarray, P: np.ndarray, Q: np.ndarray, inflate, u) -> FloatPrior | None:
        """Eqs. 24-35: points of ``(x, P)`` through ``fx``, ``P- = inflate * spread + Q`` (``inflate`` None:
        1), points redrawn from ``(x-, P-)``. None (nothing computed) when a factorisation fails."""
        A = self._sqrt3(P[0])
        if A is None:
            return None
        x0, x1, x2 = x[0].tolist()
        X = self._points3(x0, x1, x2, A)
        ff = getattr(fx, "float_points", None)
        Xf = ff(X, u) if ff is not None else self._model("fx", fx, X, (1, 7, 3), u)
        # eq. 30 (x- = sum Wm_i X_i) and eq. 35 (sum (Wc_i dX_i) dX_i^T from i = 0) over the 7 points, with the
        # weights of points 1..6 equal factored out
        a0, b0, c0, a1, b1, c1, a2, b2, c2, a3, b3, c3, a4, b4, c4, a5, b5, c5, a6, b6, c6 = Xf
        w0, w = self._wm[0], self._w1
        m0 = w0 * a0 + w * (a1 + a2 + a3 + a4 + a5 + a6)
        m1 = w0 * b0 + w * (b1 + b2 + b3 + b4 + b5 + b6)
        m2 = w0 * c0 + w * (c1 + c2 + c3 + c4 + c5 + c6)
        a0, a1, a2, a3, a4, a5, a6 = a0 - m0, a1 - m0, a2 - m0, a3 - m0, a4 - m0, a5 - m0, a6 - m0
        b0, b1, b2, b3, b4, b5, b6 = b0 - m1, b1 - m1, b2 - m1, b3 - m1, b4 - m1, b5 - m1, b6 - m1
        c0, c1, c2, c3, c4, c5, c6 = c0 - m2, c1 - m2, c2 - m2, c3 - m2, c4 - m2, c5 - m2, c6 - m2
        w0 = self._wc[0]
        s00 = w0 * a0 * a0 + w * (a1 * a1 + a2 * a2 + a3 * a3 + a4 * a4 + a5 * a5 + a6 * a6)
        s01 = w0 * a0 * b0 + w * (a1 * b1 + a2 * b2 + a3 * b3 + a4 * b4 + a5 * b5 + a6 * b6)
        s02 = w0 * a0 * c0 + w * (a1 * c1 + a2 * c2 + a3 * c3 + a4 * c4 + a5 * c5 + a6 * c6)
        s11 = w0 * b0 * b0 + w * (b1 * b1 + b2 * b2 + b3 * b3 + b4 * b4 + b5 * b5 + b6 * b6)
        s12 = w0 * b0 * c0 + w * (b1 * c1 + b2 * c2 + b3 * c3 + b4 * c4 + b5 * c5 + b6 * c6)
        s22 = w0 * c0 * c0 + w * (c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5 + c6 * c6)
        q = Q.ravel().tolist()
        if inflate is not None:  # eqs. 31-33
            sc = inflate
            s00, s01, s02, s11, s12, s22 = s00 * sc, s01 * sc, s02 * sc, s11 * sc, s12 * sc, s22 * sc
        Pf = [
            s00 + q[0], s01 + q[1], s02 + q[2],
            s01 + q[3], s11 + q[4], s12 + q[5],
            s02 + q[6], s12 + q[7], s22 + q[8],
        ]  # fmt: skip
        Pa = np.array(Pf).reshape(1, 3, 3)
        A2 = self._sqrt3(Pa[0])
        if A2 is None:
            return None
        return FloatPrior(np.array(((m0, m1, m2),)), Pa, (m0, m1, m2), Pf, A2, self._points3(m0, m1, m2, A2))

    def measure(self, hx, prior: FloatPrior) -> tuple[float, float, tuple]:
        """``(y-, P_zz, P_xy)`` (eqs. 36-37, 41 without R, 42) from the prior points through ``hx``; ``P_xy``
        3 floats."""
        hf = getattr(hx, "float_points", None)
        Y = hf(prior.points) if hf is not None else self._model("hx", hx, prior.points, (1, 7, 1))
        y0, y1, y2, y3, y4, y5, y6 = Y
        w0, w1, w2, w3, w4, w5, w6 = self._wm
        # eq. 37, summed left to right from 0.0 (the order of the loop it replaces)
        y_pred = 0.0 + w0 * y0 + w1 * y1 + w2 * y2 + w3 * y3 + w4 * y4 + w5 * y5 + w6 * y6
        w0, w1, w2, w3, w4, w5, w6 = self._wc
        d0, d1, d2, d3 = y0 - y_pred, y1 - y_pred, y2 - y_pred, y3 - y_pred
        d4, d5, d6 = y4 - y_pred, y5 - y_pred, y6 - y_pred
        pzz = (
            0.0 + (d0 * w0) * d0 + (d1 * w1) * d1 + (d2 * w2) * d2 + (d3 * w3) * d3 + (d4 * w4) * d4
            + (d5 * w5) * d5 + (d6 * w6) * d6
        )
        h1, h2 = self._h1, self._h2
        M0 = h1[0] * y1 + h2[0] * y4  # eq. 42: P_xy = A M (see needle_gym.filters.unscented.measurement_moments)
        M1 = h1[1] * y2 + h2[1] * y5
        M2 = h1[2] * y3 + h2[2] * y6
        a, b, c, d, e, f, g, h, i = prior.A
        return y_pred, pzz, (a * M0 + b * M1 + c * M2, d * M0 + e * M1 + f * M2, g * M0 + h * M1 + i * M2)

    def correct(self, prior: FloatPrior, Pxy: tuple, S_inv: float, e: float):
        """``K = P_xy S^-1``, ``x = x- + K e``, ``P = P- - K P_xy^T`` symmetrised (eqs. 44-46): ``(x (1, 3),
        P (1, 3, 3), K (3 floats))``."""
        x0, x1, x2 = prior.mean
        Pp = prior.Pf
        px0, px1, px2 = Pxy
        k0, k1, k2 = px0 * S_inv, px1 * S_inv, px2 * S_inv  # eq. 44
        x = np.array(((x0 + k0 * e, x1 + k1 * e, x2 + k2 * e),))  # eq. 45
        p00 = Pp[0] - k0 * px0  # eq. 46, P = P- - K P_xy^T, then (P + P^T) / 2
        p11 = Pp[4] - k1 * px1
        p22 = Pp[8] - k2 * px2
        p01 = ((Pp[1] - k0 * px1) + (Pp[3] - k1 * px0)) * 0.5
        p02 = ((Pp[2] - k0 * px2) + (Pp[6] - k2 * px0)) * 0.5
        p12 = ((Pp[5] - k1 * px2) + (Pp[7] - k2 * px1)) * 0.5
        P = np.array((p00, p01, p02, p01, p11, p12, p02, p12, p22)).reshape(1, 3, 3)
        return x, P, (k0, k1, k2)
