"""The filters of :mod:`needle_gym.filters`, unchanged, on the full pose of the 3-D needle.

**State.** The pose of eq. 6, ``[x, y, z, alpha, beta, gamma]`` (mm, rad), and optionally ``log k'`` (the
curvature state, as the 2-D env's ``estimate_curvature``). Euler angles rather than a rotation with a local error
state: the task keeps the heading within 80 deg of +z (the env terminates beyond), so eq. 6's singularity at
``|beta| = 90 deg`` is never near; the bevel angle ``gamma`` is not wrapped (an unbounded real: the model reads it
through sin and cos), and with it the filters' additive sigma points and means are exact operations on this chart.
A rotation-vector error state would serve a task that turns through 90 deg; this one does not.

**Model.** ``fx(X (B, k, n), u (B, 1, 2))``: one control period of RK4 of eq. 6 (the plant's
:func:`needle_gym.plant.kinematics.rk4`, the same substeps) with the input ``u = [rotation rate (rad/s), duty
cycle]`` and the duty-cycled curvature ``(1 - d) k`` (``k`` the nominal, or ``exp(log k')`` of each point);
``hx`` the sensor's lateral position (:func:`needle_gym.target3d.sensor.hx_lateral`), ``R = variance I_2``.

**Noise.** ``Q`` per period, diagonal: :data:`DEFAULT_Q3D` (positions 1e-6 mm^2, ``z`` 1e-6, angles 1e-7 rad^2,
``gamma`` 1e-6; ``log k'`` 1e-7), chosen for the +/-5 % curvature offset of the default scenario (an angle-rate
error of 4e-4 rad/s). The prior: the start pose's mean (the entry at the origin heading +z, ``gamma = 0``) and the
scenario's ``start_std`` (every sd floored at 1e-4); ``log k'`` ~ ``N(log k, 0.5^2)`` (radius 50-300 mm is
``log k`` -0.9 ... +0.9 around 1/122 mm^-1).
"""

from __future__ import annotations

import numpy as np

from needle_gym.estimation.estimator import env_filter, warn_diverged
from needle_gym.plant.backend import NUMPY
from needle_gym.plant.kinematics import full_rates, rk4
from needle_gym.target3d.sensor import hx_lateral
from needle_gym.target3d.task import INSERTION_SPEED, Task3DConfig

__all__ = ["target3d_models", "Estimator3D", "DEFAULT_Q3D", "LOG_KAPPA_SD0", "LOG_KAPPA_Q"]

DEFAULT_Q3D = (1e-6, 1e-6, 1e-6, 1e-7, 1e-7, 1e-6)
LOG_KAPPA_SD0 = 0.5
LOG_KAPPA_Q = 1e-7
_LOG_K_RANGE = (np.log(1e-4), np.log(0.1))  # radius 10 mm ... 10 m, as the 2-D model clips


def target3d_models(dt: float, kappa: float, substeps: int = 1, estimate_curvature: bool = False):
    """``(fx, hx)`` of the module docstring for the filters."""

    def fx(X, u):
        k = np.exp(np.clip(X[..., 6], *_LOG_K_RANGE)) if estimate_curvature else kappa
        out = rk4(full_rates, tuple(np.moveaxis(X[..., :6], -1, 0)), dt, substeps, (1.0 - u[..., 1]) * k, u[..., 0],
                  INSERTION_SPEED, NUMPY)
        pose = np.stack(np.broadcast_arrays(*out), axis=-1)
        return np.concatenate([pose, X[..., 6:]], axis=-1) if estimate_curvature else pose

    return fx, hx_lateral


class Estimator3D:
    """``n_envs`` filters of one preset (or a factory ``(fx, hx, x0, P0, Q, R, **options) -> filter``) for the
    envs of a 3-D env, with per-env resets; a row that diverges is frozen (``diverged``) and warned of once."""

    _warned = False

    def __init__(self, filter, cfg: Task3DConfig, n_envs: int, options: dict | None = None, *,
                 estimate_curvature: bool = False):
        opts = dict(options or {})
        self.estimate_curvature = aug = bool(estimate_curvature)
        sc = cfg.scenario
        sd = np.maximum(np.array([sc.start_std[0], sc.start_std[1], 0.0, *sc.start_std[2:]]), 1e-4)
        q = list(DEFAULT_Q3D)
        x0 = np.zeros(6)
        if aug:
            sd, q, x0 = np.append(sd, LOG_KAPPA_SD0), q + [LOG_KAPPA_Q], np.append(x0, np.log(sc.kappa))
        self.x0, self.P0 = x0, np.diag(sd ** 2)
        Q = np.diag(q) * float(opts.pop("Q_scale", 1.0))
        fx, hx = target3d_models(cfg.dt, sc.kappa, cfg.substeps, aug)
        X0, P0 = np.tile(self.x0, (n_envs, 1)), np.tile(self.P0, (n_envs, 1, 1))
        self.filter, self.name = env_filter(filter, fx, hx, X0, P0, Q, cfg.sensor.R, opts, options)
        self.n_envs = n_envs

    @property
    def x(self) -> np.ndarray:
        """The estimates ``(N, n)``."""
        return self.filter.x

    @property
    def sd(self) -> np.ndarray:
        """Their standard deviations ``(N, n)``."""
        return np.sqrt(np.maximum(np.diagonal(self.filter.P, axis1=1, axis2=2), 0.0))

    @property
    def diverged(self) -> np.ndarray:
        """``(N,)`` bools: the rows the filter marked diverged (frozen until their env resets)."""
        return np.asarray(self.filter.diverged, dtype=bool)

    def reset_rows(self, idx) -> None:
        """Rows ``idx`` restart from the prior."""
        self.filter.reset_rows(idx, self.x0, self.P0)

    def step(self, y, u) -> None:
        """Predict with ``u (N, 2)`` (rotation rate, duty cycle), update with frames ``y (N, 2)`` (NaN rows: none)."""
        self.filter.predict(np.asarray(u, dtype=np.float64).reshape(self.n_envs, 2))
        self.filter.update(np.asarray(y, dtype=np.float64).reshape(self.n_envs, 2))
        if not self._warned:
            warn_diverged(self)
