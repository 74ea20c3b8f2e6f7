"""The 3-D task's ultrasound: a transverse image at the tip's depth gives the lateral tip position ``(x, y)``.

:class:`TransverseUltrasound` applies the 2-D env's sensor model (:class:`needle_gym.plant.ultrasound.Ultrasound`:
noise of variance ``R_k`` with its deviation and breathing, outliers, dropouts, bias) to each lateral axis. The two
axes of one frame share the frame's quality (the variance deviation, the outlier event, the dropout: a frame is
dropped whole) and have their own noise and outlier sign. A filter is told ``hx(q) = q[..., :2]`` and
``R = variance I_2``. The probe follows the tip (Vrooijink et al. 2014), so the frame is at the tip's depth.
"""

from __future__ import annotations

import math
from collections import namedtuple
from dataclasses import dataclass

import numpy as np

from needle_gym.plant.backend import NUMPY
from needle_gym.plant.ultrasound import Ultrasound

__all__ = ["TransverseUltrasound", "hx_lateral"]

#: the y axis's draws under the names Ultrasound.measure reads
_AxisDraws = namedtuple("_AxisDraws", ("noise", "deviation", "outlier", "outlier_sign", "dropout"))


def hx_lateral(x):
    """The filters' measurement function: the lateral tip position ``x[..., :2]`` (mm) of poses ``(..., n >= 2)``."""
    return x[..., :2]


@dataclass(frozen=True)
class TransverseUltrasound:
    """The frame ``(y_x, y_y)`` of the lateral tip position, each axis by :class:`Ultrasound` (``settings``)."""

    settings: Ultrasound

    #: the draws of one frame beyond the x axis's (Ultrasound's): the y axis's noise and outlier sign
    STEP_NORMALS = (*Ultrasound.STEP_NORMALS, "noise_y")
    STEP_UNIFORMS = (*Ultrasound.STEP_UNIFORMS, "outlier_sign_y")
    RESET_NORMALS = Ultrasound.RESET_NORMALS
    RESET_UNIFORMS = Ultrasound.RESET_UNIFORMS
    hx = staticmethod(hx_lateral)

    @property
    def R(self) -> np.ndarray:
        """The nominal noise covariance a filter is told, ``variance I_2`` (mm^2)."""
        return self.settings.variance * np.eye(2)

    def init(self, draws):
        """The episode's sensor state (the breathing phase) from the reset draws."""
        return self.settings.init(draws, NUMPY)

    def measure(self, phase, q, t, draws, *, can_drop: bool = True):
        """``(y (N, 2), R_k (N,))`` of the poses ``q`` (six ``(N,)`` components) at time ``t``; NaN rows: dropped."""
        us = self.settings
        yx, var = us.measure(phase, q, t, draws, NUMPY, can_drop=can_drop)
        ydraws = _AxisDraws(draws.noise_y, draws.deviation, draws.outlier, draws.outlier_sign_y, draws.dropout)
        yy, _ = us.measure(phase, (q[1],), t, ydraws, NUMPY, can_drop=False)
        yy = np.where(np.isnan(yx), math.nan, yy)
        return np.stack([yx, yy], axis=-1), var
