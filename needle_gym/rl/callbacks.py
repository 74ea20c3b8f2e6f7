"""The training run's callbacks and the eval env's tracking totals (all at module level; SB3's public hooks only).

* :class:`EvalTracking` — a ``VecEnvWrapper`` in the eval env (above the action repeat, so it sees decisions)
  that adds up, over the first episode of every env after each ``reset()`` (``evaluate_policy`` with one
  episode per eval env), the squared tracking error ``sq_err`` and the ``periods`` it covers, and charges a
  terminated episode ``x_limit`` for every remaining period (the convention of
  :func:`needle_gym.studies.evaluate.evaluate_controller`).
* :class:`EvalTargeting` — its twin for the 3-D task (``NeedleTarget3D-v0``): over the same first episodes, the
  success rate, obstacle hits, exits from the workspace and the mean targeting error of the runs that reached the
  target's depth.
* :class:`TrackingEvalCallback` — SB3's ``EvalCallback`` that re-seeds its env before every evaluation (the same
  episodes every time), reads the metrics of the eval env's :class:`EvalTracking` or :class:`EvalTargeting`, logs
  them (``eval/tracking_rmse_mm``; ``eval/success_rate``, ...), writes a CSV row per evaluation and saves the best
  policy so far (the lowest RMSE; the 3-D task: the highest success rate, then fewer hits, then the lower error).
* :class:`TrainStateCallback` — writes ``train_state.json`` (wall time so far, timesteps) every ``every`` calls,
  so a resumed run reports its whole wall time.
* :class:`PolicyWriter` — writes a policy of the run through
  :func:`needle_gym.controllers.policy_file.write_policy` with the run's effective settings (the
  :class:`~needle_gym.rl.config.TrainConfig`).
"""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

from needle_gym.controllers.policy_file import git_commit, write_policy
from needle_gym.rl.config import ENV_ID, TrainConfig

__all__ = ["EvalTracking", "EvalTargeting", "TrackingEvalCallback", "TrainStateCallback", "PolicyWriter",
           "find_wrapper"]


def find_wrapper(venv, cls):
    """The first wrapper of type ``cls`` in the chain of ``venv`` (outermost first), or None."""
    while venv is not None:
        if isinstance(venv, cls):
            return venv
        venv = getattr(venv, "venv", None) if isinstance(venv, VecEnvWrapper) else None
    return None


class EvalTracking(VecEnvWrapper):
    """Tracking totals of the first episode of each env since the last ``reset()`` (see the module docstring).

    ``max_steps``, ``x_limit``, ``dt``: the env config's episode length (periods), termination bound (mm) and
    control period (s). Totals: ``sq`` (mm^2), ``periods``, ``terminated``; :attr:`rmse` (mm).
    """

    def __init__(self, venv, *, max_steps: int, x_limit: float, dt: float):
        super().__init__(venv)
        self.max_steps, self.x_limit, self.dt = int(max_steps), float(x_limit), float(dt)
        self._clear()

    def _clear(self) -> None:
        self.sq, self.periods, self.terminated = 0.0, 0, 0
        self._counted = np.zeros(self.num_envs, dtype=bool)

    @property
    def rmse(self) -> float:
        return float(np.sqrt(self.sq / max(self.periods, 1)))

    def reset(self):
        self._clear()
        return self.venv.reset()

    def metrics(self) -> dict:
        """The evaluation's figures (a row of the evaluation curve)."""
        return dict(tracking_rmse_mm=self.rmse, terminated=self.terminated)

    def key(self) -> tuple:
        """What the best policy minimises: the RMSE."""
        return (self.rmse,)

    def selection(self) -> dict:
        """The figures a selected policy's ``selection`` block records."""
        return dict(eval_tracking_rmse_mm=self.rmse)

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in range(self.num_envs):
            if self._counted[i]:
                continue
            info = infos[i]
            self.sq += info.get("sq_err", 0.0)
            self.periods += info.get("periods", 0)
            if dones[i]:
                self._counted[i] = True
                if not info.get("TimeLimit.truncated", False):
                    left = self.max_steps - int(round(info["t"] / self.dt))
                    self.sq += left * self.x_limit**2
                    self.periods += left
                    self.terminated += 1
        return obs, rewards, dones, infos


class EvalTargeting(VecEnvWrapper):
    """The 3-D task's totals over the first episode of each env since the last ``reset()`` (module docstring), from
    the infos of :class:`~needle_gym.rl.vec_env.Target3DSB3VecEnv` (``success``, ``obstacle_hit``,
    ``out_of_workspace``, ``targeting_error`` on reaching the target's depth)."""

    def __init__(self, venv):
        super().__init__(venv)
        self._clear()

    def _clear(self) -> None:
        self.episodes, self.successes, self.hits, self.outs, self.errors = 0, 0, 0, 0, []
        self._counted = np.zeros(self.num_envs, dtype=bool)

    def reset(self):
        self._clear()
        return self.venv.reset()

    def metrics(self) -> dict:
        n = max(self.episodes, 1)
        err = float(np.mean(self.errors)) if self.errors else float("nan")
        return dict(success_rate=self.successes / n, obstacle_hits=self.hits, out_of_workspace=self.outs,
                    targeting_error_mm=err, episodes=self.episodes)

    def key(self) -> tuple:
        """What the best policy minimises: the failure rate, then the hits, then the mean targeting error."""
        m = self.metrics()
        err = m["targeting_error_mm"]
        return (1.0 - m["success_rate"], m["obstacle_hits"], err if np.isfinite(err) else np.inf)

    def selection(self) -> dict:
        m = self.metrics()
        return dict(eval_success_rate=m["success_rate"], eval_obstacle_hits=m["obstacle_hits"],
                    eval_targeting_error_mm=m["targeting_error_mm"])

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        for i in np.flatnonzero(dones & ~self._counted).tolist():
            info = infos[i]
            self._counted[i] = True
            self.episodes += 1
            self.successes += bool(info.get("success", False))
            self.hits += bool(info.get("obstacle_hit", False))
            self.outs += bool(info.get("out_of_workspace", False))
            if "targeting_error" in info:
                self.errors.append(float(info["targeting_error"]))
        return obs, rewards, dones, infos


class TrackingEvalCallback(EvalCallback):
    """``EvalCallback`` on a fixed seed with the tracking RMSE (see the module docstring).

    ``eval_env`` must contain an :class:`EvalTracking` wrapper and play one episode per env
    (``n_eval_episodes == eval_env.num_envs``); ``csv_path``: the evaluation curve; ``best_stem``: where the best
    policy goes (None: not saved); ``writer``: a :class:`PolicyWriter`; ``t0``: ``time.perf_counter()`` at the
    run's start (minus the wall time of earlier parts of a resumed run); ``action_repeat``: periods per
    timestep, for the CSV's env steps; ``on_evaluation``: called as ``on_evaluation(self, row)`` after every
    evaluation (its CSV row written, the best policy saved), e.g. the Tune report of :mod:`needle_gym.rl.sweep`.
    Other keywords go to ``EvalCallback``.
    """

    def __init__(self, eval_env, *, eval_seed: int, csv_path: str, best_stem: str | None, writer, t0: float,
                 action_repeat: int, on_evaluation=None, **kwargs):
        super().__init__(eval_env, **kwargs)
        self.tracking = find_wrapper(eval_env, (EvalTracking, EvalTargeting))
        if self.tracking is None:
            raise ValueError("eval_env needs an EvalTracking or EvalTargeting wrapper "
                             "(needle_gym.rl.train.make_training_env(..., track=True))")
        if self.n_eval_episodes != eval_env.num_envs:
            raise ValueError(f"n_eval_episodes must equal the eval env's {eval_env.num_envs} envs (one episode "
                             f"each), got n_eval_episodes={self.n_eval_episodes}")
        self.eval_seed, self.csv_path, self.best_stem, self.writer = eval_seed, csv_path, best_stem, writer
        self.t0, self.k, self.on_evaluation = t0, action_repeat, on_evaluation
        self.best_key: tuple = (np.inf,)
        self.rows: list[dict] = []

    @property
    def best_rmse(self) -> float:
        """The best policy's evaluation RMSE (2-D; the 3-D task: its failure rate)."""
        return float(self.best_key[0])

    def _on_step(self) -> bool:
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if due:
            self.eval_env.seed(self.eval_seed)
        cont = super()._on_step()
        if due:
            metrics = self.tracking.metrics()
            for name, value in metrics.items():
                self.logger.record(f"eval/{name}", value)
            row = dict(timesteps=self.num_timesteps, env_steps=self.num_timesteps * self.k,
                       wall_s=round(time.perf_counter() - self.t0, 1), mean_reward=float(self.last_mean_reward),
                       **metrics)
            self.rows.append(row)
            new = not os.path.exists(self.csv_path)
            with open(self.csv_path, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)
            key = self.tracking.key()
            if self.best_stem is not None and key < self.best_key:
                self.best_key = key
                selection = dict(**self.tracking.selection(), timesteps=self.num_timesteps,
                                 eval_seed=self.eval_seed, n_eval_episodes=self.n_eval_episodes)
                self.writer.save(self.model, self.model.get_env(), self.best_stem, selection=selection)
            if self.on_evaluation is not None:
                self.on_evaluation(self, row)
        return cont


class TrainStateCallback(BaseCallback):
    """Write ``{"wall_s": ..., "timesteps": ...}`` to ``path`` every ``every`` calls (``t0`` as above)."""

    def __init__(self, path: str, *, every: int, t0: float):
        super().__init__()
        self.path, self.every, self.t0 = path, max(int(every), 1), t0

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            with open(self.path, "w") as f:
                json.dump({"wall_s": time.perf_counter() - self.t0, "timesteps": int(self.model.num_timesteps)}, f)
        return True


class PolicyWriter:
    """Saves the run's policies (:func:`needle_gym.controllers.policy_file.write_policy`): the effective settings
    (``config``), the observation names of one frame, the git commit of the code at the run's start (read once
    here, so a commit made while the run trains is not recorded as its code) and a training block with the wall
    time since ``t0``."""

    def __init__(self, config: TrainConfig, *, obs_names, t0: float):
        self.config, self.obs_names, self.t0 = config, list(obs_names), t0
        self.commit = git_commit()

    def training_block(self, model) -> dict:
        import stable_baselines3 as sb3
        import torch

        c, steps = self.config, int(model.num_timesteps)
        return dict(command=c.command, seed=c.seed, scenario=c.scenario, decisions=steps,
                    env_steps=steps * c.action_repeat, n_envs=c.n_envs,
                    wall_s=round(time.perf_counter() - self.t0, 1), sb3=sb3.__version__, torch=torch.__version__,
                    threads=c.threads, **({"init_from": c.init_from} if c.init_from else {}))

    def save(self, model, venv, stem: str, *, selection: dict | None = None) -> dict:
        c = self.config
        env_kwargs = dict(c.env_kwargs)
        if c.env_id == ENV_ID:  # the 2-D env's reference (the 3-D task has none)
            env_kwargs["reference"] = c.env_kwargs.get("reference", "regulate")
        return write_policy(stem, model, venv, algo=c.algo, env_id=c.env_id, env_kwargs=env_kwargs,
                            action_repeat=c.action_repeat, history=c.history, history_stride=c.history_stride,
                            history_reduce=c.history_reduce, obs_names=self.obs_names, normalize=c.normalize,
                            training_reward=c.reward, config=c.to_dict(), training=self.training_block(model),
                            selection=selection, commit=self.commit)
