"""The native vector environment: N needles in one batch, the same formulas as the single env on arrays."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from gymnasium import logger, spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from needle_gym.envs.inputs import parse_actions, parse_seed, reset_options
from needle_gym.envs.render import render_path
from needle_gym.envs.settings import configure_env
from needle_gym.envs.spec import complete_spec
from needle_gym.plant.backend import NUMPY, SCALAR
from needle_gym.plant.draws import BatchDraws, RowDraws
from needle_gym.plant.lean_draws import LeanBatchDraws
from needle_gym.plant.step import advance, init_episode, score

__all__ = ["NeedleSteeringVectorEnv"]

_MODES = (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP, AutoresetMode.DISABLED)
_NONE = np.zeros(0, dtype=np.intp)


class Period(NamedTuple):
    """What one control period of every env gives (``(N,)`` arrays unless said): the full state ``q`` (six
    ``(N,)`` components), the curvature model's state ``cs``, the true curvature ``kappa``, this period's frame
    ``y`` (NaN if dropped) and its noise variance ``var``, the time ``t``, the reference ``ref`` ``(N, 2)``
    (value, rate), ``reward``, ``terminated``, ``truncated``, ``fresh`` (a frame arrived) and ``held`` (the last
    frame received: what the observation shows)."""

    q: tuple
    cs: np.ndarray
    kappa: np.ndarray
    y: np.ndarray
    var: np.ndarray
    t: np.ndarray
    ref: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    fresh: np.ndarray
    held: np.ndarray


#: the columns of one env's row in the float path (:meth:`NeedleSteeringVectorEnv._advance_scalar`): the full state
#: (columns 0-5), then these, looked up once here
_ROW_COLUMNS = ("x", "y_pos", "z", "alpha", "beta", "gamma", "cs", "t", "kappa", "y", "var", "r", "dr", "reward",
                "terminated", "truncated", "fresh", "held")
_CS, _T, _KAPPA, _Y, _VAR, _R, _DR, _REWARD, _TERM, _FRESH, _HELD = (
    _ROW_COLUMNS.index(n) for n in ("cs", "t", "kappa", "y", "var", "r", "dr", "reward", "terminated", "fresh", "held"))
_COPY_ON_RESET = ("_cs", "_phase", "_t", "_k", "_a", "_y", "_fresh", "_var", "_kappa", "_ref", "_done")


class NeedleSteeringVectorEnv(VectorEnv):
    """``num_envs`` needle-steering envs stepped as one batch (see :class:`~needle_gym.envs.single.NeedleSteeringEnv`).

    Same arguments as the single env plus ``num_envs``, ``autoreset_mode`` (``AutoresetMode.NEXT_STEP``, the
    default; ``SAME_STEP``, which returns the reset observation at once and puts the last one in
    ``info["final_obs"]`` / ``info["final_info"]``; or ``DISABLED``: stepping a finished env raises, reset it
    with ``reset(options={"reset_mask": mask})``), ``max_episode_steps`` (truncate there too, as
    ``gym.make(..., max_episode_steps=...)``'s ``TimeLimit`` does, so that ``make_vec`` takes the same kwargs
    for this env as for ``SyncVectorEnv``), ``render_envs`` (the envs :meth:`render` draws, default all) and
    ``lean_draws`` (hold the random draws as :class:`~needle_gym.plant.lean_draws.LeanBatchDraws`: the same numbers in
    1.2 KB per env instead of 15 KB, at a cost in speed; ``None``, the default, chooses it from
    :attr:`LEAN_MIN_ENVS` envs on, so that 10^6 envs fit in 4 GB; its ``np_random`` is then a copy of env 0's
    generator; batches of up to :attr:`SCALAR_MAX_ENVS` envs step on floats either way).

    Equal to ``SyncVectorEnv`` of single envs: after ``reset(seed=s)`` env i draws what a single env reset
    with ``seed=s + i`` draws (``seed=[s0, s1, ...]``: env i draws with ``s_i``), also across autoresets, so it
    follows the same trajectory. Batches of up to :attr:`SCALAR_MAX_ENVS` envs step each env with the single
    env's Python-float code (bit for bit the single env's numbers, and faster than NumPy on tiny arrays);
    larger ones evaluate the same formulas on arrays (to the last few ulps: NumPy and libm may round ``sin``
    differently). ``info`` holds the single env's keys as arrays with a leading axis of ``num_envs``. In
    ``obs_mode="estimate"`` one batched filter serves all envs.

    ``reset(options=...)``: ``{"start_state": (3,) or (N, 3)}`` and Gymnasium's partial reset
    ``{"reset_mask": bool (N,)}`` (only those envs restart, as ``SyncVectorEnv`` resets them: with ``seed`` given,
    env i is reseeded with its seed, else its generator continues; the first reset must reset every env). Other
    keys, and actions that are not real numbers, are refused (:mod:`needle_gym.envs.inputs`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}
    #: Batches up to this many envs step env by env on Python floats (see the class docstring).
    SCALAR_MAX_ENVS = 8
    #: keywords of this class besides the env's (named in the error for an unknown keyword)
    OWN_KWARGS = ("num_envs", "autoreset_mode", "max_episode_steps", "render_envs", "lean_draws")
    #: ``lean_draws=None`` holds the draws as :class:`~needle_gym.plant.lean_draws.LeanBatchDraws` from this many
    #: envs on
    LEAN_MIN_ENVS = 2**17

    def __init__(self, num_envs: int = 1, *, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, render_envs=None, lean_draws: bool | None = None,
                 **settings):
        if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer, float)) \
                or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got num_envs={num_envs!r}")
        self._spec = None
        self.num_envs = n = int(num_envs)
        self.single_observation_space = configure_env(self, n, **settings)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode not in _MODES:
            raise ValueError(f"autoreset_mode must be an AutoresetMode (NEXT_STEP, SAME_STEP or DISABLED), "
                             f"got autoreset_mode={autoreset_mode!r}")
        if max_episode_steps is not None and (isinstance(max_episode_steps, bool) or
                                              int(max_episode_steps) != max_episode_steps or max_episode_steps < 1):
            raise ValueError(f"max_episode_steps must be None or an integer >= 1, got "
                             f"max_episode_steps={max_episode_steps!r}")
        self.max_episode_steps = None if max_episode_steps is None else int(max_episode_steps)
        self._limit = min(self.config.max_steps, self.max_episode_steps or self.config.max_steps)
        envs = range(n) if render_envs is None else [int(i) for i in np.atleast_1d(render_envs)]  # (no list of 10^6)
        if any(not 0 <= i < n for i in envs):
            raise ValueError(f"render_envs must be env indices in [0, {n}), got render_envs={render_envs!r}")
        self.render_envs = envs
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._scalar = n <= self.SCALAR_MAX_ENVS
        if lean_draws is not None and not isinstance(lean_draws, (bool, np.bool_)):
            raise TypeError(f"lean_draws must be None (automatic), True or False, got lean_draws={lean_draws!r}")
        self.lean_draws = bool(n >= self.LEAN_MIN_ENVS if lean_draws is None else lean_draws) and not self._scalar
        self._worst = self.config.worst_reward
        self._draws: BatchDraws | RowDraws | None = None
        self._q = self._rows = self._full = None

    @property
    def spec(self):
        """The ``EnvSpec`` (from ``make_vec``), with ``max_episode_steps`` the episode length the env keeps."""
        return self._spec

    @spec.setter
    def spec(self, value):
        self._spec = complete_spec(value, self._limit)

    # -- seeding and resets ------------------------------------------------------------------------------------
    def _seed(self, seeds: list, idx: np.ndarray) -> None:
        """New generators for envs ``idx`` from ``seeds`` (one per env; None keeps an env's generator)."""
        if self._draws is None:
            draws = RowDraws if self._scalar else LeanBatchDraws if self.lean_draws else BatchDraws
            self._draws = draws([seeding.np_random(s)[0] for s in seeds])
        else:
            for i in idx.tolist():
                if seeds[i] is not None:
                    self._draws.reseed(i, seeding.np_random(seeds[i])[0])
        self._np_random = self._draws.rng(0)
        self._np_random_seed = seeds[0] if seeds[0] is not None else self._np_random_seed

    def _start_rows(self, idx: np.ndarray, start_state=None):
        """The starts of new episodes in envs ``idx``: ``(q components, curvature state, phase, y, var)``; the
        true start ``[x, beta, gamma]`` of env i replaced by ``start_state[i]`` if given (before the first frame)."""
        cfg, noise = self.config, self.scenario.noise
        if not self._scalar:
            q, cs, ph = init_episode(cfg, self._draws.episode(idx), NUMPY)
            if start_state is not None:
                s = start_state[idx]
                q = (s[:, 0].copy(), q[1], q[2], q[3], s[:, 1].copy(), s[:, 2].copy())
            y, var = noise.measure(ph, q, 0.0, self._draws.step(idx), NUMPY, can_drop=False)
            return q, cs, ph, y, var
        rows = []
        for i, d in zip(idx.tolist(), self._draws.episode(idx)):
            q, cs, ph = init_episode(cfg, d, SCALAR)
            if start_state is not None:
                x0, b0, g0 = start_state[i].tolist()
                q = (x0, q[1], q[2], q[3], b0, g0)
            y, var = noise.measure(ph, q, 0.0, self._draws.step([i])[0], SCALAR, can_drop=False)
            rows.append((*q, cs, ph, y, var))
        out = np.array(rows).T
        return tuple(out[:6]), out[6], out[7], out[8], out[9]

    def _reset_rows(self, idx: np.ndarray, start_state=None) -> None:
        """Start new episodes in envs ``idx`` (state, measurement at t = 0, filter)."""
        q, cs, ph, y, var = self._start_rows(idx, start_state)
        self._rows = self._full = None  # the float path's copies of the state are stale
        for name in _COPY_ON_RESET:  # new arrays: the infos already returned keep their values
            setattr(self, name, getattr(self, name).copy())
        self._q = tuple(comp.copy() for comp in self._q)
        for comp, new in zip(self._q, q):  # the six component arrays (N,)
            comp[idx] = new
        self._cs[idx], self._phase[idx] = cs, ph
        self._t[idx], self._k[idx], self._a[idx] = 0.0, 0, 0.0
        self._y[idx], self._fresh[idx], self._var[idx] = y, True, var
        self._kappa[idx] = self.scenario.kappa
        self._ref[idx] = self.reference(np.zeros(idx.size))[:, :2]
        self._done[idx] = False
        if self.estimator is not None:
            self.estimator.reset_rows(idx)
        if self._hist is not None:
            for i in set(idx.tolist()).intersection(self._hist):
                self._hist[i] = [(self._q[2][i], self._q[0][i], self._ref[i, 0])]

    def reset(self, *, seed=None, options: dict | None = None):
        """Start new episodes in every env, or with ``options={"reset_mask": mask}`` (Gymnasium's partial reset;
        how ``AutoresetMode.DISABLED`` restarts finished envs) only in the envs where ``mask`` is True, the others
        going on. ``seed``: env i gets ``seed + i`` (or ``seed[i]``), only the reset envs are reseeded."""
        n = self.num_envs
        start, mask = reset_options(options, n, self.config.limits)
        if mask is not None and not mask.any():
            raise ValueError(f"options['reset_mask'] must be True for at least one env (as SyncVectorEnv's), got "
                             f"{mask!r}")
        if mask is not None and self._q is None and not mask.all():
            raise RuntimeError(f"call reset() before a partial reset: the first reset() resets every env, so "
                               f"options['reset_mask'] must be all True, got {mask!r}")
        idx = np.arange(n) if mask is None else np.flatnonzero(mask)
        seeds = parse_seed(seed, n)
        if seed is not None or self._draws is None:
            self._seed(seeds, idx)
        if self._q is None or mask is None:
            self._q = tuple(np.zeros(n) for _ in range(6))  # the state: component i of every env, (N,) each
            self._cs, self._phase = np.zeros(n), np.zeros(n)
            self._t, self._k, self._a = np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n)
            self._y, self._fresh, self._var = np.zeros(n), np.ones(n, dtype=bool), np.zeros(n)
            self._kappa, self._ref = np.zeros(n), np.zeros((n, 2))
            self._done = np.zeros(n, dtype=bool)
            self._hist = {i: [] for i in self.render_envs} if self.render_mode else None
        self._reset_rows(idx, start)
        return self._obs(), self._info()

    # -- stepping ----------------------------------------------------------------------------------------------
    def _advance_scalar(self, a: np.ndarray, k: np.ndarray, skip: np.ndarray):
        """One period of every env on Python floats (the single env's code path, env by env)."""
        cfg, ref_at = self.config, self.reference.at
        dt, u_max, worst, n_max = cfg.dt, cfg.u_max, self._worst, cfg.max_steps
        limit = n_max + 1 if self.max_episode_steps is None else self.max_episode_steps  # TimeLimit's
        state = self._rows  # per env (x, y, z, alpha, beta, gamma, curvature state, t) as floats
        if state is None:
            state = list(zip(*[c.tolist() for c in self._q], self._cs.tolist(), self._t.tolist()))
            self._phases = self._phase.tolist()
        rows = []
        for s, ph, ai, ki, d, held in zip(state, self._phases, a.tolist(), k.tolist(), self._draws.step(skip=skip),
                                          self._y.tolist()):
            q, c, kappa, y, var = advance(cfg, s[:6], s[6], ph, s[7], ai * u_max, d, SCALAR)
            t = s[7] + dt
            r, dr = ref_at(t)
            reward, term = score(cfg, q, r, ai, SCALAR)
            if term:
                reward += worst * (n_max - ki)
            fresh = y == y
            rows.append((*q, c, t, kappa, y, var, r, dr, reward, term, (ki >= n_max and not term) or ki >= limit,
                         fresh, y if fresh else held))  # the columns of _ROW_COLUMNS
        self._rows = rows
        rows_array = np.array(rows)
        self._full = rows_array[:, :6].copy()  # info["full_state"] of this step (None once a reset changes it)
        out = rows_array.T  # (18, n) views: never written in place (resets copy them first)
        flags = out[_TERM:_FRESH + 1].astype(bool)  # terminated, truncated, fresh
        return Period(q=tuple(out[:6]), cs=out[_CS], kappa=out[_KAPPA], y=out[_Y], var=out[_VAR], t=out[_T],
                      ref=out[_R:_DR + 1].T, reward=out[_REWARD], terminated=flags[0], truncated=flags[1],
                      fresh=flags[2], held=out[_HELD])

    def _advance_numpy(self, a: np.ndarray, k: np.ndarray, skip: np.ndarray):
        """One period of every env on arrays."""
        cfg = self.config
        q, cs, kappa, y, var = advance(cfg, self._q, self._cs, self._phase, self._t, a * cfg.u_max,
                                       self._draws.step(skip=skip), NUMPY)
        t = self._t + cfg.dt
        ref = self.reference(t)[:, :2]
        reward, term = score(cfg, q, ref[:, 0], a, NUMPY)
        reward = reward + np.where(term, self._worst * (cfg.max_steps - k), 0.0)
        trunc = (k >= cfg.max_steps) & ~term
        if self.max_episode_steps is not None:  # what gym.make's TimeLimit adds
            trunc |= k >= self.max_episode_steps
        fresh = y == y
        return Period(q=q, cs=cs, kappa=kappa, y=y, var=var, t=t, ref=ref, reward=reward, terminated=term,
                      truncated=trunc, fresh=fresh, held=np.where(fresh, y, self._y))

    def step(self, actions):
        if self._q is None:
            raise RuntimeError("call reset() before step()")
        n, cfg = self.num_envs, self.config
        a = parse_actions(actions, n)  # (n,) finite float64, or TypeError / ValueError naming the misuse
        if self._scalar:  # a few envs: Python floats are cheaper than NumPy calls (the same clipped values)
            a = np.array([1.0 if v > 1.0 else -1.0 if v < -1.0 else v for v in a.tolist()])
        else:
            a = np.minimum(np.maximum(a, -1.0), 1.0)
        mode = self.autoreset_mode
        redo = _NONE
        if (True in self._done.tolist()) if self._scalar else self._done.any():  # (a few envs: a list is cheaper)
            redo = np.flatnonzero(self._done)
            if mode is AutoresetMode.DISABLED:
                raise RuntimeError(f"envs {redo.tolist()} have finished their episodes (terminated or truncated) "
                                   f"and autoreset_mode is DISABLED: reset(options={{'reset_mask': mask}}) first")
        self._k = k = self._k + 1
        step = self._advance_scalar if self._scalar else self._advance_numpy
        # y: this period's frame (NaN if dropped); held: the last frame received (what the observation shows)
        p = step(a, k, redo)
        self._q, self._cs, self._t, self._ref = p.q, p.cs, p.t, p.ref
        self._a, self._kappa, self._var = a, p.kappa, p.var
        self._fresh, self._y = p.fresh, p.held
        y, reward, terminated, truncated = p.y, p.reward, p.terminated, p.truncated
        if self.estimator is not None:
            if n == 1:  # floats: the single env's filter kernel
                self.estimator.step(float(y[0]), float(a[0]) * cfg.u_max)
            else:
                self.estimator.step(y, a * cfg.u_max)
        self._record(redo)
        info_extra = {}
        if mode is AutoresetMode.NEXT_STEP:
            if redo.size:
                self._reset_rows(redo)
                reward[redo] = 0.0
                terminated[redo] = False
                truncated[redo] = False
            self._done = terminated | truncated
        else:
            mask = terminated | truncated
            self._done = mask.copy()
            if mode is AutoresetMode.SAME_STEP and mask.any():
                info_extra = {"final_obs": self._obs(), "final_info": self._info(), "_final_obs": mask,
                              "_final_info": mask}
                self._reset_rows(np.flatnonzero(mask))
        info = self._info()
        info.update(info_extra)
        return self._obs(), reward, terminated, truncated, info

    # -- views -------------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        n = self.num_envs
        ref = self._ref
        out = np.empty((n, self.single_observation_space.shape[0]), dtype=np.float32)
        q = self._q
        if self.obs_mode == "measurement":
            out[:, 0], out[:, 1] = self._y, self._fresh
        elif self.obs_mode == "state":
            out[:, 0], out[:, 1], out[:, 2] = q[0], q[4], q[5]
        elif n == 1:
            out[0, :-3] = self.estimator.observation_row(self.include_cov)
        else:
            out[:, :-3] = self.estimator.observation(self.include_cov)
        out[:, -3], out[:, -2], out[:, -1] = ref[:, 0], ref[:, 1], self._a
        return out

    def _info(self) -> dict:
        # Snapshots: the env never writes these arrays after this step (it replaces them; a reset copies first).
        # What the caller writes into them never reaches the simulation: Q is new (the float path's, made this
        # step) and the two arrays a step reads again, the held frame and t, are copies. (The others are the env's
        # until its next step: written into, they show in what a partial reset returns for the envs that go on;
        # copying them too costs a few per cent of a 1-env step.)
        Q = np.array(self._q).T if self._full is None else self._full
        info = {
            "state": Q[:, [0, 4, 5]],
            "full_state": Q,
            "curvature": self._kappa,
            "measurement": self._y.copy(),
            "measurement_fresh": self._fresh,
            "noise_variance": self._var,
            "t": self._t.copy(),
            "x_ref": self._ref[:, 0],
        }
        est = self.estimator
        if est is not None:
            info["estimate"] = est.x.copy()
            info["estimate_cov"] = est.P.copy()
            info["filter_diverged"] = np.array(est.diverged, dtype=bool)
            if self.estimate_curvature:
                info["curvature_estimate"] = est.curvature_estimate
                info["curvature_estimate_sd"] = est.curvature_estimate_sd
        return info

    def _record(self, skip: np.ndarray) -> None:
        """Append this step's point to the drawn envs' paths (not to envs ``skip``, which start anew)."""
        if self._hist is not None:
            q0, q2, r = self._q[0], self._q[2], self._ref[:, 0]
            for i, h in self._hist.items():
                if i not in skip:
                    h.append((q2[i], q0[i], r[i]))

    def render(self):
        """A tuple of RGB images, the path of each env of ``render_envs`` (default all) since its last reset
        (``render_mode="rgb_array"``), as ``VectorEnv.render`` of ``SyncVectorEnv`` returns."""
        if self.render_mode is None:
            logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make_vec().")
            return None
        return tuple(self.frame(i) for i in self.render_envs)

    def frame(self, i: int):
        """Env ``i``'s path since its last reset as an RGB image (``render_mode="rgb_array"``; ``i`` one of
        ``render_envs``), else None."""
        if self.render_mode is None:
            return None
        if self._q is None:
            raise RuntimeError("call reset() before render(): there is no episode to draw yet")
        if i not in self._hist:
            raise ValueError(f"env {i!r} is not drawn: render_envs={self.render_envs}")
        h = np.asarray(self._hist[i])
        return render_path(h[:, 0], h[:, 1], h[:, 0], h[:, 2], length=self.config.horizon,
                           x_limit=self.config.x_limit)
