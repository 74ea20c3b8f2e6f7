"""The static multiple-model estimator: a bank of ``M`` filters per run, weighted by their likelihoods.

For a parameter ``theta`` that is constant over a run and known to lie among ``M`` hypotheses ``theta_1 ..
theta_M`` (a grid), run one filter per hypothesis and weigh them by Bayes' rule (Magill, "Optimal adaptive
estimation of sampled stochastic processes", IEEE Trans. Automatic Control 10(4), 1965; Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, Wiley 2001, sec. 11.6.2)::

    log mu_m(k) = log mu_m(k-1) + log N(e_m(k); 0, S_m(k)) - c(k)      (c: normalises sum_m mu_m(k) to 1)
    x(k) = sum_m mu_m x_m,   P(k) = sum_m mu_m (P_m + (x_m - x)(x_m - x)^T)

with ``e_m, S_m`` the innovation and its covariance of filter ``m``. For a linear-Gaussian model these are the
exact posterior probabilities of the hypotheses and the exact posterior mean and covariance of the state (tested
against the stacked Gaussian of all measurements). The ``M`` filters of ``B`` runs are one batched filter of
``B * M`` rows, run-major (row ``b * M + m`` is hypothesis ``m`` of run ``b``): the hypotheses are whatever tells
those rows apart (a per-row ``Q`` or ``R``, or a parameter held in the state with zero variance). Nothing here
knows what the hypotheses mean.

The weights use the filter's own ``log_likelihood`` of each update, ``log N(e; 0, S)``, which is the
predictive density of the measurement only if ``S`` was fixed before the measurement came. A filter whose update
depends on this frame's residual is therefore refused: an NIS gate (a gated row has no likelihood), robust weights
(``S`` holds ``R / w``), an estimate of ``R`` (Sage-Husa or VB: ``S`` holds the ``R`` updated with this residual)
and an adaptive factor (it inflates ``P`` on the residual). A row
without a measurement (NaN) leaves the weights as they are; a hypothesis whose filter diverged (marked in
``diverged``, or a likelihood that is not a number) gets weight 0, and a run all of whose hypotheses diverged is
``diverged`` (its ``x`` and ``P`` NaN).
"""

from __future__ import annotations

import numpy as np

from .validation import as_input, as_measurement, as_real, as_rows

__all__ = ["MultipleModelEstimator"]


class MultipleModelEstimator:
    """A bank of ``n_models`` hypotheses for each of ``B`` runs (module docstring).

    Parameters
    ----------
    filter : a batched filter of the package (or any object with ``batch_size``, ``dim_x``, ``dim_z``, ``x``, ``P``,
        ``diverged``, ``predict(u)``, ``update(y)`` and ``diagnostics.log_likelihood``) with
        ``batch_size = B * n_models`` rows, run-major.
    n_models : ``M >= 1``, the hypotheses per run.
    log_prior : prior log-probabilities of the hypotheses, ``(M,)`` (the same for every run) or ``(B, M)``;
        normalised here. Default: uniform.
    """

    def __init__(self, filter, n_models: int, log_prior=None):
        if isinstance(n_models, bool) or not isinstance(n_models, (int, np.integer)) or n_models < 1:
            raise ValueError(f"n_models must be an int >= 1, got n_models={n_models!r}")
        total = getattr(filter, "batch_size", None)
        if not isinstance(total, (int, np.integer)) or total % n_models:
            raise ValueError(f"filter.batch_size must be a multiple of n_models={n_models} (B runs x n_models rows, "
                             f"run-major), got batch_size={total!r}")
        robust = getattr(filter, "robust", None)
        if robust is not None and robust.threshold is not None:
            raise ValueError("filter must not gate (gate=None): a gated update has no likelihood to weigh the "
                             f"hypotheses by; got a gate at NIS > {robust.threshold:.4g}")
        cfg = getattr(filter, "config", None)
        adapts = {"weighting": getattr(robust, "weighting", None), "noise": getattr(cfg, "noise", None),
                  "adaptive": getattr(cfg, "adaptive", None)}
        if robust is not None and robust.vb:
            adapts["noise"] = "vb"
        adapts = {k: v for k, v in adapts.items() if v is not None}
        if adapts:
            raise ValueError(f"filter must have a fixed R and no adaptation (weighting=None, noise=None, "
                             f"adaptive=None): its likelihood must be the predictive density of the measurement, "
                             f"which {adapts} make depend on the measurement itself")
        self.filter = filter
        self._M = int(n_models)
        self._B = int(total) // self._M
        self.log_weights = self._log_prior(np.zeros(self._M) if log_prior is None else log_prior, self._B)

    def _log_prior(self, log_prior, runs: int) -> np.ndarray:
        """``log_prior`` ``(M,)`` or ``(runs, M)`` checked and normalised, as ``(runs, M)``."""
        lp = as_real("log_prior", log_prior)
        if lp.shape not in ((self._M,), (runs, self._M)):
            raise ValueError(f"log_prior must have shape ({self._M},) or ({runs}, {self._M}), got shape {lp.shape}")
        if np.isnan(lp).any() or (lp == np.inf).any() or not (lp > -np.inf).any(axis=-1).all():
            raise ValueError("log_prior must hold numbers < inf (-inf: a hypothesis ruled out), not NaN, with at "
                             f"least one finite entry per run; got log_prior={log_prior!r:.200}")
        return self._normalise(np.broadcast_to(lp, (runs, self._M)))

    @property
    def batch_size(self) -> int:
        """``B``, the number of runs."""
        return self._B

    @property
    def n_models(self) -> int:
        return self._M

    @property
    def weights(self) -> np.ndarray:
        """Posterior probabilities of the hypotheses ``(B, M)`` (NaN for a diverged run)."""
        return np.exp(self.log_weights)

    @property
    def diverged(self) -> np.ndarray:
        """``(B,)``: every hypothesis of the run diverged."""
        return np.isnan(self.log_weights).all(axis=1)

    @staticmethod
    def _normalise(lw: np.ndarray) -> np.ndarray:
        top = np.max(lw, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            lw = lw - (top + np.log(np.sum(np.exp(lw - top), axis=1, keepdims=True)))
        return np.where(np.isnan(lw).any(axis=1, keepdims=True) | np.isneginf(top), np.nan, lw)

    def reset_runs(self, runs, x0, P0, log_prior) -> None:
        """Restart ``runs`` (ints or a boolean mask over the ``B`` runs): their hypotheses' filters from ``x0``
        ``(r * M, n)`` and ``P0`` ``(r * M, n, n)`` (run-major, as the filter's rows) and their weights from
        ``log_prior`` ``(r, M)`` or ``(M,)`` (normalised here)."""
        runs = as_rows(runs, self._B)
        lp = self._log_prior(log_prior, runs.size)
        rows = (runs[:, None] * self._M + np.arange(self._M)).ravel()
        self.filter.reset_rows(rows, x0, P0)
        lw = np.array(self.log_weights)
        lw[runs] = lp
        self.log_weights = lw

    def _rows(self, a: np.ndarray) -> np.ndarray:
        return np.repeat(a, self._M, axis=0)

    def predict(self, u=None) -> None:
        """Predict every hypothesis with the runs' inputs ``u`` ``(B, m)`` (or ``(B,)`` for ``m = 1``, or None)."""
        self.filter.predict(None if u is None else self._rows(as_input(u, self._B, None)))

    def update(self, y) -> None:
        """Update every hypothesis with the runs' measurements ``y`` ``(B, p)`` (NaN: none) and reweigh."""
        y, skip = as_measurement(y, self._B, self.filter.dim_z)
        self.filter.update(self._rows(y))
        ll = np.asarray(self.filter.diagnostics.log_likelihood, dtype=np.float64).reshape(self._B, self._M)
        dead = np.isnan(ll)
        if skip is not None:  # no measurement: no likelihood, and nothing learnt
            ll = np.where(skip[:, None], 0.0, ll)
            dead &= ~skip[:, None]
        dead |= np.asarray(self.filter.diverged).reshape(self._B, self._M)  # a failed member, measured or not
        self.log_weights = self._normalise(np.where(dead, -np.inf, self.log_weights + ll))

    def step(self, y, u=None) -> None:
        """``predict(u)`` then ``update(y)``."""
        self.predict(u)
        self.update(y)

    def _moments(self):
        n = self.filter.dim_x
        w = np.nan_to_num(self.weights)[:, :, None]  # (a diverged run: weights NaN -> 0, then NaN below)
        xs = np.asarray(self.filter.x).reshape(self._B, self._M, n)
        xs = np.where(w > 0.0, xs, 0.0)  # a hypothesis of weight 0 (e.g. a diverged filter) adds nothing
        x = np.sum(w * xs, axis=1)
        return w, xs, x

    @property
    def x(self) -> np.ndarray:
        """The posterior mean ``sum_m mu_m x_m`` ``(B, n)``."""
        _, _, x = self._moments()
        return np.where(self.diverged[:, None], np.nan, x)

    @property
    def P(self) -> np.ndarray:
        """The covariance of the mixture ``sum_m mu_m (P_m + d_m d_m^T)``, ``d_m = x_m - x``, ``(B, n, n)``."""
        w, xs, x = self._moments()
        n = xs.shape[-1]
        Ps = np.asarray(self.filter.P).reshape(self._B, self._M, n, n)
        Ps = np.where(w[:, :, :, None] > 0.0, Ps, 0.0)
        d = xs - x[:, None, :]
        P = np.einsum("bm,bmij->bij", w[:, :, 0], Ps + d[:, :, :, None] * d[:, :, None, :])
        return np.where(self.diverged[:, None, None], np.nan, P)

    def mean_of(self, values) -> np.ndarray:
        """``sum_m mu_m values_m`` ``(B,)`` of a per-hypothesis quantity ``values`` ``(M,)`` or ``(B, M)`` (e.g. the
        posterior mean of the parameter on its grid)."""
        v = as_real("values", values)
        if v.shape not in ((self._M,), (self._B, self._M)):
            raise ValueError(f"values must have shape ({self._M},) or ({self._B}, {self._M}), got shape {v.shape}")
        return np.sum(self.weights * v, axis=1)
