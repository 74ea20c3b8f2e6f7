"""Uncertainty of the needle plant: how the true curvature and the ultrasound measurement deviate from nominal.

Every model is a small frozen object whose formulas are written against a namespace ``xp``
(:mod:`needle_gym.plant.backend`) so they run on Python floats (one env) and on arrays (a batch). Models never draw
random numbers themselves: the plant hands them standard draws taken from the episode's generator, in the fixed
layout of :mod:`needle_gym.plant.draws` (uniforms on [0, 1), standard normals; ``offset``, ``drift`` and ``curvature``
are the curvature models'). This keeps every run
reproducible bit for bit and makes a batch of N envs draw exactly what N single envs would.

Curvature (paper eq. 8: ``k' = k + dk``) — the paper says only "random fluctuation within +/-p %"; each reading
is a model here, and the scenarios say which one they use:

=========================  ==============================================================================
:class:`Nominal`           ``k' = k``
:class:`ConstantOffset`    one uniform offset per episode, ``k' = k (1 + p U(-1, 1))``
:class:`PerStep`           a new uniform value every control period, ``k' = k (1 + p U(-1, 1))``
:class:`Drift`             Ornstein-Uhlenbeck deviation with time constant ``tau``, clipped to +/-p
:class:`TissueLayers`      piecewise-constant factor that changes at given insertion depths (mm)
:class:`LogUniformRadius`  one radius of curvature per episode, log-uniform on [r_min, r_max]: ``k' = 1/R``
:class:`Scaled`            a fixed ratio, ``k' = ratio k`` (a curvature-mismatch sweep)
=========================  ==============================================================================

Every model keeps to :class:`CurvatureModel`. The measurement model (``y = x + noise``: Gaussian noise of
variance R, a per-step deviation of the variance by +/-q %, a breathing-like periodic factor, outliers, dropouts
(NaN) and a bias) is the sensor's: :class:`needle_gym.plant.ultrasound.Ultrasound`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

__all__ = [
    "CurvatureModel",
    "Nominal",
    "ConstantOffset",
    "PerStep",
    "Drift",
    "TissueLayers",
    "LogUniformRadius",
    "Scaled",
]


@runtime_checkable
class CurvatureModel(Protocol):
    """The contract of a curvature model: the true curvature ``k'`` of each control period (paper eq. 8).

    A model is a frozen object; its formulas use only the namespace ``xp`` (:mod:`needle_gym.plant.backend`),
    so that one model serves a single env (Python floats) and a batch (arrays ``(N,)``). It draws nothing
    itself: the plant hands it standard draws of the episode's generator (:mod:`needle_gym.plant.draws`), so a
    batch of N envs draws exactly what N single envs would.
    """

    def init(self, uniform, normal, xp):
        """The episode's model state from the reset draws: ``uniform`` on [0, 1) (the draw ``offset``) and
        ``normal`` standard normal (``drift``)."""

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        """``(k', new state)`` of one control period of length ``dt`` (s) at time ``t`` (s) and insertion depth
        ``depth`` (mm, the tip's z) for the nominal curvature ``kappa`` (1/mm), from the step draws ``uniform``
        (the draw ``curvature``) and ``normal`` (``drift``). Every returned value has the shape of ``kappa +
        depth`` (a float, or ``(N,)``)."""


def _check_fraction(name: str, value: float, upper: float = 1.0) -> None:
    if not (math.isfinite(value) and 0.0 <= value <= upper):
        raise ValueError(f"{name} must be a finite fraction in [0, {upper}], got {name}={value!r}")


@dataclass(frozen=True)
class Nominal:
    """True curvature equals the nominal one: ``k' = k``."""

    def init(self, uniform, normal, xp):
        """Episode state from the reset draws (see :class:`CurvatureModel`)."""
        return 0.0 * uniform

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        """``(k', new_state)`` of one control period (see :class:`CurvatureModel`)."""
        return kappa + 0.0 * depth, state


@dataclass(frozen=True)
class ConstantOffset:
    """One uniform relative offset per episode: ``k' = k (1 + p (2 U - 1))``, ``p = percent / 100``."""

    percent: float

    def __post_init__(self):
        _check_fraction("percent/100", self.percent / 100.0, 0.99)

    def init(self, uniform, normal, xp):
        return (self.percent / 100.0) * (2.0 * uniform - 1.0)

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        return kappa * (1.0 + state), state


@dataclass(frozen=True)
class PerStep:
    """A fresh uniform relative deviation every control period: ``k'_k = k (1 + p (2 U_k - 1))``."""

    percent: float

    def __post_init__(self):
        _check_fraction("percent/100", self.percent / 100.0, 0.99)

    def init(self, uniform, normal, xp):
        return 0.0 * uniform

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        return kappa * (1.0 + (self.percent / 100.0) * (2.0 * uniform - 1.0)), state


@dataclass(frozen=True)
class Drift:
    """Bounded slow drift: an Ornstein-Uhlenbeck relative deviation ``d`` clipped to +/-p.

    ``d_{k+1} = clip(a d_k + sigma sqrt(1 - a^2) N_k, -p, p)`` with ``a = exp(-dt / tau)`` and stationary
    standard deviation ``sigma = p / 2``; ``d_0 ~ clip(sigma N)``; ``k' = k (1 + d)``.
    """

    percent: float
    tau: float = 10.0

    def __post_init__(self):
        _check_fraction("percent/100", self.percent / 100.0, 0.99)
        if not (math.isfinite(self.tau) and self.tau > 0):
            raise ValueError(f"tau must be a drift time constant > 0 s, got tau={self.tau!r}")

    def init(self, uniform, normal, xp):
        p = self.percent / 100.0
        return xp.clip(0.5 * p * normal, -p, p)

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        p = self.percent / 100.0
        a = math.exp(-dt / self.tau)
        new = xp.clip(a * state + 0.5 * p * math.sqrt(1.0 - a * a) * normal, -p, p)
        return kappa * (1.0 + state), new


@dataclass(frozen=True)
class TissueLayers:
    """Piecewise-constant curvature over insertion depth: factor ``factors[i]`` from depth ``starts[i]`` (mm).

    ``starts`` must begin at 0 and increase; ``k' = k * factors[i]`` for ``starts[i] <= depth < starts[i+1]``.
    """

    starts: tuple[float, ...]
    factors: tuple[float, ...]

    def __post_init__(self):
        if len(self.starts) != len(self.factors) or not self.starts or self.starts[0] != 0.0:
            raise ValueError(
                f"starts and factors must have the same length >= 1 and starts[0] == 0, got "
                f"starts={self.starts!r}, factors={self.factors!r}"
            )
        if any(b <= a for a, b in zip(self.starts, self.starts[1:])):
            raise ValueError(f"starts must increase strictly, got starts={self.starts!r}")
        if any(not (math.isfinite(f) and f > 0) for f in self.factors):
            raise ValueError(f"factors must be finite and > 0 (curvature > 0), got factors={self.factors!r}")

    def init(self, uniform, normal, xp):
        return 0.0 * uniform

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        factor = self.factors[0] + 0.0 * depth
        for start, prev, cur in zip(self.starts[1:], self.factors, self.factors[1:]):
            factor = factor + xp.where(depth >= start, cur - prev, 0.0)
        return kappa * factor, state


@dataclass(frozen=True)
class LogUniformRadius:
    """One radius of curvature per episode, log-uniform: ``log R = log r_min + U (log r_max - log r_min)``,
    ``k' = 1/R`` (1/mm) whatever the nominal ``k``; ``U`` is the reset uniform ``offset`` (the draw
    :class:`ConstantOffset` uses), so it adds no draw to the layout."""

    r_min: float
    r_max: float

    def __post_init__(self):
        if not (math.isfinite(self.r_min) and math.isfinite(self.r_max) and 0 < self.r_min < self.r_max):
            raise ValueError(f"r_min and r_max must be radii of curvature with 0 < r_min < r_max (mm), got "
                             f"r_min={self.r_min!r}, r_max={self.r_max!r}")

    def init(self, uniform, normal, xp):
        lo = math.log(self.r_min)
        return xp.exp(-(lo + (math.log(self.r_max) - lo) * uniform))  # k' = 1 / R

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        return state + 0.0 * depth, state


@dataclass(frozen=True)
class Scaled:
    """A fixed curvature ratio: ``k' = ratio k`` at every step (e.g. 0.4 ... 2.4 for radius 300 ... 50 mm
    against the nominal 122 mm). No draws."""

    ratio: float

    def __post_init__(self):
        if not (math.isfinite(self.ratio) and self.ratio > 0):
            raise ValueError(f"ratio must be a finite curvature ratio k'/k > 0, got ratio={self.ratio!r}")

    def init(self, uniform, normal, xp):
        return 0.0 * uniform

    def step(self, state, kappa, t, depth, uniform, normal, dt, xp):
        return kappa * self.ratio + 0.0 * depth, state
