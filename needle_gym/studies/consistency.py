"""Filter consistency: NEES and NIS against their chi-square 95 % bands (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, Wiley 2001, sec. 5.4).

Per run i and control step k (the filter's posterior after the update at step k):

* NEES ``eps_k = e_k^T P_k^-1 e_k`` with ``e_k = s_k - x_hat_k`` the error of the filter state (``n`` dof: the
  reduced state ``[x, beta, gamma]``, n = 3; a filter with a curvature state ``[x, beta, gamma, log k']``,
  n = 4, is compared with the log of the plant's true curvature over the step that led to k);
* NIS ``nu_k = y_k^T S_k^-1 y_k`` with the innovation ``y_k`` and its covariance ``S_k`` as predicted before the
  frame (``p = 1`` dof; NaN on a dropped frame: no update, no NIS): the filter's ``Diagnostics.nis``. Where the
  filter adapts ``S`` to the frame itself (Sage-Husa's ``R_k``, VB, robust weights, Yang's timing of the adaptive
  factor) that is the covariance before the adaptation, and a frame the NIS gate rejects counts too: every
  filter is scored on the same frames.

If the filter is consistent, ``N * mean_i eps_k`` over N runs is chi-square with ``N n`` dof, so the N-run
average lies in ``[chi2.ppf(0.025, N n) / N, chi2.ppf(0.975, N n) / N]`` at 95 % of the steps (the two-sided
95 % band; likewise NIS with ``N p`` dof, N the runs with a frame at that step). Per cell we report the
time-averaged N-run mean of NEES and NIS (consistent: ``n`` and ``p``) and the fraction of steps whose N-run
average lies inside its band. Steps: ``t >= BURN_IN`` (5 s = 100 steps; the second half of a shorter
episode): the start state is known exactly
(``start_std = 0``, error 0 at t = 0) while the prior ``P0`` is a design choice, so the first seconds measure
how fast the filter forgets its prior, not whether it is consistent. Runs that failed (left the safe region
or diverged) are left out, as in every other metric (:mod:`needle_gym.studies.metrics`).

:class:`ConsistencyRecorder` keeps one NEES and one NIS per run and step (``(R, T+1)`` each: two numbers per
step, never the ``(T, R, n, n)`` covariances), so that runs that fail later can be left out afterwards.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

__all__ = ["BURN_IN", "mahalanobis", "filter_truth", "ConsistencyRecorder", "chi2_band", "run_average",
           "consistency_summary", "CONSISTENCY_KEYS", "CONSISTENCY_HEADS", "CONSISTENCY_NOTE"]

#: s: the steps before it are left out of the consistency figures (see the module docstring).
BURN_IN = 5.0
#: the keys :func:`consistency_summary` adds to a cell's summary.
CONSISTENCY_KEYS = ("nees_mean", "nees_in_band", "nis_mean", "nis_in_band")
#: headers of the consistency columns, and what they mean (under each table)
CONSISTENCY_HEADS = ["NEES", "NEES in 95% band", "NIS", "NIS in 95% band"]
CONSISTENCY_NOTE = (f"NEES / NIS: the time average over t >= {BURN_IN:g} s (burn-in) of the N-run mean "
                    "(consistent: the filter's state dimension n, 3, or 4 with a curvature state; NIS 1); "
                    "'in 95% band': the fraction of those steps whose N-run mean lies inside its chi-square 95 % "
                    "band (consistent: about 0.95); NIS against the innovation covariance predicted before the "
                    "frame, gated frames included (needle_gym.studies.consistency).")


def mahalanobis(e: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``e_b^T P_b^-1 e_b`` per row for ``e (B, n)`` and symmetric ``P (B, n, n)`` (its lower triangle is read).

    An LDL^T factorisation ``P = L D L^T`` written out on ``(B,)`` columns, ``e^T P^-1 e = sum_j z_j^2 / D_j``
    with ``L z = e`` (no square roots; about a third of the cost of ``np.linalg.solve`` for the small n of a
    filter); NaN where ``P`` is not positive definite (some ``D_j <= 0``) or ``e`` is not finite."""
    e = np.asarray(e, dtype=np.float64)
    P = np.asarray(P, dtype=np.float64)
    if e.ndim != 2 or P.shape != e.shape + (e.shape[1],):
        raise ValueError(f"e must be (B, n) and P (B, n, n), got e {e.shape} and P {P.shape}")
    n = e.shape[1]
    L: list[list] = [[None] * n for _ in range(n)]  # L[i][m], m < i
    LD: list[list] = [[None] * n for _ in range(n)]  # L[i][m] * D[m]
    D: list = [None] * n
    z: list = [None] * n
    out = None
    for j in range(n):
        d = P[:, j, j]
        for m in range(j):
            d = d - L[j][m] * LD[j][m]
        D[j] = d = np.where(d > 0, d, np.nan)
        for i in range(j + 1, n):
            c = P[:, i, j]
            for m in range(j):
                c = c - L[i][m] * LD[j][m]
            LD[i][j] = c
            L[i][j] = c / d
        zj = e[:, j]
        for m in range(j):
            zj = zj - L[j][m] * z[m]
        z[j] = zj
        term = zj * zj / d
        out = term if out is None else out + term
    return out


def filter_truth(state: np.ndarray, curvature: np.ndarray, n: int) -> np.ndarray:
    """The true value of an ``n``-dimensional filter state: ``state (B, 3)`` for n = 3, plus
    ``log(curvature)`` (true k', 1/mm, ``(B,)``) as the 4th component for n = 4."""
    if n == 3:
        return state
    if n == 4:
        return np.concatenate([state, np.log(np.asarray(curvature, dtype=np.float64))[:, None]], axis=1)
    raise ValueError(f"filter state dimension must be 3 ([x, beta, gamma]) or 4 (+ log k'), got n={n}")


class ConsistencyRecorder:
    """Per-run NEES and NIS of a filter over an episode: ``nees``, ``nis`` ``(runs, steps)`` (NaN until
    recorded, and where undefined; views of step-major arrays, so that recording a step writes contiguous
    memory); ``dim_x``, ``dim_z`` their dof, set by the first record."""

    def __init__(self, runs: int, steps: int):
        self._nees = np.full((steps, runs), np.nan)
        self._nis = np.full((steps, runs), np.nan)
        self.dim_x: int | None = None
        self.dim_z: int | None = None

    @property
    def nees(self) -> np.ndarray:
        return self._nees.T

    @property
    def nis(self) -> np.ndarray:
        return self._nis.T

    def record(self, k: int, truth: np.ndarray, x: np.ndarray, P: np.ndarray, y=None, S=None, nis=None) -> None:
        """Step ``k``: truth and estimate ``(B, n)``, ``P (B, n, n)``, innovation ``y (B, p)`` and ``S (B, p, p)``
        (None: no NIS); ``nis (B,)``, if given, is the NIS itself (the filter's predictive NIS, which differs
        from ``y^T S^-1 y`` where ``S`` adapted to this very innovation; ``y`` then gives only its dof)."""
        self.dim_x = x.shape[1]
        self._nees[k] = mahalanobis(truth - x, P)
        if nis is not None and y is not None:
            self.dim_z = np.shape(y)[1]
            self._nis[k] = nis
        elif y is not None and S is not None:
            y = np.asarray(y, dtype=np.float64)
            self.dim_z = y.shape[1]
            if self.dim_z == 1:
                s = np.asarray(S, dtype=np.float64)[:, 0, 0]
                with np.errstate(invalid="ignore", divide="ignore"):
                    self._nis[k] = np.where(s > 0, y[:, 0] * y[:, 0] / s, np.nan)
            else:
                self._nis[k] = mahalanobis(y, S)

    def record_estimator(self, k: int, state: np.ndarray, curvature: np.ndarray, estimator) -> None:
        """Step ``k`` of an :class:`~needle_gym.estimation.estimator.EnvEstimator`: its filter's full state ``x``, ``P``
        (with a curvature state all 4 dof, not the reduced view) and ``diagnostics.y``/``.S`` of the last update,
        against the plant's ``state (B, 3)`` and true ``curvature (B,)``."""
        f = estimator.filter
        x, P = f.x, f.P
        d = getattr(f, "diagnostics", None)
        y, S = (d.y, d.S) if d is not None else (None, None)
        nis = getattr(d, "nis", None)  # the predictive NIS (filters' Diagnostics), where the filter has it
        self.record(k, filter_truth(state, curvature, x.shape[1]), x, P, y, S, nis)


def chi2_band(n_runs, dof: int, level: float = 0.95):
    """``(low, high)`` of the ``level`` two-sided band of the average of ``n_runs`` chi-square(``dof``) values
    (``n_runs`` an int or an array; NaN where it is 0)."""
    N = np.asarray(n_runs, dtype=np.float64)
    a = (1.0 - level) / 2.0
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(N > 0, stats.chi2.ppf(a, N * dof) / N, np.nan)
        hi = np.where(N > 0, stats.chi2.ppf(1.0 - a, N * dof) / N, np.nan)
    return lo, hi


def run_average(values: np.ndarray, ok: np.ndarray | None = None):
    """``(mean (T,), count (T,))``: the average over the runs ``ok`` of ``values (R, T)`` at each step,
    skipping NaN (mean NaN where no run has a value)."""
    v = np.asarray(values, dtype=np.float64)
    if ok is not None:
        v = v[np.asarray(ok, dtype=bool)]
    have = np.isfinite(v)
    count = have.sum(axis=0)
    total = np.where(have, v, 0.0).sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, total / np.maximum(count, 1), np.nan), count


def _summary(values, ok, dof, steps) -> tuple[float, float]:
    mean, count = run_average(values[:, steps], ok)
    have = count > 0
    if dof is None or not have.any():
        return math.nan, math.nan
    lo, hi = chi2_band(count[have], dof)
    m = mean[have]
    return float(m.mean()), float(np.mean((m >= lo) & (m <= hi)))


def consistency_summary(nees: np.ndarray, nis: np.ndarray, *, dim_x: int | None, dim_z: int | None,
                        ok: np.ndarray, dt: float, burn_in: float = BURN_IN) -> dict[str, float]:
    """``nees_mean``, ``nees_in_band``, ``nis_mean``, ``nis_in_band`` of per-run ``nees``/``nis (R, T+1)``
    over the runs ``ok (R,)`` and the steps ``k >= 1`` with ``k dt >= burn_in`` (the second half of an episode
    shorter than ``2 burn_in``: smoke runs; NaN where no run has a value)."""
    T1 = nees.shape[1]
    first = min(int(math.ceil(burn_in / dt - 1e-9)), T1 // 2)
    steps = np.arange(max(1, first), T1)
    out = {}
    out["nees_mean"], out["nees_in_band"] = _summary(nees, ok, dim_x, steps)
    out["nis_mean"], out["nis_in_band"] = _summary(nis, ok, dim_z, steps)
    return out
