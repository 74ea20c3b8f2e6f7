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

A controller is either a :class:`controllers.Controller` (``u = controller(states, t)`` in rad/s; it is fed
``info[feed]``: ``"estimate"`` — the env's own filter, the same filter for every controller — or ``"state"``)
or has ``uses_observations = True`` and ``act(obs) -> a`` (normalised), fed the env's observation.
"""

from __future__ import annotations

import math
import time

import numpy as np

__all__ = ["evaluate_controller", "fl_controller", "fl_feed", "compare", "evaluate_policy_vs_fl",
           "evaluation_block", "final_evaluation"]


def fl_controller(u_max: float = 0.5, **kwargs):
    """Feedback linearisation with its default gains (triple pole at -0.1) saturated at the env's ``u_max``."""
    from controllers import FeedbackLinearization

    return FeedbackLinearization(u_max=u_max, **kwargs)


def evaluate_controller(controller, *, n_runs: int = 1000, seed: int = 0, feed: str | None = None,
                        start_state=None, **env_kwargs) -> dict:
    """Run ``controller`` on ``n_runs`` envs (seeds ``seed .. seed + n_runs - 1``); return the metrics above.

    ``env_kwargs`` go to :class:`~needle_gym.vector_env.NeedleSteeringVectorEnv` (``scenario``, ``obs_mode``,
    ``filter``, ``u_max``, ...). ``feed`` defaults to ``"estimate"`` in estimate mode, else ``"state"``.
    ``start_state``: [x, beta, gamma] (or (n_runs, 3)) for every run, the reset option. A controller with
    ``uses_curvature = True`` is called with ``curvature=`` the env filter's ``k_hat`` (its nominal ``k`` where
    ``k_hat`` is not a finite number > 0), which needs ``estimate_curvature=True``.
    """
    from controllers import reset_controller

    from ..studies.rollout import curvature_invalid, refuse_episode_cut
    from ..vector_env import NeedleSteeringVectorEnv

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
        if uses_obs:
            a = np.asarray(controller.act(obs), dtype=np.float64).reshape(n)
        else:
            if uses_k:  # certainty equivalence; a k_hat that is not a finite number > 0: the nominal k
                k_hat = info["curvature_estimate"]
                k_hat = np.where(curvature_invalid(k_hat), cfg.scenario.kappa, k_hat)
                u = np.asarray(controller(info[feed], info["t"], curvature=k_hat), dtype=np.float64).reshape(n)
            else:
                u = np.asarray(controller(info[feed], info["t"]), dtype=np.float64).reshape(n)
            a = u / env.u_max
        a = np.clip(np.nan_to_num(a, nan=0.0), -1.0, 1.0)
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
    wall = time.perf_counter() - t0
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


def policy_env_kwargs(policy) -> dict:
    """The env settings a loaded :class:`controllers.policy.PolicyController` was trained with (reference kept;
    ``obs_mode``: the policy file's, :class:`controllers.policy_file.PolicyFile`)."""
    kw = dict(getattr(policy, "trained_env_kwargs", policy.env_kwargs))
    kw.setdefault("obs_mode", policy.obs_mode)
    kw.pop("reference", None) if kw.get("reference") == "regulate" else None
    return kw


def fl_feed(kw: dict) -> tuple[str, dict]:
    """What feeds FL in a policy's comparison, from the policy's env settings ``kw``: ``(obs_mode, env_kwargs)``:
    the same filter in estimate mode, the true state in state mode, the env's filter (estimate mode) for a
    measurement policy; the env settings are the policy's without ``obs_mode``."""
    mode = kw["obs_mode"] if kw["obs_mode"] != "measurement" else "estimate"
    return mode, {k: v for k, v in kw.items() if k != "obs_mode"}


def evaluate_policy_vs_fl(path: str, *, n_runs: int = 1000, seed: int = 0, start_state=None,
                          fl_kwargs: dict | None = None, **env_overrides) -> dict:
    """The saved policy at ``path`` and feedback linearisation (default gains, the policy's ``u_max``, fed the
    same filter in estimate mode, the true state in state mode) on the same ``n_runs`` seeds; also the ratio."""
    from controllers.policy import PolicyController

    pol = PolicyController.load(path)
    kw = {**policy_env_kwargs(pol), **env_overrides}
    res_p = evaluate_controller(pol, n_runs=n_runs, seed=seed, start_state=start_state, **kw)
    fl_mode, fl_kw = fl_feed(kw)
    res_f = evaluate_controller(fl_controller(kw.get("u_max", 0.5), **(fl_kwargs or {})), n_runs=n_runs, seed=seed,
                                start_state=start_state, obs_mode=fl_mode, **fl_kw)
    return dict(policy=res_p, fl=res_f, ratio_rmse=res_p["rmse_mm"] / res_f["rmse_mm"], env_kwargs=kw,
                fl_obs=fl_mode, fl_kwargs=dict(fl_kwargs or {}))


#: the metrics of each controller an evaluation block keeps
_BLOCK_METRICS = ("rmse_mm", "rmse_ci95_mm", "run_rmse_mean_mm", "run_rmse_ci95_mm", "terminated",
                  "final_abs_err_mm", "max_abs_u")


def evaluation_block(result: dict, *, command: str | None = None) -> dict:
    """The ``evaluation`` block of a policy file (:mod:`controllers.policy_file`) from a result of
    :func:`evaluate_policy_vs_fl`: the seeds (and whether they are all test seeds, ``needle_gym.seeds``), the env
    settings, what fed each controller, both metrics (pooled RMSE and per-run mean with 95 % intervals,
    terminations, ...), FL's gains (its defaults unless ``fl_kwargs`` were given), the RMSE ratio, the git commit
    of the evaluating code and ``command`` (what to run to write it again)."""
    from controllers import FeedbackLinearization
    from controllers.policy_file import git_commit

    from ..seeds import TEST_SEEDS

    p, f, kw = result["policy"], result["fl"], result["env_kwargs"]
    mode = kw["obs_mode"]
    feed = mode + (f" ({kw['filter']})" if mode == "estimate" and kw.get("filter") else "")
    first, last = p["seed"], p["seed"] + p["n_runs"] - 1
    fl = FeedbackLinearization(u_max=kw.get("u_max", 0.5), **result.get("fl_kwargs", {}))
    poles = None if fl.requested_poles is None else [[float(z.real), float(z.imag)] for z in fl.requested_poles]
    gains = dict(K=[float(k) for k in fl.K.ravel()], poles_re_im=poles, u_max=float(fl.u_max),
                 default=not result.get("fl_kwargs"))
    return dict(seeds=f"{first}..{last}", n_runs=p["n_runs"], test_seeds=first in TEST_SEEDS and last in TEST_SEEDS,
                scenario=kw.get("scenario", "paper-table3"), env_kwargs=dict(kw), policy_obs=feed,
                fl_obs=result["fl_obs"], fl_gains=gains,
                policy={k: p[k] for k in _BLOCK_METRICS}, fl={k: f[k] for k in _BLOCK_METRICS},
                ratio_rmse=result["ratio_rmse"], git_commit=git_commit(),
                **({"command": command} if command else {}))


def final_evaluation(out: str, *, n_runs: int = 1000, seed: int = 0) -> dict:
    """Evaluate ``out/model`` and ``out/best/model`` against FL on ``n_runs`` seeds; write ``out/final_eval.json``
    and each policy's ``evaluation`` block (:func:`evaluation_block`)."""
    import json
    import os

    from controllers.policy_file import policy_paths, write_evaluation

    res = {}
    for name, stem in (("final", os.path.join(out, "model")), ("best", os.path.join(out, "best", "model"))):
        if os.path.exists(policy_paths(stem)[0]):
            res[name] = evaluate_policy_vs_fl(stem, n_runs=n_runs, seed=seed)
            write_evaluation(stem, evaluation_block(res[name], command=f"final_evaluation({out!r})"))
    with open(os.path.join(out, "final_eval.json"), "w") as f:
        json.dump(res, f, indent=1, default=float)
    return res
