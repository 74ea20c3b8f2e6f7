"""Outlier-robust measurement update and the variational-Bayes (VB) noise estimator, shared by
:class:`needle_gym.filters.SigmaPointFilter` and :class:`needle_gym.filters.ExtendedKalmanFilter`.

Both filters hand over the same three quantities of a measurement update: the innovation ``e (B, p)``, the
spread of the predicted measurement without noise ``P_zz (B, p, p)`` (the EKF's ``H P- H^T``; the sigma-point
filter's ``sum Wc dY dY^T``, eq. 42) and the noise covariance ``R (B, p, p)`` going into this step. Everything
here is written in them, so the two filters run one implementation (and agree on a linear model, where both
equal the exact Kalman filter).

1. Gating (``gate = P``, e.g. 0.999; the NIS and its chi-square law as in Bar-Shalom, Li & Kirubarajan,
   *Estimation with Applications to Tracking and Navigation*, Wiley 2001, sec. 5.4)::

       NIS = e^T S0^-1 e,   S0 = P_zz + R        (chi-square with p degrees of freedom if the model holds)
       gated  <=>  NIS > chi2.ppf(P, p)

   A gated row is not updated (as a NaN row: ``x = x-``, ``P = P-``, its noise statistics unchanged). The NIS
   of every updated or gated row is in the diagnostics (``nis``, NaN for rows without a measurement), and
   ``gated`` says which rows were rejected; an ordinary residual is gated with probability ``1 - P``.

2. Robust weighting (``weighting``): a weight ``w in (0, 1]`` per row from the same NIS; the update then uses
   ``R / w`` in place of ``R`` (``S = P_zz + R / w``). ``w = 1`` exactly below a threshold of the NIS, so that an
   update whose residuals all lie below it is the plain update bit for bit. Above it lies a share of ordinary
   residuals too (NIS chi-square with p degrees of freedom): ``P(chi2_p > huber_k^2)`` for Huber (p = 1: 4.6 % at
   ``huber_k = 2``, 0.27 % at 3, the preset's), ``P(chi2_p > p)`` for Student-t (p = 1: 32 %, with weights near
   1 there). The Huber threshold is on the Mahalanobis norm ``sqrt(NIS)``, whose ordinary size grows as
   ``sqrt(p)``: for ``p > 1`` choose it from the chi-square law, e.g. ``sqrt(chi2.ppf(0.9973, p))`` for the
   share of ``huber_k = 3`` at p = 1 (3.44 at p = 2, 4.03 at p = 4).

   * ``"huber"`` (Huber, "Robust estimation of a location parameter", Ann. Math. Statist. 35(1), 1964; on the
     normalised innovation as in Karlgaard & Schaub, "Huber-based divided difference filtering", J. Guidance,
     Control, and Dynamics 30(3), 2007)::

         w = 1                     if sqrt(NIS) <= huber_k
         w = huber_k / sqrt(NIS)   otherwise

   * ``"student-t"`` (Piché, Särkkä & Hartikainen, "Recursive outlier-robust filtering and smoothing for
     nonlinear systems using the multivariate Student-t distribution", IEEE MLSP 2012): with noise
     ``R / lambda``, ``lambda ~ Gamma(dof/2, dof/2)``, the VB posterior mean of the scale is
     ``E[lambda] = (dof + p) / (dof + NIS)``. One step of it (NIS from the prior), clipped at 1::

         w = min(1, (dof + p) / (dof + NIS))          (w = 1 for NIS <= p)

   The weight is computed once per update from ``S0`` and held through the VB iterations below.

3. VB noise estimate (``noise="vb"``; Särkkä & Nummenmaa, "Recursive noise adaptive Kalman filtering by
   variational Bayesian approximations", IEEE Trans. Automatic Control 54(3), 2009; the sigma-point form in
   Särkkä & Hartikainen, "Non-linear noise adaptive Kalman filtering via variational Bayes", IEEE MLSP 2013).
   ``R = diag(sigma_1^2 .. sigma_p^2)`` with ``sigma_j^2 ~ InvGamma(alpha_j, beta_j)`` per row, and
   ``R_hat = beta / alpha``. Prior (and after ``reset_rows``): ``alpha_0 = vb_strength`` (default
   ``1 / (2 (1 - vb_forgetting))``, the stationary value of ``alpha``: the prior weighs as much as the data in
   the forgetting window), ``beta_0 = alpha_0 R0_jj``, so that ``R_hat = R0``. Each update of a row::

       alpha- = rho alpha,  beta- = rho beta                        (prediction, rho = vb_forgetting)
       alpha  = alpha- + 1/2
       repeat vb_iterations times:
           R = diag(beta / alpha) / w,   S = P_zz + R
           D = R S^-1 e e^T S^-1 R + P_zz - P_zz S^-1 P_zz      (= E[(y - H x)(y - H x)^T] under N(x+, P+))
           beta = beta- + (c / 2) diag(D)
       R_hat = beta / alpha;  the state update then uses R_hat / w

   ``D`` is the expected squared residual under the posterior of this iteration, written in the prior
   quantities: ``y - H x+ = R S^-1 e`` and ``H P+ H^T = P_zz - P_zz S^-1 P_zz`` (exact for a linear model;
   for the sigma-point filter the statistical linearisation ``P_zz`` stands for ``H P- H^T``, as in the
   update itself, so no further ``hx`` calls are needed). A down-weighted row counts with its weight:
   ``c = w`` for the Student-t weight (the scale ``lambda`` of Piché et al. multiplies the squared residual in
   the joint VB update), ``c = w^2`` for Huber's (Huber's "Proposal 2" for the scale, loc. cit.: the residual
   enters as ``psi(r)^2 = w^2 r^2``). Either way an outlier's contribution stays bounded (about
   ``(dof + p) S0`` resp. ``huber_k^2 S0``) where the plain VB's grows as ``|e|^2``. A gated row or a row
   without a measurement leaves ``alpha, beta`` unchanged (no forgetting either), so an outlier cannot
   inflate ``R_hat``. ``R`` must be diagonal.
"""

from __future__ import annotations

import math

import numpy as np

from . import linalg

__all__ = ["WEIGHTINGS", "RobustUpdate", "check_robust_options", "from_options", "gate_threshold", "nis_of",
           "robust_weight"]

#: the most fixed-point iterations of the VB noise estimate per update (the fixed point is reached in tens)
MAX_VB_ITERATIONS = 1000

WEIGHTINGS = (None, "huber", "student-t")


def _number(name, value, cond, what):
    try:
        ok = not isinstance(value, (bool, np.bool_)) and math.isfinite(value) and cond(value)
    except TypeError:
        ok = False
    if not ok:
        raise ValueError(f"{name} must be a finite number {what}, got {name}={value!r}")


def check_robust_options(*, gate, weighting, huber_k, dof, vb_forgetting, vb_iterations, vb_strength) -> None:
    """ValueError naming the option for a bad value (see the module docstring for their meaning)."""
    if gate is not None:
        _number("gate", gate, lambda v: 0.0 < v < 1.0, "in (0, 1) (a probability, e.g. 0.999) or None")
    if weighting not in WEIGHTINGS:
        raise ValueError(f"weighting must be one of {WEIGHTINGS}, got weighting={weighting!r}")
    _number("huber_k", huber_k, lambda v: v > 0, "> 0")
    _number("dof", dof, lambda v: v > 0, "> 0")
    _number("vb_forgetting", vb_forgetting, lambda v: 0.0 < v <= 1.0, "in (0, 1]")
    if isinstance(vb_iterations, bool) or not isinstance(vb_iterations, (int, np.integer)) \
            or not 1 <= vb_iterations <= MAX_VB_ITERATIONS:
        raise ValueError(f"vb_iterations must be an int in 1..{MAX_VB_ITERATIONS}, got vb_iterations={vb_iterations!r}")
    if vb_strength is not None:
        _number("vb_strength", vb_strength, lambda v: v > 0, "> 0 or None")
    elif vb_forgetting == 1.0:
        raise ValueError("vb_strength must be given (a number > 0) when vb_forgetting=1.0 (no stationary value)")


def gate_threshold(gate: float, p: int) -> float:
    """``chi2.ppf(gate, p)``: the NIS above which a row is gated."""
    from scipy.stats import chi2

    return float(chi2.ppf(gate, p))


def robust_weight(nis: np.ndarray, p: int, weighting: str | None, huber_k: float, dof: float) -> np.ndarray:
    """The weight ``w (B,)`` in (0, 1] for ``nis (B,)`` (module docstring, item 2); 1 exactly below the threshold."""
    if weighting is None:
        return np.ones_like(nis)
    with np.errstate(divide="ignore", invalid="ignore"):
        if weighting == "huber":
            w = huber_k / np.sqrt(nis)
        else:
            w = (dof + p) / (dof + nis)
    return np.where(w < 1.0, w, 1.0)  # (NaN -> 1: rows without a measurement)


def nis_of(e: np.ndarray, S: np.ndarray) -> np.ndarray:
    """``e^T S^-1 e`` per row; NaN for a row whose ``S`` is singular or not finite (the filter reports that row
    through its own check of the innovation covariance)."""
    if e.shape[-1] == 1:
        return e[:, 0] * e[:, 0] / S[:, 0, 0]
    return np.einsum("bi,bij,bj->b", e, linalg.inverse(S)[0], e)


def from_options(opts, R: np.ndarray, B: int) -> RobustUpdate | None:
    """A :class:`RobustUpdate` for the options ``opts`` (an object with the attributes ``gate, weighting,
    huber_k, dof, noise, vb_forgetting, vb_iterations, vb_strength``, e.g. a
    :class:`needle_gym.filters.SigmaPointConfig`),
    or None when gating, weighting and VB are all off (the filter then runs its plain update)."""
    vb = opts.noise == "vb"
    if opts.gate is None and opts.weighting is None and not vb:
        return None
    return RobustUpdate(R0=R, B=B, gate=opts.gate, weighting=opts.weighting, huber_k=opts.huber_k, dof=opts.dof,
                        vb=vb, vb_forgetting=opts.vb_forgetting, vb_iterations=opts.vb_iterations,
                        vb_strength=opts.vb_strength)


class RobustUpdate:
    """Per-row state and steps of gating, robust weighting and VB noise estimation for ``B`` filters.

    The filter calls :meth:`screen` (NIS, gate, weights; returns the rows to skip) and then :meth:`noise` (the
    ``R`` to use, ``R_hat / w``; updates the VB statistics of the rows updated), both in its ``update``.
    """

    def __init__(self, *, R0: np.ndarray, B: int, gate, weighting, huber_k, dof, vb: bool, vb_forgetting=0.98,
                 vb_iterations=3, vb_strength=None):
        check_robust_options(gate=gate, weighting=weighting, huber_k=huber_k, dof=dof, vb_forgetting=vb_forgetting,
                             vb_iterations=vb_iterations, vb_strength=vb_strength if vb else 1.0)
        p = R0.shape[-1]
        self._p, self._B = p, B
        self.threshold = None if gate is None else gate_threshold(gate, p)
        self._weighting, self._huber_k, self._dof = weighting, float(huber_k), float(dof)
        self.vb = vb
        self._w = None  # the weights of the current update, or None: all 1
        if vb:
            R0 = np.broadcast_to(R0, (B, p, p))
            diag = np.diagonal(R0, axis1=1, axis2=2)
            if p > 1 and np.any(R0 != diag[:, :, None] * np.eye(p)):
                raise ValueError("R must be diagonal for noise='vb' (an inverse-gamma posterior per diagonal element)")
            self._rho = float(vb_forgetting)
            self._iters = int(vb_iterations)
            a0 = 1.0 / (2.0 * (1.0 - self._rho)) if vb_strength is None else float(vb_strength)
            self._a0 = np.full((B, p), a0)
            self._b0 = a0 * diag
            self.alpha, self.beta = self._a0.copy(), self._b0.copy()

    @property
    def weighting(self) -> str | None:
        """The robust weighting (``"huber"``, ``"student-t"``) or None."""
        return self._weighting

    @property
    def R(self) -> np.ndarray:
        """The VB estimate ``R_hat = diag(beta / alpha)`` ``(B, p, p)``."""
        return (self.beta / self.alpha)[:, :, None] * np.eye(self._p)

    def screen(self, e: np.ndarray, Pzz: np.ndarray, R: np.ndarray, skip: np.ndarray | None):
        """NIS of ``e`` against ``S0 = P_zz + R``, the gate and the weights. Returns ``skip`` with the gated rows
        added; ``nis (B,)`` (NaN for rows in the given ``skip``), ``gated (B,)`` bool and ``w (B,)`` (1 for
        skipped rows) are kept in ``extras`` (keyword arguments ``nis_given, gated, weight`` of
        :class:`needle_gym.filters.base.Diagnostics`; None for an option that is off)."""
        nis = nis_of(e, Pzz + R)
        if skip is not None:
            nis = np.where(skip, np.nan, nis)
        if self.threshold is None:
            gated = np.zeros(nis.shape, dtype=bool)
        else:
            gated = nis > self.threshold  # (NaN: False)
            if gated.any():
                skip = gated if skip is None else (skip | gated)
        w = robust_weight(nis, self._p, self._weighting, self._huber_k, self._dof)
        if skip is not None:
            w = np.where(skip, 1.0, w)
        self._w = w if (w < 1.0).any() else None
        self._c = None if self._w is None else (w * w if self._weighting == "huber" else w)  # VB weight c
        self.extras = {"nis_given": nis, "gated": None if self.threshold is None else gated,
                       "weight": None if self._weighting is None else w}
        return skip

    def noise(self, e: np.ndarray, Pzz: np.ndarray, R: np.ndarray, skip: np.ndarray | None) -> np.ndarray:
        """The ``R (B, p, p)`` of this update: ``R_hat / w`` with VB (and its statistics updated for the rows not
        in ``skip``), else ``R / w`` (``R`` itself when every weight is 1)."""
        w = self._w
        if not self.vb:
            return R if w is None else R / w[:, None, None]
        p, eye = self._p, np.eye(self._p)
        a_pred, b_pred = self._rho * self.alpha, self._rho * self.beta
        alpha = a_pred + 0.5
        w2, c2 = (1.0, 1.0) if w is None else (w[:, None], self._c[:, None])
        beta = b_pred
        for _ in range(self._iters):
            Rd = beta / alpha / w2  # (B, p): diagonal of R_hat / w
            if p == 1:
                s = Pzz[:, 0, 0] + Rd[:, 0]
                d = (Rd[:, 0] * e[:, 0] / s) ** 2 + Pzz[:, 0, 0] - Pzz[:, 0, 0] ** 2 / s
                D = d[:, None]
            else:
                Sinv = linalg.inverse(Pzz + Rd[:, :, None] * eye)[0]  # (NaN rows: the filter marks them)
                v = Rd * np.einsum("bij,bj->bi", Sinv, e)  # R S^-1 e
                D = v * v + np.diagonal(Pzz, axis1=1, axis2=2) - np.einsum("bij,bjk,bki->bi", Pzz, Sinv, Pzz)
            beta = b_pred + 0.5 * c2 * D
        if skip is not None:
            alpha = np.where(skip[:, None], self.alpha, alpha)
            beta = np.where(skip[:, None], self.beta, beta)
        self._previous = self.alpha, self.beta
        self.alpha, self.beta = alpha, beta
        Rd = beta / alpha / w2
        return Rd[:, :, None] * eye

    def finish(self, skip: np.ndarray | None) -> np.ndarray:
        """After the state update: the rows of ``skip`` (e.g. rows that failed after :meth:`noise`) get their VB
        statistics of before this update back. Returns the estimate ``R_hat (B, p, p)``."""
        if skip is not None:
            a, b = self._previous
            self.alpha = np.where(skip[:, None], a, self.alpha)
            self.beta = np.where(skip[:, None], b, self.beta)
        self._previous = None
        return self.R

    def undo(self) -> None:
        """An update that raised after :meth:`noise`: the VB statistics of before it back (no-op otherwise)."""
        if getattr(self, "_previous", None) is not None:
            self.alpha, self.beta = self._previous
            self._previous = None

    def reset(self, rows: np.ndarray) -> None:
        """The VB statistics of ``rows`` back to the prior."""
        if self.vb:
            self.alpha, self.beta = self.alpha.copy(), self.beta.copy()
            self.alpha[rows], self.beta[rows] = self._a0[rows], self._b0[rows]
