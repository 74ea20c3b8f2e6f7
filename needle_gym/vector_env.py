"""The native vector environment: N needles in one batch, the same formulas as the single env on arrays."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .backend import NUMPY
from .core import advance, init_episode, score
from .draws import BatchDraws
from .dynamics import REDUCED_INDEX
from .env_setup import configure_env
from .inputs import parse_actions, reset_options
from .render import render_path

__all__ = ["NeedleSteeringVectorEnv"]

_REDUCED = list(REDUCED_INDEX)  # [x, beta, gamma] inside the full state


class NeedleSteeringVectorEnv(VectorEnv):
    """``num_envs`` needle-steering envs stepped as one batch (see :class:`~needle_gym.env.NeedleSteeringEnv`).

    Same arguments as the single env plus ``num_envs`` and ``autoreset_mode`` (``AutoresetMode.NEXT_STEP``,
    the default, or ``AutoresetMode.SAME_STEP``, which returns the reset observation at once and puts the
    last one in ``info["final_obs"]`` / ``info["final_info"]``). Each env has its own generator: after
    ``reset(seed=s)`` env i draws what a single env reset with ``seed=s + i`` draws, so it follows the same
    trajectory (to the last few ulps: the single env evaluates the formulas on Python floats). ``info`` holds
    the single env's keys as arrays with a leading axis of ``num_envs``. In ``obs_mode="estimate"`` one
    batched filter serves all envs. ``reset(options=...)``: ``{"start_state": (3,) or (N, 3)}`` and Gymnasium's
    partial reset ``{"reset_mask": bool (N,)}`` (only those envs restart; no ``seed`` with it); other keys, and
    actions that are not real numbers, are refused (:mod:`needle_gym.inputs`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20, "autoreset_mode": AutoresetMode.NEXT_STEP}
    #: keywords of this class besides the env's (named in the error for an unknown keyword)
    OWN_KWARGS = ("num_envs", "autoreset_mode")

    def __init__(self, num_envs: int = 1, *, autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
                 **settings):
        if isinstance(num_envs, (bool, np.bool_)) or not isinstance(num_envs, (int, np.integer, float)) \
                or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got num_envs={num_envs!r}")
        self.num_envs = n = int(num_envs)
        self.single_observation_space = configure_env(self, n, **settings)
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP, got {autoreset_mode!r}"
            ) from None
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be AutoresetMode.NEXT_STEP or SAME_STEP, got {autoreset_mode!r}")
        self.metadata = {**self.metadata, "autoreset_mode": mode}
        self.autoreset_mode = mode
        self.single_action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, n)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._draws: BatchDraws | None = None
        self._q = None

    # -- seeding and resets ------------------------------------------------------------------------------------
    def _seed(self, seed) -> None:
        n = self.num_envs
        if seed is None:
            root, _ = seeding.np_random(None)
            seeds = root.integers(0, 2**31 - 1, size=n).tolist()
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be None, an int or {n} ints (one per env), got {len(seeds)} seeds")
        self._rngs = [seeding.np_random(s)[0] for s in seeds]
        self._np_random = self._rngs[0]
        self._draws = BatchDraws(self._rngs)

    def _reset_rows(self, idx: np.ndarray, start_state=None) -> None:
        """Start new episodes in envs ``idx`` (state, measurement at t = 0, filter)."""
        cfg = self.config
        q, cs, ph = init_episode(cfg, self._draws.episode(idx), NUMPY)
        if start_state is not None:
            q = (start_state[idx, 0], q[1], q[2], q[3], start_state[idx, 1], start_state[idx, 2])
        for comp, new in zip(self._q, q):  # the six component arrays (N,)
            comp[idx] = new
        self._cs[idx] = cs
        self._phase[idx] = ph
        y, var = self.scenario.noise.measure(ph, q, 0.0, self._draws.step(idx), NUMPY, can_drop=False)
        self._t[idx] = 0.0
        self._k[idx] = 0
        self._a[idx] = 0.0
        self._y[idx], self._fresh[idx], self._var[idx] = y, 1.0, var
        self._kappa[idx] = self.scenario.kappa
        self._y_now[idx] = y
        self._ref[idx] = self.reference(self._t[idx])
        if self.estimator is not None:
            self.estimator.reset_rows(idx)

    def reset(self, *, seed=None, options: dict | None = None):
        start, mask = reset_options(options, self.num_envs)
        if mask is not None:
            return self._reset_masked(mask, seed, start)
        super().reset(seed=seed)
        if seed is not None or self._draws is None:
            self._seed(seed)
        n = self.num_envs
        self._q = tuple(np.zeros(n) for _ in range(6))  # the state: component i of every env, (N,) each
        self._cs, self._phase = np.zeros(n), np.zeros(n)
        self._t, self._k, self._a = np.zeros(n), np.zeros(n, dtype=np.int64), np.zeros(n)
        self._y, self._fresh, self._var = np.zeros(n), np.ones(n), np.zeros(n)
        self._kappa, self._y_now = np.zeros(n), np.zeros(n)
        self._done = np.zeros(n, dtype=bool)
        self._ref = np.zeros((n, 4))
        self._reset_rows(np.arange(n), start)
        self._history = [] if self.render_mode else None
        self._record()
        return self._obs(), self._info()

    def _reset_masked(self, mask, seed, start):
        """Gymnasium's partial reset ``options={"reset_mask": mask}``: new episodes in the envs where ``mask`` is
        True (their generators continue, as a single env's ``reset()`` without a seed); the others go on."""
        if self._q is None:
            raise RuntimeError("call reset() before a partial reset with options['reset_mask']")
        if seed is not None:
            raise ValueError(f"seed={seed!r} with options['reset_mask'] is not supported (the batch is seeded at "
                             "once): reset(seed=s) reseeds every env, env i with s + i")
        idx = np.flatnonzero(mask)
        self._reset_rows(idx, start)
        self._done[idx] = False
        self._record()
        return self._obs(), self._info()

    # -- stepping ----------------------------------------------------------------------------------------------
    def step(self, actions):
        if self._q is None:
            raise RuntimeError("call reset() before step()")
        n, cfg = self.num_envs, self.config
        a = np.clip(parse_actions(actions, n), -1.0, 1.0)
        u = a * cfg.u_max
        redo = np.flatnonzero(self._done) if self.autoreset_mode is AutoresetMode.NEXT_STEP else None
        q, cs, kappa, y, var = advance(cfg, self._q, self._cs, self._phase, self._t, u, self._draws.step(), NUMPY)
        self._q = q
        self._cs = cs
        self._t = self._t + cfg.dt
        self._ref = ref = self.reference(self._t)
        self._k = self._k + 1
        self._a, self._kappa, self._var, self._y_now = a, kappa, var, y
        fresh = y == y
        self._fresh = fresh.astype(np.float64)
        self._y = np.where(fresh, y, self._y)
        reward, terminated = score(cfg, q, ref[:, 0], a, NUMPY)
        truncated = (self._k >= cfg.max_steps) & ~terminated
        reward = reward + np.where(terminated, cfg.worst_reward * (cfg.max_steps - self._k), 0.0)
        if self.estimator is not None:
            self.estimator.step(y, u)
        info_extra = {}
        if redo is not None:
            if redo.size:
                self._draws.unstep(redo)
                self._reset_rows(redo)
                reward[redo] = 0.0
                terminated[redo] = False
                truncated[redo] = False
            self._done = terminated | truncated
        else:
            done = np.flatnonzero(terminated | truncated)
            if done.size:
                mask = terminated | truncated
                info_extra = {"final_obs": self._obs(), "final_info": self._info(), "_final_obs": mask,
                              "_final_info": mask}
                self._reset_rows(done)
        self._record()
        info = self._info()
        info.update(info_extra)
        return self._obs(), reward.astype(np.float64), terminated, truncated, info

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
        else:
            out[:, :-3] = self.estimator.observation(self.include_cov)
        out[:, -3], out[:, -2], out[:, -1] = ref[:, 0], ref[:, 1], self._a
        return out

    def _info(self) -> dict:
        q = self._q
        Q = np.array(q)  # (6, N)
        info = {
            "state": Q[_REDUCED].T.copy(),
            "full_state": Q.T.copy(),
            "curvature": self._kappa.copy(),
            "measurement": self._y_now.copy(),
            "noise_variance": self._var.copy(),
            "t": self._t.copy(),
            "x_ref": self._ref[:, 0].copy(),
        }
        est = self.estimator
        if est is not None:
            info["estimate"] = est.x.copy()
            info["estimate_cov"] = est.P.copy()
            if self.estimate_curvature:
                info["curvature_estimate"] = est.curvature_estimate
                info["curvature_estimate_sd"] = est.curvature_estimate_sd
        return info

    def _record(self) -> None:
        if self._history is not None:
            self._history.append((self._q[2][0], self._q[0][0], self.reference(self._t[:1])[0, 0], self._k[0]))
            if self._k[0] == 0:
                self._history = self._history[-1:]

    def render(self):
        """The path of env 0 since its last reset, as an RGB image (``render_mode="rgb_array"``)."""
        if self.render_mode is None:
            return None
        if self._q is None:
            raise RuntimeError("call reset() before render(): there is no episode to draw yet")
        h = np.asarray(self._history)
        return render_path(h[:, 0], h[:, 1], h[:, 0], h[:, 2], length=self.config.horizon,
                           x_limit=self.config.x_limit)
