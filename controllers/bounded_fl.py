"""Feedback linearisation that respects the curvature limit: the outer loop's demand on z3 is saturated.

The linearising coordinate ``z3 = k cos(beta) sin(gamma)`` (eq. 10, corrected) is bounded, ``|z3| <= k cos(beta)``:
the needle cannot turn faster than its curvature. The linear outer loop of :class:`FeedbackLinearization`,
``v = r3 - K e`` with ``e = z - [r, r', r'']`` and ``K = [k0, k1, k2]`` designed on the triple integrator of eq. 14,
asks from far starts for a ``z3`` beyond that bound; the law (eq. 13) then drives ``gamma`` to 90 deg, where
its input gain ``k cos(beta) cos(gamma)`` vanishes, and the run ends at the angle limit.

Cascaded saturated design. Every Hurwitz ``K`` of the triple integrator has ``k2 > 0``, so the linear law factors
as an outer loop on the double integrator ``(z1, z2)`` that demands ``z3``, and a first-order inner loop::

    w_lin = -(k0 e1 + k1 e2) / k2                                   (the z3 error the linear law asks for)
    z3*   = sat(r'' + w_lin, L),   L = rho k cos(beta),  0 < rho < 1     (the demand, bounded by the limit)
    v     = r''' - k2 (z3 - z3*)                                      (inner loop: z3 follows z3*)
    u     = (k^2 sin(beta) + v) / (k cos(beta) cos(gamma))            (eq. 13, corrected, as in FL)

where ``sat(x, L) = clip(x, -L, L)``. Wherever ``|r'' + w_lin| <= L`` this is exactly the linear law
``v = r''' - K e`` of FL (the same ``K``), so near the reference with small errors the controller equals
:class:`FeedbackLinearization` bit for bit (tested). With the nominal model, ``dz3/dt = v`` makes ``z3`` a
first-order lag of the bounded ``z3*``, so ``|z3(t)| <= max(|z3(0)|, rho k)`` and ``|sin(gamma)| <= rho / cos(beta)``
once started inside: gamma stays away from eq. 13's singularity. The ``(z1, z2)`` part is a double integrator
driven by a saturated linear feedback, which is globally asymptotically stabilising for the double integrator
(the ``n = 2`` case of nested saturations, Teel 1992); for the whole chain, where one saturation of a linear
law is not enough in general, Teel nests one saturation per integrator. Here the inner loop is unsaturated
(``z3`` is a state of the needle, bounded anyway), so this is a cascade of Teel's ``n = 2`` design with a
first-order lag; its global stability is not proven here, it is checked numerically (from x0 = -6 mm on the
true state no run terminates; ``tests/controllers/test_bounded_fl.py``).

Gain scheduling on the curvature (``schedule = a > 0``). A needle of curvature ``k`` turns ``k / k_design`` times
as fast as the design's, so its outer loop is slowed (or sped up) with it: at call-time curvature ``k`` every
closed-loop pole is multiplied by ``c = (k / k_design)^a``, ``k_design`` the controller's ``curvature``. For the
triple integrator of eq. 14 that is a time scaling, exact for any design: the characteristic polynomial
``s^3 + k2 s^2 + k1 s + k0`` with poles ``c p_i`` has coefficients ``c k2, c^2 k1, c^3 k0``, so

    K(k) = [c^3 k0, c^2 k1, c k2],   c = (k / k_design)^a                 (:meth:`gain`; tested against acker)

``a = 0`` (the default) is the fixed design. ``a = 1/2`` scales the poles with ``sqrt(k)``.

Reference: A. R. Teel, "Global stabilization and restricted tracking for multiple integrators with bounded
controls", Systems & Control Letters 18 (1992) 165-171.

Own code rather than a library: python-control has no saturated-cascade design; the gain ``K`` is still
designed by python-control (``acker``/``place``/``lqr``,
:func:`~needle_gym.controllers.feedback_linearization.outer_loop_gain`).
"""

from __future__ import annotations

import numpy as np

from .base import check_positive
from .feedback_linearization import BIG, FeedbackLinearization

__all__ = ["BoundedFeedbackLinearization", "DEFAULT_RHO", "MAX_SCHEDULE"]

#: Default bound of the z3 demand as a fraction of the curvature limit ``k cos(beta)``: ``|sin(gamma)|`` is asked
#: for up to 0.5 (gamma up to 30 deg at beta = 0), half the turning the needle can give.
DEFAULT_RHO = 0.5
#: the largest schedule exponent accepted (poles scaled by (k / k_design)^2: four times as fast at twice the curvature)
MAX_SCHEDULE = 2.0


class BoundedFeedbackLinearization(FeedbackLinearization):
    """:class:`FeedbackLinearization` whose outer loop bounds its demand on ``z3`` to ``rho k cos(beta)``.

    Law: see the module docstring (cascaded saturated outer loop, Teel 1992; eq. 13 corrected for the inversion).

    Arguments (keyword-only): every argument of :class:`FeedbackLinearization` (``curvature``, ``poles`` or
    ``Q``/``R``, ``u_max``, ``reference``, ``denominator_floor``), and

        rho: the bound of the demanded ``z3`` as a fraction of the curvature limit ``k cos(beta)``, in (0, 1).
            Default :data:`DEFAULT_RHO`.
        schedule: the exponent ``a`` of the gain schedule on the call-time curvature (module docstring), a finite
            number in [0, 2]; 0 (the default): the fixed design.
        uses_curvature: True tells a loop that runs this controller (the package's ``rollout`` and
            ``evaluate_controller``) to call it with ``curvature=`` an estimate of ``k'`` at every step (certainty
            equivalence); the attribute of the same name. Default False.

    A subclass rather than an option of FL: it reuses FL's design, validation, guard, saturation, reference
    feed-forward and call-time ``curvature=`` unchanged, and only replaces the outer loop; FL keeps its
    documented linear law. ``ctrl(states, t, curvature=k_hat)`` uses ``k_hat`` both in eq. 13 and in the bound
    ``L = rho k_hat cos(beta)``.
    """

    def __init__(self, *, rho: float = DEFAULT_RHO, schedule: float = 0.0, uses_curvature: bool = False, **kwargs):
        rho = check_positive("rho", rho, "a fraction of the curvature limit in (0, 1)")
        if rho >= 1.0:
            raise ValueError(f"rho must be a fraction of the curvature limit in (0, 1), got rho={rho!r}")
        real = isinstance(schedule, (int, float, np.integer, np.floating)) and not isinstance(schedule, (bool,
                                                                                                      np.bool_))
        if not (real and 0.0 <= schedule <= MAX_SCHEDULE):
            raise ValueError(f"schedule must be a finite exponent in [0, {MAX_SCHEDULE:g}], got schedule={schedule!r}")
        if not isinstance(uses_curvature, (bool, np.bool_)):
            raise ValueError(f"uses_curvature must be True or False, got uses_curvature={uses_curvature!r}")
        super().__init__(**kwargs)
        self.rho = rho
        self.schedule = float(schedule)
        self.uses_curvature = bool(uses_curvature)
        if not self.K[0, 2] > 0.0:  # every stable design on eq. 14 has k2 > 0 (Routh-Hurwitz); guard anyway
            raise ValueError(f"the outer-loop gain must have K[2] > 0 to factor the loop, got K={self.K.tolist()}")

    def gain(self, k) -> np.ndarray:
        """``K(k) = [c^3 k0, c^2 k1, c k2]``, ``c = (k / curvature)^schedule`` (module docstring): ``(1, 3)`` for a
        scalar ``k``, ``(B, 3)`` for ``(B,)``; exactly ``K`` when ``schedule == 0``."""
        if self.schedule == 0.0:
            return self.K
        with np.errstate(over="ignore", under="ignore"):
            c = np.power(np.asarray(k, dtype=np.float64) / self.curvature, self.schedule).reshape(-1, 1)
            return np.minimum(self.K * c ** np.array([3.0, 2.0, 1.0]), BIG)

    def _outer_loop(self, err: np.ndarray, r: np.ndarray, states: np.ndarray, k) -> np.ndarray:
        K = self.gain(k)
        k0, k1, k2 = K[:, 0], K[:, 1], K[:, 2]
        w_lin = -np.nan_to_num(k0 * err[:, 0] + k1 * err[:, 1], nan=0.0, posinf=BIG, neginf=-BIG) / k2
        limit = np.abs(self.rho * k * np.cos(states[:, 1]))
        demand = np.clip(r[:, 2] + w_lin, -BIG, BIG)
        inside = np.abs(demand) <= limit
        w = np.clip(demand, -limit, limit) - r[:, 2]
        v = np.clip(r[:, 3], -BIG, BIG) - k2 * np.clip(np.nan_to_num(err[:, 2] - w, nan=0.0), -BIG, BIG)
        # inside the bound v = r''' - k2 (e3 - w_lin) = r''' - K e: FL's law, evaluated as FL evaluates it
        return np.where(inside, super()._outer_loop(err, r, states, k), v)

    def __repr__(self) -> str:
        sched = (f", schedule={self.schedule!r}" if self.schedule else "") + (", uses_curvature=True"
                                                                              if self.uses_curvature else "")
        return f"Bounded{super().__repr__()[:-1]}, rho={self.rho!r}{sched})"
