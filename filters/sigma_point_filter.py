"""One batched sigma-point filter: UKF, SVD-UKF, AUKF and the adaptive SVD-UKF are option sets of it.

Calling convention (``B`` filters at once, state dimension ``n``, measurement ``p``, input ``m``,
``k = 2n + 1`` sigma points)::

    fx(X, u) -> X_next     X: (B, k, n) sigma points; u: (B, 1, m), i.e. the input of each filter with an
                           axis inserted so that it broadcasts over the points, or None; returns (B, k, n).
    hx(X) -> Y             X: (B, k, n); returns (B, k, p).

Both must be float64, must not modify ``X``, and must be elementwise over the leading axes (point ``j`` of
filter ``i`` depends only on ``X[i, j]`` and ``u[i, 0]``). ``X`` is not always C-contiguous: for large
batches (``B >= 48``) it is a transposed view of a ``(n, k, B)`` buffer (batch-last memory, see
:mod:`filters.unscented`); index it by shape (``X[..., i]``), and return any layout of the right shape.
For one filter ``u`` is ``(1, 1, m)``; ``predict`` also accepts a Python float for ``B = m = 1``.

One filter with ``n = 3``, ``p = 1`` (and no Yang timing) runs predict/update in Python floats (the same
equations as the batched path, the factorisations by LAPACK; tested equal to it to 1e-12). Optionally ``fx`` and ``hx``
may carry ``float_points``: ``fx.float_points(flat, u) -> flat`` and ``hx.float_points(flat) -> flat`` on the
points as a flat point-major list of ``k n`` Python floats (``u`` a float or None; ``hx`` returns ``k p``
values), giving the same numbers as ``fx``/``hx``; the float path then skips building arrays for them.

One step (paper sec. 3.4, ERRATA; the names are FilterPy's):

``predict(u)``
    1. square-root factor ``A`` of ``P`` (Cholesky, or ``U_i sqrt(s_i)`` from the SVD, eqs. 24-25), sigma
       points ``X = [x, x + scale A_i, x - scale A_i]`` (eq. 25; weights eqs. 27-28 ERRATA form);
    2. ``X_f = fx(X, u)`` (eq. 29); ``x- = sum Wm_i X_f,i`` (eq. 30 corrected: the weighted mean);
       ``P- = inflate(sum_i Wc_i (X_f,i - x-)(X_f,i - x-)^T) + Q`` (eqs. 31-35; the sum includes i = 0,
       ERRATA; inflation by the adaptive factor, :mod:`filters.adaptive`, else none);
    3. sigma points redrawn from ``(x-, P-)`` (as FilterPy does) for the update: ``sigmas_f``.
``update(y)``
    4. ``Y = hx(sigmas_f)`` (eq. 36), ``y- = sum Wm_i Y_i`` (eq. 37), ``P_zz = sum Wc_i dY_i dY_i^T``,
       ``P_xy = sum Wc_i dX_i dY_i^T`` (eq. 42);
    5. optional Sage-Husa estimate ``R_k`` (eqs. 38-40 corrected), ``P_yy = P_zz + R_k`` (eq. 41);
    6. ``K = P_xy P_yy^-1`` (eq. 44; eigen pseudo-inverse with ``sqrt="svd"``, which for a scalar
       ``P_yy >= R > 0`` is ``1 / P_yy``), ``x = x- + K e`` (eq. 45),
       ``P = P- - K P_yy K^T`` (eq. 46, computed as ``P- - K P_xy^T``), then ``P = (P + P^T)/2``;
    7. optional adaptive factor from the predicted residual (eqs. 47-49).

A measurement row containing NaN means "no measurement": that row is not updated (``x = x-``, ``P = P-``,
its R estimate and counter unchanged; its innovation and log-likelihood are NaN).

Diagnostics after ``update``: ``y`` (innovation ``e = y - y- - r``, ``(B, p)``), ``S`` (``P_yy``), ``K``,
``log_likelihood`` (per row, ``(B,)``), ``R`` (current estimate, ``(B, p, p)`` with Sage-Husa),
``adaptive_factor`` and ``residual_statistic`` (``dV``), ``diverged``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from . import linalg
from .adaptive import adaptive_factor, inflation_scale, residual_statistic
from .config import SigmaPointConfig, config_field_names
from .errors import CholeskyError, NonFiniteError
from .sage_husa import fading_weight, sage_husa_update
from .sigma_points import SigmaPointWeights, merwe_weights, offset_matrix, sigma_points
from .unscented import BATCH_LAST_MIN, expand_weights, gain_update, measurement_moments, moments
from .validation import (
    as_covariance,
    as_input,
    as_measurement,
    as_state,
    check_callable,
    restart_rows,
)

__all__ = ["SigmaPointFilter", "make_config"]

_LOG_2PI = math.log(2.0 * math.pi)
_dsyevd = linalg._lapack.dsyevd
_dpotrf = linalg._lapack.dpotrf


# ----------------------------------------------------------------------------------------- pure functions
# (the unscented transform and the Kalman update live in filters.unscented)


def make_config(config: SigmaPointConfig | None = None, **options) -> SigmaPointConfig:
    """A :class:`SigmaPointConfig` from ``config`` (default: all defaults) with keyword overrides."""
    cfg = SigmaPointConfig() if config is None else config
    if not isinstance(cfg, SigmaPointConfig):
        raise ValueError(f"config must be a SigmaPointConfig, got {type(cfg).__name__}")
    unknown = sorted(set(options) - set(config_field_names()))
    if unknown:
        raise ValueError(f"unknown option(s) {unknown}; allowed: {list(config_field_names())}")
    return dataclasses.replace(cfg, **options) if options else cfg


# ------------------------------------------------------------------------------------------------ the class


class SigmaPointFilter:
    """Batch of ``B`` sigma-point Kalman filters sharing ``fx``, ``hx`` and the options.

    Parameters (keyword-only)
    -------------------------
    fx, hx : batched model callables, see the module docstring.
    x0 : ``(B, n)`` initial estimates (``(n,)`` for one filter).
    P0 : ``(n, n)`` or ``(B, n, n)``: symmetric, finite, diagonal >= 0 (need not be positive definite for
        ``sqrt="svd"``).
    Q : ``(n, n)`` or ``(B, n, n)`` process noise per step: symmetric, finite, diagonal >= 0.
    R : ``(p, p)`` or ``(B, p, p)`` measurement noise (initial value ``R_0`` with Sage-Husa): symmetric,
        finite, diagonal > 0.
    config : a :class:`SigmaPointConfig`; further keyword options override its fields (``sqrt``, ``alpha``,
        ``beta``, ``kappa``, ``rho``, ``spread``, ``adaptive``, ``c``, ``c1``, ``factor_min``, ``timing``,
        ``inflation``, ``noise``, ``b``, ``estimate_mean``, ``guard``, ``R_min``, ``R_max``, ``on_failure``,
        ``kernel``).

    Attributes
    ----------
    x, P : current estimate (after ``predict``: the prior, after ``update``: the posterior).
    x_prior, P_prior, x_post, P_post : the last prior / posterior.
    Q, R : noise covariances (``R`` is the current estimate with Sage-Husa, ``(B, p, p)``).
    r : estimated measurement-noise mean ``(B, p)`` (zeros unless ``estimate_mean``).
    K, y, S, log_likelihood : gain, innovation, innovation covariance, per-row log-likelihood.
    Wm, Wc : sigma-point weights; ``sigmas_f``: the redrawn prior sigma points ``(B, k, n)``.
    adaptive_factor, residual_statistic : the last adaptive factor ``alpha_k`` and ``dV`` ``(B,)``.
    diverged : ``(B,)`` bool, rows marked with ``on_failure="mark"``.
    """

    def __init__(
        self,
        *,
        fx: Callable[[np.ndarray, np.ndarray | None], np.ndarray],
        hx: Callable[[np.ndarray], np.ndarray],
        x0,
        P0,
        Q,
        R,
        config: SigmaPointConfig | None = None,
        **options,
    ):
        check_callable("fx", fx)
        check_callable("hx", hx)
        cfg = make_config(config, **options)
        self.config = cfg
        self.fx = fx
        self.hx = hx
        x = as_state(x0)
        B, n = x.shape
        self._B, self._n = B, n
        self.P = as_covariance("P0", P0, B, n, batch="expand")
        self.Q = as_covariance("Q", Q, B, n)
        R_arr = np.array(R, dtype=np.float64) if np.ndim(R) else np.array(R, dtype=np.float64).reshape(1, 1)
        p = R_arr.shape[-1] if R_arr.ndim >= 2 else -1
        if p < 1:
            raise ValueError(f"R must have shape (p, p) or ({B}, p, p), got shape {R_arr.shape}")
        R_arr = as_covariance("R", R_arr, B, p, strict_diag=True)
        self._p = p
        self._m: int | None = None
        self.x = x
        w: SigmaPointWeights = merwe_weights(
            n, alpha=cfg.alpha, beta=cfg.beta, kappa=cfg.kappa, rho=cfg.rho, spread=cfg.spread
        )
        self.weights = w
        self.Wm, self.Wc = w.Wm, w.Wc
        self._scale = w.scale
        self._k = w.num_sigmas
        self._wc_nonneg = bool((w.Wc >= 0).all())
        self._E = offset_matrix(n, w.scale)
        self._y_shape = (B, self._k, p)
        self._svd = cfg.sqrt == "svd"
        self._sqrt_kind = cfg.sqrt
        self._sqrt1 = linalg.cholesky_one if cfg.sqrt == "cholesky" else linalg.svd_sqrt_one
        self._kernel = cfg.kernel
        self._mark = cfg.on_failure == "mark"
        self._adaptive = cfg.adaptive
        self._yang_timing = cfg.adaptive is not None and cfg.timing == "yang"
        self._paper_timing = cfg.adaptive is not None and cfg.timing == "paper"
        self._inflation = cfg.inflation
        self._c, self._c1, self._factor_min = cfg.c, cfg.c1, cfg.factor_min
        self._b, self._guard, self._estimate_mean = cfg.b, cfg.guard, cfg.estimate_mean
        self._sage = cfg.noise == "sage-husa"
        # one filter: LAPACK directly on the matrix; with a scalar measurement also scalar arithmetic for the
        # scalar quantities of the update
        self._one = B == 1 and cfg.kernel != "vectorized"
        self._scalar = self._one and p == 1 and self._wc_nonneg
        # SVD square root by the vectorised Jacobi kernel: P- is factorised from the eigenvectors of P found in
        # the same predict (P- = spread of f(points of P) + Q is close to P), which saves about a third of the
        # rotations. Only within one step: a chain of warm starts across steps would carry the basis's
        # non-orthogonality along (a few ulps more per link), so P itself always starts from the identity.
        self._jacobi = self._svd and not self._one and linalg.uses_vectorized(cfg.kernel, B, n, "eigh")
        self._basis: np.ndarray | None = None  # eigenvectors of the last factorisation of this step
        self._Wc_b = expand_weights(w.Wc, B) if B >= BATCH_LAST_MIN else None
        if self._sage:
            self.R = np.broadcast_to(R_arr, (B, p, p)).copy()
            R0 = self._R0 = self.R.copy()
            self._R_lo = self._bound("R_min", cfg.R_min, 0.01 * R0, B, p)
            self._R_hi = self._bound("R_max", cfg.R_max, 100.0 * R0, B, p)
            if p > 1:
                self._R_lo_eig = np.linalg.eigvalsh(np.broadcast_to(self._R_lo, (B, p, p))).min(axis=-1)
                self._R_hi_eig = np.linalg.eigvalsh(np.broadcast_to(self._R_hi, (B, p, p))).max(axis=-1)
            else:
                self._R_lo_eig = self._R_hi_eig = None
            self._b_pow = np.full(B, cfg.b)
            self._R_lo_f = float(np.broadcast_to(self._R_lo, (B, p, p))[0, 0, 0])
            self._R_hi_f = float(np.broadcast_to(self._R_hi, (B, p, p))[0, 0, 0])
        else:
            self.R = R_arr
        self.r = np.zeros((B, p))
        self.diverged = np.zeros(B, dtype=bool)
        self._any_diverged = False
        self.x_prior, self.P_prior = self.x, self.P
        self.x_post, self.P_post = self.x, self.P
        self._K = np.zeros((B, n, p))
        self._y = np.full((B, p), np.nan)
        self._S = np.full((B, p, p), np.nan)
        self._Sinv = None
        self._ll = None
        self._af = np.ones(B)
        self._dv = np.zeros(B)
        self._diag: tuple | None = None  # single-filter diagnostics kept as floats until asked for
        # single filter, scalar measurement: [y-, M] = H Y with H = [Wm; G], G = scale [0, diag(Wc_1..n),
        # -diag(Wc_n+1..2n)]; then P_xy = A M (the centre cancels: G's rows sum to zero, Wc_i = Wc_n+i)
        H = np.zeros((n + 1, self._k))
        H[0] = w.Wm
        H[1:, 1 : n + 1] = w.scale * np.diag(w.Wc[1 : n + 1])
        H[1:, n + 1 :] = -w.scale * np.diag(w.Wc[n + 1 :])
        H.flags.writeable = False
        self._H = H
        # one filter, n = 3, p = 1 (the needle model in an env): predict and update in Python floats, the same
        # equations as the batched path; fx/hx's optional float_points (see the module docstring) skip arrays
        self._wm, self._wc = w.Wm.tolist(), w.Wc.tolist()
        self._wm0, self._wc0, self._w1 = self._wm[0], self._wc[0], self._wm[1]  # Wm_i = Wc_i for i >= 1
        equal = all(v == self._w1 for v in self._wm[1:] + self._wc[1:])
        self._float = self._scalar and n == 3 and not self._yang_timing and equal
        self._h1 = np.diagonal(H[1:, 1 : n + 1]).tolist()  # scale Wc_j
        self._h2 = np.diagonal(H[1:, n + 1 :]).tolist()  # -scale Wc_(n+j)
        # last float predict: (the arrays x-, P-, x- and P- as floats, the factor of P- and the points, flat)
        self._fprior: tuple | None = None
        self._alpha_next: np.ndarray | None = None  # paper timing: factor to apply at the next predict
        self._sigmas_f: np.ndarray | None = None
        self._A_prior: np.ndarray | None = None
        self._spread: np.ndarray | None = None

    # ------------------------------------------------------------------------------------------ helpers

    @staticmethod
    def _bound(name, value, default, B, p):
        if value is None:
            return default
        v = np.array(value, dtype=np.float64)
        if v.ndim == 0:
            v = v * np.eye(p)
        return as_covariance(name, v, B, p, strict_diag=True)

    @property
    def sigmas_f(self) -> np.ndarray | None:
        """The prior sigma points ``(B, k, n)`` of the last predict (redrawn from ``(x-, P-)``)."""
        if self._sigmas_f is None and self._fprior is not None:
            self._materialize()
        return self._sigmas_f

    @sigmas_f.setter
    def sigmas_f(self, X: np.ndarray | None) -> None:
        self._sigmas_f = X
        self._fprior = None

    def _materialize(self) -> None:
        """Arrays of the float prior (for the array paths)."""
        *_, A, pts = self._fprior
        self._sigmas_f = np.array(pts).reshape(1, self._k, self._n)
        self._A_prior = np.array(A).reshape(1, self._n, self._n)

    @property
    def batch_size(self) -> int:
        return self._B

    @property
    def dim_x(self) -> int:
        return self._n

    @property
    def dim_z(self) -> int:
        return self._p

    def __repr__(self):
        c = self.config
        return (
            f"SigmaPointFilter(B={self._B}, n={self._n}, p={self._p}, sqrt={c.sqrt!r}, adaptive={c.adaptive!r}, "
            f"noise={c.noise!r})"
        )

    def _failed(self, bad: np.ndarray, step: str, what: str, M: np.ndarray) -> None:
        """Rows ``bad`` could not be factorised (``M`` the matrices): raise, or mark them diverged."""
        rows = np.flatnonzero(bad & ~self.diverged)
        if rows.size == 0:
            return
        if not self._mark:
            nonfinite = ~np.isfinite(M[rows].reshape(rows.size, -1)).all(axis=1)
            if nonfinite.any():
                raise NonFiniteError(step=step, rows=rows[nonfinite], what=f"{what} (from fx/hx)")
            raise CholeskyError(step=step, rows=rows, what=what)
        self.diverged = self.diverged | bad
        self._any_diverged = True

    def _factor(self, P: np.ndarray, step: str, what: str, warm: bool = False) -> np.ndarray:
        """Square-root factor of ``P`` (failed rows: raise, or mark and zero). ``warm``: ``P`` is close to the
        matrix factorised last in this step (Jacobi kernel: start from its eigenvectors)."""
        if self._one:
            A = self._sqrt1(P[0])
            if A is not None:
                return A[None]
        if self._jacobi:
            A, bad, V = linalg.svd_sqrt_jacobi(P, self._basis if warm else None)
            self._basis = None
            if bad is not None:
                self._failed(bad, step, what, P)
            self._basis = V
            return A
        A, bad = linalg.sqrt_factor(P, self._sqrt_kind, self._kernel)
        if bad is not None:
            self._failed(bad, step, what, P)
        return A

    def _points(self, x: np.ndarray, A: np.ndarray) -> np.ndarray:
        if self._one:
            return (np.dot(self._E, A[0].T) + x)[None]
        return sigma_points(x, A, self._scale, self._E)

    def _draw(self, x: np.ndarray, P: np.ndarray, step: str, what: str, warm: bool = False):
        """Square-root factor of ``P`` and the sigma points of ``(x, P)``; failed rows handled."""
        A = self._factor(P, step, what, warm)
        return A, self._points(x, A)

    # ---------------------------------------------------------------------------------------------- steps

    def predict(self, u=None) -> None:
        """Time update (eqs. 24-35): sigma points of ``(x, P)`` through ``fx``, then points redrawn from
        ``(x-, P-)``. ``u``: ``(B, m)``, ``(B,)`` when ``m = 1``, a scalar when ``B = m = 1``, or None."""
        B = self._B
        if (
            self._float
            and not self._any_diverged
            and self._m in (None, 1)
            and (u is None or (type(u) is float and math.isfinite(u)))
            and self._predict_float(u)
        ):
            if u is not None:
                self._m = 1
            return
        if u is not None:
            if type(u) is float and B == 1 and self._m in (None, 1) and math.isfinite(u):
                u = np.array(u).reshape(1, 1, 1)
                self._m = 1
            else:
                u = as_input(u, B, self._m)
                self._m = u.shape[1]
                u = u[:, None, :]
        if self._float and not self._any_diverged and u is not None and u.size == 1 and self._predict_float(u.item()):
            return
        if self._one and not self._any_diverged and self._predict_one(u):
            return
        x, P = self.x, self.P
        X = self._points(x, self._factor(P, "predict", "covariance P"))
        Xf = self.fx(X, u)
        if type(Xf) is not np.ndarray or Xf.dtype != np.float64:
            Xf = np.asarray(Xf, dtype=np.float64)
        if Xf.shape != X.shape:
            raise ValueError(f"fx must return the shape of its input (B, k, n) = {X.shape}, got shape {Xf.shape}")
        x_prior, spread = moments(Xf, self.Wm, self.Wc, self._Wc_b)  # eqs. 30, 35 (weighted mean; from i = 0)
        alpha = self._alpha_next
        if alpha is None:
            P_prior = spread + self.Q
        else:  # paper timing: factor of the previous step inflates this prediction (eqs. 31-33)
            P_prior = spread * inflation_scale(alpha, self._inflation)[:, None, None]
            P_prior += self.Q
        A = self._factor(P_prior, "predict", "predicted covariance P-", warm=True)
        if self._any_diverged:  # frozen rows keep their last good state, points collapse onto it
            dv = self.diverged
            x_prior = np.where(dv[:, None], x, x_prior)
            P_prior = np.where(dv[:, None, None], P, P_prior)
            spread = np.where(dv[:, None, None], 0.0, spread)
            A = np.where(dv[:, None, None], 0.0, A)
        self._spread = spread
        self._A_prior = A
        self.sigmas_f = self._points(x_prior, A)
        self.x = self.x_prior = x_prior
        self.P = self.P_prior = P_prior
        self._alpha_next = None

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
        """The 7 sigma points ``[x, x + scale A_j, x - scale A_j]`` flat (point-major) from a :meth:`_sqrt3` factor."""
        s = self._scale
        a, b, c, d, e, f, g, h, i = A
        a, b, c, d, e, f, g, h, i = s * a, s * b, s * c, s * d, s * e, s * f, s * g, s * h, s * i
        return [
            x0, x1, x2,
            x0 + a, x1 + d, x2 + g, x0 + b, x1 + e, x2 + h, x0 + c, x1 + f, x2 + i,
            x0 - a, x1 - d, x2 - g, x0 - b, x1 - e, x2 - h, x0 - c, x1 - f, x2 - i,
        ]  # fmt: skip

    def _predict_float(self, u: float | None) -> bool:
        """:meth:`predict` for one filter with n = 3 in Python floats (the same equations and LAPACK factors as
        :meth:`_predict_one`); False (nothing changed) when a factorisation fails."""
        P = self.P
        A = self._sqrt3(P[0])
        if A is None:
            return False
        x0, x1, x2 = self.x[0].tolist()
        X = self._points3(x0, x1, x2, A)
        fxf = getattr(self.fx, "float_points", None)
        if fxf is not None:
            Xf = fxf(X, u)
        else:
            Xa = np.array(X).reshape(1, 7, 3)
            Xfa = self.fx(Xa, None if u is None else np.array(u).reshape(1, 1, 1))
            if type(Xfa) is not np.ndarray or Xfa.dtype != np.float64:
                Xfa = np.asarray(Xfa, dtype=np.float64)
            if Xfa.shape != Xa.shape:
                raise ValueError(f"fx must return the shape of its input (B, k, n) = {Xa.shape}, got shape {Xfa.shape}")
            Xf = Xfa.ravel().tolist()
        # eq. 30 (x- = sum Wm_i X_i) and eq. 35 (sum (Wc_i dX_i) dX_i^T from i = 0) over the 7 points, with the
        # weights of points 1..6 equal (sigma_points: Wm_i = Wc_i = 1 / (2 (n + lambda))) factored out
        a0, b0, c0, a1, b1, c1, a2, b2, c2, a3, b3, c3, a4, b4, c4, a5, b5, c5, a6, b6, c6 = Xf
        w0, w = self._wm0, self._w1
        m0 = w0 * a0 + w * (a1 + a2 + a3 + a4 + a5 + a6)
        m1 = w0 * b0 + w * (b1 + b2 + b3 + b4 + b5 + b6)
        m2 = w0 * c0 + w * (c1 + c2 + c3 + c4 + c5 + c6)
        a0, a1, a2, a3, a4, a5, a6 = a0 - m0, a1 - m0, a2 - m0, a3 - m0, a4 - m0, a5 - m0, a6 - m0
        b0, b1, b2, b3, b4, b5, b6 = b0 - m1, b1 - m1, b2 - m1, b3 - m1, b4 - m1, b5 - m1, b6 - m1
        c0, c1, c2, c3, c4, c5, c6 = c0 - m2, c1 - m2, c2 - m2, c3 - m2, c4 - m2, c5 - m2, c6 - m2
        w0 = self._wc0
        s00 = w0 * a0 * a0 + w * (a1 * a1 + a2 * a2 + a3 * a3 + a4 * a4 + a5 * a5 + a6 * a6)
        s01 = w0 * a0 * b0 + w * (a1 * b1 + a2 * b2 + a3 * b3 + a4 * b4 + a5 * b5 + a6 * b6)
        s02 = w0 * a0 * c0 + w * (a1 * c1 + a2 * c2 + a3 * c3 + a4 * c4 + a5 * c5 + a6 * c6)
        s11 = w0 * b0 * b0 + w * (b1 * b1 + b2 * b2 + b3 * b3 + b4 * b4 + b5 * b5 + b6 * b6)
        s12 = w0 * b0 * c0 + w * (b1 * c1 + b2 * c2 + b3 * c3 + b4 * c4 + b5 * c5 + b6 * c6)
        s22 = w0 * c0 * c0 + w * (c1 * c1 + c2 * c2 + c3 * c3 + c4 * c4 + c5 * c5 + c6 * c6)
        q = self.Q.ravel().tolist()
        alpha = self._alpha_next
        if alpha is not None:  # eqs. 31-33, paper timing
            a = float(alpha[0])
            sc = 1.0 / a if self._inflation == "yang" else 1.0 / math.sqrt(a)
            s00, s01, s02, s11, s12, s22 = s00 * sc, s01 * sc, s02 * sc, s11 * sc, s12 * sc, s22 * sc
        Pp = [
            s00 + q[0], s01 + q[1], s02 + q[2],
            s01 + q[3], s11 + q[4], s12 + q[5],
            s02 + q[6], s12 + q[7], s22 + q[8],
        ]  # fmt: skip
        Pa = np.array(Pp).reshape(1, 3, 3)
        A2 = self._sqrt3(Pa[0])
        if A2 is None:
            return False
        xa = np.array(((m0, m1, m2),))
        self._fprior = (xa, Pa, (m0, m1, m2), Pp, A2, self._points3(m0, m1, m2, A2))
        self._sigmas_f = self._A_prior = self._spread = None
        self.x = self.x_prior = xa
        self.P = self.P_prior = Pa
        self._alpha_next = None
        return True

    def _update_float(self, yv: float) -> None:
        """:meth:`_update_scalar` after :meth:`_predict_float`: the whole update in Python floats."""
        _, _, (x0, x1, x2), Pp, A, pts = self._fprior
        hxf = getattr(self.hx, "float_points", None)
        if hxf is not None:
            Y = hxf(pts)
        else:
            Ya = self.hx(np.array(pts).reshape(1, 7, 3))
            if type(Ya) is not np.ndarray or Ya.dtype != np.float64:
                Ya = np.asarray(Ya, dtype=np.float64)
            if Ya.shape != self._y_shape:
                raise ValueError(f"hx must return shape (B, k, p) = {self._y_shape} for points of shape "
                                 f"{(1, 7, 3)}, got shape {Ya.shape}")
            Y = Ya.ravel().tolist()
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
        M0 = h1[0] * y1 + h2[0] * y4  # eq. 42: P_xy = A M (see unscented.measurement_moments)
        M1 = h1[1] * y2 + h2[1] * y5
        M2 = h1[2] * y3 + h2[2] * y6
        a, b, c, d, e_, f, g, h, i = A
        px0 = a * M0 + b * M1 + c * M2
        px1 = d * M0 + e_ * M1 + f * M2
        px2 = g * M0 + h * M1 + i * M2
        e, Rv = self._noise_scalar(yv - y_pred, pzz)
        pyy = pzz + Rv  # eq. 41
        sinv = 1.0 / pyy
        k0, k1, k2 = px0 * sinv, px1 * sinv, px2 * sinv  # eq. 44
        xn = (x0 + k0 * e, x1 + k1 * e, x2 + k2 * e)  # eq. 45
        p00 = Pp[0] - k0 * px0  # eq. 46, P = P- - K P_xy^T, then (P + P^T) / 2
        p11 = Pp[4] - k1 * px1
        p22 = Pp[8] - k2 * px2
        p01 = ((Pp[1] - k0 * px1) + (Pp[3] - k1 * px0)) * 0.5
        p02 = ((Pp[2] - k0 * px2) + (Pp[6] - k2 * px0)) * 0.5
        p12 = ((Pp[5] - k1 * px2) + (Pp[7] - k2 * px1)) * 0.5
        fac = dV = None
        if self._paper_timing:  # eqs. 47-49, used at the next predict
            dV = abs(e) / math.sqrt(pyy)
            fac = self._factor_scalar(dV)
            self._alpha_next = np.array([fac]) if fac < 1.0 else None
        self._diag = ((k0, k1, k2), e, pyy, sinv, fac, dV)
        self._ll = None
        self.x = self.x_post = np.array((xn,))
        self.P = self.P_post = np.array((p00, p01, p02, p01, p11, p12, p02, p12, p22)).reshape(1, 3, 3)

    def _predict_one(self, u) -> bool:
        """:meth:`predict` for one filter on 2-D arrays (fewest NumPy calls); False (nothing changed) when a
        factorisation fails, so that the general path handles it."""
        sqrt1, E = self._sqrt1, self._E
        x = self.x
        A = sqrt1(self.P[0])
        if A is None:
            return False
        X = (np.dot(E, A.T) + x)[None]
        Xf = self.fx(X, u)
        if type(Xf) is not np.ndarray or Xf.dtype != np.float64:
            Xf = np.asarray(Xf, dtype=np.float64)
        if Xf.shape != X.shape:
            raise ValueError(f"fx must return the shape of its input (B, k, n) = {X.shape}, got shape {Xf.shape}")
        Xf = Xf[0]
        m = np.dot(self.Wm, Xf)  # eq. 30 (weighted mean)
        D = Xf - m
        spread = np.dot(D.T * self.Wc, D)  # eq. 35 (from i = 0)
        Q = self.Q if self.Q.ndim == 2 else self.Q[0]
        alpha = self._alpha_next
        if alpha is None:
            P_prior = spread + Q
        else:  # eqs. 31-33, paper timing
            P_prior = spread * inflation_scale(alpha, self._inflation)[0]
            P_prior += Q
        A2 = sqrt1(P_prior)
        if A2 is None:
            return False
        self._spread = spread[None]
        self._A_prior = A2[None]
        self.sigmas_f = (np.dot(E, A2.T) + m)[None]
        self.x = self.x_prior = m[None]
        self.P = self.P_prior = P_prior[None]
        self._alpha_next = None
        return True

    def _measure(self, X: np.ndarray, A: np.ndarray):
        """``y-``, ``P_zz`` and ``P_xy`` (eqs. 36-37, 41 without R, 42) from the prior points ``X``."""
        Y = self.hx(X)
        if type(Y) is not np.ndarray or Y.dtype != np.float64:
            Y = np.asarray(Y, dtype=np.float64)
        if Y.shape != self._y_shape:
            raise ValueError(
                f"hx must return shape (B, k, p) = {self._y_shape} for points of shape {X.shape}, got shape {Y.shape}"
            )
        return measurement_moments(Y, A, self.Wm, self.Wc, self._scale, self._Wc_b)

    def _inverse(self, Pyy: np.ndarray) -> np.ndarray:
        if self._p == 1 and self._wc_nonneg:
            return 1.0 / Pyy  # Pyy >= R > 0 here; equals the pseudo-inverse for a positive scalar
        if self._svd:
            return linalg.sym_pinv(Pyy, self._kernel)
        _, bad = linalg.cholesky_lower(Pyy, self._kernel)
        if bad is not None:
            self._failed(bad, "update", "innovation covariance S = P_yy", Pyy)
            Pyy = np.where(bad[:, None, None], np.eye(self._p), Pyy)
        return np.linalg.inv(Pyy)

    def _inflate_and_redraw(self, f: np.ndarray, skip: np.ndarray | None):
        """Yang timing: ``P- = spread / alpha + Q`` (or ``/ sqrt(alpha)``), points redrawn (eqs. 31-35)."""
        P_prior = self._spread * inflation_scale(f, self._inflation)[:, None, None]
        P_prior += self.Q
        A, X = self._draw(self.x_prior, P_prior, "update", "inflated predicted covariance P-", warm=True)
        if self._any_diverged:
            dv = self.diverged
            P_prior = np.where(dv[:, None, None], self.P_prior, P_prior)
            A = np.where(dv[:, None, None], 0.0, A)
            X = self._points(self.x_prior, A)
            skip = dv.copy() if skip is None else (skip | dv)
        self.sigmas_f, self._A_prior = X, A
        self.P = self.P_prior = P_prior
        return skip

    def update(self, y) -> None:
        """Measurement update (eqs. 36-49). ``y``: ``(B, p)`` (``(B,)`` when ``p = 1``); NaN rows are skipped."""
        fprior = self._fprior
        if fprior is not None and (fprior[0] is not self.x_prior or fprior[1] is not self.P_prior):
            self._materialize()  # x- or P- were replaced since the float predict: the array paths use them
            fprior = self._fprior = None
        if fprior is None and self._sigmas_f is None:
            raise RuntimeError("update() needs a predict() first (the sigma points come from the prior)")
        if self._scalar and type(y) is float and not self._any_diverged and math.isfinite(y):
            if fprior is not None:
                return self._update_float(y)
            return self._update_scalar(y)
        if fprior is not None and self._A_prior is None:
            self._materialize()
        y, skip = as_measurement(y, self._B, self._p)
        if self._any_diverged:
            skip = self.diverged.copy() if skip is None else (skip | self.diverged)
        if self._scalar and skip is None:
            if fprior is not None:
                return self._update_float(y.item())
            return self._update_scalar(y.item())
        y_pred, Pzz, Pxy = self._measure(self.sigmas_f, self._A_prior)
        if skip is not None:
            y = np.where(skip[:, None], y_pred, y)  # skipped rows: zero residual, results discarded below
        resid = y - y_pred
        r_prev = self.r if self._estimate_mean else None
        if self._yang_timing:  # eqs. 47-49 on the uninflated prior, then inflate and redraw
            V = resid if r_prev is None else resid - r_prev
            dV = residual_statistic(V, Pzz + self.R)
            f = adaptive_factor(dV, self._adaptive, self._c, self._c1, self._factor_min)
            if skip is not None:
                f = np.where(skip, 1.0, f)
            self._af, self._dv = f, dV
            if (f < 1.0).any():
                skip = self._inflate_and_redraw(f, skip)
                y_pred, Pzz, Pxy = self._measure(self.sigmas_f, self._A_prior)
                if skip is not None:
                    y = np.where(skip[:, None], y_pred, y)
                resid = y - y_pred
        x_prior, P_prior = self.x_prior, self.P_prior
        if self._sage:  # eqs. 38-40 (ERRATA): R_k from this step's residual and P_zz, then P_yy = P_zz + R_k
            d = fading_weight(self._b, self._b_pow)
            R, r, e = sage_husa_update(
                self.R, r_prev, resid, Pzz, d, guard=self._guard, R_lo=self._R_lo, R_hi=self._R_hi,
                R_lo_eig=self._R_lo_eig, R_hi_eig=self._R_hi_eig,
            )
        else:
            R, r = self.R, r_prev
            e = resid if r_prev is None else resid - r_prev
        Pyy = Pzz + R  # eq. 41
        Sinv = self._inverse(Pyy)
        if self._any_diverged:
            skip = self.diverged.copy() if skip is None else (skip | self.diverged)
        K, x, P = gain_update(x_prior, P_prior, Pxy, Sinv, e)  # eqs. 44-46
        if self._paper_timing:  # eqs. 47-49 at the end of step k, used at k + 1
            dV = residual_statistic(e, Pyy)
            f = adaptive_factor(dV, self._adaptive, self._c, self._c1, self._factor_min)
            if skip is not None:
                f = np.where(skip, 1.0, f)
            self._af, self._dv = f, dV
            self._alpha_next = f if (f < 1.0).any() else None
        if skip is None:
            if self._sage:
                self.R = R
                self._b_pow = self._b_pow * self._b
                if r is not None:
                    self.r = r
        else:
            s1, s3 = skip[:, None], skip[:, None, None]
            x = np.where(s1, x_prior, x)
            P = np.where(s3, P_prior, P)
            e = np.where(s1, np.nan, e)
            if self._sage:
                self.R = np.where(s3, self.R, R)
                self._b_pow = np.where(skip, self._b_pow, self._b_pow * self._b)
                if r is not None:
                    self.r = np.where(s1, self.r, r)
        self._diag = None
        self._K, self._y, self._S, self._Sinv, self._ll = K, e, Pyy, Sinv, None
        self.x = self.x_post = x
        self.P = self.P_post = P

    def _measure_scalar(self):
        """:meth:`_measure` for one filter with a scalar measurement: ``(y-, P_zz, P_xy (n,))``."""
        X = self.sigmas_f
        Y = self.hx(X)
        if type(Y) is not np.ndarray or Y.dtype != np.float64:
            Y = np.asarray(Y, dtype=np.float64)
        if Y.shape != self._y_shape:
            raise ValueError(
                f"hx must return shape (B, k, p) = {self._y_shape} for points of shape {X.shape}, got shape {Y.shape}"
            )
        Yv = Y[0, :, 0]
        h = np.dot(self._H, Yv)
        y_pred = h[0]  # eq. 37
        dY = Yv - y_pred
        Pxy = np.dot(self._A_prior[0], h[1:])  # eq. 42, see unscented.measurement_moments
        return float(y_pred), float(np.dot(dY * self.Wc, dY)), Pxy

    def _factor_scalar(self, dV: float) -> float:
        """:func:`filters.adaptive.adaptive_factor` for one float (same formulas)."""
        c = self._c
        a = abs(dV)
        if self._adaptive == "two-segment":
            f = c / max(a, c)
        else:
            m = max(a, c)
            q = min(max((self._c1 - m) / (self._c1 - c), 0.0), 1.0)
            f = (c / m) * q * q
        return max(f, self._factor_min)

    def _noise_scalar(self, resid: float, pzz: float) -> tuple[float, float]:
        """``(e, R)`` for one filter with a scalar measurement, in floats: the residual less the noise mean and the
        measurement-noise variance of this update, after the Sage-Husa step when it is on (eqs. 38-40, ERRATA;
        the same formulas as :func:`filters.sage_husa.sage_husa_update`)."""
        rv = self.r.item() if self._estimate_mean else 0.0
        if not self._sage:
            return resid - rv, self.R.item()
        b = self._b
        b_pow = self._b_pow.item()  # a float: np.float64 arithmetic is slower
        d = (1.0 - b) / (1.0 - b_pow)  # eq. 40 (ERRATA)
        if self._estimate_mean:
            rv = rv + d * (resid - rv)  # eq. 38
            self.r = np.array(rv).reshape(1, 1)
        e = resid - rv
        bracket = e * e - pzz  # eq. 39 (ERRATA: P_zz without R)
        Rold = self.R.item()
        if self._guard == "clamp":
            Rv = min(max(Rold * (1.0 - d) + d * bracket, self._R_lo_f), self._R_hi_f)
        else:
            Rv = max(Rold * (1.0 - d) + (d * bracket if bracket >= 0.0 else 0.0), self._R_lo_f)
        self.R = np.array(Rv).reshape(1, 1, 1)
        self._b_pow[0] = b_pow * b  # internal array
        return e, Rv

    def _update_scalar(self, yv: float) -> None:
        """The update for one filter with a scalar measurement (B = p = 1): the same equations as the batched
        path, with the scalar quantities (residual, P_zz, R, P_yy, factor) in Python floats."""
        y_pred, pzz, Pxy = self._measure_scalar()
        resid = yv - y_pred
        f = dV = None
        if self._yang_timing:
            rv = self.r.item() if self._estimate_mean else 0.0
            dV = abs(resid - rv) / math.sqrt(pzz + self.R.item())
            f = self._factor_scalar(dV)
            if f < 1.0:
                self._inflate_and_redraw(np.array([f]), None)
                y_pred, pzz, Pxy = self._measure_scalar()
                resid = yv - y_pred
        e, Rv = self._noise_scalar(resid, pzz)
        pyy = pzz + Rv  # eq. 41
        sinv = 1.0 / pyy
        K = Pxy * sinv  # eq. 44
        x = self.x_prior + K * e  # eq. 45
        P = self.P_prior - np.multiply.outer(K, Pxy)  # eq. 46
        P = linalg.symmetrize(P)
        if self._paper_timing:  # eqs. 47-49, used at the next predict
            dV = abs(e) / math.sqrt(pyy)
            f = self._factor_scalar(dV)
            self._alpha_next = np.array([f]) if f < 1.0 else None
        self._diag = (K, e, pyy, sinv, f, dV)
        self._ll = None
        self.x = self.x_post = x
        self.P = self.P_post = P

    def step(self, y, u=None) -> None:
        """``predict(u)`` then ``update(y)``."""
        self.predict(u)
        self.update(y)

    def reset_rows(self, rows, x0, P0) -> None:
        """Restart batch ``rows`` (an int, ints, or a boolean mask) from ``x0`` ``(n,)``/``(r, n)`` and ``P0``
        ``(n, n)``/``(r, n, n)``: their estimate, the Sage-Husa state (``R = R_0``, counter 0, ``r = 0``), the
        pending adaptive factor and the ``diverged`` mark. Call it between steps (after ``update``); the other
        rows are untouched. New arrays are made (arrays handed out before are not modified)."""
        rows = restart_rows(self, rows, x0, P0)
        if rows.size == 0:
            return
        if self._sage:
            R = np.array(self.R)
            R[rows] = self._R0[rows]
            self.R = R
            self._b_pow = np.array(self._b_pow)
            self._b_pow[rows] = self._b
        if self._estimate_mean:
            self.r = np.array(self.r)
            self.r[rows] = 0.0
        if self._alpha_next is not None:
            self._alpha_next = np.array(self._alpha_next)
            self._alpha_next[rows] = 1.0
        self.sigmas_f = None  # a reset row has no prior sigma points: the next call must be predict()
        self._basis = None

    # ------------------------------------------------------------------------------------- diagnostics

    def _sync(self) -> None:
        K, e, pyy, sinv, f, dV = self._diag
        self._diag = None
        self._K = np.array(K, dtype=np.float64).reshape(1, self._n, 1)
        self._y = np.array(e).reshape(1, 1)
        self._S = np.array(pyy).reshape(1, 1, 1)
        self._Sinv = np.array(sinv).reshape(1, 1, 1)
        if f is not None:
            self._af, self._dv = np.array([f]), np.array([dV])

    @property
    def K(self) -> np.ndarray:
        """Kalman gain of the last update ``(B, n, p)``."""
        if self._diag is not None:
            self._sync()
        return self._K

    @property
    def y(self) -> np.ndarray:
        """Innovation ``e = y - y- - r`` of the last update ``(B, p)`` (NaN for skipped rows)."""
        if self._diag is not None:
            self._sync()
        return self._y

    @property
    def S(self) -> np.ndarray:
        """Innovation covariance ``P_yy = P_zz + R`` of the last update ``(B, p, p)``."""
        if self._diag is not None:
            self._sync()
        return self._S

    @property
    def adaptive_factor(self) -> np.ndarray:
        """The last adaptive factor ``alpha_k`` per row ``(B,)`` (1 when off or not computed)."""
        if self._diag is not None:
            self._sync()
        return self._af

    @property
    def residual_statistic(self) -> np.ndarray:
        """The last ``dV = sqrt(V^T V / tr(Sigma_V))`` per row ``(B,)`` (eq. 18/48; 0 when not computed)."""
        if self._diag is not None:
            self._sync()
        return self._dv

    @property
    def log_likelihood(self) -> np.ndarray:
        """Log-likelihood ``log N(e; 0, S)`` of the last innovation per row ``(B,)`` (NaN for skipped rows)."""
        if self._ll is None:
            if self._diag is not None:
                self._sync()
            self._ll = _gaussian_loglik(self._y, self._S, self._Sinv)
        return self._ll


def _gaussian_loglik(e: np.ndarray, S: np.ndarray, Sinv: np.ndarray | None) -> np.ndarray:
    p = e.shape[-1]
    if Sinv is None:
        return np.full(e.shape[0], np.nan)
    maha = np.einsum("bi,bij,bj->b", e, Sinv, e)
    sign, logdet = np.linalg.slogdet(S)
    logdet = np.where(sign > 0, logdet, np.nan)
    return -0.5 * (maha + logdet + p * _LOG_2PI)
