"""The ultrasound sensor: the one home of the measurement model (plant side and filter side).

:class:`Ultrasound` holds the sensor's settings (a scenario's ``noise``) and owns everything about the
measurement:

* the draws it uses, by name (:attr:`Ultrasound.STEP_NORMALS`, :attr:`~Ultrasound.STEP_UNIFORMS`,
  :attr:`~Ultrasound.RESET_NORMALS`, :attr:`~Ultrasound.RESET_UNIFORMS`); :mod:`needle_gym.plant.draws` puts them
  first in each step's draws and hands them to the plant as fields of a :class:`~needle_gym.plant.draws.StepDraws`
  (``draws.noise``, ``draws.dropout``, ...);
* the frame the plant produces, :meth:`Ultrasound.measure` (``y = x + b + sqrt(R_k) N_k + outlier_k``, or NaN
  when the frame is dropped) and the true variance ``R_k`` of that frame;
* what a filter is told: the measurement function :attr:`Ultrasound.hx` of the filter's state
  ``[x, beta, gamma]`` (``y = x``; bias, outliers and dropouts unknown to it) and the nominal noise
  covariance :attr:`Ultrasound.R` (``[[variance]]``, never the true ``R_k``).

A different measurement model is a change of this file only. Its formulas are written against a namespace
``xp`` (:mod:`needle_gym.plant.backend`): Python floats for one env, arrays ``(N,)`` for a batch.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

#: the largest constant bias of the ultrasound a scenario may set, mm (beyond the observation space's bounds)
MAX_BIAS = 100.0

__all__ = ["Ultrasound"]


def _hx(x):
    """The filter's measurement function: the tip offset ``x[..., :1]`` (mm) of states ``(..., 3)``, a view."""
    return x[..., :1]


@dataclass(frozen=True)
class Ultrasound:
    """Ultrasound measurement of the tip offset: ``y = x + b + sqrt(R_k) N_k + outlier_k``, or NaN when dropped.

    The true variance at step k is ``R_k = variance (1 + q (2 U - 1)) (1 + A sin(2 pi t / T + phi))`` with
    ``q = variance_deviation`` (the paper's "+/-5 % / +/-10 % noise-statistics deviation", a new value every
    step), breathing amplitude ``A`` and period ``T`` (s) with a random phase ``phi`` per episode. With
    probability ``outlier_prob`` the frame carries an extra offset of +/-``outlier_magnitude`` mm; with
    probability ``dropout_prob`` the frame is missing (NaN). From ``variance_jump_time`` (s) on, ``R_k`` is
    multiplied by ``variance_jump_factor`` (a probe losing contact, a worse view; frames at ``t >=
    variance_jump_time - 1e-9`` s: time accumulates in steps of ``dt``); default never. A filter is told only
    ``variance`` (:attr:`R`), also after a jump.
    """

    variance: float = 0.02
    variance_deviation: float = 0.0
    breathing_amplitude: float = 0.0
    breathing_period: float = 4.0
    outlier_prob: float = 0.0
    outlier_magnitude: float = 0.0
    dropout_prob: float = 0.0
    bias: float = 0.0
    variance_jump_time: float = math.inf
    variance_jump_factor: float = 1.0

    #: Names of the standard normals one frame uses (first in each step's draws): the measurement noise N_k.
    STEP_NORMALS: ClassVar[tuple[str, ...]] = ("noise",)
    #: Names of the uniforms on [0, 1) one frame uses (first in each step's draws): the variance deviation, is it
    #: an outlier, the outlier's sign, is it dropped. Drawn whether or not the feature is on (fixed layout).
    STEP_UNIFORMS: ClassVar[tuple[str, ...]] = ("deviation", "outlier", "outlier_sign", "dropout")
    #: Names of the standard normals an episode start uses (after the plant's): none.
    RESET_NORMALS: ClassVar[tuple[str, ...]] = ()
    #: Names of the uniforms an episode start uses (after the curvature model's): the breathing phase.
    RESET_UNIFORMS: ClassVar[tuple[str, ...]] = ("phase",)
    #: The filter's measurement function ``hx(x) = x[..., :1]``.
    hx: ClassVar = staticmethod(_hx)

    def __post_init__(self):
        bad = [n for n in ("variance", "variance_deviation", "breathing_amplitude", "breathing_period", "outlier_prob",
                           "outlier_magnitude", "dropout_prob", "bias", "variance_jump_time", "variance_jump_factor")
               if isinstance(getattr(self, n), (bool, np.bool_)) or not isinstance(getattr(self, n), numbers.Real)]
        if bad:
            raise ValueError(f"{bad[0]} must be a real number (not a bool), got {bad[0]}={getattr(self, bad[0])!r}")
        if not abs(self.bias) <= MAX_BIAS:
            raise ValueError(f"bias must be a finite offset within +/-{MAX_BIAS:g} mm, got bias={self.bias!r}")
        if not (math.isfinite(self.variance) and self.variance > 0):
            raise ValueError(
                f"variance must be a finite measurement-noise variance > 0 mm^2, got variance={self.variance!r}"
            )
        for name, upper in (("variance_deviation", 0.99), ("breathing_amplitude", 0.99), ("outlier_prob", 1.0),
                            ("dropout_prob", 1.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= upper):
                raise ValueError(f"{name} must be a finite fraction in [0, {upper}], got {name}={value!r}")
        if not (math.isfinite(self.breathing_period) and self.breathing_period > 0):
            raise ValueError(f"breathing_period must be > 0 s, got breathing_period={self.breathing_period!r}")
        if not (math.isfinite(self.outlier_magnitude) and self.outlier_magnitude >= 0):
            raise ValueError(f"outlier_magnitude must be >= 0 mm, got {self.outlier_magnitude!r}")
        if not math.isfinite(self.bias):
            raise ValueError(f"bias must be finite (mm), got bias={self.bias!r}")
        if not (self.variance_jump_time >= 0):  # inf allowed: never
            raise ValueError(f"variance_jump_time must be a time >= 0 s (inf: never), got {self.variance_jump_time!r}")
        if not (math.isfinite(self.variance_jump_factor) and self.variance_jump_factor > 0):
            raise ValueError(f"variance_jump_factor must be a finite factor > 0, got {self.variance_jump_factor!r}")

    @property
    def R(self) -> np.ndarray:
        """The nominal measurement-noise covariance a filter is told, ``[[variance]]`` (mm^2), shape ``(1, 1)``."""
        return np.array([[self.variance]])

    def init(self, draws, xp):
        """Episode state from the reset draws (a :class:`~needle_gym.plant.draws.ResetDraws`): the breathing phase."""
        return 2.0 * math.pi * draws.phase

    def measure(self, phase, q, t, draws, xp, *, can_drop: bool = True):
        """``(y, R_k)`` of the plant state ``q`` (its six components ``x, y, z, alpha, beta, gamma``; the sensor
        sees the tip offset ``x`` in mm, as :attr:`hx` does on the filter's state) at time ``t`` (s) from one step's
        draws.

        ``draws`` is a :class:`~needle_gym.plant.draws.StepDraws` (fields ``noise, deviation, outlier, outlier_sign,
        dropout``); ``phase`` the episode state of :meth:`init`. ``can_drop=False``: the frame is never
        dropped (the first frame of an episode). ``y`` is NaN for a dropped frame.
        """
        x = q[0]
        var = self.variance
        if self.variance_deviation:
            var = var * (1.0 + self.variance_deviation * (2.0 * draws.deviation - 1.0))
        if self.breathing_amplitude:
            var = var * (1.0 + self.breathing_amplitude * xp.sin(2.0 * math.pi * t / self.breathing_period + phase))
        if self.variance_jump_factor != 1.0:
            var = var * xp.where(t >= self.variance_jump_time - 1e-9, self.variance_jump_factor, 1.0)
        y = x + self.bias + xp.sqrt(var) * draws.noise
        if self.outlier_prob:
            sign = xp.where(draws.outlier_sign < 0.5, -1.0, 1.0)
            y = y + xp.where(draws.outlier < self.outlier_prob, self.outlier_magnitude * sign, 0.0)
        if self.dropout_prob and can_drop:
            y = xp.where(draws.dropout < self.dropout_prob, math.nan, y)
        return y, var + 0.0 * x
