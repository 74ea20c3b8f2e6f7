"""A saved policy's evaluation against feedback linearisation in its own setting, and the record of it.

The closed-loop evaluation itself (any controller, N seeded runs of the native vector env, its metrics):
:func:`needle_gym.studies.evaluate.evaluate_controller`.
"""

from __future__ import annotations

from needle_gym.studies.evaluate import evaluate_controller, fl_controller

__all__ = ["policy_env_kwargs", "fl_feed", "evaluate_policy_vs_fl", "evaluation_block", "final_evaluation"]


def policy_env_kwargs(policy) -> dict:
    """The env settings a loaded :class:`needle_gym.controllers.policy.PolicyController` was trained with
    (reference kept; ``obs_mode``: the policy file's, :class:`needle_gym.controllers.policy_file.PolicyFile`)."""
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
    from needle_gym.controllers.policy import PolicyController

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
    """The ``evaluation`` block of a policy file (:mod:`needle_gym.controllers.policy_file`) from a result of
    :func:`evaluate_policy_vs_fl`: the seeds (and whether they are all test seeds, ``needle_gym.seeds``), the env
    settings, what fed each controller, both metrics (pooled RMSE and per-run mean with 95 % intervals,
    terminations, ...), FL's gains (its defaults unless ``fl_kwargs`` were given), the RMSE ratio, the git commit
    of the evaluating code and ``command`` (what to run to write it again)."""
    from needle_gym.controllers import FeedbackLinearization
    from needle_gym.controllers.policy_file import git_commit
    from needle_gym.seeds import TEST_SEEDS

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

    from needle_gym.controllers.policy_file import policy_paths, write_evaluation

    res = {}
    for name, stem in (("final", os.path.join(out, "model")), ("best", os.path.join(out, "best", "model"))):
        if os.path.exists(policy_paths(stem)[0]):
            res[name] = evaluate_policy_vs_fl(stem, n_runs=n_runs, seed=seed)
            write_evaluation(stem, evaluation_block(res[name], command=f"final_evaluation({out!r})"))
    with open(os.path.join(out, "final_eval.json"), "w") as f:
        json.dump(res, f, indent=1, default=float)
    return res
