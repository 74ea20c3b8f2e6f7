"""The estimation study behind the paper's tables: every filter on the same closed-loop trajectories.

The needle is driven by the feedback-linearising controller on the TRUE state (so that every filter sees the
same trajectories and the same measurements — our reading; the paper does not say what drove the needle), and
each filter runs offline on the recorded measurements and inputs. The metric is the error of the filter's
estimate of x over steps 1..T (:mod:`needle_gym.studies.metrics`).
"""

from __future__ import annotations

import numpy as np

from needle_gym.studies.consistency import ConsistencyRecorder, consistency_summary
from needle_gym.studies.metrics import per_run_errors, summarize_runs
from needle_gym.studies.rollout import Rollout, filter_offline, rollout

__all__ = ["oracle_rollout", "estimation_cell"]


def oracle_rollout(scenario, n_runs: int, seed: int, progress: bool = False, drive: str = "fl",
                   **env_kwargs) -> Rollout:
    """The scenario under true-state feedback linearisation (default gains; ``drive="open-loop"``: u = 0),
    ``n_runs`` seeds from ``seed``."""
    from needle_gym.controllers import FeedbackLinearization, OpenLoop

    if drive not in ("fl", "open-loop"):
        raise ValueError(f"drive must be 'fl' or 'open-loop', got drive={drive!r}")
    ctrl = FeedbackLinearization() if drive == "fl" else OpenLoop(0.0)
    return rollout(ctrl, scenario=scenario, n_runs=n_runs, seed=seed, progress=progress, **env_kwargs)


def estimation_cell(ro: Rollout, filter_name: str, filter_options: dict | None = None, *, metrics=None,
                    **offline_kwargs):
    """Summary metrics of one filter on a rollout, and the estimate itself: ``(summary, estimate)``.

    ``summary`` has ``max``, ``mean_abs``, ``rmse`` and ``mse`` (mean over runs of the per-run mean squared
    error) of the x-estimation error, each with ``_lo``/``_hi`` 95 % bounds, and the failure counts (runs
    that left the safe region or whose filter diverged are excluded from the error metrics), then the
    consistency figures ``nees_mean``, ``nees_in_band``, ``nis_mean``, ``nis_in_band``
    (:func:`~needle_gym.studies.consistency.consistency_summary`). ``metrics(est, failed, k_hat) -> (per_run,
    extra)`` (``k_hat``: the curvature estimate ``(R, T+1)`` of a filter with a curvature state, else None)
    adds per-run metrics (summarised like the others) and plain values; ``offline_kwargs`` go to
    :func:`~needle_gym.studies.rollout.filter_offline`.
    """
    rec = ConsistencyRecorder(*ro.measurement.shape)
    out = filter_offline(ro, filter_name, filter_options, recorder=rec, **offline_kwargs)
    est, var, diverged = out[:3]
    k_hat = out[3] if len(out) > 3 else None  # with estimate_curvature: the curvature estimate (R, T+1)
    failed = diverged | ro.terminated
    err = est[:, 1:, 0] - ro.state[:, 1:, 0]
    err = np.where(failed[:, None], 0.0, err)
    per_run = per_run_errors(err)
    per_run["mse"] = per_run["rmse"] ** 2
    extra = {}
    if metrics is not None:
        more, extra = metrics(est, failed, k_hat)
        per_run.update(more)
    summary = summarize_runs(per_run, failed)
    summary.update(extra)
    summary["diverged"] = int(diverged.sum())
    summary.update(consistency_summary(rec.nees, rec.nis, dim_x=rec.dim_x, dim_z=rec.dim_z, ok=~failed, dt=ro.dt))
    return summary, est
