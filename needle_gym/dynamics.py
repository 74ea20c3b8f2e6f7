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

Every function here is written per component against a namespace ``xp`` (:mod:`needle_gym.backend`), so one
formula serves a Python float (a single env) and arrays of any batch shape (a vector env, a Monte Carlo study).
The array wrappers at the bottom take and return stacked states ``(..., 6)`` / ``(..., 3)``. Two written-out
forms of ``rk4(full_rates, ...)``, :func:`rk4_full_float` (one state of Python floats, the single env) and
:func:`rk4_full_stacked` (a float64 ``(6, N)`` array, the batched plant), give the same numbers bit for bit
with fewer interpreter steps and NumPy calls.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from controllers.needle import K_NOMINAL, from_z, to_z

from .backend import NUMPY

__all__ = [
    "K_NOMINAL",
    "REDUCED_INDEX",
    "full_rates",
    "reduced_rates",
    "rk4",
    "rk4_full_float",
    "rk4_full_stacked",
    "step_full",
    "step_reduced",
    "to_z",
    "from_z",
]

# K_NOMINAL, to_z and from_z live in controllers.needle (one home for both packages) and are re-exported here.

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


def reduced_rates(s: Sequence, kappa, u, u1=1.0, xp=NUMPY) -> tuple:
    """Right-hand side of eq. 9 for the components ``s = (x, beta, gamma)``."""
    _, beta, gamma = s
    sb, cb = xp.sin(beta), xp.cos(beta)
    sg, cg = xp.sin(gamma), xp.cos(gamma)
    return (u1 * sb, u1 * kappa * sg, u - u1 * kappa * cg * sb / cb)


def rk4(rates: Callable[..., tuple], state: Sequence, dt: float, substeps: int, *args, **kwargs) -> tuple:
    """Classical Runge-Kutta over ``dt`` in ``substeps`` equal steps; inputs held constant (zero-order hold).

    ``rates(state, *args, **kwargs)`` returns the time derivative of each component of ``state``.
    """
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    s = tuple(state)
    for _ in range(substeps):
        k1 = rates(s, *args, **kwargs)
        k2 = rates(tuple(a + h2 * b for a, b in zip(s, k1)), *args, **kwargs)
        k3 = rates(tuple(a + h2 * b for a, b in zip(s, k2)), *args, **kwargs)
        k4 = rates(tuple(a + h * b for a, b in zip(s, k3)), *args, **kwargs)
        s = tuple(a + h6 * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(s, k1, k2, k3, k4))
    return s


def rk4_full_float(q: tuple, dt: float, substeps: int, kappa: float, u: float, u1: float = 1.0) -> tuple:
    """``rk4(full_rates, q, dt, substeps, kappa, u, u1, SCALAR)`` for one state of Python floats, written out.

    The same floating-point operations in the same order as the generic :func:`rk4` over :func:`full_rates`
    (so the same numbers, bit for bit; tested), without its per-stage tuples and namespace look-ups: the single
    env's plant step, about half the cost of the generic form.
    """
    sin, cos = math.sin, math.cos
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    uk = u1 * kappa
    nu1 = -u1
    x, y, z, al, be, ga = q
    for _ in range(substeps):
        # k1 .. k4 of full_rates: (u1 sb, -u1 cb sa, u1 cb ca, kc / cb, u1 kappa sg, u - kc sb / cb), kc = u1 kappa cg
        sb, cb = sin(be), cos(be)
        sa, ca = sin(al), cos(al)
        kc = uk * cos(ga)
        x1, y1, z1, a1, b1, g1 = u1 * sb, nu1 * cb * sa, u1 * cb * ca, kc / cb, uk * sin(ga), u - kc * sb / cb
        al2, be2, ga2 = al + h2 * a1, be + h2 * b1, ga + h2 * g1
        sb, cb = sin(be2), cos(be2)
        sa, ca = sin(al2), cos(al2)
        kc = uk * cos(ga2)
        x2, y2, z2, a2, b2, g2 = u1 * sb, nu1 * cb * sa, u1 * cb * ca, kc / cb, uk * sin(ga2), u - kc * sb / cb
        al2, be2, ga2 = al + h2 * a2, be + h2 * b2, ga + h2 * g2
        sb, cb = sin(be2), cos(be2)
        sa, ca = sin(al2), cos(al2)
        kc = uk * cos(ga2)
        x3, y3, z3, a3, b3, g3 = u1 * sb, nu1 * cb * sa, u1 * cb * ca, kc / cb, uk * sin(ga2), u - kc * sb / cb
        al2, be2, ga2 = al + h * a3, be + h * b3, ga + h * g3
        sb, cb = sin(be2), cos(be2)
        sa, ca = sin(al2), cos(al2)
        kc = uk * cos(ga2)
        x4, y4, z4, a4, b4, g4 = u1 * sb, nu1 * cb * sa, u1 * cb * ca, kc / cb, uk * sin(ga2), u - kc * sb / cb
        x = x + h6 * (x1 + 2.0 * x2 + 2.0 * x3 + x4)
        y = y + h6 * (y1 + 2.0 * y2 + 2.0 * y3 + y4)
        z = z + h6 * (z1 + 2.0 * z2 + 2.0 * z3 + z4)
        al = al + h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        be = be + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        ga = ga + h6 * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
    return (x, y, z, al, be, ga)


def _full_rates_stacked(S: np.ndarray, kappa, u, u1: float) -> np.ndarray:
    """:func:`full_rates` of a component-stacked ``(6, ...)`` array into one ``(6, ...)`` array (same operations)."""
    sa, ca = np.sin(S[3]), np.cos(S[3])
    sb, cb = np.sin(S[4]), np.cos(S[4])
    sg, cg = np.sin(S[5]), np.cos(S[5])
    kc = u1 * kappa * cg
    K = np.empty(S.shape)
    K[0] = u1 * sb
    K[1] = -u1 * cb * sa
    K[2] = u1 * cb * ca
    K[3] = kc / cb
    K[4] = u1 * kappa * sg
    K[5] = u - kc * sb / cb
    return K


def rk4_full_stacked(Q: np.ndarray, dt: float, substeps: int, kappa, u, u1: float = 1.0) -> np.ndarray:
    """``rk4(full_rates, tuple(Q), dt, substeps, kappa, u, u1)`` on a component-stacked ``(6, ...)`` array.

    The same element-wise operations in the same order as the generic form (the same numbers, bit for bit;
    tested), with each stage's six components updated by one array operation instead of six: the batched
    plant's step (the vector env, the studies), about a quarter fewer NumPy calls. ``Q`` is float64 (the
    stages are computed in float64).
    """
    h = dt / substeps
    h2 = 0.5 * h
    h6 = h / 6.0
    for _ in range(substeps):
        k1 = _full_rates_stacked(Q, kappa, u, u1)
        k2 = _full_rates_stacked(Q + h2 * k1, kappa, u, u1)
        k3 = _full_rates_stacked(Q + h2 * k2, kappa, u, u1)
        k4 = _full_rates_stacked(Q + h * k3, kappa, u, u1)
        Q = Q + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return Q


def _check_step_args(dt, substeps):
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite time step > 0 s, got dt={dt!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got substeps={substeps!r}")


def step_full(q: np.ndarray, kappa, u, dt: float, substeps: int = 1, u1: float = 1.0) -> np.ndarray:
    """Advance stacked full states ``q`` of shape ``(..., 6)`` by ``dt`` with RK4 (eq. 6).

    ``kappa`` and ``u`` broadcast against the batch shape ``q.shape[:-1]``.
    """
    _check_step_args(dt, substeps)
    q = np.asarray(q, dtype=np.float64)
    out = rk4(full_rates, tuple(np.moveaxis(q, -1, 0)), dt, int(substeps), kappa, u, u1)
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def step_reduced(s: np.ndarray, kappa, u, dt: float, substeps: int = 1, u1: float = 1.0) -> np.ndarray:
    """Advance stacked reduced states ``s`` of shape ``(..., 3)`` by ``dt`` with RK4 (eq. 9)."""
    _check_step_args(dt, substeps)
    s = np.asarray(s, dtype=np.float64)
    out = rk4(reduced_rates, tuple(np.moveaxis(s, -1, 0)), dt, int(substeps), kappa, u, u1)
    return np.stack(np.broadcast_arrays(*out), axis=-1)
