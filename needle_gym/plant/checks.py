"""Checks of the plant's numeric settings and start states, named in every message (the envs' own inputs:
:mod:`needle_gym.envs.inputs`)."""

from __future__ import annotations

import math
import numbers

import numpy as np

__all__ = ["real_setting", "check_safe_start"]


def real_setting(name: str, value, allowed: str) -> float:
    """A numeric constructor setting as a float: ``TypeError`` naming ``name`` unless ``value`` is a real number
    (``numbers.Real``: int, float, NumPy scalars; not a bool), ``ValueError`` unless it is finite."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be {allowed}, a real number, got {name}={value!r} (a {type(value).__name__})")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be {allowed}, a finite number, got {name}={value!r}")
    return v


def check_safe_start(name: str, s0, value, limits: tuple[float, float]) -> None:
    """``ValueError`` naming ``name`` unless every start ``s0`` (``(3,)`` or ``(N, 3)``: ``[x, beta, gamma]``) lies in
    the safe region ``limits = (x_limit, angle_limit)``: ``|x| <= x_limit``, ``|beta|, |gamma| <= angle_limit``
    (``value``: what the caller gave, for the message)."""
    x_lim, a_lim = limits
    s0 = np.asarray(s0, dtype=np.float64)
    if np.any((np.abs(s0[..., 0]) > x_lim) | (np.abs(s0[..., 1:]) > a_lim).any(axis=-1)):
        raise ValueError(f"{name} must lie in the safe region |x| <= x_limit = {x_lim:g} mm, |beta|, |gamma| <= "
                         f"angle_limit = {a_lim:.6g} rad, got {value!r}")
