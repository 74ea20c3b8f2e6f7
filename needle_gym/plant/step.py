"""The batched core of the plant: one set of pure functions behind the single env, the vector env and studies.

A plant step (one control period ``dt``) is: draw the true curvature from the scenario's curvature model,
integrate the full kinematics (eq. 6) with RK4 under a zero-order hold on the rotation speed, measure the tip
offset with the scenario's sensor (:class:`~needle_gym.plant.ultrasound.Ultrasound`), and score the step. Every function
takes the state as a tuple of components, the named draws of :mod:`needle_gym.plant.draws` and a namespace ``xp``
(:mod:`needle_gym.plant.backend`): Python floats for a single env, arrays of shape (N,) for N envs — the same
formulas, so a single env is a batch of one.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numpy as np

from needle_gym.controllers.observation import BOUNDS
from needle_gym.plant.backend import SCALAR
from needle_gym.plant.checks import check_safe_start, real_setting
from needle_gym.plant.draws import ResetDraws, StepDraws
from needle_gym.plant.kinematics import full_rates, rk4, rk4_full_float
from needle_gym.plant.scenarios import Scenario, get_scenario

__all__ = ["PlantConfig", "init_episode", "advance", "score"]

#: the observation space's bound on lengths, mm (needle_gym.controllers.observation.BOUNDS["x"])
X_BOUND = BOUNDS["x"][1]
#: RK4 steps per control period at most (1 is accurate to ~1e-12; more only costs time)
MAX_SUBSTEPS = 1000
#: control periods per episode at most (horizon / dt)
MAX_STEPS = 10**9
#: the start draws ``start + start_std * N(0, 1)`` must stay in the safe region out to this many sds (a draw beyond
#: has probability below 2e-9 per component): a wider ``start_std`` is refused
START_SD_REACH = 6.0


@dataclass(frozen=True)
class PlantConfig:
    """Everything that defines the plant and the task besides the random draws.

    Attributes:
        scenario: the :class:`~needle_gym.plant.scenarios.Scenario` (or its name).
        dt: control period in s (the paper's sampling time 0.05 s).
        substeps: RK4 steps per control period (1 is accurate to ~1e-12 here; see the tests).
        u_max: largest bevel rotation speed in rad/s; the env's action a in [-1, 1] means u = a * u_max.
        x_limit: the episode terminates when |x| exceeds this (mm).
        angle_limit: ... or when |beta| or |gamma| exceeds this (rad); the feedback-linearising law is
            singular at 90 deg and the kinematics at |beta| = 90 deg.
        x_scale: tracking errors are measured in units of x_scale mm in the reward.
        action_cost: weight of a^2 (normalised action) in the reward.
        max_time: episode length in s (None: the scenario's horizon).
    """

    scenario: Scenario | str = "paper-table3"
    dt: float = 0.05
    substeps: int = 1
    u_max: float = 0.5
    x_limit: float = 15.0
    angle_limit: float = math.radians(80.0)
    x_scale: float = 1.0
    action_cost: float = 0.01
    max_time: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "scenario", get_scenario(self.scenario))
        # the ranges keep every number the env returns finite and its observation inside observation_space:
        # a control period moves x by at most dt mm (1 mm/s insertion), so x stays within X_BOUND mm on the step
        # that crosses x_limit; rewards stay finite (worst_reward * max_steps <= ~1e23)
        checks = (  # (name, what is allowed, the test of its float value), in this order (u_max's range uses dt)
            ("dt", "a control period in (0, 1] s", lambda v: 0 < v <= 1),
            ("u_max", "a rotation speed > 0 rad/s of at most pi/2 rad per control period (u_max * dt)",
             lambda v: 0 < v * self.dt <= math.pi / 2),
            ("x_limit", f"a bound in (0, {X_BOUND - 1:g}] mm (|x| <= {X_BOUND:g} mm in the observation space, "
             "less one period's motion)", lambda v: 0 < v <= X_BOUND - 1),
            ("x_scale", "a length >= 1e-3 mm", lambda v: v >= 1e-3),
            ("action_cost", "a weight in [0, 1e6]", lambda v: 0 <= v <= 1e6),
        )
        for name, allowed, ok in checks:
            value = getattr(self, name)
            if not ok(real_setting(name, value, allowed)):
                raise ValueError(f"{name} must be {allowed}, got {name}={value!r}")
        allowed = "an angle in (0, pi/2) rad (the env's angle_limit_deg in (0, 90) deg)"
        if not 0 < real_setting("angle_limit", self.angle_limit, allowed) < math.pi / 2:
            raise ValueError(f"angle_limit must be {allowed}, got angle_limit={self.angle_limit!r}")
        if isinstance(self.substeps, (bool, np.bool_)) or not isinstance(self.substeps, numbers.Real) \
                or not math.isfinite(self.substeps) or int(self.substeps) != self.substeps \
                or not 1 <= self.substeps <= MAX_SUBSTEPS:
            raise ValueError(f"substeps must be an integer in [1, {MAX_SUBSTEPS}] (RK4 steps per control period; "
                             f"1 is accurate to ~1e-12), got substeps={self.substeps!r}")
        object.__setattr__(self, "substeps", int(self.substeps))
        if self.max_time is not None:
            v = real_setting("max_time", self.max_time, "None or an episode length > 0 s")
            if not v > 0:
                raise ValueError(f"max_time must be None or > 0 s, got max_time={self.max_time!r}")
        steps = self.horizon / self.dt
        if not 1 <= round(steps) <= MAX_STEPS:
            raise ValueError(f"an episode must last 1 to {MAX_STEPS:.0e} control periods (horizon / dt), got "
                             f"{steps:.6g} from horizon {self.horizon:g} s (max_time={self.max_time!r} or the "
                             f"scenario's) and dt={self.dt!r}")
        sc = self.scenario
        check_safe_start("the scenario's start", sc.start, sc.start, self.limits)
        reach = np.abs(np.asarray(sc.start)) + START_SD_REACH * np.asarray(sc.start_std)  # the draws stay inside
        check_safe_start(f"the scenario's start +/- {START_SD_REACH:g} start_std", reach,
                         f"start={sc.start!r}, start_std={sc.start_std!r}", self.limits)

    @property
    def limits(self) -> tuple[float, float]:
        """``(x_limit, angle_limit)``: the safe region, where a start state must lie."""
        return self.x_limit, self.angle_limit

    @property
    def horizon(self) -> float:
        """Episode length in s."""
        return self.scenario.horizon if self.max_time is None else self.max_time

    @property
    def max_steps(self) -> int:
        """Control periods per episode (truncation)."""
        return int(round(self.horizon / self.dt))

    @property
    def worst_reward(self) -> float:
        """The lowest reward a step inside the safe region can earn: ``-(x_limit/x_scale)^2 - action_cost``."""
        return -((self.x_limit / self.x_scale) ** 2) - self.action_cost


def init_episode(cfg: PlantConfig, draws: ResetDraws, xp):
    """Start of an episode from the reset draws: ``(q, curvature_state, sensor_state)``.

    ``q = (x, y, z, alpha, beta, gamma)`` with ``[x, beta, gamma] = start + start_std * [draws.start_x,
    draws.start_beta, draws.start_gamma]`` and ``y = z = alpha = 0``.
    """
    sc = cfg.scenario
    start = (draws.start_x, draws.start_beta, draws.start_gamma)
    x0, b0, g0 = (m + sd * n for m, sd, n in zip(sc.start, sc.start_std, start))
    zero = 0.0 * x0
    q = (x0, zero, zero, zero, b0, g0)
    return q, sc.curvature.init(draws.offset, draws.drift, xp), sc.noise.init(draws, xp)


def advance(cfg: PlantConfig, q, cstate, phase, t, u, draws: StepDraws, xp):
    """One control period from time ``t`` with rotation speed ``u`` (rad/s) and the step's ``draws``.

    Returns ``(q_next, cstate_next, kappa_true, y, R_true)``: the true curvature used over the period,
    the sensor's frame of the new tip offset (NaN when dropped) and its true noise variance. ``q`` holds the
    six components, floats (``SCALAR``: the written-out :func:`~needle_gym.plant.kinematics.rk4_full_float`) or arrays
    of one shape (``NUMPY``: the generic :func:`~needle_gym.plant.kinematics.rk4`); the same numbers either way.
    """
    sc = cfg.scenario
    kappa, cstate = sc.curvature.step(cstate, sc.kappa, t, q[2], draws.curvature, draws.drift, cfg.dt, xp)
    if xp is SCALAR:
        q = rk4_full_float(q, cfg.dt, cfg.substeps, kappa, u)
    else:
        q = rk4(full_rates, q, cfg.dt, cfg.substeps, kappa, u, 1.0, xp)
    y, var = sc.noise.measure(phase, q, t + cfg.dt, draws, xp)
    return q, cstate, kappa, y, var


def score(cfg: PlantConfig, q, r, a, xp):
    """``(reward, terminated)`` of a step that ended in ``q`` with reference ``r`` and normalised action ``a``.

    reward = -((x - r) / x_scale)^2 - action_cost * a^2. Termination (|x| > x_limit, |beta| or |gamma| >
    angle_limit, or a non-finite state) is charged ``worst_reward`` for every remaining step by the env, so
    leaving the safe region never pays.
    """
    x, beta, gamma = q[0], q[4], q[5]
    e = (x - r) / cfg.x_scale
    reward = -(e * e) - cfg.action_cost * (a * a)
    lim = cfg.angle_limit
    bad = (xp.abs(x) > cfg.x_limit) | (xp.abs(beta) > lim) | (xp.abs(gamma) > lim)
    # NaN compares False above: catch it explicitly
    bad = bad | (x != x) | (beta != beta) | (gamma != gamma)
    return reward, bad
