"""One batched sigma-point filter: UKF, SVD-UKF, AUKF and the adaptive SVD-UKF are option sets of it.

Calling convention (``B`` filters at once, state dimension ``n``, measurement ``p``, input ``m``,
``k = 2n + 1`` sigma points)::

    fx(X, u) -> X_next     X: (B, k, n) sigma points; u: (B, 1, m), i.e. the input of each filter with an
                           axis inserted so that it broadcasts over the points, or None; returns (B, k, n).
    hx(X) -> Y             X: (B, k, n); returns (B, k, p).

Both must be float64, must not modify ``X``, and must be elementwise over the leading axes (point ``j`` of
filter ``i`` depends only on ``X[i, j]`` and ``u[i, 0]``). ``X`` is not always C-contiguous: for large
batches (``B >= 48``) it is a transposed view of a ``(n, k, B)`` buffer (batch-last memory, see
:mod:`needle_gym.filters.unscented`); index it by shape (``X[..., i]``), and return any layout of the right shape.
For one filter ``u`` is ``(1, 1, m)``; ``predict`` also accepts a Python float for ``B = m = 1``.

The code below is the one implementation for every batch size. A specialised kernel for a single small filter,
where NumPy's cost per call outweighs the arithmetic, can be plugged in with ``single_kernel=`` (an application
supplies it for its model; the interface: :mod:`needle_gym.filters.kernel`); it is not used with the robust update or VB
noise (``gate``, ``weighting``, ``noise="vb"``, :mod:`needle_gym.filters.robust`): then the batched code runs.

One step (paper sec. 3.4, MODEL.md §5.2-5.5; the names are FilterPy's):

``predict(u)``
    1. square-root factor ``A`` of ``P`` (Cholesky, or ``U_i sqrt(s_i)`` from the SVD, eqs. 24-25), sigma
       points ``X = [x, x + scale A_i, x - scale A_i]`` (eq. 25; weights eqs. 27-28 as corrected, MODEL.md C6-C7);
    2. ``X_f = fx(X, u)`` (eq. 29); ``x- = sum Wm_i X_f,i`` (eq. 30 corrected: the weighted mean);
       ``P- = inflate(sum_i Wc_i (X_f,i - x-)(X_f,i - x-)^T) + Q`` (eqs. 31-35; the sum includes i = 0,
       MODEL.md C8-C10; inflation by the adaptive factor, :mod:`needle_gym.filters.adaptive`, else none);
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

Diagnostics after ``update`` (one :class:`needle_gym.filters.base.Diagnostics`, ``filter.diagnostics``, also read as
attributes): ``y`` (innovation ``e = y - y- - r``, ``(B, p)``), ``S`` (``P_yy``), ``K``, ``log_likelihood``, ``nis``
(per row, ``(B,)``), ``adaptive_factor``, ``residual_statistic`` (``dV``), ``gated``, ``weight``; further ``R``
(current estimate, ``(B, p, p)`` with Sage-Husa or VB) and ``diverged``. Step 5 with the robust update: gate and
weights from the NIS, ``R_k`` by VB, ``P_yy = P_zz + R_k / w`` (:mod:`needle_gym.filters.robust`).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from . import linalg
from .adaptive import adaptive_factor, inflation_scale, residual_statistic
from .base import BatchFilter, Diagnostics
from .config import SigmaPointConfig, make_config
from .errors import CholeskyError, NonFiniteError
from .robust import from_options, nis_of
from .sage_husa import fading_weight, sage_husa_update
from .sigma_points import SigmaPointWeights, merwe_weights, offset_matrix, sigma_points
from .unscented import BATCH_LAST_MIN, expand_weights, gain_update, measurement_moments, moments
from .validation import as_bound, as_measurement, as_real

__all__ = ["SigmaPointFilter", "make_config"]


class SigmaPointFilter(BatchFilter):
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
    config : a :class:`SigmaPointConfig`; further keyword options override its fields (any of them: ``sqrt``,
        ``adaptive``, ``noise``, ``gate``, ``weighting``, ``on_failure``, ``kernel``, ...; see its docstring).
    single_kernel : ``None`` (default: the batched code at every step) or a factory ``make(filter) -> kernel
        | None`` of a specialised kernel for one filter, called once here (the interface:
        :mod:`needle_gym.filters.kernel`).

    Attributes
    ----------
    x, P : current estimate (after ``predict``: the prior, after ``update``: the posterior).
    x_prior, P_prior, x_post, P_post : the last prior / posterior.
    Q, R : noise covariances (``R`` is the current estimate with Sage-Husa or VB, ``(B, p, p)``).
    r : estimated measurement-noise mean ``(B, p)`` (zeros unless ``estimate_mean``).
    diagnostics : :class:`needle_gym.filters.base.Diagnostics` of the last update; its fields ``K, y, S, log_likelihood,
        adaptive_factor, residual_statistic`` are also attributes of the filter.
    Wm, Wc : sigma-point weights (``weights``: all of them); ``sigmas_f``: the redrawn prior sigma points
        ``(B, k, n)``.
    diverged : ``(B,)`` bool, rows marked with ``on_failure="mark"``.
    """

    def __init__(
        self,
        *,
        fx: Callable[[np.ndarray, np.ndarray | None], np.ndarray],
        hx: Callable[[np.ndarray], np.ndarray],
        x0, P0, Q, R,
        config: SigmaPointConfig | None = None,
        single_kernel: Callable | None = None,
        **options,
    ):
        cfg = make_config(config, **options)
        self.config = cfg
        self._init_state(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, on_failure=cfg.on_failure)
        B, n, p = self._B, self._n, self._p
        w: SigmaPointWeights = merwe_weights(
            n, alpha=cfg.alpha, beta=cfg.beta, kappa=cfg.kappa, rho=cfg.rho, spread=cfg.spread
        )
        self.weights = w
        self.Wm, self.Wc = w.Wm, w.Wc
        self._scale = w.scale
        self._wc_nonneg = bool((w.Wc >= 0).all())
        self._E = offset_matrix(n, w.scale)
        self._y_shape = (B, w.num_sigmas, p)
        self._svd = cfg.sqrt == "svd"
        self._kernel = cfg.kernel
        self._yang_timing = cfg.adaptive is not None and cfg.timing == "yang"
        self._inflation, self._factor_args = cfg.inflation, (cfg.adaptive, cfg.c, cfg.c1, cfg.factor_min)
        self._paper_timing = cfg.adaptive is not None and cfg.timing == "paper"
        self._b, self._estimate_mean, self._guard = cfg.b, cfg.estimate_mean, cfg.guard
        self._sage = cfg.noise == "sage-husa"
        # SVD square root by the vectorised Jacobi kernel: P- is factorised from the eigenvectors of P found in
        # the same predict (P- = spread of f(points of P) + Q is close to P), which saves about a third of the
        # rotations. Only within one step: a chain of warm starts across steps would carry the basis's
        # non-orthogonality along (a few ulps more per link), so P itself always starts from the identity.
        self._jacobi = self._svd and linalg.uses_vectorized(cfg.kernel, B, n, "eigh")
        self._basis: np.ndarray | None = None  # eigenvectors of the last factorisation of this step
        self._Wc_b = expand_weights(w.Wc, B) if B >= BATCH_LAST_MIN else None
        if self._sage:
            self.R = np.broadcast_to(self.R, (B, p, p)).copy()
            R0 = self._R0 = self.R.copy()
            self._R_lo = as_bound("R_min", cfg.R_min, 0.01 * R0, B, p)
            self._R_hi = as_bound("R_max", cfg.R_max, 100.0 * R0, B, p)
            w_lo = np.linalg.eigvalsh(np.broadcast_to(self._R_lo, (B, p, p)))
            w_hi = np.linalg.eigvalsh(np.broadcast_to(self._R_hi, (B, p, p)))
            if (w_lo.max(axis=-1) > w_hi.min(axis=-1)).any():
                raise ValueError(f"R_min must not exceed R_max, got R_min={cfg.R_min!r:.200}, R_max={cfg.R_max!r:.200} "
                                 f"(defaults 0.01 R0 and 100 R0)")
            if p > 1:
                self._R_lo_eig, self._R_hi_eig = w_lo.min(axis=-1), w_hi.max(axis=-1)
            else:
                self._R_lo_eig = self._R_hi_eig = None
            self._b_pow = np.full(B, cfg.b)
            self._R_lo_f = float(np.broadcast_to(self._R_lo, (B, p, p))[0, 0, 0])  # the bounds as floats
            self._R_hi_f = float(np.broadcast_to(self._R_hi, (B, p, p))[0, 0, 0])  # (single kernel)
        self.r = np.zeros((B, p))
        self._alpha_next: np.ndarray | None = None  # paper timing: factor to apply at the next predict
        self._sigmas_f = self._A_prior = self._spread = None  # prior points, their factor, the spread (eq. 35)
        self._prior = None  # the single kernel's prior of the last predict
        self._pending: tuple | None = None  # the single kernel's diagnostics as floats, until asked for
        self._robust = from_options(cfg, self.R, B)  # gate, weights, VB noise (None: all off)
        if self._robust is not None and self._robust.vb:
            self.R = self._robust.R
        usable = B == p == 1 and not self._yang_timing and self._robust is None and self._wc_nonneg  # kernel.py
        self._single = single_kernel(self) if single_kernel and usable and cfg.kernel != "vectorized" else None

    @property
    def sigmas_f(self) -> np.ndarray | None:
        """The prior sigma points ``(B, k, n)`` of the last predict (redrawn from ``(x-, P-)``)."""
        if self._sigmas_f is None and self._prior is not None:
            self._sigmas_f, self._A_prior = self._prior.arrays()
        return self._sigmas_f

    @sigmas_f.setter
    def sigmas_f(self, X: np.ndarray | None) -> None:
        self._sigmas_f = X
        self._prior = None

    @property
    def single_kernel(self):
        """The single-filter kernel in use (see ``single_kernel``), or None."""
        return self._single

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
            self._before_raise()
            nonfinite = ~np.isfinite(M[rows].reshape(rows.size, -1)).all(axis=1)
            if nonfinite.any():
                raise NonFiniteError(step=step, rows=rows[nonfinite], what=f"{what} (from fx/hx)")
            raise CholeskyError(step=step, rows=rows, what=what)
        self._fail(bad, step, what)

    def _fail_rows(self, skip: np.ndarray | None, what: str, *arrays: np.ndarray, fill=0.0):
        """Rows of ``arrays`` with NaN/inf (not in ``skip``) failed in the update: raise :class:`NonFiniteError`,
        or mark them and return them added to ``skip`` with ``fill`` in their place (so that the other rows'
        arithmetic stays warning-free and NumPy's eigen solvers are never given NaN)."""
        bad = self._nonfinite_rows(*arrays)
        if bad is None:
            return skip, arrays
        if skip is not None:
            bad &= ~skip
        if not bad.any():
            return skip, arrays
        self._fail(bad, "update", what)
        fixed = tuple(np.where(bad.reshape((-1,) + (1,) * (a.ndim - 1)), fill, a) for a in arrays)
        return (bad if skip is None else (skip | bad)), fixed

    def _factor(self, P: np.ndarray, step: str, what: str, warm: bool = False) -> np.ndarray:
        """Square-root factor of ``P`` (failed rows: raise, or mark and zero). ``warm``: ``P`` is close to the
        matrix factorised last in this step (Jacobi kernel: start from its eigenvectors)."""
        if self._jacobi:
            A, bad, V = linalg.svd_sqrt_jacobi(P, self._basis if warm else None)
            self._basis = None
            if bad is not None:
                self._failed(bad, step, what, P)
            self._basis = V
            return A
        A, bad = linalg.sqrt_factor(P, self.config.sqrt, self._kernel)
        if bad is not None:
            self._failed(bad, step, what, P)
        return A

    def _points(self, x: np.ndarray, A: np.ndarray) -> np.ndarray:
        return sigma_points(x, A, self._scale, self._E)

    def _draw(self, x: np.ndarray, P: np.ndarray, step: str, what: str, warm: bool = False):
        """Square-root factor of ``P`` and the sigma points of ``(x, P)``; failed rows handled."""
        A = self._factor(P, step, what, warm)
        return A, self._points(x, A)

    def _model(self, name: str, f, X: np.ndarray, *args) -> np.ndarray:
        """``f(X, *args)`` as float64, checked to have the shape the filter needs."""
        out = f(X, *args)
        if type(out) is not np.ndarray or out.dtype != np.float64:
            out = as_real(f"the value {name} returned", out)
        if name == "fx" and out.shape != X.shape:
            raise ValueError(f"fx must return the shape of its input (B, k, n) = {X.shape}, got shape {out.shape}")
        if name == "hx" and out.shape != self._y_shape:
            raise ValueError(f"hx must return shape (B, k, p) = {self._y_shape} for points of shape {X.shape}, got "
                             f"shape {out.shape}")
        return out

    # ---------------------------------------------------------------------------------------------- steps

    def predict(self, u=None) -> None:
        """Time update (eqs. 24-35): sigma points of ``(x, P)`` through ``fx``, then points redrawn from
        ``(x-, P-)``. ``u``: ``(B, m)``, ``(B,)`` when ``m = 1``, a scalar when ``B = m = 1``, or None."""
        if type(u) is float and math.isfinite(u) and self._m in (None, 1):
            uf, u3 = u, None  # one number, checked; an array is made only if the batched code runs
        else:
            u3 = self._input(u)
            uf = None if u3 is None else (u3.item() if u3.size == 1 else u3)
        alpha = self._alpha_next
        if self._single is not None and not self._any_diverged and type(uf) is not np.ndarray:
            scale = None if alpha is None else inflation_scale(alpha.item(), self._inflation)
            prior = self._single.predict(self.fx, self.x, self.P, self.Q, scale, uf)
            if prior is not None:
                if uf is not None:
                    self._m = 1
                self._sigmas_f = self._A_prior = self._spread = None
                self._prior = prior
                self.x = self.x_prior = prior.x
                self.P = self.P_prior = prior.P
                self._alpha_next = None
                return
        if u3 is None and uf is not None:
            u3 = self._input(uf)
        x, P = self.x, self.P
        X = self._points(x, self._factor(P, "predict", "covariance P"))
        Xf = self._model("fx", self.fx, X, u3)
        x_prior, spread = moments(Xf, self.Wm, self.Wc, self._Wc_b)  # eqs. 30, 35 (weighted mean; from i = 0)
        if alpha is None:
            P_prior = spread + self.Q
        else:  # paper timing: factor of the previous step inflates this prediction (eqs. 31-33)
            P_prior = spread * inflation_scale(alpha, self._inflation)[:, None, None]
            P_prior += self.Q
        bad = self._nonfinite_rows(x_prior, P_prior)
        if bad is not None:  # NaN/inf from fx (or an overflow): raise, or mark the rows (frozen below)
            self._fail(bad & ~self.diverged, "predict", "predicted state x- or covariance P- (from fx)")
            P_prior = np.where(bad[:, None, None], P, P_prior)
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

    def _measure(self, X: np.ndarray, A: np.ndarray):
        """``y-``, ``P_zz`` and ``P_xy`` (eqs. 36-37, 41 without R, 42) from the prior points ``X``."""
        Y = self._model("hx", self.hx, X)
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
        Sinv, bad = linalg.inverse(Pyy)
        if bad is not None:  # factorised, yet an exact zero pivot (entries near the float minimum)
            self._failed(bad, "update", "innovation covariance S = P_yy (singular)", Pyy)
            Sinv = np.where(bad[:, None, None], np.eye(self._p), Sinv)
        return Sinv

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

    def _factor_of(self, dV):
        """The adaptive factor (eqs. 48-49) for ``dV`` (``(B,)`` or a float)."""
        return adaptive_factor(dV, *self._factor_args)

    def _noise(self, resid, Pzz, one: bool):
        """``(R_k, r_k, e_k)`` of this update (eqs. 38-40, :func:`needle_gym.filters.sage_husa.sage_husa_update` when it
        is on); ``one``: the scalars of a single filter as Python floats."""
        r_prev = None if not self._estimate_mean else (self.r.item() if one else self.r)
        if not self._sage:
            return (self.R.item() if one else self.R), r_prev, (resid if r_prev is None else resid - r_prev)
        if one:
            R, d, lo, hi = self.R.item(), fading_weight(self._b, self._b_pow.item()), self._R_lo_f, self._R_hi_f
        else:
            R, d, lo, hi = self.R, fading_weight(self._b, self._b_pow), self._R_lo, self._R_hi
        return sage_husa_update(R, r_prev, resid, Pzz, d, guard=self._guard, R_lo=lo, R_hi=hi,
                                R_lo_eig=self._R_lo_eig, R_hi_eig=self._R_hi_eig)

    def update(self, y) -> None:
        """Measurement update (eqs. 36-49). ``y``: ``(B, p)`` (``(B,)`` when ``p = 1``); NaN rows are skipped."""
        prior = self._prior
        if prior is not None and (prior.x is not self.x_prior or prior.P is not self.P_prior):
            self.sigmas_f  # noqa: B018  (x- or P- were replaced since the kernel's predict: the batched code)
            prior = self._prior = None
        if prior is None and self._sigmas_f is None:
            raise RuntimeError("update() needs a predict() first (the sigma points come from the prior)")
        if prior is not None and type(y) is float and math.isfinite(y):
            return self._update_single(prior, y)
        y, skip = as_measurement(y, self._B, self._p)
        if prior is not None and skip is None:
            return self._update_single(prior, y.item())
        skip = self._skip_diverged(skip)
        y_pred, Pzz, Pxy = self._measure(self.sigmas_f, self._A_prior)
        skip, (y_pred, Pzz, Pxy) = self._fail_rows(skip, "predicted measurement y- or P_zz, P_xy (from hx)",
                                                   y_pred, Pzz, Pxy)
        if skip is not None:
            y = np.where(skip[:, None], y_pred, y)  # skipped rows: zero residual, results discarded below
        resid = y - y_pred
        V = resid if not self._estimate_mean else resid - self.r  # less the noise mean going into the update
        d = self.diagnostics
        af, dv = d.adaptive_factor, d.residual_statistic
        rob = self._robust
        nis0 = None  # the predictive NIS where S of this update depends on its own residual (Diagnostics.nis)
        if self._sage or self._yang_timing:
            nis0 = nis_of(V, Pzz + self.R)
            if skip is not None:
                nis0 = np.where(skip, np.nan, nis0)
        if self._yang_timing:  # eqs. 47-49 on the uninflated prior, then inflate and redraw
            dv = residual_statistic(V, Pzz + self.R)
            af = self._factor_of(dv)
            if skip is not None:
                af = np.where(skip, 1.0, af)
            if rob is not None and rob.threshold is not None:  # a frame the gate will reject: no inflation
                af = np.where(nis0 > rob.threshold, 1.0, af)  # (the gate's test, needle_gym.filters.robust; NaN: False)
            if (af < 1.0).any():
                skip = self._inflate_and_redraw(af, skip)
                y_pred, Pzz, Pxy = self._measure(self.sigmas_f, self._A_prior)
                if skip is not None:
                    y = np.where(skip[:, None], y_pred, y)
                resid = y - y_pred
                V = resid if not self._estimate_mean else resid - self.r
        x_prior, P_prior = self.x_prior, self.P_prior
        if rob is not None:  # NIS gate and robust weights from S0 = P_zz + R (needle_gym.filters.robust)
            skip = rob.screen(V, Pzz, self.R, skip)
        R, r, e = self._noise(resid, Pzz, False)  # eqs. 38-40: R_k from this step's residual and P_zz
        if rob is not None:
            R = rob.noise(e, Pzz, R, skip)  # R_hat / w (VB statistics updated where not skipped)
        Pyy = Pzz + R  # eq. 41
        skip, (Pyy,) = self._fail_rows(skip, "innovation covariance S = P_zz + R (R estimate overflowed)", Pyy,
                                       fill=np.eye(self._p))
        Sinv = self._inverse(Pyy)
        skip = self._skip_diverged(skip)
        K, x, P = gain_update(x_prior, P_prior, Pxy, Sinv, e)  # eqs. 44-46
        skip = self._fail_update(x, P, skip)  # (NaN/inf from an overflow in the update: raise or mark)
        if self._paper_timing:  # eqs. 47-49 at the end of step k, used at k + 1
            dv = residual_statistic(e, Pyy)
            af = self._factor_of(dv)
            if skip is not None:
                af = np.where(skip, 1.0, af)
            self._alpha_next = af if (af < 1.0).any() else None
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
        if rob is not None and rob.vb:
            self.R = rob.finish(skip)
        self._pending = None
        extras = {} if rob is None else dict(rob.extras)
        if nis0 is not None:
            extras["nis_given"] = nis0
        self._set_diagnostics(Diagnostics(K=K, y=e, S=Pyy, adaptive_factor=af, residual_statistic=dv, S_inv=Sinv,
                                          **extras))
        self.x = self.x_post = x
        self.P = self.P_post = P

    def _update_single(self, prior, yv: float) -> None:
        """:meth:`update` through the single kernel: its measurement moments and gain update, the Sage-Husa
        step and the adaptive factor on Python floats (the same functions as the batched code)."""
        kern = self._single
        y_pred, pzz, Pxy = kern.measure(self.hx, prior)
        nis0 = None
        if self._sage:  # the predictive NIS (Diagnostics.nis): against R before this update
            v0 = yv - y_pred if not self._estimate_mean else yv - y_pred - self.r.item()
            nis0 = v0 * v0 / (pzz + self.R.item())
        R, r, e = self._noise(yv - y_pred, pzz, True)
        pyy = pzz + R  # eq. 41
        sinv = 1.0 / pyy
        x, P, K = kern.correct(prior, Pxy, sinv, e)  # eqs. 44-46
        f = dV = None
        if self._paper_timing:  # eqs. 47-49, used at the next predict
            dV = residual_statistic(e, pyy)
            f = adaptive_factor(dV, *self._factor_args)
            self._alpha_next = np.array([f]) if f < 1.0 else None
        if self._sage:
            self.R = np.array(R).reshape(1, 1, 1)
            self._b_pow[0] *= self._b  # (an array of this filter's own: reset_rows and the batched code copy)
            if r is not None:
                self.r = np.array(r).reshape(1, 1)
        self._pending = (K, e, pyy, sinv, f, dV, nis0)
        self.x = self.x_post = x
        self.P = self.P_post = P

    def _reset_state(self, rows: np.ndarray) -> None:
        """The rest of :meth:`reset_rows`: ``R = R_0``, counter 0, ``r = 0``, no pending adaptive factor."""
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
        if self._robust is not None and self._robust.vb:
            self._robust.reset(rows)
            self.R = self._robust.R
        self.sigmas_f = None  # a reset row has no prior sigma points: the next call must be predict()
        self._basis = None

    @property
    def diagnostics(self) -> Diagnostics:
        """The :class:`needle_gym.filters.base.Diagnostics` of the last update."""
        if self._pending is not None:  # the single kernel's floats, as arrays
            self._diagnostics = Diagnostics.of_one(*self._pending, previous=self._diagnostics)
            self._pending = None
        return self._diagnostics
