"""Batched extended Kalman filter: the baseline, with the interface and batching of the sigma-point filter.

Same callables as :class:`needle_gym.filters.SigmaPointFilter`: ``fx(X, u)`` with ``X (B, k, n)``, ``u (B, 1, m)`` or
None, and ``hx(X) -> (B, k, p)``. The EKF calls them with ``k = 1`` (the mean) or, for the finite-difference
Jacobians, with ``k = 2n + 1`` points ``[x, x + h_i e_i, x - h_i e_i]`` in one call, so the mean propagation
and the Jacobian cost one model call::

    F[:, :, i] = (f(x + h_i e_i) - f(x - h_i e_i)) / (2 h_i),    h_i = fd_step * max(1, |x_i|)

(central differences, default ``fd_step = eps^(1/3) ~ 6e-6``: error ~1e-10 relative). Or pass the analytic
Jacobians ``F_jacobian(x (B, n), u (B, m) | None) -> (B, n, n)`` and ``H_jacobian(x (B, n)) -> (B, p, n)``.

Equations: ``x- = f(x, u)``, ``P- = F P F^T + Q``; ``e = y - h(x-)``, ``S = H P- H^T + R``,
``K = P- H^T S^-1``, ``x = x- + K e``, ``P = P- - K S K^T`` symmetrised. NaN measurement rows are skipped.

The outlier-robust update and the VB noise estimate are those of the sigma-point filter, one implementation in
:mod:`needle_gym.filters.robust` on ``(e, H P- H^T, R)``: options ``gate``, ``weighting``, ``huber_k``, ``dof``,
``noise`` (``None`` | ``"vb"``), ``vb_forgetting``, ``vb_iterations``, ``vb_strength`` (defaults as in
:class:`needle_gym.filters.SigmaPointConfig`; all off by default).

Failures (``on_failure``, as :class:`needle_gym.filters.SigmaPointFilter`): a row whose innovation covariance ``S``
cannot be inverted (not positive definite, or not finite) or whose predicted or updated state/covariance is not finite
(the model returned NaN/inf, or the covariance overflowed) raises :class:`needle_gym.filters.CholeskyError` /
:class:`needle_gym.filters.NonFiniteError` naming the step and rows (``"raise"``, the default; the filter is left as it
was before the call), or is marked in ``diverged`` and frozen at its last good estimate (``"mark"``: its
innovation and log-likelihood are NaN, the other rows carry on) until :meth:`ExtendedKalmanFilter.reset_rows`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from types import SimpleNamespace

import numpy as np

from . import linalg
from .base import BatchFilter, Diagnostics
from .config import SigmaPointConfig
from .robust import check_robust_options, from_options
from .validation import as_measurement, as_real, check_callable

__all__ = ["ExtendedKalmanFilter", "central_difference_jacobian"]

_FD_STEP = float(np.finfo(np.float64).eps ** (1.0 / 3.0))


def _fd_points(x: np.ndarray, fd_step: float) -> tuple[np.ndarray, np.ndarray]:
    B, n = x.shape
    h = fd_step * np.maximum(1.0, np.abs(x))  # (B, n)
    X = np.empty((B, 2 * n + 1, n))
    X[:, 0, :] = x
    xb = x[:, None, :]
    D = h[:, :, None] * np.eye(n)  # (B, n, n): row i = h_i e_i
    np.add(xb, D, out=X[:, 1 : n + 1, :])
    np.subtract(xb, D, out=X[:, n + 1 :, :])
    # the actual steps after rounding (x + h) - (x - h), for an exact divisor
    h2 = np.diagonal(X[:, 1 : n + 1, :] - X[:, n + 1 :, :], axis1=1, axis2=2)
    return X, h2


def central_difference_jacobian(
    f: Callable[[np.ndarray], np.ndarray], x: np.ndarray, fd_step: float = _FD_STEP, *, name: str = "the model"
) -> tuple[np.ndarray, np.ndarray]:
    """``(f(x), J)`` for a batched ``f: (B, k, n) -> (B, k, d)`` at ``x (B, n)``; ``J (B, d, n)``.

    One call of ``f`` on the ``2n + 1`` points ``[x, x + h_i e_i, x - h_i e_i]``; ``name`` names ``f`` in errors.
    """
    x = np.asarray(x, dtype=np.float64)
    B, n = x.shape
    X, h2 = _fd_points(x, fd_step)
    FX = as_real(f"the value {name} returned", f(X))
    if FX.ndim != 3 or FX.shape[:2] != (B, 2 * n + 1):
        raise ValueError(f"{name} must return (B, k, d) for points of shape {X.shape}, got shape {FX.shape}")
    J = (FX[:, 1 : n + 1, :] - FX[:, n + 1 :, :]) / h2[:, :, None]  # (B, n, d): row i = d f / d x_i
    return FX[:, 0, :], J.swapaxes(-1, -2)


class ExtendedKalmanFilter(BatchFilter):
    """Batch of ``B`` extended Kalman filters (keyword-only constructor).

    Parameters
    ----------
    fx, hx, x0, P0, Q, R : as for :class:`needle_gym.filters.SigmaPointFilter` (``P0`` must be positive semidefinite).
    F_jacobian, H_jacobian : analytic Jacobians, or None for batched central differences.
    fd_step : relative finite-difference step (default ``eps^(1/3)``).
    on_failure : ``"raise"`` (default) or ``"mark"``, see the module docstring.
    gate, weighting, huber_k, dof, noise, vb_forgetting, vb_iterations, vb_strength : the robust update and the
        VB noise estimate (:mod:`needle_gym.filters.robust`; ``noise`` is ``None`` or ``"vb"``); ``R`` is then the
        current estimate ``(B, p, p)``, and :meth:`reset_rows` restarts the VB statistics of its rows.

    Attributes: ``x, P, x_prior, P_prior, x_post, P_post, Q, R, F, H, diverged`` (``(B,)`` bool: rows marked
    with ``on_failure="mark"``) and the :class:`needle_gym.filters.base.Diagnostics` of the last update (``K, y, S,
    log_likelihood``; see :class:`needle_gym.filters.base.BatchFilter`).
    """

    def __init__(
        self,
        *,
        fx: Callable,
        hx: Callable,
        x0,
        P0,
        Q,
        R,
        F_jacobian: Callable | None = None,
        H_jacobian: Callable | None = None,
        fd_step: float = _FD_STEP,
        on_failure: str = "raise",
        **robust_options,
    ):
        self._init_state(fx=fx, hx=hx, x0=x0, P0=P0, Q=Q, R=R, on_failure=on_failure)
        names = ("gate", "weighting", "huber_k", "dof", "noise", "vb_forgetting", "vb_iterations", "vb_strength")
        bad = sorted(set(robust_options) - set(names))
        if bad:
            raise ValueError(f"unknown option(s) {bad} of the EKF; allowed: F_jacobian, H_jacobian, fd_step, "
                             f"on_failure, {', '.join(names)}")
        if robust_options.get("noise") not in (None, "vb"):
            raise ValueError(f"noise must be None or 'vb' for the EKF, got noise={robust_options['noise']!r}")
        defaults = SigmaPointConfig()
        opts = SimpleNamespace(**{k: robust_options.get(k, getattr(defaults, k)) for k in names})
        checked = {k: getattr(opts, k) for k in names if k != "noise"}
        if opts.noise != "vb":  # (the VB options are checked only with VB on, as in SigmaPointConfig)
            checked["vb_strength"] = 1.0
        check_robust_options(**checked)
        self._robust = from_options(opts, self.R, self._B)
        if self._robust is not None and self._robust.vb:
            self.R = self._robust.R
        self.on_failure = on_failure
        if F_jacobian is not None:
            check_callable("F_jacobian", F_jacobian)
        if H_jacobian is not None:
            check_callable("H_jacobian", H_jacobian)
        ok = isinstance(fd_step, (int, float, np.integer, np.floating)) and not isinstance(fd_step, bool)
        if not (ok and math.isfinite(fd_step) and fd_step > 0):
            raise ValueError(f"fd_step must be a finite relative step > 0, got fd_step={fd_step!r}")
        self.F_jacobian, self.H_jacobian = F_jacobian, H_jacobian
        self.fd_step = float(fd_step)
        B, n, p = self._B, self._n, self._p
        self.F = np.broadcast_to(np.eye(n), (B, n, n))
        self.H = np.zeros((B, p, n))
        self._no_factor = self._diagnostics.adaptive_factor, self._diagnostics.residual_statistic

    def _failed(self, bad: np.ndarray, step: str, what: str, cholesky: bool = False) -> None:
        """Rows ``bad`` (not yet diverged) failed in ``step``: raise, or mark them diverged."""
        self._fail(bad, step, what, cholesky=cholesky, hint="Use on_failure='mark'" if cholesky else None)

    def predict(self, u=None) -> None:
        """``x- = f(x, u)``, ``P- = F P F^T + Q``."""
        B, n = self._B, self._n
        u3 = self._input(u)
        u2 = None if u3 is None else u3[:, 0, :]
        x = self.x
        if self.F_jacobian is None:
            xf, F = central_difference_jacobian(lambda X: self.fx(X, u3), x, self.fd_step, name="fx")
        else:
            xf = as_real("the value fx returned", self.fx(x[:, None, :], u3))
            if xf.shape != (B, 1, n):
                raise ValueError(f"fx must return shape {(B, 1, n)} for points of shape {(B, 1, n)}, got {xf.shape}")
            xf = xf[:, 0, :]
            F = as_real("the value F_jacobian returned", self.F_jacobian(x, u2))
            if F.shape != (B, n, n):
                raise ValueError(f"F_jacobian must return shape {(B, n, n)}, got shape {F.shape}")
        if xf.shape != (B, n):
            raise ValueError(f"fx must return states of dimension {n}, got shape {xf.shape}")
        with np.errstate(invalid="ignore", over="ignore"):  # non-finite rows are handled below
            P = linalg.symmetrize(F @ self.P @ F.swapaxes(-1, -2) + self.Q)
        bad = self._nonfinite_rows(xf, P)
        if bad is not None:
            self._failed(bad & ~self.diverged, "predict", "predicted state x- or covariance P- (from fx)")
        if self._any_diverged:  # frozen rows keep their last good estimate
            dv = self.diverged
            xf = np.where(dv[:, None], x, xf)
            P = np.where(dv[:, None, None], self.P, P)
        self.F = F
        self.x = self.x_prior = xf
        self.P = self.P_prior = P

    def update(self, y) -> None:
        """``K = P- H^T S^-1``, ``x = x- + K e``, ``P = P- - K S K^T``; NaN rows of ``y`` are skipped."""
        y, skip = as_measurement(y, self._B, self._p)
        x, P = self.x_prior, self.P_prior
        yp, H = self._measurement_model(x)
        skip = self._skip_diverged(skip)
        bad = self._nonfinite_rows(yp, H)
        if bad is not None:  # a non-finite measurement model: the row is not updated
            if skip is not None:
                bad &= ~skip
            self._failed(bad, "update", "predicted measurement or its Jacobian (from hx)")
            if self._mark:
                skip = bad if skip is None else (skip | bad)
                yp = np.where(bad[:, None], 0.0, yp)
                H = np.where(bad[:, None, None], 0.0, H)
        if skip is not None:
            y = np.where(skip[:, None], yp, y)
        e = y - yp
        rob, R = self._robust, self.R
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):  # non-finite rows are handled here
            PHt = P @ H.swapaxes(-1, -2)
            if rob is None:
                S = H @ PHt + R
            else:  # gate, weights and VB R from (e, H P- H^T, R), robust.py
                Pzz = H @ PHt
                skip = rob.screen(e, Pzz, R, skip)
                R = rob.noise(e, Pzz, R, skip)
                S = Pzz + R
            Sinv, skip = self._innovation_inverse(S if skip is None else np.where(skip[:, None, None], R, S), skip)
            K = PHt @ Sinv
            xn = x + (K @ e[:, :, None])[:, :, 0]
            Pn = linalg.symmetrize(P - K @ S @ K.swapaxes(-1, -2))
        skip = self._fail_update(xn, Pn, skip)
        if skip is not None:
            xn = np.where(skip[:, None], x, xn)
            Pn = np.where(skip[:, None, None], P, Pn)
            e = np.where(skip[:, None], np.nan, e)
        self.H = H
        if rob is not None and rob.vb:
            self.R = rob.finish(skip)  # (rows that failed after the VB step get their statistics back)
        af, dv = self._no_factor
        self._set_diagnostics(Diagnostics(K=K, y=e, S=S, adaptive_factor=af, residual_statistic=dv, S_inv=Sinv,
                                          **({} if rob is None else rob.extras)))
        self.x = self.x_post = xn
        self.P = self.P_post = Pn

    def _measurement_model(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(h(x-) (B, p), H (B, p, n))``: by central differences, or ``hx`` and ``H_jacobian``; shapes checked."""
        B, n, p = self._B, self._n, self._p
        if self.H_jacobian is None:
            yp, H = central_difference_jacobian(self.hx, x, self.fd_step, name="hx")
        else:
            yp = as_real("the value hx returned", self.hx(x[:, None, :]))
            if yp.ndim != 3 or yp.shape[:2] != (B, 1):
                raise ValueError(f"hx must return shape ({B}, 1, {p}) for points of shape {(B, 1, n)}, got shape "
                                 f"{yp.shape}")
            yp = yp[:, 0, :]
            H = as_real("the value H_jacobian returned", self.H_jacobian(x))
            if H.shape != (B, p, n):
                raise ValueError(f"H_jacobian must return shape {(B, p, n)}, got shape {H.shape}")
        if yp.shape != (B, p):
            raise ValueError(f"hx must return measurements of dimension {p}, got shape {yp.shape}")
        return yp, H

    def _innovation_inverse(self, S_ok: np.ndarray, skip: np.ndarray | None):
        """``(S^-1, skip)``: a row whose ``S`` is not positive definite raises, or is marked and skipped."""
        B, p = self._B, self._p
        what = "innovation covariance S = H P- H^T + R"
        if p == 1:
            s0 = S_ok[:, 0, 0]
            if B == 1:
                v = s0.item()
                ok = v > 0.0 and math.isfinite(v)
            else:
                ok = s0.min() > 0.0 and math.isfinite(s0.max())
            if not ok:
                bad = ~(s0 > 0.0) | ~np.isfinite(s0)
                self._failed(bad, "update", what, cholesky=True)
                S_ok = np.where(bad[:, None, None], 1.0, S_ok)
                skip = bad if skip is None else (skip | bad)
            return 1.0 / S_ok, skip
        _, bad = linalg.cholesky_lower(S_ok)
        if bad is not None:
            self._failed(bad, "update", what, cholesky=True)
            S_ok = np.where(bad[:, None, None], np.eye(p), S_ok)
            skip = bad if skip is None else (skip | bad)
        Sinv, bad = linalg.inverse(S_ok)
        if bad is not None:  # factorised, yet an exact zero pivot (entries near the float minimum)
            self._failed(bad, "update", what + " (singular)", cholesky=True)
            Sinv = np.where(bad[:, None, None], np.eye(p), Sinv)
            skip = bad if skip is None else (skip | bad)
        return Sinv, skip

    def _reset_state(self, rows: np.ndarray) -> None:
        """The rest of :meth:`reset_rows`: the VB statistics of ``rows`` (with ``noise="vb"``)."""
        if self._robust is not None and self._robust.vb:
            self._robust.reset(rows)
            self.R = self._robust.R
