"""Closed-loop evaluation of controllers on the native vector env: tracking RMSE over N seeded runs.

Every controller runs on the same N envs (env i reset with seed ``seed + i``, so the same curvature offsets
and noise draws), for one full episode each. Metrics (``x_ref`` the reference, e = x - x_ref in mm):

* ``rmse_mm``: sqrt(mean over all periods of all runs of e^2) — the pooled tracking RMSE;
* ``rmse_ci95_mm``: the half-width of its 95 % interval over runs (delta method: the runs' mean squares are
  i.i.d., their mean has standard error sd / sqrt(N), and d sqrt(m) = dm / (2 sqrt(m)));
* ``run_rmse_mean_mm`` and ``run_rmse_ci95_mm``: the mean over runs of each run's RMSE and its 95 % interval
  (normal approximation, 1.96 standard errors);
* a run that terminates (|x| > x_limit or an angle beyond the limit) is charged e = x_limit for each of its
  remaining periods (the env's convention for the reward); ``terminated`` counts such runs;
* ``final_abs_err_mm``: mean |e| over the last 10 s (the whole episode if shorter), ``max_abs_u``: the
  largest |u| applied (rad/s).

A controller is either a :class:`needle_gym.controllers.Controller` (``u = controller(states, t)`` in rad/s; it is fed
``info[feed]``: ``"estimate"`` — the env's own filter, the same filter for every controller — or ``"state"``)
or has ``uses_observations = True`` and ``act(obs) -> a`` (normalised), fed the env's observation.
"""

from __future__ import annotations

import math
import time

import numpy as np

from needle_gym.studies.rollout import curvature_invalid, refuse_episode_cut

__all__ = ["evaluate_controller", "fl_controller", "compare"]


def fl_controller(u_max: float = 0.5, **kwargs):
    """Feedback linearisation with its default gains (triple pole at -0.1) saturated at the env's ``u_max``."""
    from needle_gym.controllers import FeedbackLinearization

    return FeedbackLinearization(u_max=u_max, **kwargs)


def evaluate_controller(controller, *, n_runs: int = 1000, seed: int = 0, feed: str | None = None,
                        start_state=None, **env_kwargs) -> dict:
    """Run ``controller`` on ``n_runs`` envs (seeds ``seed`` to ``seed + n_runs - 1``); return the metrics above.

    ``env_kwargs`` go to :class:`~needle_gym.envs.vector.NeedleSteeringVectorEnv` (``scenario``, ``obs_mode``,
    ``filter``, ``u_max``, ...). ``feed`` defaults to ``"estimate"`` in estimate mode, else ``"state"``.
    ``start_state``: [x, beta, gamma] (or (n_runs, 3)) for every run, the reset option. A controller with
    ``uses_curvature = True`` is called with ``curvature=`` the env filter's ``k_hat`` (its nominal ``k`` where
    ``k_hat`` is not a finite number > 0), which needs ``estimate_curvature=True``.
    """
    from needle_gym.controllers import reset_controller
    from needle_gym.envs.vector import NeedleSteeringVectorEnv
    refuse_episode_cut("evaluate_controller", env_kwargs)
    env = NeedleSteeringVectorEnv(n_runs, **env_kwargs)
    cfg = env.config
    feed = feed or ("estimate" if env.obs_mode == "estimate" else "state")
    opts = None if start_state is None else {"start_state": start_state}
    obs, info = env.reset(seed=seed, options=opts)
    reset_controller(controller, n_runs)
    uses_obs = bool(getattr(controller, "uses_observations", False))
    uses_k = bool(getattr(controller, "uses_curvature", False)) and not uses_obs
    if uses_k and not (env.obs_mode == "estimate" and env.estimator.estimate_curvature):
        raise ValueError("a controller with uses_curvature=True needs the env's filter to estimate the curvature: "
                         "obs_mode='estimate' with estimate_curvature=True")
    n, T = n_runs, cfg.max_steps
    sq = np.zeros(n)
    alive = np.ones(n, dtype=bool)
    last_window = min(int(round(10.0 / cfg.dt)), T)  # the last 10 s, or the whole of a shorter episode
    final_abs = np.zeros(n)
    max_u = 0.0
    t0 = time.perf_counter()
    for step in range(T):
        a = _action(controller, obs, info, feed, uses_obs, uses_k, cfg.scenario.kappa, env.u_max, n)
        max_u = max(max_u, float(np.max(np.abs(a[alive]))) * env.u_max if alive.any() else 0.0)
        obs, _, term, trunc, info = env.step(a.astype(np.float32)[:, None])
        e = info["state"][:, 0] - info["x_ref"]
        sq[alive] += (e * e)[alive]
        if step >= T - last_window:
            final_abs[alive] += np.abs(e)[alive] / last_window
        ended = term & alive
        if ended.any():
            left = T - (step + 1)
            sq[ended] += left * cfg.x_limit**2
            final_abs[ended] = cfg.x_limit
            alive &= ~ended
    return _metrics(sq, alive, final_abs, max_u, n, T, seed, time.perf_counter() - t0)


def _action(controller, obs, info, feed, uses_obs: bool, uses_k: bool, nominal: float, u_max: float, n: int):
    """The normalised action of every run (NaN -> 0, clipped to [-1, 1]); certainty equivalence for a
    ``uses_curvature`` controller, a ``k_hat`` that is not a finite number > 0 replaced by the nominal ``k``."""
    if uses_obs:
        a = np.asarray(controller.act(obs), dtype=np.float64).reshape(n)
    else:
        if uses_k:
            k_hat = info["curvature_estimate"]
            k_hat = np.where(curvature_invalid(k_hat), nominal, k_hat)
            u = np.asarray(controller(info[feed], info["t"], curvature=k_hat), dtype=np.float64).reshape(n)
        else:
            u = np.asarray(controller(info[feed], info["t"]), dtype=np.float64).reshape(n)
        a = u / u_max
    return np.clip(np.nan_to_num(a, nan=0.0), -1.0, 1.0)


def _metrics(sq, alive, final_abs, max_u: float, n: int, T: int, seed: int, wall: float) -> dict:
    """The metrics of the module docstring from each run's summed squared error ``sq`` and final ``|e|``."""
    run_rmse = np.sqrt(sq / T)
    rmse = math.sqrt(sq.sum() / (n * T))
    return dict(
        n_runs=n, seed=seed, steps=T, rmse_mm=float(rmse),
        rmse_ci95_mm=float(1.96 * np.std(sq / T, ddof=1) / math.sqrt(n) / (2 * rmse)) if n > 1 and rmse > 0
        else float("nan"),
        run_rmse_mean_mm=float(run_rmse.mean()),
        run_rmse_ci95_mm=float(1.96 * run_rmse.std(ddof=1) / math.sqrt(n)) if n > 1 else float("nan"),
        terminated=int((~alive).sum()), final_abs_err_mm=float(final_abs.mean()), max_abs_u=max_u,
        wall_s=round(wall, 2),
    )


def compare(controllers: dict, **kwargs) -> dict:
    """``{name: evaluate_controller(c, **kwargs)}`` for several controllers on the same seeds."""
    return {name: evaluate_controller(c, **kwargs) for name, c in controllers.items()}
