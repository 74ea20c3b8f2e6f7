"""The single Gymnasium environment ``NeedleSteering-v0``."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from needle_gym.envs.inputs import parse_action, parse_seed, reset_options
from needle_gym.envs.render import render_path
from needle_gym.envs.settings import configure_env
from needle_gym.envs.spec import complete_spec
from needle_gym.plant.backend import SCALAR
from needle_gym.plant.draws import ScalarDraws
from needle_gym.plant.step import advance, init_episode, score

__all__ = ["NeedleSteeringEnv", "parse_action"]  # parse_action: re-exported from needle_gym.envs.inputs


class NeedleSteeringEnv(gym.Env):
    """Steer a flexible bevel-tip needle onto a target plane from noisy ultrasound measurements.

    ## Description

    A bevel-tip needle is pushed into tissue at 1 mm/s; the asymmetric tip makes it follow an arc of curvature
    k' (nominally k = 1/122 mm^-1, truly ``k' = k + dk``, paper eq. 8). The only input is the bevel rotation
    speed u (rad/s). The kinematics are the paper's eq. 6 (six states ``x, y, z, alpha, beta, gamma``);
    the task variables are the tip offset ``x`` (mm) and two Euler angles, whose reduced model is eq. 9::

        dx/dt = sin(beta),  dbeta/dt = k' sin(gamma),  dgamma/dt = -k' cos(gamma) tan(beta) + u

    Ultrasound measures ``y = x + noise`` every control period (dt = 0.05 s, 20 Hz). The curvature
    deviation and the measurement imperfections (variance off nominal, breathing, outliers, dropped frames)
    come from a named scenario (``needle_gym.list_scenarios()``). The paper's task (Lou, Zhang & Liang 2022,
    sec. 4) is to bring the tip from s0 = [-3 mm, 4 deg, 15 deg] onto the plane x = 0.

    ## Action Space

    ``Box(-1, 1, (1,), float32)``:

    | Num | Action                                   | Min | Max |
    |-----|------------------------------------------|-----|-----|
    | 0   | bevel rotation speed u / u_max           | -1  | 1   |

    ``u = a * u_max`` rad/s (``u_max`` = 0.5 rad/s by default). Actions outside [-1, 1] are clipped; a NaN or
    infinite action raises ``ValueError``, a string, complex or bool action ``TypeError``
    (:mod:`needle_gym.envs.inputs`).

    ## Observation Space

    ``Box(-inf, inf, (n,), float32)``, by ``obs_mode``:

    | obs_mode      | components                                                                     |
    |---------------|--------------------------------------------------------------------------------|
    | "estimate"    | x_hat (mm), beta_hat, gamma_hat (rad), [sd_x, sd_beta, sd_gamma], x_ref, x_ref', a_prev |
    | "measurement" | y (mm, latest frame; held when a frame is dropped), y_fresh (1 or 0), x_ref, x_ref', a_prev |
    | "state"       | x (mm), beta, gamma (rad) — the true state, an oracle — x_ref, x_ref', a_prev  |

    ``x_ref`` (mm) and ``x_ref'`` (mm/s) come from the reference; ``a_prev`` is the last (clipped) action.
    In ``"estimate"`` mode a filter (``filter=``, default the adaptive SVD-UKF) runs inside the env on the
    measurements, told only the scenario's nominal curvature and nominal noise variance. With
    ``estimate_curvature=True`` it also estimates the curvature (state ``[x, beta, gamma, log k']``, MODEL.md
    §3.1) and the observation is ``x_hat, beta_hat, gamma_hat, kappa_hat (1/mm), [sd_x, sd_beta, sd_gamma,
    sd_kappa], x_ref, x_ref', a_prev`` (``needle_gym.controllers.observation.observation_names``).

    ## Rewards

    ``r = -((x - x_ref) / x_scale)^2 - action_cost * a^2`` per step (x_scale = 1 mm, action_cost = 0.01).
    On termination the step is also charged ``worst_reward`` (-(x_limit/x_scale)^2 - action_cost) for every
    remaining step of the episode, so that leaving the safe region never pays.

    ## Starting State

    ``[x, beta, gamma] = scenario.start + scenario.start_std * N(0, I)`` (the paper's s0, deterministic in
    the paper scenarios), ``y = z = alpha = 0``; ``options={"start_state": [x, beta, gamma]}`` overrides the
    true start only: the filter's prior (estimate mode) stays the scenario's, so the filter starts off by the
    difference. To move both, use a scenario ``get_scenario(name).with_(start=...)``.
    The first measurement is taken at t = 0 (never dropped).

    ## Episode End

    * Termination: |x| > x_limit (15 mm), or |beta| or |gamma| > angle_limit (80 deg; the kinematics are
      singular at |beta| = 90 deg and the feedback-linearising law at |gamma| = 90 deg).
    * Truncation: after ``max_time`` s (the scenario's horizon, 100 s = 100 mm of insertion by default), i.e.
      ``max_time / dt`` steps (2000), which ``env.spec.max_episode_steps`` reports.
    * Stepping a finished episode without ``reset()`` raises ``RuntimeError``.

    ## Arguments

    ``gym.make("NeedleSteering-v0", scenario="paper-table3", obs_mode="estimate", reference="regulate",
    render_mode=None, dt=0.05, substeps=1, u_max=0.5, x_limit=15.0, angle_limit_deg=80.0, x_scale=1.0,
    action_cost=0.01, max_time=None, filter=None, filter_options=None, include_cov=False,
    estimate_curvature=False)``

    * ``scenario``: a name from ``list_scenarios()``, a ``Scenario`` or a dict of its fields (what
      ``EnvSpec.to_json()`` makes of one; :func:`~needle_gym.plant.scenarios.scenario_from_arg`);
    * ``reference``: ``"regulate"`` (x_ref = 0), ``"step"`` (0 then 2 mm at 40 s), ``"sinusoid"`` (0.5 mm,
      period 80 s) or a reference object (:mod:`needle_gym.controllers.references`);
    * ``filter``: a preset name of ``needle_gym.filters.list_filters()`` or a filter object (default ``"asvd-ukf"``);
      ``filter``, ``filter_options`` and ``include_cov=True`` apply to ``obs_mode="estimate"`` only (else
      ValueError);
    * ``estimate_curvature``: the filter estimates ``k'`` too (``obs_mode="estimate"`` only, else ValueError);
    * the numeric settings (``dt, substeps, u_max, x_limit, angle_limit_deg, x_scale, action_cost, max_time``) are
      real numbers (else ``TypeError`` naming the setting) within the ranges :class:`~needle_gym.plant.step.PlantConfig`
      checks (else ``ValueError``), which keep every observation finite and inside ``observation_space`` and every
      reward finite; ``reset(seed=...)`` takes None or an int >= 0 and ``options`` as :mod:`needle_gym.envs.inputs`
      says (a ``start_state`` inside the safe region).

    ``info`` holds ``state`` (true [x, beta, gamma], float64), ``full_state`` (all six), ``curvature`` (true
    k'), ``measurement`` (the latest frame y in mm, held when a frame is dropped, as in the observation),
    ``measurement_fresh`` (True when that frame is new, False when this step's frame was dropped: the filter got
    no update), ``noise_variance`` (true R of that frame), ``t`` (s) and ``x_ref``; in estimate mode also
    ``estimate`` and ``estimate_cov`` (of ``[x, beta, gamma]``), and with
    ``estimate_curvature`` ``curvature_estimate`` and ``curvature_estimate_sd`` (the filter's ``k'`` and its sd,
    1/mm, floats; ``(N,)`` in the vector env). A dropped frame shows as the held frame and
    ``measurement_fresh=False`` rather than NaN, so that two equal episodes give equal infos
    (``gymnasium.utils.env_match.check_environments_match``, ``data_equivalence``).

    ## Vectorized environment

    ``gym.make_vec("NeedleSteering-v0", num_envs=N)`` returns
    :class:`~needle_gym.envs.vector.NeedleSteeringVectorEnv`: the same formulas on arrays of N envs (and one
    batched filter), with next-step autoreset; it takes what ``make_vec`` passes to ``SyncVectorEnv``
    (``max_episode_steps``, seed lists, ``render_mode``). Env i of a vector env reset with ``seed=s`` makes the
    draws, and so follows the trajectory, of a single env reset with ``seed=s + i``.

    ## Version History

    * v0: initial version.

    ## Example

    >>> import gymnasium as gym, numpy as np, needle_gym
    >>> env = gym.make("NeedleSteering-v0", scenario="nominal", obs_mode="state")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, obs.dtype
    ((6,), dtype('float32'))
    >>> obs, reward, terminated, truncated, info = env.step(np.zeros(1, dtype=np.float32))
    >>> round(float(info["t"]), 2), bool(terminated)
    (0.05, False)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, **settings):
        self.observation_space = configure_env(self, 1, **settings)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self._draws: ScalarDraws | None = None
        self._q = None
        self._history = None
        self._done = False

    @property
    def spec(self):
        """The ``EnvSpec`` (from ``gym.make``), with ``max_episode_steps`` the episode length the env keeps."""
        return getattr(self, "_spec", None)

    @spec.setter
    def spec(self, value):
        self._spec = complete_spec(value, self.config.max_steps)

    # -- the episode -------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        s0, _ = reset_options(options, limits=self.config.limits)
        super().reset(seed=parse_seed(seed))
        if self._draws is None or self._draws.rng is not self.np_random:
            self._draws = ScalarDraws(self.np_random)
        cfg = self.config
        q, self._cs, self._phase = init_episode(cfg, self._draws.episode(), SCALAR)
        if s0 is not None:
            q = (float(s0[0]), 0.0, 0.0, 0.0, float(s0[1]), float(s0[2]))
        y, var = self.scenario.noise.measure(self._phase, q, 0.0, self._draws.step(), SCALAR, can_drop=False)
        self._q, self._t, self._k, self._a = q, 0.0, 0, 0.0
        self._ref, self._max_steps = self.reference.at(0.0), cfg.max_steps
        self._y, self._fresh, self._kappa, self._var = y, 1.0, self.scenario.kappa, var
        self._done = False
        if self.estimator is not None:
            self.estimator.reset_rows(0)
        self._history = [(q[2], q[0], self._ref[0])] if self.render_mode else None
        return self._obs(), self._info()

    def step(self, action):
        if self._q is None:
            raise RuntimeError("call reset() before step()")
        if self._done:
            raise RuntimeError("the episode has ended (terminated or truncated at t = "
                               f"{self._t:g} s): call reset() before step()")
        a = parse_action(action)
        a = 1.0 if a > 1.0 else -1.0 if a < -1.0 else a
        cfg = self.config
        u = a * cfg.u_max
        q, self._cs, kappa, y, var = advance(cfg, self._q, self._cs, self._phase, self._t, u, self._draws.step(),
                                             SCALAR)
        self._t = t = self._t + cfg.dt
        self._k += 1
        self._q, self._a, self._kappa, self._var = q, a, kappa, var
        if y == y:
            self._y, self._fresh = y, 1.0
        else:
            self._fresh = 0.0
        self._ref = self.reference.at(t)
        r = self._ref[0]
        reward, terminated = score(cfg, q, r, a, SCALAR)
        truncated = self._k >= self._max_steps
        self._done = terminated or truncated
        if terminated:
            reward += cfg.worst_reward * (self._max_steps - self._k)
        if self.estimator is not None:
            self.estimator.step(y, u)
        if self._history is not None:
            self._history.append((q[2], q[0], r))
        return self._obs(), float(reward), bool(terminated), bool(truncated and not terminated), self._info()

    # -- views -------------------------------------------------------------------------------------------------
    def _obs(self) -> np.ndarray:
        r, dr = self._ref
        q = self._q
        if self.obs_mode == "measurement":
            return np.array((self._y, self._fresh, r, dr, self._a), dtype=np.float32)
        if self.obs_mode == "state":
            return np.array((q[0], q[4], q[5], r, dr, self._a), dtype=np.float32)
        head = self.estimator.observation_row(self.include_cov)
        return np.array((*head, r, dr, self._a), dtype=np.float32)

    def _info(self) -> dict:
        q = self._q
        info = {
            "state": np.array((q[0], q[4], q[5])),
            "full_state": np.array(q),
            "curvature": self._kappa,
            "measurement": self._y,
            "measurement_fresh": self._fresh == 1.0,
            "noise_variance": self._var,
            "t": self._t,
            "x_ref": self._ref[0],
        }
        est = self.estimator
        if est is not None:
            info["estimate"] = est.x[0].copy()
            info["estimate_cov"] = est.P[0].copy()
            info["filter_diverged"] = bool(est.diverged[0])
            if self.estimate_curvature:
                info["curvature_estimate"] = float(est.curvature_estimate[0])
                info["curvature_estimate_sd"] = float(est.curvature_estimate_sd[0])
        return info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' to make().")
            return None
        if self._q is None:
            raise RuntimeError("call reset() before render(): there is no episode to draw yet")
        h = np.asarray(self._history if self._history else np.zeros((0, 3)))
        return render_path(
            h[:, 0], h[:, 1], h[:, 0], h[:, 2], length=self.config.horizon, x_limit=self.config.x_limit
        )
