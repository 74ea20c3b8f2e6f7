"""The 3-D task's plant: draws, the episode's target and obstacles, one control period, and its score.

A control period of length ``dt``: the true curvature ``k'`` from the scenario's curvature model (the 2-D env's,
:mod:`needle_gym.plant.curvature`), the duty-cycled curvature ``k_eff = (1 - d) k'`` (below), RK4 of the full
kinematics eq. 6 (:func:`needle_gym.plant.kinematics.rk4` on :func:`~needle_gym.plant.kinematics.full_rates`,
insertion at 1 mm/s, zero-order hold on the rotation rate ``u`` and the duty cycle ``d``), the transverse ultrasound
frame (:class:`~needle_gym.target3d.sensor.TransverseUltrasound`), and the score. Every function works on ``(N,)``
arrays: a single env is a batch of one.

**Duty cycling** (Minhas, Engh, Fenske & Riviere 2007; the variable-curvature model of Patil et al. 2014): spinning
the needle for a fraction ``d`` of each period at a rate far above the control rate cancels the bevel's deflection
over that fraction, so the period's path is an arc of curvature ``(1 - d) k'``. We use this linear, averaged model:
it holds when a spin period is short beside ``dt`` (0.1 s here: spinning at >= 10 rev/s; Minhas et al. measured the
linear law in gel phantoms, Majewicz et al. 2014 found it only roughly linear in ex vivo tissue, an error the
curvature-unknown scenario covers). The net bevel angle changes only by the commanded rate ``u`` (the spins are
whole turns).
"""

from __future__ import annotations

import functools
import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from needle_gym.controllers.arcs import heading_cosine, normal_basis, polyline_clear
from needle_gym.plant.backend import NUMPY
from needle_gym.plant.checks import real_setting
from needle_gym.plant.draws import DrawLayout
from needle_gym.plant.kinematics import full_rates, rk4
from needle_gym.target3d.scenarios import MAX_OBSTACLES, Target3DScenario, get_scenario3d
from needle_gym.target3d.sensor import TransverseUltrasound

__all__ = ["Task3DConfig", "LAYOUT3D", "INSERTION_SPEED", "draw_task", "init_episode", "advance", "score",
           "segment_sphere_hit"]

#: insertion speed, mm/s (the paper's u1)
INSERTION_SPEED = 1.0

_RESET_NORMALS = ("start_x", "start_y", "start_alpha", "start_beta", "start_gamma", "drift",
                  *TransverseUltrasound.RESET_NORMALS)
_RESET_UNIFORMS = ("offset", "target_depth", "target_radius", "target_angle", "obstacle_depth", "obstacle_radius",
                   "obstacle_offset", "obstacle_angle", "obstacle2_radius", "obstacle2_angle",
                   *TransverseUltrasound.RESET_UNIFORMS)
_STEP_NORMALS = (*TransverseUltrasound.STEP_NORMALS, "drift")
_STEP_UNIFORMS = (*TransverseUltrasound.STEP_UNIFORMS, "curvature")
#: the draws of an episode start (normals, then uniforms), by name
Reset3DDraws = namedtuple("Reset3DDraws", _RESET_NORMALS + _RESET_UNIFORMS)
#: the draws of one control period, by name
Step3DDraws = namedtuple("Step3DDraws", _STEP_NORMALS + _STEP_UNIFORMS)
#: the 3-D task's draw layout (:class:`needle_gym.plant.draws.BatchDraws` draws it)
LAYOUT3D = DrawLayout.of(Reset3DDraws, Step3DDraws, len(_RESET_NORMALS), len(_STEP_NORMALS))


@dataclass(frozen=True)
class Task3DConfig:
    """The task besides its random draws.

    Attributes:
        scenario: a :class:`~needle_gym.target3d.scenarios.Target3DScenario` or its name.
        dt: control period, s (an ultrasound frame each period).
        substeps: RK4 steps per period.
        u_max: largest bevel rotation rate, rad/s (action[0] in [-1, 1] times u_max).
        lateral_limit: the workspace: |x|, |y| <= this (mm).
        heading_limit_deg: ... and the heading within this angle of +z (deg; keeps eq. 6 off its singularity).
        action_cost: weight of action[0]^2 in the reward.
        success_bonus: reward on reaching the target depth inside the target sphere.
        failure_penalty: reward subtracted on touching an obstacle or leaving the workspace.
        max_time: episode length, s (None: the scenario's horizon).
    """

    scenario: Target3DScenario | str = "open"
    dt: float = 0.1
    substeps: int = 1
    u_max: float = 3.0
    lateral_limit: float = 40.0
    heading_limit_deg: float = 80.0
    action_cost: float = 0.01
    success_bonus: float = 10.0
    failure_penalty: float = 100.0
    max_time: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "scenario", get_scenario3d(self.scenario))
        checks = (("dt", "a control period in (0, 1] s", lambda v: 0 < v <= 1),
                  ("u_max", "a rotation rate in (0, 100] rad/s", lambda v: 0 < v <= 100),
                  ("lateral_limit", "a bound in (0, 500] mm", lambda v: 0 < v <= 500),
                  ("heading_limit_deg", "an angle in (0, 85] deg", lambda v: 0 < v <= 85),
                  ("action_cost", "a weight in [0, 1e6]", lambda v: 0 <= v <= 1e6),
                  ("success_bonus", "a reward in [0, 1e6]", lambda v: 0 <= v <= 1e6),
                  ("failure_penalty", "a penalty in [0, 1e6]", lambda v: 0 <= v <= 1e6))
        for name, allowed, ok in checks:
            if not ok(real_setting(name, getattr(self, name), allowed)):
                raise ValueError(f"{name} must be {allowed}, got {name}={getattr(self, name)!r}")
        if isinstance(self.substeps, (bool, np.bool_)) or not isinstance(self.substeps, (int, np.integer)) \
                or not 1 <= self.substeps <= 1000:
            raise ValueError(f"substeps must be an integer in [1, 1000], got substeps={self.substeps!r}")
        if self.max_time is not None and not 0 < real_setting("max_time", self.max_time, "None or > 0 s") <= 3600:
            raise ValueError(f"max_time must be None or in (0, 3600] s, got max_time={self.max_time!r}")

    @functools.cached_property
    def sensor(self) -> TransverseUltrasound:
        """The scenario's ultrasound as a transverse frame (made once: the plant's step reads it)."""
        return TransverseUltrasound(self.scenario.noise)

    @property
    def max_steps(self) -> int:
        """Control periods per episode (truncation)."""
        horizon = self.scenario.horizon if self.max_time is None else self.max_time
        return max(1, int(round(horizon / self.dt)))


def draw_task(sc: Target3DScenario, d) -> tuple[np.ndarray, np.ndarray]:
    """``(target (N, 3), obstacles (N, MAX_OBSTACLES, 4))`` of the reset draws ``d`` (the scenarios module's
    geometry): each obstacle row ``[cx, cy, cz, radius]``, radius 0 in an unused slot."""
    lo, hi = sc.target_depth
    gz = lo + (hi - lo) * d.target_depth
    R = 1.0 / sc.kappa
    reach = R - np.sqrt(np.maximum(R * R - gz * gz, 0.0))
    rho = np.minimum(sc.target_lateral * reach, sc.target_lateral_max) * np.sqrt(d.target_radius)
    ang = 2.0 * math.pi * d.target_angle
    g = np.stack([rho * np.cos(ang), rho * np.sin(ang), gz], axis=1)
    obs = np.zeros((gz.shape[0], MAX_OBSTACLES, 4))
    if sc.obstacles:
        chord = g / np.linalg.norm(g, axis=1, keepdims=True)
        e1, e2 = normal_basis(chord)
        f = sc.obstacle_depth[0] + (sc.obstacle_depth[1] - sc.obstacle_depth[0]) * d.obstacle_depth
        rlo, rhi = sc.obstacle_radius
        r1 = rlo + (rhi - rlo) * d.obstacle_radius
        off = sc.obstacle_offset * r1 * np.sqrt(d.obstacle_offset)
        a1 = 2.0 * math.pi * d.obstacle_angle
        c1 = f[:, None] * g + off[:, None] * (np.cos(a1)[:, None] * e1 + np.sin(a1)[:, None] * e2)
        obs[:, 0, :3], obs[:, 0, 3] = c1, r1
        if sc.obstacles > 1:
            r2 = rlo + (rhi - rlo) * d.obstacle2_radius
            a2 = 2.0 * math.pi * d.obstacle2_angle
            side = np.cos(a2)[:, None] * e1 + np.sin(a2)[:, None] * e2
            obs[:, 1, :3], obs[:, 1, 3] = c1 + (r1 + r2)[:, None] * side, r2
    return g, obs


def init_episode(cfg: Task3DConfig, d):
    """``(q, curvature_state, sensor_state, target, obstacles)`` of an episode from its reset draws ``d``:
    ``q = (x, y, 0, alpha, beta, gamma)`` with ``[x, y, alpha, beta, gamma] = start_std * N(0, 1)``."""
    sc = cfg.scenario
    sx, sy, sa, sb, sg = sc.start_std
    x, y = sx * d.start_x, sy * d.start_y
    q = (x, y, 0.0 * x, sa * d.start_alpha, sb * d.start_beta, sg * d.start_gamma)
    target, obstacles = draw_task(sc, d)
    return q, sc.curvature.init(d.offset, d.drift, NUMPY), cfg.sensor.init(d), target, obstacles


def advance(cfg: Task3DConfig, q, cstate, phase, t, u, duty, d):
    """One control period from time ``t`` with rotation rate ``u`` (rad/s) and duty cycle ``duty`` in [0, 1]:
    ``(q_next, cstate_next, kappa_true, y (N, 2), R_k)`` (module docstring)."""
    sc = cfg.scenario
    kappa, cstate = sc.curvature.step(cstate, sc.kappa, t, q[2], d.curvature, d.drift, cfg.dt, NUMPY)
    q = rk4(full_rates, q, cfg.dt, cfg.substeps, (1.0 - duty) * kappa, u, INSERTION_SPEED, NUMPY)
    y, var = cfg.sensor.measure(phase, q, t + cfg.dt, d)
    return q, cstate, kappa, y, var


def segment_sphere_hit(p0, p1, spheres):
    """Whether the segments ``p0 -> p1`` ``(N, 3)`` pass within any sphere ``(N, K, 4)`` (``[c, r]``, ``r > 0``):
    ``(N,)`` bools (the closest point of each segment to each centre, inside its radius:
    :func:`~needle_gym.controllers.arcs.polyline_clear` of the two points)."""
    return ~polyline_clear(np.stack([p0, p1], axis=1), spheres)


def score(cfg: Task3DConfig, q_prev, q, a_rot, target, obstacles):
    """The period's ``(reward, terminated, reached, success, hit, out, error)`` (``(N,)`` each).

    ``reached``: the tip crossed the target's depth this period; ``error``: then the distance from the target's
    centre of the crossing point (the step's segment at that depth), else NaN; ``success``: reached with ``error <=
    target_radius``; ``hit``: the period's segment touched an obstacle; ``out``: left the workspace (``|x|, |y| >
    lateral_limit``, the heading beyond ``heading_limit_deg`` of +z, or a non-finite state). Reward: the progress
    toward the target's centre (mm), less ``action_cost * a_rot^2``; on reaching, ``success_bonus`` if a success,
    less the error (mm); on a hit or leaving, ``-failure_penalty``. ``terminated = reached | hit | out``.
    """
    p0 = np.stack(q_prev[:3], axis=1)
    p1 = np.stack(q[:3], axis=1)
    d0 = np.linalg.norm(p0 - target, axis=1)
    d1 = np.linalg.norm(p1 - target, axis=1)
    gz = target[:, 2]
    reached = (p1[:, 2] >= gz) & (p0[:, 2] < gz)
    dz = p1[:, 2] - p0[:, 2]
    frac = np.clip((gz - p0[:, 2]) / np.where(dz > 0, dz, 1.0), 0.0, 1.0)
    cross = p0 + frac[:, None] * (p1 - p0)
    error = np.where(reached, np.linalg.norm(cross - target, axis=1), math.nan)
    success = reached & (error <= cfg.scenario.target_radius)
    hit = segment_sphere_hit(p0, p1, obstacles)
    lim = cfg.lateral_limit
    finite = np.all(np.isfinite(p1), axis=1) & np.isfinite(q[3]) & np.isfinite(q[4]) & np.isfinite(q[5])
    out = ~finite | (np.abs(p1[:, 0]) > lim) | (np.abs(p1[:, 1]) > lim) \
        | ~(heading_cosine(q[3], q[4]) >= math.cos(math.radians(cfg.heading_limit_deg)))
    reward = (d0 - d1) - cfg.action_cost * a_rot * a_rot
    reward = reward + np.where(reached, cfg.success_bonus * success - np.nan_to_num(error, nan=0.0), 0.0)
    reward = np.where(hit | out, -cfg.failure_penalty, reward)
    reward = np.where(np.isfinite(reward), reward, -cfg.failure_penalty)
    return reward, reached | hit | out, reached & ~(hit | out), success & ~(hit | out), hit, out & ~hit, error
