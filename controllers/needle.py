"""The needle facts that both the controllers and the simulator use, in one place.

``needle_gym.controllers`` designs on the reduced model (MODEL.md, eq. 9) and ``needle_gym`` simulates it; both need the
nominal curvature and the feedback-linearising coordinates. They live here because ``needle_gym`` already
depends on ``needle_gym.controllers`` (never the other way round), so each fact has one home and no import cycle.
"""

from __future__ import annotations

import numpy as np

__all__ = ["K_NOMINAL", "to_z", "from_z"]

#: Nominal curvature of the paper's needle, 1/122 mm^-1 (paper section 4; radius of curvature 122 mm).
K_NOMINAL = 1.0 / 122.0


def to_z(s: np.ndarray, kappa: float = K_NOMINAL) -> np.ndarray:
    """Feedback-linearising coordinates (eq. 10, corrected, MODEL.md): ``z = [x, sin b, k cos b sin g]``.

    ``s`` ``(..., 3)`` = ``[x, beta, gamma]`` -> ``z`` ``(..., 3)``. The print has a minus sign in z3; the Lie
    derivative of ``z2 = sin(beta)`` along eq. 9 is ``k cos(beta) sin(gamma)``. ``kappa`` may be a scalar or
    broadcast against ``s[..., 0]``.
    """
    s = np.asarray(s, dtype=np.float64)
    x, b, g = np.moveaxis(s, -1, 0)
    return np.stack([x, np.sin(b), kappa * np.cos(b) * np.sin(g)], axis=-1)


def from_z(z: np.ndarray, kappa: float = K_NOMINAL) -> np.ndarray:
    """Inverse of :func:`to_z` on ``|beta| < 90 deg, |gamma| < 90 deg``; needs ``|z2| < 1, |z3| < k cos(beta)``."""
    z = np.asarray(z, dtype=np.float64)
    z1, z2, z3 = np.moveaxis(z, -1, 0)
    if np.any(np.abs(z2) >= 1.0):
        raise ValueError(f"z2 = sin(beta) must lie in (-1, 1), got max |z2| = {np.max(np.abs(z2))!r}")
    b = np.arcsin(z2)
    ratio = z3 / (kappa * np.cos(b))
    if np.any(np.abs(ratio) > 1.0):
        raise ValueError(
            f"z3 must satisfy |z3| <= kappa cos(beta) (|z3| <= k always); got max |z3|/(k cos b) = "
            f"{np.max(np.abs(ratio))!r}"
        )
    return np.stack([z1, b, np.arcsin(ratio)], axis=-1)
