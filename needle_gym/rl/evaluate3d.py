"""A saved policy on the 3-D task (``NeedleTarget3D-v0``): N seeded runs of the native batch, the study's metrics.

:func:`evaluate_policy3d` runs the policy (a :class:`~needle_gym.controllers.policy.PolicyController`, a path or
a shipped name) on :class:`~needle_gym.target3d.vector.NeedleTarget3DVectorEnv` with the env settings it was
trained with (its filter, observation mode; the scenario its own unless given), run i on seed ``seed + i``, each
to the end of its first episode, as :func:`needle_gym.studies.target3d.run_cell` runs the model-based rows: success
rate (with a 95 % interval), obstacle hits, exits from the workspace, the mean targeting error of the runs that
reached the target's depth (with its 95 % interval) and the policy's wall time per decision (the batch's call time
over its live envs, the study's amortised figure). Default seeds: the study's test seeds 2000-2999
(:data:`needle_gym.studies.target3d.DEFAULT_SEED`).
"""

from __future__ import annotations

import math
import time

import numpy as np

from needle_gym.studies.target3d import DEFAULT_SEED

__all__ = ["evaluate_policy3d", "outcome_key", "METRICS3D"]

#: the metrics of a run set that records and tables keep
METRICS3D = ("runs", "seed", "success_rate", "success_ci95", "obstacle_hits", "out_of_workspace",
             "targeting_error_mean_mm", "targeting_error_ci95_mm", "targeting_error_p95_mm", "decision_ms", "reached")


def outcome_key(m: dict) -> tuple:
    """What "better" means between two evaluations (lower is better): the failure rate, then the obstacle hits,
    then the mean targeting error (NaN: none reached, last)."""
    err = m["targeting_error_mean_mm"]
    return (1.0 - m["success_rate"], m["obstacle_hits"], err if math.isfinite(err) else math.inf)


def _policy(policy):
    from needle_gym.controllers.policy import PolicyController

    if isinstance(policy, PolicyController):
        return policy
    return PolicyController.load(policy)


def evaluate_policy3d(policy, *, n_runs: int = 1000, seed: int = DEFAULT_SEED, scenario=None,
                      **env_overrides) -> dict:
    """The metrics (:data:`METRICS3D`) of ``policy`` on ``n_runs`` runs from ``seed`` (module docstring);
    ``scenario``: another scenario than the policy's own; ``env_overrides``: other env settings (``max_time``)."""
    from needle_gym.rl.config import TARGET3D_ID
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or n_runs < 1:
        raise ValueError(f"n_runs must be an integer >= 1, got n_runs={n_runs!r}")
    pol = _policy(policy)
    if pol.env_id != TARGET3D_ID:
        raise ValueError(f"evaluate_policy3d takes a policy of env_id={TARGET3D_ID!r}, got env_id={pol.env_id!r}")
    kw = {**pol.trained_env_kwargs, **env_overrides}
    if scenario is not None:
        kw["scenario"] = scenario
    env = NeedleTarget3DVectorEnv(n_runs, **kw)
    obs, info = env.reset(seed=seed)
    pol.reset(n_runs)
    done = np.zeros(n_runs, dtype=bool)
    out = {k: np.zeros(n_runs, dtype=bool) for k in ("success", "obstacle_hit", "out_of_workspace")}
    err = np.full(n_runs, math.nan)
    decide, calls = 0.0, 0
    while not done.all():
        t0 = time.perf_counter()
        a = pol.act(obs)
        decide += time.perf_counter() - t0
        calls += int((~done).sum())
        obs, _, term, trunc, info = env.step(a)
        fin = (term | trunc) & ~done
        for k in out:
            out[k][fin] = info[k][fin]
        err[fin] = info["targeting_error"][fin]
        done |= term | trunc
    env.close()
    p = float(out["success"].mean())
    reached = err[np.isfinite(err)]
    sd = float(reached.std(ddof=1)) if reached.size > 1 else math.nan
    return dict(runs=n_runs, seed=seed, success_rate=p, success_ci95=1.96 * math.sqrt(p * (1 - p) / n_runs),
                obstacle_hits=int(out["obstacle_hit"].sum()), out_of_workspace=int(out["out_of_workspace"].sum()),
                targeting_error_mean_mm=float(reached.mean()) if reached.size else math.nan,
                targeting_error_ci95_mm=1.96 * sd / math.sqrt(reached.size) if reached.size > 1 else math.nan,
                targeting_error_p95_mm=float(np.percentile(reached, 95)) if reached.size else math.nan,
                decision_ms=1e3 * decide / max(calls, 1), reached=int(reached.size))
