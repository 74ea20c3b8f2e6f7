"""Kinematics of a bevel-tip needle (Lou, Zhang & Liang 2022, section 2) and its feedback-linearising coordinates.

State of the full model (eq. 6), in this order: ``q = [x, y, z, alpha, beta, gamma]`` — tip position in mm
(z is the insertion depth) and three Euler angles in rad. The reduced model (eqs. 7-9) keeps
``s = [x, beta, gamma]``; none of its rates depends on ``y, z, alpha``, so it is exact for those three states.

With insertion speed ``u1`` (mm/s), bevel rotation speed ``u`` (rad/s) and true curvature ``kappa`` (1/mm)::

    dx/dt     =  u1 sin(beta)
    dy/dt     = -u1 cos(beta) sin(alpha)
    dz/dt     =  u1 cos(beta) cos(alpha)
    dalpha/dt =  u1 kappa cos(gamma) / cos(beta)
    dbeta/dt  =  u1 kappa sin(gamma)
    dgamma/dt = -u1 kappa cos(gamma) tan(beta) + u

Every function here is written per component against a namespace ``xp`` (:mod:`needle_gym.plant.backend`), so one
formula serves a Python float (a single env) and arrays of any batch shape (a vector env, a Monte Carlo study).
The array wrappers at the bottom take and return stacked states ``(..., 6)`` / ``(..., 3)``. One RK4,
:func:`rk4`, serves both models (with :func:`full_rates` or :func:`reduced_rates`) on floats and on arrays;
the one written-out form, :func:`rk4_full_float` (one state of Python floats: the single env's plant step),
gives its numbers bit for bit with fewer interpreter steps. The filters' reduced model
(:mod:`needle_gym.estimation.model`) has its own float and batched kernels, tested against :func:`rk4`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from needle_gym.controllers.needle import K_NOMINAL, from_z, to_z
from needle_gym.plant.backend import NUMPY

__all__ = [
    "K_NOMINAL",
    "REDUCED_INDEX",
    "full_rates",
    "reduced_rates",
    "rk4",
    "rk4_full_float",
    "step_full",
    "step_reduced",
    "to_z",
    "from_z",
]

# K_NOMINAL, to_z and from_z live in needle_gym.controllers.needle (one home for both packages) and are
# re-exported here.

#: Positions of the reduced state ``[x, beta, gamma]`` inside the full state.
REDUCED_INDEX = (0, 4, 5)


def full_rates(q: Sequence, kappa, u, u1=1.0, xp=NUMPY) -> tuple:
    """Right-hand side of eq. 6 for the components ``q = (x, y, z, alpha, beta, gamma)``."""
    _, _, _, alpha, beta, gamma = q
    sa, ca = xp.sin(alpha), xp.cos(alpha)
    sb, cb = xp.sin(beta), xp.cos(beta)
    sg, cg = xp.sin(gamma), xp.cos(gamma)
    kc = u1 * kappa * cg
    return (u1 * sb, -u1 * cb * sa, u1 * cb * ca, kc / cb, u1 * kappa * sg, u - kc * sb / cb)


full_rates.reads = (3, 4, 5)  # the rates depend on the angles alpha, beta, gamma only


def reduced_rates(s: Sequence, kappa, u, u1=1.0, xp=NUMPY) -> tuple:
    """Right-hand side of eq. 9 for the components ``s = (x, beta, gamma)``."""
    _, beta, gamma = s
    sb, cb = xp.sin(beta), xp.cos(beta)
    sg, cg = xp.sin(gamma), xp.cos(gamma)
    return (u1 * sb, u1 * kappa * sg, u - u1 * kappa * cg * sb / cb)


reduced_rates.reads = (1, 2)  # beta, gamma only


def rk4(rates: Callable[..., tuple], state: Sequence, dt: float, substeps: int, *args, **kwargs) -> tuple:
    """Classical Runge-Kutta over ``dt`` in ``substeps`` equal steps; inputs held constant (zero-order hold).

    ``rates(state, *args, **kwargs)`` returns the time derivative of each component of ``state``. If
    ``rates.reads`` lists the components the rates depend on (:func:`full_rates`: the three angles), the inner
    stage points are formed in those only (the others are not read): the same numbers, fewer operations.
    """
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    s = tuple(state)
    reads = getattr(rates, "reads", range(len(s)))
    for _ in range(substeps):
        k1 = rates(s, *args, **kwargs)
        p = list(s)
        for i in reads:
            p[i] = s[i] + h2 * k1[i]
        k2 = rates(p, *args, **kwargs)
        for i in reads:
            p[i] = s[i] + h2 * k2[i]
        k3 = rates(p, *args, **kwargs)
        for i in reads:
            p[i] = s[i] + h * k3[i]
        k4 = rates(p, *args, **kwargs)
        s = tuple([a + h6 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(s, k1, k2, k3, k4)])
    return s


def rk4_full_float(q: tuple, dt: float, substeps: int, kappa: float, u: float, u1: float = 1.0) -> tuple:
    """``rk4(full_rates, q, dt, substeps, kappa, u, u1, SCALAR)`` for one state of Python floats, written out.

    The only written-out form of the full model (the single env's plant step, about a third of the generic
    form's cost): one stage loop over :func:`full_rates` inlined, with the generic form's floating-point
    operations in its order, so the same numbers bit for bit (tested, signed zeros included). The weighted sum
    ``k1 + 2 k2 + 2 k3 + k4`` is accumulated from ``-0.0``, which ``-0.0 + v = v`` leaves exact for every
    ``v``; ``c`` is the offset of the next stage's point (``h/2, h/2, h``; unused after the last stage).
    """
    sin, cos = math.sin, math.cos
    h = dt / substeps
    h6 = h / 6.0
    stages = ((1.0, 0.5 * h), (2.0, 0.5 * h), (2.0, h), (1.0, 0.0))  # (weight of the stage, next offset)
    uk, nu1 = u1 * kappa, -u1
    x, y, z, al, be, ga = q
    for _ in range(substeps):
        a, b, g = al, be, ga
        dx = dy = dz = da = db = dg = -0.0
        for w, c in stages:
            # full_rates: (u1 sb, -u1 cb sa, u1 cb ca, kc / cb, u1 kappa sg, u - kc sb / cb), kc = u1 kappa cg
            sb, cb, kc = sin(b), cos(b), uk * cos(g)
            ra, rb, rg = kc / cb, uk * sin(g), u - kc * sb / cb
            dx += w * (u1 * sb)
            dy += w * (nu1 * cb * sin(a))
            dz += w * (u1 * cb * cos(a))
            da += w * ra
            db += w * rb
            dg += w * rg
            a, b, g = al + c * ra, be + c * rb, ga + c * rg
        x, y, z = x + h6 * dx, y + h6 * dy, z + h6 * dz
        al, be, ga = al + h6 * da, be + h6 * db, ga + h6 * dg
    return (x, y, z, al, be, ga)


def _check_step_args(dt, substeps):
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite time step > 0 s, got dt={dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got substeps={substeps!r}")


def _step(rates, state, kappa, u, dt, substeps, u1) -> np.ndarray:
    _check_step_args(dt, substeps)
    state = np.asarray(state, dtype=np.float64)
    out = rk4(rates, tuple(np.moveaxis(state, -1, 0)), dt, int(substeps), kappa, u, u1)
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def step_full(q: np.ndarray, kappa, u, dt: float, substeps: int = 1, u1: float = 1.0) -> np.ndarray:
    """Advance stacked full states ``q`` of shape ``(..., 6)`` by ``dt`` with RK4 (eq. 6).

    ``kappa`` and ``u`` broadcast against the batch shape ``q.shape[:-1]``.
    """
    return _step(full_rates, q, kappa, u, dt, substeps, u1)


def step_reduced(s: np.ndarray, kappa, u, dt: float, substeps: int = 1, u1: float = 1.0) -> np.ndarray:
    """Advance stacked reduced states ``s`` of shape ``(..., 3)`` by ``dt`` with RK4 (eq. 9)."""
    return _step(reduced_rates, s, kappa, u, dt, substeps, u1)
