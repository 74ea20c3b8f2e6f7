"""Train an SB3 algorithm on ``NeedleSteering-v0`` through :class:`~needle_gym.sb3_vec_env.NeedleSB3VecEnv`.

What one run writes under ``out`` (default ``results/rl/runs/<algo>-<obs>-<scenario>-s<seed>``)::

    model.zip, model.vecnormalize.pkl, model.json     the final policy (load with controllers.policy)
    best/model.{zip,vecnormalize.pkl,json}            the policy with the lowest eval tracking RMSE so far
    checkpoints/                                      CheckpointCallback (model, VecNormalize, replay buffer)
    eval_curve.csv, evaluations.npz                   every evaluation (EvalCallback on fixed seeds)
    tb/                                               TensorBoard logs
    final_eval.json                                   evaluation of the final and best policies

Observation choices (``obs``): ``"estimate"`` (a filter preset inside the env, ``filter=``), ``"measurement"``
(raw ultrasound measurements with a short history, no filter), ``"state"`` (the true state, an oracle).
"""

from __future__ import annotations

import csv
import glob
import json
import os
import re
import shlex
import sys
import time

import numpy as np

from .config import ENV_ID, load_hyperparams, split_hyperparams

__all__ = ["train", "make_training_env", "save_policy", "latest_checkpoint", "env_settings"]

OBS_CHOICES = ("estimate", "measurement", "state")


def env_settings(hp_env: dict, *, obs: str | None = None, filter: str | None = None, history: int | None = None,
                 action_repeat: int | None = None, u_max: float | None = None, scenario: str | None = None,
                 extra: dict | None = None) -> tuple[dict, int, int]:
    """``(env_kwargs, action_repeat, history)`` from the YAML's ``env_kwargs`` and explicit overrides."""
    kw = dict(hp_env or {})
    k = int(kw.pop("action_repeat", 1) if action_repeat is None else action_repeat)
    kw.pop("action_repeat", None)
    h_yaml = kw.pop("history", None)
    h_meas = kw.pop("measurement_history", 10)
    if obs is not None:
        if obs not in OBS_CHOICES:
            raise ValueError(f"obs must be one of {OBS_CHOICES}, got obs={obs!r}")
        kw["obs_mode"] = obs
    kw.setdefault("obs_mode", "estimate")
    if history is None:
        history = h_meas if kw["obs_mode"] == "measurement" else (h_yaml or 1)
    if filter is not None:
        kw["filter"] = filter
    if kw["obs_mode"] != "estimate":
        kw.pop("filter", None)
        kw.pop("filter_options", None)
        kw.pop("include_cov", None)
    if u_max is not None:
        kw["u_max"] = float(u_max)
    if scenario is not None:
        kw["scenario"] = scenario
    kw.update(extra or {})
    return kw, k, int(history)


def make_training_env(n_envs: int, env_kwargs: dict, action_repeat: int, history: int, seed: int | None,
                      normalize: dict | None, training: bool = True, reward: dict | None = None,
                      history_stride: int = 1, history_reduce: str = "last"):
    """``VecNormalize([TrainingReward](VecMonitor(NeedleSB3VecEnv(...))))``: no VecNormalize when ``normalize`` is
    falsy; :class:`~needle_gym.rl.wrappers.TrainingReward` when ``reward={"scale":, "floor":}`` (VecMonitor sits inside
    it, so logged episode returns and the eval ``mean_reward`` stay in the env's own reward)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from ..sb3_vec_env import NeedleSB3VecEnv
    from .wrappers import TrainingReward

    venv = NeedleSB3VecEnv(n_envs, action_repeat=action_repeat, history=history, history_stride=history_stride,
                           history_reduce=history_reduce,
                           **env_kwargs)
    if seed is not None:
        venv.seed(seed)
    venv = VecMonitor(venv)
    if reward:  # also on the eval env: sync_envs_normalization needs the same wrapper chain
        venv = TrainingReward(venv, **reward)
    if normalize:
        opts = dict(normalize)
        if not training:
            opts["norm_reward"] = False
        venv = VecNormalize(venv, training=training, **opts)
    return venv


def save_policy(model, venv, stem: str, meta: dict) -> None:
    """Write ``stem.zip`` (model), ``stem.vecnormalize.pkl`` (if ``venv`` is a VecNormalize) and ``stem.json``."""
    from stable_baselines3.common.vec_env import VecNormalize

    os.makedirs(os.path.dirname(os.path.abspath(stem)), exist_ok=True)
    model.save(stem + ".zip", exclude=["replay_buffer", "ep_info_buffer", "ep_success_buffer"])
    if isinstance(venv, VecNormalize):
        venv.save(stem + ".vecnormalize.pkl")
    tmp = stem + ".json.tmp"
    with open(tmp, "w") as f:
        json.dump(meta, f, indent=1, default=_jsonable)
    os.replace(tmp, stem + ".json")


def _jsonable(v):
    if isinstance(v, (np.integer, np.floating)):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return repr(v)


def latest_checkpoint(folder: str) -> tuple[str, str | None, str | None, int] | None:
    """``(model.zip, vecnormalize.pkl, replay_buffer.pkl, steps)`` of the newest checkpoint in ``folder``."""
    best = None
    for p in glob.glob(os.path.join(folder, "rl_model_*_steps.zip")):
        m = re.search(r"rl_model_(\d+)_steps\.zip$", p)
        if m and (best is None or int(m.group(1)) > best[1]):
            best = (p, int(m.group(1)))
    if best is None:
        return None
    p, n = best
    vn = os.path.join(folder, f"rl_model_vecnormalize_{n}_steps.pkl")
    rb = os.path.join(folder, f"rl_model_replay_buffer_{n}_steps.pkl")
    return p, (vn if os.path.exists(vn) else None), (rb if os.path.exists(rb) else None), n


def _warm_start(model, env, init_from: str, history: tuple | None = None) -> None:
    """Load the network weights of the saved policy ``init_from`` into ``model`` and its VecNormalize observation
    statistics into ``env`` (shapes must match: same observation layout, history and network). ``history``:
    this run's ``(history, history_stride, history_reduce)``, which the saved policy's must equal (the same
    shapes with other frames would pass unnoticed)."""
    import pickle

    from stable_baselines3.common.vec_env import VecNormalize

    stem = init_from
    for ext in (".zip", ".json", ".vecnormalize.pkl"):
        if stem.endswith(ext):
            stem = stem[: -len(ext)]
    if history is not None:
        if not os.path.exists(stem + ".json"):
            raise ValueError(f"init_from={init_from!r}: no {stem}.json beside it (a saved policy: model.zip with "
                             "its .json and .vecnormalize.pkl, e.g. a run's model or best/model, not a checkpoint)")
        with open(stem + ".json") as f:
            meta = json.load(f)
        saved = (int(meta.get("history", 1)), int(meta.get("history_stride", 1)), meta.get("history_reduce", "last"))
        if saved != tuple(history):
            raise ValueError(f"{init_from}: trained with (history, history_stride, history_reduce) = {saved}, "
                             f"this run uses {tuple(history)}")
    from stable_baselines3.common.save_util import load_from_zip_file

    model.set_parameters(stem + ".zip", exact_match=False, device="cpu")
    # set_parameters loads networks and optimisers only; also take the tensors saved beside them (SAC's
    # log_ent_coef: else the entropy weight restarts at 1 and the first updates wreck the loaded policy)
    _, _, tensors = load_from_zip_file(stem + ".zip", device="cpu")
    for name, value in (tensors or {}).items():
        cur = getattr(model, name, None)
        if hasattr(cur, "data") and getattr(cur, "shape", None) == value.shape:
            cur.data.copy_(value.data)
    if isinstance(env, VecNormalize) and os.path.exists(stem + ".vecnormalize.pkl"):
        with open(stem + ".vecnormalize.pkl", "rb") as f:
            old = pickle.load(f)
        if old.obs_rms.mean.shape != env.obs_rms.mean.shape:
            raise ValueError(f"{init_from}: observation statistics of shape {old.obs_rms.mean.shape}, "
                             f"this run needs {env.obs_rms.mean.shape}")
        env.obs_rms = old.obs_rms.copy()


def _tracking_eval_callback_class():
    from stable_baselines3.common.callbacks import EvalCallback

    class TrackingEvalCallback(EvalCallback):
        """EvalCallback that re-seeds its env before every evaluation (the same episodes every time), also
        measures the tracking RMSE (termination charged x_limit for every remaining period), writes a CSV row
        per evaluation and saves the policy with the lowest RMSE together with its VecNormalize statistics."""

        def __init__(self, eval_env, *, eval_seed: int, csv_path: str, best_stem: str | None, meta_fn, t0: float,
                     action_repeat: int, max_steps: int, x_limit: float, **kwargs):
            super().__init__(eval_env, **kwargs)
            self.eval_seed, self.csv_path, self.best_stem, self.meta_fn = eval_seed, csv_path, best_stem, meta_fn
            self.t0, self.k, self.max_steps, self.x_limit = t0, action_repeat, max_steps, x_limit
            self.best_rmse = np.inf
            self.rows: list[dict] = []

        def _log_success_callback(self, locals_, globals_):
            super()._log_success_callback(locals_, globals_)
            info = locals_["info"]
            self._sq += info.get("sq_err", 0.0)
            self._periods += info.get("periods", 0)
            if locals_["done"] and not info.get("TimeLimit.truncated", False):
                left = self.max_steps - int(round(info["t"] / self.dt))
                self._sq += left * self.x_limit**2
                self._periods += left
                self._terminated += 1

        def _on_step(self) -> bool:
            due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
            if due:
                self.eval_env.seed(self.eval_seed)
                self._sq, self._periods, self._terminated = 0.0, 0, 0
                self.dt = self.eval_env.get_attr("config")[0].dt
            cont = super()._on_step()
            if due:
                rmse = float(np.sqrt(self._sq / max(self._periods, 1)))
                self.logger.record("eval/tracking_rmse_mm", rmse)
                row = dict(timesteps=self.num_timesteps, env_steps=self.num_timesteps * self.k,
                           wall_s=round(time.perf_counter() - self.t0, 1), mean_reward=float(self.last_mean_reward),
                           tracking_rmse_mm=rmse, terminated=self._terminated)
                self.rows.append(row)
                new = not os.path.exists(self.csv_path)
                with open(self.csv_path, "a", newline="") as f:
                    w = csv.DictWriter(f, fieldnames=list(row))
                    if new:
                        w.writeheader()
                    w.writerow(row)
                if self.best_stem is not None and rmse < self.best_rmse:
                    self.best_rmse = rmse
                    meta = self.meta_fn()
                    meta["selection"] = dict(eval_tracking_rmse_mm=rmse, timesteps=self.num_timesteps,
                                             eval_seed=self.eval_seed, n_eval_episodes=self.n_eval_episodes)
                    save_policy(self.model, self.model.get_env(), self.best_stem, meta)
            return cont

    return TrackingEvalCallback


def train(
    algo: str = "SAC",
    *,
    scenario: str = "paper-table3",
    obs: str | None = None,
    filter: str | None = None,
    history: int | None = None,
    history_stride: int | None = None,
    history_reduce: str | None = None,
    action_repeat: int | None = None,
    u_max: float | None = None,
    env_extra: dict | None = None,
    seed: int = 0,
    n_timesteps: int | None = None,
    out: str | None = None,
    eval_freq: int | None = None,
    n_eval_envs: int | None = None,
    eval_seed: int = 100_000,
    checkpoint_freq: int = 50_000,
    resume: bool = False,
    progress_bar: bool = True,
    tensorboard: bool = True,
    hyperparams_path: str | None = None,
    overrides: dict | None = None,
    verbose: int = 0,
    command: str | None = None,
    threads: int = 1,
    init_from: str | None = None,
) -> dict:
    """Train ``algo`` (any SB3 algorithm by name) with the YAML hyperparameters of ``scenario``; return a summary.

    Timesteps (``n_timesteps``, ``eval_freq``, ``checkpoint_freq``) count SB3 timesteps = decisions summed over
    envs; one decision is ``action_repeat`` control periods (env steps). ``overrides`` replace YAML keys
    (e.g. ``{"learning_rate": 1e-3}``). ``resume=True`` continues from the newest checkpoint in ``out``.
    ``init_from``: a saved policy (stem, .zip or .json) whose network weights (and observation statistics) start
    a fresh run (e.g. fine-tuning a true-state policy on the filter's estimate; the replay buffer starts empty).
    """
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(int(threads))
    algo_name = algo.upper()
    cls = getattr(sb3, algo_name, None)
    if cls is None:
        raise ValueError(f"unknown SB3 algorithm {algo!r}; use one of PPO, SAC, TD3, A2C, DDPG")
    hp = load_hyperparams(algo_name.lower(), scenario, path=hyperparams_path)
    for k_, v_ in (overrides or {}).items():
        hp[k_] = v_
    setup, algo_kwargs = split_hyperparams(hp)
    env_kwargs, k, h = env_settings(setup.get("env_kwargs", {}), obs=obs, filter=filter, history=history,
                                    action_repeat=action_repeat, u_max=u_max, scenario=scenario, extra=env_extra)
    hs = int(history_stride if history_stride is not None else env_kwargs.pop("history_stride", 1))
    env_kwargs.pop("history_stride", None)
    hr = str(history_reduce if history_reduce is not None else env_kwargs.pop("history_reduce", "last"))
    env_kwargs.pop("history_reduce", None)
    n_envs = int(setup.get("n_envs", 8))
    total = int(float(n_timesteps if n_timesteps is not None else setup.get("n_timesteps", 100_000)))
    eval_freq = int(float(eval_freq if eval_freq is not None else setup.get("eval_freq", 20_000)))
    n_eval = int(n_eval_envs if n_eval_envs is not None else setup.get("n_eval_envs", 16))
    normalize = setup.get("normalize", {"norm_obs": True, "norm_reward": True})
    if isinstance(normalize, dict) and "gamma" not in normalize and "gamma" in algo_kwargs:
        normalize = {**normalize, "gamma": algo_kwargs["gamma"]}
    mode = env_kwargs["obs_mode"]
    out = out or os.path.join("results", "rl", "runs", f"{algo_name.lower()}-{mode}-{scenario}-s{seed}")
    os.makedirs(out, exist_ok=True)
    ckpt_dir = os.path.join(out, "checkpoints")
    command = command or " ".join(shlex.quote(a) for a in sys.argv)

    reward = setup.get("reward")
    env = make_training_env(n_envs, env_kwargs, k, h, seed, normalize, training=True, reward=reward,
                            history_stride=hs, history_reduce=hr)
    eval_env = make_training_env(n_eval, env_kwargs, k, h, None, normalize, training=False, reward=reward,
                                 history_stride=hs, history_reduce=hr)
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    cfg = base.config

    start_steps = 0
    prior_wall = 0.0
    ck = latest_checkpoint(ckpt_dir) if resume else None
    if resume and ck is None and os.path.exists(os.path.join(out, "model.json")):
        raise ValueError(f"--resume: no checkpoint in {ckpt_dir}")
    if ck is not None:
        zip_path, vn_path, rb_path, start_steps = ck
        if vn_path and normalize:
            env = VecNormalize.load(vn_path, env.venv)
            env.training = True
        model = cls.load(zip_path, env=env, device="cpu")
        if rb_path and hasattr(model, "load_replay_buffer"):
            model.load_replay_buffer(rb_path)
        state_path = os.path.join(out, "train_state.json")
        if os.path.exists(state_path):
            with open(state_path) as f:
                prior_wall = json.load(f).get("wall_s", 0.0)
    else:
        for f_ in glob.glob(os.path.join(out, "eval_curve.csv")):
            os.remove(f_)
        model = cls(setup.get("policy", "MlpPolicy"), env, seed=seed, verbose=verbose, device="cpu",
                    tensorboard_log=os.path.join(out, "tb") if tensorboard else None, **algo_kwargs)
        if init_from is not None:
            _warm_start(model, env, init_from, history=(h, hs, hr))

    t0 = time.perf_counter()

    def meta_fn() -> dict:
        steps = int(model.num_timesteps)
        return dict(
            format="needle-gym-policy/1", algo=algo_name, env_id=ENV_ID,
            env_kwargs={**env_kwargs, "reference": env_kwargs.get("reference", "regulate")},
            action_repeat=k, history=h, **({"history_stride": hs} if hs > 1 else {}),
            **({"history_reduce": hr} if hr != "last" else {}),
            obs_names=list(base.venv.observation_names),
            normalize=normalize, training_reward=reward,
            training=dict(command=command, seed=seed, scenario=scenario, decisions=steps, env_steps=steps * k,
                          n_envs=n_envs, wall_s=round(prior_wall + time.perf_counter() - t0, 1),
                          hyperparams={kk: vv for kk, vv in hp.items()}, sb3=sb3.__version__,
                          torch=torch.__version__, threads=int(threads),
                          **({"init_from": init_from} if init_from else {})),
        )

    Eval = _tracking_eval_callback_class()
    eval_cb = Eval(eval_env, eval_seed=eval_seed, csv_path=os.path.join(out, "eval_curve.csv"),
                   best_stem=os.path.join(out, "best", "model"), meta_fn=meta_fn, t0=t0 - prior_wall,
                   action_repeat=k, max_steps=cfg.max_steps, x_limit=cfg.x_limit,
                   n_eval_episodes=n_eval, eval_freq=max(eval_freq // n_envs, 1), log_path=out,
                   deterministic=True, verbose=verbose)
    ckpt_cb = CheckpointCallback(save_freq=max(int(checkpoint_freq) // n_envs, 1), save_path=ckpt_dir,
                                 name_prefix="rl_model", save_replay_buffer=hasattr(model, "replay_buffer"),
                                 save_vecnormalize=bool(normalize))

    class _WallState(BaseCallback):
        def _on_step(self_inner) -> bool:
            if self_inner.n_calls % max(int(checkpoint_freq) // n_envs, 1) == 0:
                with open(os.path.join(out, "train_state.json"), "w") as f:
                    json.dump({"wall_s": prior_wall + time.perf_counter() - t0,
                               "timesteps": int(model.num_timesteps)}, f)
            return True

    remaining = max(total - start_steps, 0)
    model.learn(remaining, callback=CallbackList([ckpt_cb, eval_cb, _WallState()]), progress_bar=progress_bar,
                reset_num_timesteps=ck is None, tb_log_name=f"{algo_name.lower()}")
    wall = prior_wall + time.perf_counter() - t0
    meta = meta_fn()
    meta["training"]["wall_s"] = round(wall, 1)
    save_policy(model, env, os.path.join(out, "model"), meta)
    summary = dict(out=out, algo=algo_name, seed=seed, decisions=int(model.num_timesteps),
                   env_steps=int(model.num_timesteps) * k, wall_s=round(wall, 1), eval_curve=eval_cb.rows,
                   best_eval_rmse_mm=float(eval_cb.best_rmse), env_kwargs=env_kwargs, action_repeat=k, history=h,
                   history_stride=hs, history_reduce=hr)
    with open(os.path.join(out, "train_summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=_jsonable)
    env.close()
    eval_env.close()
    return summary
