"""Train an SB3 algorithm on ``NeedleSteering-v0`` through
:class:`~needle_gym.rl.vec_env.NeedleSB3VecEnv`.

What one run writes under ``out`` (default ``results/rl/runs/<algo>-<obs>-<scenario>-s<seed>``)::

    model.zip, model.vecnormalize.pkl, model.json     the final policy (load with needle_gym.controllers.policy)
    best/model.{zip,vecnormalize.pkl,json}            the policy with the lowest eval tracking RMSE so far
    checkpoints/                                      CheckpointCallback (model, VecNormalize, replay buffer)
    eval_curve.csv, evaluations.npz                   every evaluation (EvalCallback on fixed seeds)
    tb/                                               TensorBoard logs
    final_eval.json                                   evaluation of the final and best policies

In parts, as rl-baselines3-zoo's ``ExperimentManager``: the settings are a
:class:`~needle_gym.rl.config.TrainConfig` (``TrainConfig.build``: the YAML + overrides, checked); :func:`setup`
builds the envs and the model (fresh, resumed or warm-started), :func:`learn` runs SB3's ``learn`` with the
module-level callbacks of :mod:`needle_gym.rl.callbacks`, :func:`save` writes the final policy (through
:mod:`needle_gym.controllers.policy_file`) and the summary; :func:`train` does all three::

    from needle_gym.rl.config import TrainConfig
    from needle_gym.rl.train import train
    summary = train(TrainConfig.build("sac", obs="state", seed=0, n_timesteps=20_000))

The command line is :func:`needle_gym.rl.cli.train_main`.

Seeds (:mod:`needle_gym.seeds`, never a test seed): training env i starts at ``training_seed(config.seed) + i``
and continues its own random stream from episode to episode; the eval env's env i is re-seeded with
``config.eval_seed + i`` (inside ``SELECTION_SEEDS``) before every evaluation, so every evaluation plays the
same episodes; the model's own RNGs (torch, the action space) take ``config.seed``.

Observation choices (``obs``): ``"estimate"`` (a filter preset inside the env, ``filter=``), ``"measurement"``
(raw ultrasound measurements with a short history, no filter), ``"state"`` (the true state, an oracle).
"""

from __future__ import annotations

import glob
import json
import os
import re
import sys
import time
from dataclasses import dataclass

from needle_gym.controllers.policy_file import find_policy, policy_paths, read_normalization, read_policy
from needle_gym.rl.config import TARGET3D_ID, TrainConfig

__all__ = ["train", "setup", "learn", "save", "TrainingRun", "make_training_env", "latest_checkpoint"]


def make_training_env(config: TrainConfig, *, n_envs: int, seed: int | None, training: bool = True,
                      track: bool = False):
    """``VecNormalize([TrainingReward](VecMonitor([EvalTracking](make_sb3_vec_env(...)))))`` for ``config`` (the
    3-D task: :class:`~needle_gym.rl.vec_env.Target3DSB3VecEnv` in the same chain, ``EvalTargeting``): no
    VecNormalize when ``config.normalize`` is None; :class:`~needle_gym.rl.wrappers.TrainingReward` when
    ``config.reward`` is set (VecMonitor sits inside it, so logged episode returns and the eval ``mean_reward``
    stay in the env's own reward); :class:`~needle_gym.rl.callbacks.EvalTracking` when ``track`` (the eval env).
    The adapter chain: :func:`needle_gym.rl.vec_env.make_sb3_vec_env` (action repeat, history)."""
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    from needle_gym.rl.callbacks import EvalTargeting, EvalTracking
    from needle_gym.rl.vec_env import Target3DSB3VecEnv, make_sb3_vec_env
    from needle_gym.rl.wrappers import TrainingReward

    frames = dict(action_repeat=config.action_repeat, history=config.history, history_stride=config.history_stride,
                  history_reduce=config.history_reduce)
    three_d = config.env_id == TARGET3D_ID
    if three_d:
        venv = make_sb3_vec_env(venv=Target3DSB3VecEnv(n_envs, **config.env_kwargs), **frames)
    else:
        venv = make_sb3_vec_env(n_envs, **frames, **config.env_kwargs)
    if seed is not None:
        venv.seed(seed)
    if track and three_d:
        venv = EvalTargeting(venv)
    elif track:
        cfg = venv.unwrapped.config
        venv = EvalTracking(venv, max_steps=cfg.max_steps, x_limit=cfg.x_limit, dt=cfg.dt)
    venv = VecMonitor(venv)
    if config.reward:  # also on the eval env: sync_envs_normalization needs the same wrapper chain
        venv = TrainingReward(venv, **config.reward)
    if config.normalize:
        opts = dict(config.normalize)
        if not training:
            opts["norm_reward"] = False
        venv = VecNormalize(venv, training=training, **opts)
    return venv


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
    shapes with other frames would pass unnoticed). ``init_from`` may be a shipped policy's name."""
    from stable_baselines3.common.vec_env import VecNormalize

    init_from = find_policy(init_from)
    zip_path, _, meta_path = policy_paths(init_from)
    if history is not None:
        if not os.path.exists(meta_path):
            raise ValueError(f"init_from={init_from!r}: no {meta_path} beside it (a saved policy: model.zip with "
                             "its .json and .vecnormalize.pkl, e.g. a run's model or best/model, not a checkpoint)")
        rec = read_policy(init_from)
        saved = (rec.history, rec.history_stride, rec.history_reduce)
        if saved != tuple(history):
            raise ValueError(f"{init_from}: trained with (history, history_stride, history_reduce) = {saved}, "
                             f"this run uses {tuple(history)}")
    from stable_baselines3.common.save_util import load_from_zip_file

    model.set_parameters(zip_path, exact_match=False, device="cpu")
    # set_parameters loads networks and optimisers only; also take the tensors saved beside them (SAC's
    # log_ent_coef: else the entropy weight restarts at 1 and the first updates wreck the loaded policy)
    _, _, tensors = load_from_zip_file(zip_path, device="cpu")
    for name, value in (tensors or {}).items():
        cur = getattr(model, name, None)
        if hasattr(cur, "data") and getattr(cur, "shape", None) == value.shape:
            cur.data.copy_(value.data)
    old = read_normalization(init_from) if isinstance(env, VecNormalize) else None
    if old is not None:
        if old.obs_rms.mean.shape != env.obs_rms.mean.shape:
            raise ValueError(f"{init_from}: observation statistics of shape {old.obs_rms.mean.shape}, "
                             f"this run needs {env.obs_rms.mean.shape}")
        env.obs_rms = old.obs_rms.copy()


@dataclass
class TrainingRun:
    """What :func:`setup` builds: the model, its training and eval envs, where a resumed run starts
    (``start_steps`` timesteps, ``prior_wall`` s of earlier parts), ``t0`` (``time.perf_counter()`` at the start
    of this part) and the policy writer."""

    config: TrainConfig
    model: object
    env: object
    eval_env: object
    start_steps: int
    prior_wall: float
    resumed: bool
    t0: float
    writer: object


def setup(config: TrainConfig) -> TrainingRun:
    """Build the envs and the model of ``config`` (resumed from the newest checkpoint in ``config.out`` with
    ``resume``; warm-started from ``init_from``); create the run folder."""
    import stable_baselines3 as sb3
    import torch
    from stable_baselines3.common.vec_env import VecNormalize

    from needle_gym.rl.callbacks import PolicyWriter

    if not isinstance(config, TrainConfig):
        raise TypeError(f"train/setup take a TrainConfig (TrainConfig.build(...)), got {type(config).__name__}")
    torch.set_num_threads(config.threads)
    c = config
    cls = getattr(sb3, c.algo)
    out = c.out
    os.makedirs(out, exist_ok=True)
    ckpt_dir = os.path.join(out, "checkpoints")
    env = make_training_env(c, n_envs=c.n_envs, seed=c.train_env_seed, training=True)
    eval_env = make_training_env(c, n_envs=c.n_eval_envs, seed=None, training=False, track=True)
    start_steps, prior_wall = 0, 0.0
    ck = latest_checkpoint(ckpt_dir) if c.resume else None
    if c.resume and ck is None and os.path.exists(policy_paths(os.path.join(out, "model"))[2]):
        raise ValueError(f"--resume: no checkpoint in {ckpt_dir}")
    if ck is not None:
        zip_path, vn_path, rb_path, start_steps = ck
        if vn_path and c.normalize:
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
        curve = os.path.join(out, "eval_curve.csv")
        if os.path.exists(curve):
            os.remove(curve)
        model = cls(c.policy, env, seed=c.seed, verbose=c.verbose, device="cpu",
                    tensorboard_log=os.path.join(out, "tb") if c.tensorboard else None, **c.algo_kwargs())
        if c.init_from is not None:
            _warm_start(model, env, c.init_from, history=(c.history, c.history_stride, c.history_reduce))
    # SB3's constructor seeds the env with the model's seed (set_random_seed: env i would start at test seed
    # seed + i); the training envs take their own range (needle_gym.seeds.training_seed), also when resumed
    env.seed(c.train_env_seed)
    t0 = time.perf_counter()
    native = env.unwrapped.venv
    names = native.obs_names if config.env_id == TARGET3D_ID else native.observation_names
    return TrainingRun(config=c, model=model, env=env, eval_env=eval_env, start_steps=start_steps,
                       prior_wall=prior_wall, resumed=ck is not None, t0=t0,
                       writer=PolicyWriter(c, obs_names=names, t0=t0 - prior_wall))


def learn(run: TrainingRun, *, on_evaluation=None):
    """``model.learn`` up to ``config.n_timesteps`` with the checkpoint, evaluation and train-state callbacks
    (``on_evaluation``: the evaluation callback's hook, called after every evaluation); returns the
    :class:`~needle_gym.rl.callbacks.TrackingEvalCallback` (its ``rows`` and ``best_rmse``)."""
    from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback

    from needle_gym.rl.callbacks import TrackingEvalCallback, TrainStateCallback

    c, model = run.config, run.model
    every = max(c.checkpoint_freq // c.n_envs, 1)
    t0 = run.t0 - run.prior_wall
    eval_cb = TrackingEvalCallback(run.eval_env, eval_seed=c.eval_seed, csv_path=os.path.join(c.out, "eval_curve.csv"),
                                   best_stem=os.path.join(c.out, "best", "model"), writer=run.writer, t0=t0,
                                   action_repeat=c.action_repeat, n_eval_episodes=c.n_eval_envs,
                                   eval_freq=max(c.eval_freq // c.n_envs, 1), log_path=c.out, deterministic=True,
                                   verbose=c.verbose, on_evaluation=on_evaluation)
    ckpt_cb = CheckpointCallback(save_freq=every, save_path=os.path.join(c.out, "checkpoints"),
                                 name_prefix="rl_model", save_replay_buffer=hasattr(model, "replay_buffer"),
                                 save_vecnormalize=bool(c.normalize))
    state_cb = TrainStateCallback(os.path.join(c.out, "train_state.json"), every=every, t0=t0)
    remaining = max(c.n_timesteps - run.start_steps, 0)
    # the evaluation before the checkpoint of the same step: a run resumed from the checkpoint at step n has had
    # (and reported) its evaluation at n, else a run stopped between the two would skip that evaluation for good
    # the bar only on a terminal (the config keeps what was asked, so a record's settings do not depend on where
    # it ran)
    model.learn(remaining, callback=CallbackList([eval_cb, ckpt_cb, state_cb]),
                progress_bar=c.progress_bar and sys.stderr.isatty(), reset_num_timesteps=not run.resumed,
                tb_log_name=c.algo.lower())
    return eval_cb


def save(run: TrainingRun, eval_cb) -> dict:
    """Write the final policy (``out/model.*``) and ``out/train_summary.json``; close the envs; return the
    summary."""
    c, model = run.config, run.model
    wall = run.prior_wall + time.perf_counter() - run.t0
    run.writer.save(model, run.env, os.path.join(c.out, "model"))
    steps = int(model.num_timesteps)
    summary = dict(out=c.out, algo=c.algo, seed=c.seed, decisions=steps, env_steps=steps * c.action_repeat,
                   wall_s=round(wall, 1), eval_curve=eval_cb.rows, env_id=c.env_id,
                   env_kwargs=c.env_kwargs, action_repeat=c.action_repeat, history=c.history,
                   history_stride=c.history_stride, history_reduce=c.history_reduce)
    if c.env_id == TARGET3D_ID:
        summary["best_eval_success_rate"] = 1.0 - float(eval_cb.best_key[0])
    else:
        summary["best_eval_rmse_mm"] = float(eval_cb.best_rmse)
    with open(os.path.join(c.out, "train_summary.json"), "w") as f:
        json.dump(summary, f, indent=1, default=float)
    run.env.close()
    run.eval_env.close()
    return summary


def train(config: TrainConfig) -> dict:
    """Train ``config`` (a :class:`~needle_gym.rl.config.TrainConfig`): :func:`setup`, :func:`learn`,
    :func:`save`; return the summary (``out``, ``decisions``, ``env_steps``, ``wall_s``, ``eval_curve``, ...)."""
    run = setup(config)
    eval_cb = learn(run)
    return save(run, eval_cb)
