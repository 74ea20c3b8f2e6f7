"""What every batched filter of the package shares: its state, argument checks, failure marking and row resets.

:class:`BatchFilter` holds ``B`` filters of state dimension ``n`` and measurement dimension ``p`` on stacked
arrays: ``x (B, n)``, ``P (B, n, n)`` (the current estimate: the prior after ``predict``, the posterior after
``update``), their aliases ``x_prior, P_prior, x_post, P_post``, ``Q (n, n)``/``(B, n, n)``,
``R (p, p)``/``(B, p, p)`` and ``diverged (B,)``. A subclass implements ``predict(u)`` and ``update(y)`` and
calls :meth:`BatchFilter._set_diagnostics` at the end of ``update``; :meth:`BatchFilter.step` and
:meth:`BatchFilter.reset_rows` are common (a subclass with more per-row state extends
:meth:`BatchFilter._reset_state`).

The quantities of the last update live in one small dataclass, :class:`Diagnostics` (``filter.diagnostics``);
the FilterPy-style attributes ``K, y, S, log_likelihood`` read it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .config import ON_FAILURE
from .errors import CholeskyError, NonFiniteError
from .validation import as_covariance, as_input, as_real, as_rows, as_state, check_callable, reset_values

__all__ = ["BatchFilter", "Diagnostics", "gaussian_loglik"]

_LOG_2PI = math.log(2.0 * math.pi)


def gaussian_loglik(e: np.ndarray, S: np.ndarray, S_inv: np.ndarray | None) -> np.ndarray:
    """``log N(e; 0, S)`` per row for ``e (B, p)``, ``S (B, p, p)`` and its inverse ``S_inv`` (NaN where
    ``S`` is not positive definite or ``e`` is NaN; all NaN when ``S_inv`` is None: no update yet)."""
    if S_inv is None:
        return np.full(e.shape[0], np.nan)
    maha = np.einsum("bi,bij,bj->b", e, S_inv, e)
    sign, logdet = np.linalg.slogdet(S)
    logdet = np.where(sign > 0, logdet, np.nan)
    return -0.5 * (maha + logdet + e.shape[-1] * _LOG_2PI)


@dataclass(eq=False)
class Diagnostics:
    """What the last ``update`` computed, per batch row.

    Attributes
    ----------
    K : Kalman gain ``(B, n, p)`` (eq. 44).
    y : innovation ``e = y - y- (- r)`` ``(B, p)`` (NaN for rows that were not updated).
    S : innovation covariance ``P_yy`` ``(B, p, p)`` (eq. 41).
    adaptive_factor : the last adaptive factor ``alpha_k`` ``(B,)`` (eq. 49; 1 when off or not computed).
    residual_statistic : the last ``dV`` ``(B,)`` (eq. 48; 0 when not computed).
    S_inv : the inverse of ``S`` used for the gain ``(B, p, p)``, or None before the first update.
    log_likelihood : ``log N(y; 0, S)`` ``(B,)`` (computed when first read).
    nis : the predictive normalised innovation squared ``(B,)``: the innovation against the covariance predicted
        before the measurement, ``S0 = P_zz + R`` with the ``R`` going into the update and the ``P_zz`` of the
        prior as predicted (NaN for rows without a measurement), the statistic of the NIS test. Where ``S`` does
        not depend on the update's own residual it is ``e^T S^-1 e``, computed from ``y`` and ``S_inv`` when first
        read; with the robust update (:mod:`needle_gym.filters.robust`: before any weighting or VB step, given for the
        gated rows too), Sage-Husa (``S`` holds the ``R_k`` of this residual) or Yang's timing of the adaptive factor
        (before the inflation) it is given, and differs from ``e^T S^-1 e``.
    gated : ``(B,)`` bool, rows rejected by the NIS gate (None: no gate). weight : robust weight ``w`` ``(B,)``
        (None: no weighting).
    """

    K: np.ndarray
    y: np.ndarray
    S: np.ndarray
    adaptive_factor: np.ndarray
    residual_statistic: np.ndarray
    S_inv: np.ndarray | None = field(default=None, repr=False)
    gated: np.ndarray | None = None
    weight: np.ndarray | None = None
    nis_given: np.ndarray | None = field(default=None, repr=False)

    @cached_property
    def log_likelihood(self) -> np.ndarray:
        return gaussian_loglik(self.y, self.S, self.S_inv)

    @cached_property
    def nis(self) -> np.ndarray:
        if self.nis_given is not None:
            return self.nis_given
        if self.S_inv is None:
            return np.full(self.y.shape[0], np.nan)
        return np.einsum("bi,bij,bj->b", self.y, self.S_inv, self.y)

    @classmethod
    def of_one(cls, K, e: float, S: float, S_inv: float, factor, stat, nis=None, *,
               previous: Diagnostics) -> Diagnostics:
        """One filter with a scalar measurement, from floats (``K``: ``n`` of them; ``factor``/``stat`` None:
        not computed, the previous ones are kept; ``nis``: the predictive NIS where it differs from ``e^2 / S``)."""
        return cls(K=np.array(K, dtype=np.float64).reshape(1, -1, 1), y=np.array(e).reshape(1, 1),
                   S=np.array(S).reshape(1, 1, 1), S_inv=np.array(S_inv).reshape(1, 1, 1),
                   adaptive_factor=previous.adaptive_factor if factor is None else np.array([factor]),
                   residual_statistic=previous.residual_statistic if factor is None else np.array([stat]),
                   nis_given=None if nis is None else np.array([nis]))

    @classmethod
    def initial(cls, B: int, n: int, p: int) -> Diagnostics:
        """Before the first update: zero gain, NaN innovation and covariance."""
        return cls(K=np.zeros((B, n, p)), y=np.full((B, p), np.nan), S=np.full((B, p, p), np.nan),
                   adaptive_factor=np.ones(B), residual_statistic=np.zeros(B))


def _field(name: str, doc: str) -> property:
    """A read-only attribute of the filter that reads field ``name`` of its :class:`Diagnostics`."""
    return property(lambda self: getattr(self.diagnostics, name), doc=doc)


class BatchFilter:
    """Common state and methods of the batched filters (see the module docstring); not used on its own."""

    def _init_state(self, *, fx, hx, x0, P0, Q, R, on_failure: str) -> None:
        """Check and store the model, the initial estimate and the noise covariances (all batch rows)."""
        if on_failure not in ON_FAILURE:
            raise ValueError(f"on_failure must be one of {ON_FAILURE}, got on_failure={on_failure!r}")
        check_callable("fx", fx)
        check_callable("hx", hx)
        self.fx, self.hx = fx, hx
        self._mark = on_failure == "mark"
        x = as_state(x0)
        B, n = x.shape
        self._B, self._n = B, n
        self.P = as_covariance("P0", P0, B, n, batch="expand")
        self.Q = as_covariance("Q", Q, B, n)
        R_arr = as_real("R", R)
        if R_arr.ndim == 0:
            R_arr = R_arr.reshape(1, 1)
        if R_arr.ndim < 2:
            raise ValueError(f"R must have shape (p, p) or ({B}, p, p), got shape {R_arr.shape}")
        p = R_arr.shape[-1]
        self.R = as_covariance("R", R_arr, B, p, strict_diag=True)
        self._p = p
        self._m: int | None = None  # input dimension, fixed by the first predict with an input
        self.x = x
        self.x_prior, self.P_prior, self.x_post, self.P_post = x, self.P, x, self.P
        self.diverged = np.zeros(B, dtype=bool)
        self._any_diverged = False
        self._diagnostics = Diagnostics.initial(B, n, p)

    # ------------------------------------------------------------------------------------------ shape

    @property
    def batch_size(self) -> int:
        return self._B

    @property
    def dim_x(self) -> int:
        return self._n

    @property
    def dim_z(self) -> int:
        return self._p

    def _input(self, u) -> np.ndarray | None:
        """``u`` checked as ``(B, 1, m)`` (an axis for the points), or None; the first input fixes ``m``."""
        if u is None:
            return None
        u = as_input(u, self._B, self._m)
        self._m = u.shape[1]
        return u[:, None, :]

    # --------------------------------------------------------------------------------------- failures

    def _fail(self, bad: np.ndarray, step: str, what: str, *, cholesky: bool = False,
              hint: str | None = None) -> None:
        """Rows ``bad`` failed in ``step``: raise :class:`CholeskyError` (``cholesky``) or
        :class:`NonFiniteError`, or with ``on_failure="mark"`` mark them in ``diverged``."""
        rows = np.flatnonzero(bad)
        if rows.size == 0:
            return
        if not self._mark:
            self._before_raise()
            if cholesky:
                raise CholeskyError(step=step, rows=rows, what=what, hint=hint)
            raise NonFiniteError(step=step, rows=rows, what=what)
        self.diverged = self.diverged | bad
        self._any_diverged = True

    @staticmethod
    def _nonfinite_rows(*arrays: np.ndarray) -> np.ndarray | None:
        """Rows with NaN/inf in any of the ``(B, ...)`` arrays, or None: a quick test first (a sum is finite when
        every term is, barring overflow of the sum itself, which only sends it to the exact test)."""
        for a in arrays:
            if not math.isfinite(sum(a.ravel().tolist()) if a.size <= 32 else float(a.sum())):
                break
        else:
            return None
        bad = np.zeros(arrays[0].shape[0], dtype=bool)
        for a in arrays:
            bad |= ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
        return bad

    def _fail_update(self, x: np.ndarray, P: np.ndarray, skip: np.ndarray | None) -> np.ndarray | None:
        """The posterior ``x, P`` of an update checked for NaN/inf in the rows not in ``skip``: raise
        :class:`NonFiniteError`, or mark those rows diverged; returns ``skip`` with them added."""
        bad = self._nonfinite_rows(x, P)
        if bad is None:
            return skip
        if skip is not None:
            bad &= ~skip
        if not bad.any():
            return skip
        self._fail(bad, "update", "updated state x or covariance P")
        return bad if skip is None else (skip | bad)

    def _factorisation_failed(self, bad: np.ndarray, step: str, what: str, M: np.ndarray) -> None:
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

    def _before_raise(self) -> None:
        """A step is about to raise: the VB statistics it changed are restored (the filter stays as it was)."""
        rob = getattr(self, "_robust", None)
        if rob is not None and rob.vb:
            rob.undo()

    def _skip_diverged(self, skip: np.ndarray | None) -> np.ndarray | None:
        """``skip`` (rows not to update, or None) with the diverged rows added."""
        if not self._any_diverged:
            return skip
        return self.diverged.copy() if skip is None else (skip | self.diverged)

    # ---------------------------------------------------------------------------------------- the steps

    def predict(self, u=None) -> None:  # pragma: no cover - implemented by the subclasses
        raise NotImplementedError

    def update(self, y) -> None:  # pragma: no cover - implemented by the subclasses
        raise NotImplementedError

    def step(self, y, u=None) -> None:
        """``predict(u)`` then ``update(y)``."""
        self.predict(u)
        self.update(y)

    def reset_rows(self, rows, x0, P0) -> None:
        """Restart batch ``rows`` (an int, ints, or a boolean mask) from ``x0`` ``(n,)``/``(r, n)`` and ``P0``
        ``(n, n)``/``(r, n, n)``: their estimate, the ``diverged`` mark and any further per-row state of the
        filter (for the sigma-point filter: ``R = R_0``, the Sage-Husa counter, ``r = 0``, the pending adaptive
        factor). Call it between steps (after ``update``); the other rows are untouched. New arrays are made
        (arrays handed out before are not modified)."""
        rows = as_rows(rows, self._B)
        if rows.size == 0:
            return
        x0, P0 = reset_values(rows, x0, P0, self._n)
        x = np.array(self.x)
        P = np.array(self.P)
        x[rows] = x0
        P[rows] = P0
        self.x = self.x_prior = self.x_post = x
        self.P = self.P_prior = self.P_post = P
        if self._any_diverged:
            self.diverged = np.array(self.diverged)
            self.diverged[rows] = False
            self._any_diverged = bool(self.diverged.any())
        self._reset_state(rows)

    def _reset_state(self, rows: np.ndarray) -> None:
        """Further per-row state of a subclass to restart in :meth:`reset_rows` (none here)."""

    # ------------------------------------------------------------------------------------- diagnostics

    def _set_diagnostics(self, d: Diagnostics) -> None:
        self._diagnostics = d

    @property
    def diagnostics(self) -> Diagnostics:
        """The :class:`Diagnostics` of the last update."""
        return self._diagnostics

    robust = property(lambda self: getattr(self, "_robust", None), doc="The :class:`~.robust.RobustUpdate` "
                      "of the filter (its VB statistics ``alpha, beta`` ``(B, p)``, the gate ``threshold``), or None.")

    K = _field("K", "Kalman gain of the last update ``(B, n, p)``.")
    y = _field("y", "Innovation of the last update ``(B, p)`` (NaN for skipped rows).")
    S = _field("S", "Innovation covariance of the last update ``(B, p, p)``.")
    nis = _field("nis", "Normalised innovation squared of the last update per row ``(B,)`` (NaN for skipped rows).")
    log_likelihood = _field("log_likelihood", "``log N(e; 0, S)`` of the last innovation per row ``(B,)`` (NaN for "
                            "skipped rows).")
    adaptive_factor = _field("adaptive_factor", "The last adaptive factor ``alpha_k`` per row ``(B,)`` (1 when off "
                             "or not computed).")
    residual_statistic = _field("residual_statistic", "The last ``dV = sqrt(V^T V / tr(Sigma_V))`` per row ``(B,)`` "
                                "(eq. 18/48; 0 when not computed).")
