"""Metrics of a Monte Carlo study, per run and summarised over runs with 95 % confidence intervals.

Definitions (every table of the project uses these; ``e_k`` is the error at control step k):

* estimation error of x: ``e_k = x_hat_k - x_k`` (the filter's posterior after the update at step k, against
  the true tip offset), over steps ``k = 1 .. T`` of runs that did not fail; per run: **max** ``max |e_k|``,
  **mean absolute** ``mean |e_k|``, **RMSE** ``sqrt(mean e_k^2)``;
* tracking error: ``e_k = x_k - x_ref_k`` over ``k = 1 .. T``; per run: **RMSE**, **final** ``|e_T|``,
  **settling time** — the first time after which ``|e_k|`` stays within ``band`` mm (``inf`` if never);
* control effort: per run the RMS rotation speed ``sqrt(mean u_k^2)`` (rad/s);
* failure: a run fails if it leaves the safe region (terminated) or its filter failed at some step (a row it
  marked diverged, e.g. on a Cholesky failure, an estimate that is not finite, or a curvature estimate that is
  not a finite number > 0); the **failure rate** is the fraction of runs that fail.

Over runs: the mean of the per-run values with a Student-t 95 % interval (``mean +/- t_{0.975, n-1} s/sqrt(n)``);
rates with a Wilson 95 % interval. A settling time of ``inf`` makes the mean ``inf``; the median is also given.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import stats

__all__ = ["per_run_errors", "settling_time", "mean_ci", "wilson_ci", "summarize_runs"]


def per_run_errors(err: np.ndarray) -> dict[str, np.ndarray]:
    """``{"max", "mean_abs", "rmse"}`` per run of an error array ``(runs, steps)``."""
    err = np.asarray(err, dtype=np.float64)
    if err.ndim != 2:
        raise ValueError(f"err must have shape (runs, steps), got {err.shape}")
    a = np.abs(err)
    return {"max": a.max(axis=1), "mean_abs": a.mean(axis=1), "rmse": np.sqrt(np.mean(err * err, axis=1))}


def settling_time(err: np.ndarray, dt: float, band: float) -> np.ndarray:
    """Per run, the first time ``t_k = k dt`` (step index k = 1..T of ``err[:, k-1]``) after which ``|e|`` stays
    ``<= band``; 0 if it always does, ``inf`` if the last step is outside."""
    outside = np.abs(np.asarray(err, dtype=np.float64)) > band
    steps = outside.shape[1]
    last_out = np.where(outside.any(axis=1), steps - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    t = (last_out + 1).astype(np.float64) * dt
    t[last_out == steps - 1] = np.inf
    return t


def mean_ci(values: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, low, high)`` of ``values`` with a Student-t interval; NaNs in ``values`` are an error."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    if np.isnan(v).any():
        raise ValueError("values contain NaN: drop failed runs before summarising")
    m = float(v.mean())
    if v.size < 2 or not np.isfinite(m):
        return (m, math.nan, math.nan)
    half = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return (m, m - half, m + half)


def wilson_ci(successes: int, n: int, level: float = 0.95) -> tuple[float, float, float]:
    """``(rate, low, high)`` of a proportion with the Wilson score interval."""
    if n == 0:
        return (math.nan, math.nan, math.nan)
    z = float(stats.norm.ppf(0.5 + level / 2))
    p = successes / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (p, max(0.0, centre - half), min(1.0, centre + half))


def summarize_runs(per_run: dict[str, np.ndarray], failed: np.ndarray) -> dict[str, float]:
    """Flatten per-run metrics of the runs that did not fail into ``name``, ``name_lo``, ``name_hi`` (and
    ``name_median``), plus ``failure_rate`` (with its interval) and ``runs``."""
    failed = np.asarray(failed, dtype=bool)
    ok = ~failed
    out: dict[str, float] = {"runs": int(failed.size), "failed": int(failed.sum())}
    rate, lo, hi = wilson_ci(int(failed.sum()), failed.size)
    out.update(failure_rate=rate, failure_rate_lo=lo, failure_rate_hi=hi)
    for name, values in per_run.items():
        v = np.asarray(values, dtype=np.float64)[ok]
        m, lo, hi = mean_ci(v)
        out[name], out[name + "_lo"], out[name + "_hi"] = m, lo, hi
        out[name + "_median"] = float(np.median(v)) if v.size else math.nan
    return out
