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

The code below is the one implementation for every batch size, and the reference. One compiled kernel
(numba) takes whole steps where it applies (``compiled=``: a model the application supplies as jitted code, the
hook :mod:`needle_gym.filters.kernel`; the algebra :mod:`needle_gym.filters.compiled`; what it covers and what
falls back to the code below: :mod:`needle_gym.filters.compiled_steps`); it is tested equal to this code.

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

from collections.abc import Callable

import numpy as np

from . import linalg
from .adaptive import adaptive_factor, inflation_scale, residual_statistic
from .base import BatchFilter, Diagnostics
from .compiled_steps import CompiledKernel, CompiledSteps
from .config import SigmaPointConfig, make_config
from .robust import from_options, nis_of
from .sage_husa import SageHusaNoise
from .sigma_points import merwe_weights, sigma_points
from .step_plan import StepPlan
from .unscented import gain_update, measurement_moments, moments
from .validation import as_measurement, as_real

__all__ = ["SigmaPointFilter", "make_config"]


class SigmaPointFilter(CompiledSteps, BatchFilter):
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
    compiled : ``None`` (default: the code below at every step) or the application's
        :class:`needle_gym.filters.kernel.CompiledModel` (the same model as ``fx``, ``hx``, jitted): the compiled
        kernel then takes the steps it applies to (:mod:`needle_gym.filters.compiled_steps`).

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
        compiled=None,
        **options,
    ):
        cfg = make_config(config, **options)
        self._config = cfg
        self._init_state(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, on_failure=cfg.on_failure)
        B, n, p = self._B, self._n, self._p
        w = merwe_weights(n, alpha=cfg.alpha, beta=cfg.beta, kappa=cfg.kappa, rho=cfg.rho, spread=cfg.spread)
        self.weights = w
        self.Wm, self.Wc = w.Wm, w.Wc
        self._plan = plan = StepPlan.of(cfg, w, B, n, p)  # every path of the steps, derived here once
        self._basis: np.ndarray | None = None  # eigenvectors of the last factorisation of this step (Jacobi)
        self._sh = None  # the Sage-Husa state
        if plan.sage:
            self._sh = SageHusaNoise(self.R, b=cfg.b, guard=cfg.guard, R_min=cfg.R_min, R_max=cfg.R_max, B=B, p=p)
            self.R = self._sh.R0.copy()
        self.r = np.zeros((B, p))
        self._alpha_next: np.ndarray | None = None  # paper timing: factor to apply at the next predict
        self._sigmas_f = self._A_prior = self._spread = None  # prior points, their factor, the spread (eq. 35)
        self._pending: np.ndarray | None = None  # the compiled kernel's packed rows, until diagnostics are asked for
        self._robust = from_options(cfg, self.R, B)  # gate, weights, VB noise (None: all off)
        if self._robust is not None and self._robust.vb:
            self.R = self._robust.R
        self._kernel = CompiledKernel.of(self, compiled)  # None where it does not apply
        self._fx_batch = None if compiled is None else compiled.fx_batch  # fx in compiled code (kernel.py)

    @property
    def config(self) -> SigmaPointConfig:
        """The filter's options (frozen; every path of its steps is derived from them at construction)."""
        return self._config

    @property
    def sage_husa(self) -> SageHusaNoise | None:
        """The Sage-Husa state (``R_0``, the guard's bounds, each row's counter ``b^k``), or None."""
        return self._sh

    def __repr__(self):
        c = self.config
        return (
            f"SigmaPointFilter(B={self._B}, n={self._n}, p={self._p}, sqrt={c.sqrt!r}, adaptive={c.adaptive!r}, "
            f"noise={c.noise!r})"
        )

    def _factor(self, P: np.ndarray, step: str, what: str, warm: bool = False) -> np.ndarray:
        """Square-root factor of ``P`` (failed rows: raise, or mark and zero). ``warm``: ``P`` is close to the
        matrix factorised last in this step (Jacobi kernel: start from its eigenvectors)."""
        if self._plan.jacobi:
            A, bad, V = linalg.svd_sqrt_jacobi(P, self._basis if warm else None)
            self._basis = None
            if bad is not None:
                self._factorisation_failed(bad, step, what, P)
            self._basis = V
            return A
        A, bad = linalg.sqrt_factor(P, self.config.sqrt, self._plan.kernel)
        if bad is not None:
            self._factorisation_failed(bad, step, what, P)
        return A

    def _points(self, x: np.ndarray, A: np.ndarray) -> np.ndarray:
        return sigma_points(x, A, self._plan.scale, self._plan.E)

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
        if name == "hx" and out.shape != self._plan.y_shape:
            raise ValueError(f"hx must return shape (B, k, p) = {self._plan.y_shape} for points of shape {X.shape}, "
                             f"got shape {out.shape}")
        return out

    # ---------------------------------------------------------------------------------------------- steps

    def predict(self, u=None) -> None:
        """Time update (eqs. 24-35): sigma points of ``(x, P)`` through ``fx``, then points redrawn from
        ``(x-, P-)``. ``u``: ``(B, m)``, ``(B,)`` when ``m = 1``, a scalar when ``B = m = 1``, or None."""
        if self._kernel is not None and self._kernel.run(self, 1, None, u):
            return
        self._predict_batched(self._input(u))

    def step(self, y, u=None) -> None:
        """``predict(u)`` then ``update(y)``: one call of the compiled kernel where it applies."""
        if self._kernel is not None and self._kernel.run(self, 3, y, u):
            return
        self.predict(u)
        self.update(y)

    def _predict_batched(self, u3: np.ndarray | None) -> None:
        alpha = self._alpha_next
        x, P = self.x, self.P
        X = self._points(x, self._factor(P, "predict", "covariance P"))
        Xf = self._model("fx", self._fx_batch or self.fx, X, u3)
        x_prior, spread = moments(Xf, self.Wm, self.Wc, self._plan.Wc_b)  # eqs. 30, 35 (weighted mean; from i = 0)
        if alpha is None:
            P_prior = spread + self.Q
        else:  # paper timing: factor of the previous step inflates this prediction (eqs. 31-33)
            P_prior = spread * inflation_scale(alpha, self._plan.inflation)[:, None, None]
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
        return measurement_moments(Y, A, self.Wm, self.Wc, self._plan.scale, self._plan.Wc_b)

    def _inverse(self, Pyy: np.ndarray) -> np.ndarray:
        if self._p == 1 and self._plan.wc_nonneg:
            return 1.0 / Pyy  # Pyy >= R > 0 here; equals the pseudo-inverse for a positive scalar
        if self._plan.svd:
            return linalg.sym_pinv(Pyy, self._plan.kernel)
        _, bad = linalg.cholesky_lower(Pyy, self._plan.kernel)
        if bad is not None:
            self._factorisation_failed(bad, "update", "innovation covariance S = P_yy", Pyy)
            Pyy = np.where(bad[:, None, None], np.eye(self._p), Pyy)
        Sinv, bad = linalg.inverse(Pyy)
        if bad is not None:  # factorised, yet an exact zero pivot (entries near the float minimum)
            self._factorisation_failed(bad, "update", "innovation covariance S = P_yy (singular)", Pyy)
            Sinv = np.where(bad[:, None, None], np.eye(self._p), Sinv)
        return Sinv

    def _inflate_and_redraw(self, f: np.ndarray, skip: np.ndarray | None):
        """Yang timing: ``P- = spread / alpha + Q`` (or ``/ sqrt(alpha)``), points redrawn (eqs. 31-35)."""
        P_prior = self._spread * inflation_scale(f, self._plan.inflation)[:, None, None]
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
        return adaptive_factor(dV, *self._plan.factor_args)

    def _noise(self, resid, Pzz, one: bool):
        """``(R_k, r_k, e_k)`` of this update (eqs. 38-40, :func:`needle_gym.filters.sage_husa.sage_husa_update` when it
        is on); ``one``: the scalars of a single filter as Python floats."""
        r_prev = None if not self._plan.estimate_mean else (self.r.item() if one else self.r)
        if self._sh is None:
            return (self.R.item() if one else self.R), r_prev, (resid if r_prev is None else resid - r_prev)
        return self._sh.estimate(self.R, r_prev, resid, Pzz, one)

    def update(self, y) -> None:
        """Measurement update (eqs. 36-49). ``y``: ``(B, p)`` (``(B,)`` when ``p = 1``); NaN rows are skipped."""
        if self._kernel is not None and self._kernel.run(self, 2, y):
            return
        if self.sigmas_f is None:  # (the kernel's prior points made here)
            raise RuntimeError("update() needs a predict() first (the sigma points come from the prior)")
        self._update_batched(*as_measurement(y, self._B, self._p))

    def _update_batched(self, y: np.ndarray, skip: np.ndarray | None) -> None:
        """:meth:`update` on arrays: measurement moments, the Yang-timed factor, the gate and weights, the noise
        estimate, the gain update, the paper-timed factor, then the skipped rows put back."""
        skip = self._skip_diverged(skip)
        y_pred, Pzz, Pxy = self._measure(self.sigmas_f, self._A_prior)
        skip, (y_pred, Pzz, Pxy) = self._fail_rows(skip, "predicted measurement y- or P_zz, P_xy (from hx)",
                                                   y_pred, Pzz, Pxy)
        if skip is not None:
            y = np.where(skip[:, None], y_pred, y)  # skipped rows: zero residual, results discarded below
        resid = y - y_pred
        V = resid if not self._plan.estimate_mean else resid - self.r  # less the noise mean going into the update
        d = self.diagnostics
        af, dv = d.adaptive_factor, d.residual_statistic
        rob = self._robust
        nis0 = None  # the predictive NIS where S of this update depends on its own residual (Diagnostics.nis)
        if self._plan.sage or self._plan.yang_timing:
            nis0 = nis_of(V, Pzz + self.R)
            if skip is not None:
                nis0 = np.where(skip, np.nan, nis0)
        if self._plan.yang_timing:  # eqs. 47-49 on the uninflated prior, then inflate and redraw
            af, dv, skip, moments_ = self._yang_factor(V, Pzz, nis0, skip)
            if moments_ is not None:
                y_pred, Pzz, Pxy = moments_
                if skip is not None:
                    y = np.where(skip[:, None], y_pred, y)
                resid = y - y_pred
                V = resid if not self._plan.estimate_mean else resid - self.r
        if rob is not None:  # NIS gate and robust weights from S0 = P_zz + R (robust.py)
            skip = rob.screen(V, Pzz, self.R, skip)
        R, r, e = self._noise(resid, Pzz, False)  # eqs. 38-40: R_k from this step's residual and P_zz
        if rob is not None:
            R = rob.noise(e, Pzz, R, skip)  # R_hat / w (VB statistics updated where not skipped)
        Pyy = Pzz + R  # eq. 41
        skip, (Pyy,) = self._fail_rows(skip, "innovation covariance S = P_zz + R (R estimate overflowed)", Pyy,
                                       fill=np.eye(self._p))
        Sinv = self._inverse(Pyy)
        skip = self._skip_diverged(skip)
        K, x, P = gain_update(self.x_prior, self.P_prior, Pxy, Sinv, e)  # eqs. 44-46
        skip = self._fail_update(x, P, skip)  # (NaN/inf from an overflow in the update: raise or mark)
        if self._plan.paper_timing:  # eqs. 47-49 at the end of step k, used at k + 1
            dv = residual_statistic(e, Pyy)
            af = self._factor_of(dv)
            if skip is not None:
                af = np.where(skip, 1.0, af)
            self._alpha_next = af if (af < 1.0).any() else None
        x, P, e = self._commit(x, P, e, R, r, skip)
        extras = {} if rob is None else dict(rob.extras)
        if nis0 is not None:
            extras["nis_given"] = nis0
        self._set_diagnostics(Diagnostics(K=K, y=e, S=Pyy, adaptive_factor=af, residual_statistic=dv, S_inv=Sinv,
                                          **extras))
        self.x = self.x_post = x
        self.P = self.P_post = P

    def _yang_factor(self, V, Pzz, nis0, skip):
        """Yang timing (eqs. 47-49 on the uninflated prior): ``(factor, dV, skip, moments)``; where some row's
        factor is < 1, its prior inflated and redrawn and ``moments = (y-, P_zz, P_xy)`` measured again (else
        None). A frame the gate will reject (its test in robust.py; NaN: not rejected) inflates nothing."""
        rob = self._robust
        dv = residual_statistic(V, Pzz + self.R)
        af = self._factor_of(dv)
        if skip is not None:
            af = np.where(skip, 1.0, af)
        if rob is not None and rob.threshold is not None:
            af = np.where(nis0 > rob.threshold, 1.0, af)
        if not (af < 1.0).any():
            return af, dv, skip, None
        skip = self._inflate_and_redraw(af, skip)
        return af, dv, skip, self._measure(self.sigmas_f, self._A_prior)

    def _commit(self, x, P, e, R, r, skip):
        """The update's results kept for the rows not in ``skip`` (the others keep their prior, their noise state
        and get a NaN innovation); the Sage-Husa and VB states advanced; ``(x, P, e)``."""
        if skip is None:
            if self._plan.sage:
                self.R = R
                self._sh.advance()
                if r is not None:
                    self.r = r
        else:
            s1, s3 = skip[:, None], skip[:, None, None]
            x = np.where(s1, self.x_prior, x)
            P = np.where(s3, self.P_prior, P)
            e = np.where(s1, np.nan, e)
            if self._plan.sage:
                self.R = np.where(s3, self.R, R)
                self._sh.advance(skip)
                if r is not None:
                    self.r = np.where(s1, self.r, r)
        rob = self._robust
        if rob is not None and rob.vb:
            self.R = rob.finish(skip)
        self._pending = None
        return x, P, e

    def _reset_state(self, rows: np.ndarray) -> None:
        """The rest of :meth:`reset_rows`: ``R = R_0``, counter 0, ``r = 0``, no pending adaptive factor."""
        if self._plan.sage:
            R = np.array(self.R)
            R[rows] = self._sh.R0[rows]
            self.R = R
            self._sh.reset(rows)
        if self._plan.estimate_mean:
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
