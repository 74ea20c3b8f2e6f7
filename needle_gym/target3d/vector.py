"""``NeedleTarget3D-v0`` as a native vector env: N needles, their targets, obstacles and filters in one batch.

The single env (:class:`~needle_gym.target3d.single.NeedleTarget3DEnv`) is this batch with one row; its manual is
there. After ``reset(seed=s)`` env i draws what a single env reset with ``seed=s + i`` draws, also across
autoresets (``AutoresetMode.NEXT_STEP``: the step after an episode ends resets that env, ignores its action and
returns reward 0), so env i follows the single env's trajectory bit for bit (tested).
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from needle_gym.envs.inputs import parse_seed
from needle_gym.plant.draws import BatchDraws
from needle_gym.target3d.estimation import Estimator3D
from needle_gym.target3d.scenarios import MAX_OBSTACLES
from needle_gym.target3d.task import INSERTION_SPEED, LAYOUT3D, Task3DConfig, advance, init_episode, score

__all__ = ["NeedleTarget3DVectorEnv", "OBS_MODES", "observation_names"]

OBS_MODES = ("estimate", "measurement", "state")
_POSE = ("dx", "dy", "dz", "alpha", "beta", "sin_gamma", "cos_gamma")
_OBST = tuple(f"obstacle{k}_{c}" for k in range(1, MAX_OBSTACLES + 1) for c in ("dx", "dy", "dz", "r"))
_ACT = ("a_prev_rotation", "a_prev_duty")
_SD = ("sd_x", "sd_y", "sd_alpha", "sd_beta", "sd_gamma")
_BIG = 1e3


def observation_names(obs_mode: str, estimate_curvature: bool = False) -> tuple[str, ...]:
    """The observation's entries in order (``dx, dy, dz``: the tip, estimated tip or frame less the target's
    centre; ``obstacle{k}_d*``: obstacle k's centre less the same point, ``_r`` its radius, all 0 for an absent
    one)."""
    if obs_mode == "state":
        return _POSE + _OBST + _ACT
    if obs_mode == "estimate":
        return _POSE + _OBST + _ACT + _SD + (("kappa_ratio", "sd_log_kappa") if estimate_curvature else ())
    return ("dx", "dy", "fresh", "dz") + _OBST + _ACT


def _bounds(names) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for n in names:
        if n in ("sin_gamma", "cos_gamma"):
            a, b = -1.0, 1.0
        elif n in ("alpha", "beta"):
            a, b = -math.pi, math.pi
        elif n in ("fresh", "a_prev_duty"):
            a, b = 0.0, 1.0
        elif n == "a_prev_rotation":
            a, b = -1.0, 1.0
        elif n.startswith("sd_") or n.endswith("_r") or n == "kappa_ratio":
            a, b = 0.0, _BIG
        else:
            a, b = -_BIG, _BIG
        lo.append(a)
        hi.append(b)
    return np.array(lo), np.array(hi)


class NeedleTarget3DVectorEnv(VectorEnv):
    """``num_envs`` 3-D needle envs stepped as one batch (the arguments of
    :class:`~needle_gym.target3d.single.NeedleTarget3DEnv`, plus ``num_envs``)."""

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, *, scenario="open", obs_mode: str = "estimate", filter="robust-ukf",
                 filter_options: dict | None = None, estimate_curvature: bool = False, max_episode_steps=None,
                 render_mode=None, **task_kwargs):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or not 1 <= num_envs <= 10**7:
            raise ValueError(f"num_envs must be an integer in 1..10^7, got num_envs={num_envs!r}")
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got obs_mode={obs_mode!r}")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (this env does not render yet), got {render_mode!r}")
        if estimate_curvature and obs_mode != "estimate":
            raise ValueError("estimate_curvature=True needs obs_mode='estimate'")
        self.num_envs = n = int(num_envs)
        self.config = cfg = Task3DConfig(scenario, **task_kwargs)
        self.obs_mode = obs_mode
        self.render_mode = None
        self.estimate_curvature = bool(estimate_curvature)
        self.max_steps = cfg.max_steps
        if max_episode_steps is not None:
            if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)) \
                    or max_episode_steps < 1:
                raise ValueError(f"max_episode_steps must be None or an integer >= 1, got {max_episode_steps!r}")
            self.max_steps = min(self.max_steps, int(max_episode_steps))
        self.obs_names = observation_names(obs_mode, self.estimate_curvature)
        low, high = _bounds(self.obs_names)
        self._low, self._high = low, high
        self.single_observation_space = spaces.Box(low.astype(np.float32), high.astype(np.float32), dtype=np.float32)
        self.single_action_space = spaces.Box(np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32),
                                              dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self.estimator = Estimator3D(filter, cfg, n, filter_options, estimate_curvature=estimate_curvature) \
            if obs_mode == "estimate" else None
        self._draws: BatchDraws | None = None
        self._done = np.zeros(n, dtype=bool)
        self.q = tuple(np.zeros(n) for _ in range(6))
        self._cs = np.zeros(n)
        self._phase = np.zeros(n)
        self._t = np.zeros(n)
        self._steps = np.zeros(n, dtype=np.int64)
        self._a = np.zeros((n, 2))
        self._held = np.zeros((n, 2))
        self._fresh = np.zeros(n)
        self.target = np.zeros((n, 3))
        self.obstacles = np.zeros((n, MAX_OBSTACLES, 4))
        self._kappa = np.full(n, cfg.scenario.kappa)
        self._last = None  # the last period's score (for info)

    # -- the batch -------------------------------------------------------------------------------------------
    def _seed(self, seed) -> None:
        n = self.num_envs
        if seed is None:
            rngs = [seeding.np_random()[0] for _ in range(n)] if self._draws is None else None
        elif isinstance(seed, (list, tuple, np.ndarray)):
            if len(seed) != n:
                raise ValueError(f"seed must be an int or a list of {n} ints (one per env), got {len(seed)} seeds")
            rngs = [seeding.np_random(parse_seed(s))[0] for s in seed]
        else:
            s = parse_seed(seed)
            rngs = [seeding.np_random(s + i)[0] for i in range(n)]
        if rngs is not None:
            self._draws = BatchDraws(rngs, LAYOUT3D)
        self._np_random = self._draws.rng(0)

    def reseed_row(self, i: int, rng: np.random.Generator) -> None:
        """Env ``i`` draws from ``rng`` from its next episode on (the single env hands its own generator)."""
        if self._draws is None:
            self._seed(None)
        self._draws.reseed(i, rng)

    def _reset_rows(self, idx: np.ndarray) -> None:
        d = self._draws.episode(idx)
        q, cs, ph, g, obs = init_episode(self.config, d)
        self.q = tuple(np.array(c) for c in self.q)
        for comp, new in zip(self.q, q):
            comp[idx] = new
        self._cs = np.array(self._cs)
        self._cs[idx] = cs
        self._phase[idx] = ph
        self._t[idx] = 0.0
        self._steps[idx] = 0
        self._a[idx] = 0.0
        self._held[idx] = 0.0  # no frame yet: the entry point, known
        self._fresh[idx] = 0.0
        self.target[idx] = g
        self.obstacles[idx] = obs
        self._kappa[idx] = self.config.scenario.kappa
        self._done[idx] = False
        if self.estimator is not None:
            self.estimator.reset_rows(idx)

    def _advance(self, actions: np.ndarray, skip: np.ndarray):
        """One period of every env; rows ``skip`` (just reset) take no draws and keep their start."""
        cfg = self.config
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2), [-1.0, 0.0], [1.0, 1.0])
        a[skip] = 0.0
        d = self._draws.step(skip=skip)
        u, duty = a[:, 0] * cfg.u_max, a[:, 1]
        q_prev = self.q
        q, cs, kappa, y, var = advance(cfg, q_prev, self._cs, self._phase, self._t, u, duty, d)
        moved = np.ones(self.num_envs, dtype=bool)
        moved[skip] = False
        if skip.size:
            q = tuple(np.where(moved, a1, a0) for a0, a1 in zip(q_prev, q))
            cs = np.where(moved, cs, self._cs)
            y = np.where(moved[:, None], y, math.nan)
        reward, term, reached, success, hit, out, err = score(cfg, q_prev, q, a[:, 0], self.target, self.obstacles)
        self.q, self._cs = q, cs
        self._t = np.where(moved, self._t + cfg.dt, self._t)
        self._steps = self._steps + moved
        self._kappa = np.where(moved, kappa, self._kappa)
        self._a = a
        fresh = ~np.isnan(y[:, 0])
        self._held = np.where(fresh[:, None], y, self._held)
        self._fresh = fresh.astype(np.float64)
        if self.estimator is not None:
            self.estimator.step(y, np.stack([u, duty], axis=1))
            if skip.size:
                self.estimator.reset_rows(skip)
        term = term & moved
        trunc = (self._steps >= self.max_steps) & ~term & moved
        reward = np.where(moved, reward, 0.0)
        self._last = (reached & moved, success & moved, hit & moved, out & moved, np.where(moved, err, math.nan))
        return reward, term, trunc

    def _observation(self) -> np.ndarray:
        cfg = self.config
        if self.obs_mode == "measurement":
            p = np.stack([self._held[:, 0], self._held[:, 1], self._t * INSERTION_SPEED], axis=1)
            head = np.stack([p[:, 0] - self.target[:, 0], p[:, 1] - self.target[:, 1], self._fresh,
                             p[:, 2] - self.target[:, 2]], axis=1)
            parts = [head]
        else:
            pose = np.stack(self.q, axis=1) if self.obs_mode == "state" else self.estimator.x[:, :6]
            p = pose[:, :3]
            parts = [p - self.target, pose[:, 3:5], np.sin(pose[:, 5:6]), np.cos(pose[:, 5:6])]
        rel = self.obstacles[:, :, :3] - p[:, None, :]
        present = self.obstacles[:, :, 3:] > 0
        parts.append(np.concatenate([np.where(present, rel, 0.0), self.obstacles[:, :, 3:]], axis=2).reshape(
            self.num_envs, -1))
        parts.append(self._a)
        if self.obs_mode == "estimate":
            sd = self.estimator.sd
            parts.append(sd[:, [0, 1, 3, 4, 5]])
            if self.estimate_curvature:
                parts.append(np.stack([np.exp(np.clip(self.estimator.x[:, 6], -50, 50)) / cfg.scenario.kappa,
                                       sd[:, 6]], axis=1))
        obs = np.concatenate(parts, axis=1)
        obs = np.where(np.isfinite(obs), obs, self._high)  # a diverged filter: still inside the space
        return np.minimum(np.maximum(obs, self._low), self._high).astype(np.float32)

    def _info(self) -> dict:
        reached, success, hit, out, err = self._last if self._last is not None else (
            np.zeros(self.num_envs, bool),) * 4 + (np.full(self.num_envs, math.nan),)
        info = {"t": self._t.copy(), "state": np.stack(self.q, axis=1), "target": self.target.copy(),
                "obstacles": self.obstacles.copy(), "kappa": self._kappa.copy(), "frame": self._held.copy(),
                "reached": reached, "success": success, "obstacle_hit": hit, "out_of_workspace": out,
                "targeting_error": err}
        if self.estimator is not None:
            info["estimate"] = self.estimator.x.copy()
            info["estimate_sd"] = self.estimator.sd
            info["filter_diverged"] = self.estimator.diverged.copy()
        return info

    # -- Gymnasium VectorEnv API -------------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        if options:
            raise ValueError(f"options must be None or empty (no reset options yet), got options={options!r}")
        self._seed(seed)
        self._last = None
        self._reset_rows(np.arange(self.num_envs))
        return self._observation(), self._info()

    def step(self, actions):
        if self._draws is None:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (self.num_envs, 2) or not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be a finite array of shape ({self.num_envs}, 2) [rotation in [-1, 1], "
                             f"duty cycle in [0, 1]], got shape {a.shape}")
        skip = np.flatnonzero(self._done)
        if skip.size:
            self._reset_rows(skip)
        reward, term, trunc = self._advance(a, skip)
        self._done = term | trunc
        return self._observation(), reward, term, trunc, self._info()
