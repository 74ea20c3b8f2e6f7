"""Plain baselines with the same interface as :class:`needle_gym.controllers.FeedbackLinearization`.

- :class:`PDController`: a PD law on the tip position x with an orientation-damping term, no model inversion.
- :class:`OpenLoop`: a constant or time-scheduled rotation speed (zero by default: the needle keeps its bevel
  orientation and follows its natural arc).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .base import DEFAULT_U_MAX, K_NOMINAL, as_real, check_positive, check_states, check_time
from .references import evaluate_reference

__all__ = ["PDController", "OpenLoop", "DEFAULT_PD_GAINS"]


def _gains_for_triple_pole(p: float, k: float) -> tuple[float, float, float]:
    # Jacobian linearisation of eq. 9 at s = 0: x' = beta, beta' = k gamma, gamma' = u. With
    # u = -kp x - kd beta - kg gamma the characteristic polynomial is s^3 + kg s^2 + k kd s + k kp = (s + p)^3.
    return p**3 / k, 3.0 * p**2 / k, 3.0 * p


#: Default PD gains ``(kp, kd, k_gamma)``: a triple pole at -0.1 1/s of the loop linearised at s = 0 with the
#: nominal curvature 1/122 mm^-1, i.e. kp = 0.122 rad/(s mm), kd = 3.66 rad/s, k_gamma = 0.3 1/s.
DEFAULT_PD_GAINS = _gains_for_triple_pole(0.1, K_NOMINAL)


class PDController:
    """PD on the tip position with orientation damping: a heuristic baseline (no inversion of eq. 13).

    Law, with ``e = x - r`` and its rate ``e' = sin(beta) - r'`` (the rate comes from the state estimate:
    ``dx/dt = sin(beta)`` for insertion speed 1 mm/s, eq. 9)::

        u = clip(-kp e - kd e' - k_gamma sin(gamma), -u_max, u_max)

    Why the third term: x has relative degree 3 from u. ``x'' = k cos(beta) sin(gamma)`` depends on gamma and
    only ``gamma'`` on u, so a PD on x alone (``k_gamma = 0``) gives the loop linearised at s = 0 the
    characteristic polynomial ``s^3 + k kd s + k kp`` with no ``s^2`` term: never asymptotically stable. The
    ``k_gamma sin(gamma)`` term supplies that damping (Hurwitz when kp, kd, k_gamma > 0 and
    ``k_gamma kd > kp``). It is a heuristic: it neither cancels the nonlinearity nor uses ``r''``/``r'''``, so
    it only guarantees stability near the origin and lags a moving reference.

    Arguments (keyword-only):
        kp: rad/(s mm) on e. kd: rad/s on e' (dimensionless sin(beta)). k_gamma: 1/s on sin(gamma).
            Defaults :data:`DEFAULT_PD_GAINS` (0.122, 3.66, 0.3): triple pole at -0.1 1/s of the loop linearised
            at the origin with k = 1/122 mm^-1, the same poles as the default feedback linearisation.
        u_max: saturation in rad/s, default 0.5 (the environment's default).
        reference: ``None`` (regulate x to 0) or a callable ``reference(t) -> (..., 4)`` of
            ``[r, r', r'', r''']``; only ``r`` and ``r'`` are used.
    """

    def __init__(
        self,
        *,
        kp: float = DEFAULT_PD_GAINS[0],
        kd: float = DEFAULT_PD_GAINS[1],
        k_gamma: float = DEFAULT_PD_GAINS[2],
        u_max: float = DEFAULT_U_MAX,
        reference: Callable[[np.ndarray], np.ndarray] | None = None,
    ):
        for name, value in (("kp", kp), ("kd", kd), ("k_gamma", k_gamma)):
            try:
                arr = as_real(name, value)
                ok = arr.ndim == 0 and bool(np.isfinite(arr)) and float(arr) >= 0.0
            except ValueError:
                ok = False
            if not ok:
                raise ValueError(f"{name} must be a finite gain >= 0, got {name}={value!r}")
        self.kp, self.kd, self.k_gamma = float(kp), float(kd), float(k_gamma)
        self.u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
        if reference is not None and not callable(reference):
            raise ValueError(
                f"reference must be None or a callable reference(t) -> [r, r', r'', r'''], got {reference!r}"
            )
        self.reference = reference

    def linearized_poles(self, curvature: float = K_NOMINAL) -> np.ndarray:
        """Closed-loop poles (1/s) of the loop linearised at s = 0 (no saturation) for a plant curvature."""
        k = check_positive("curvature", curvature, "a finite curvature > 0 (1/mm)")
        return np.roots([1.0, self.k_gamma, k * self.kd, k * self.kp])

    def __call__(self, states: np.ndarray, t: float | np.ndarray = 0.0) -> np.ndarray:
        """Rotation speeds ``u`` (B,) in rad/s for ``states`` (B, 3) at times ``t``."""
        s = check_states(states)
        tt = check_time(t, s.shape[0])
        e = s[:, 0]
        de = np.sin(s[:, 1])
        if self.reference is not None:
            r = evaluate_reference(self.reference, tt)
            e, de = e - r[:, 0], de - r[:, 1]
        with np.errstate(over="ignore", invalid="ignore"):
            e = np.clip(e, -1e300, 1e300)  # x - r may overflow for absurd positions; u saturates there anyway
            u = -self.kp * e - self.kd * de - self.k_gamma * np.sin(s[:, 2])
        return np.clip(np.nan_to_num(u, nan=0.0), -self.u_max, self.u_max)

    def __repr__(self) -> str:
        return (
            f"PDController(kp={self.kp!r}, kd={self.kd!r}, k_gamma={self.k_gamma!r}, u_max={self.u_max!r}, "
            f"reference={self.reference!r})"
        )


class OpenLoop:
    """Open-loop rotation speed: a constant ``u`` (rad/s) or a schedule ``u(t)``; ignores the states.

    Arguments:
        u: a constant with ``|u| <= u_max`` (default 0: no rotation), or a callable ``u(t)`` taking the times
            ``(B,)`` and returning values broadcastable to ``(B,)``; a schedule's output is clipped to
            ``[-u_max, u_max]``.
        u_max: saturation in rad/s (keyword-only), default 0.5 (the environment's default).
    """

    def __init__(self, u: float | Callable[[np.ndarray], np.ndarray] = 0.0, *, u_max: float = DEFAULT_U_MAX):
        self.u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
        if callable(u):
            self.u = u
        else:
            arr = np.asarray(u) if not isinstance(u, str) else None
            if arr is None or arr.dtype.kind not in "fiu" or arr.ndim != 0:
                raise ValueError(f"u must be a finite number (rad/s) or a callable u(t), got u={u!r}")
            value = float(arr)
            if not (np.isfinite(value) and abs(value) <= self.u_max):
                raise ValueError(f"u must be finite with |u| <= u_max = {self.u_max} rad/s, got u={u!r}")
            self.u = value

    def __call__(self, states: np.ndarray, t: float | np.ndarray = 0.0) -> np.ndarray:
        """Rotation speeds ``u`` (B,) in rad/s (the states are only checked)."""
        s = check_states(states)
        n = s.shape[0]
        tt = check_time(t, n)
        if not callable(self.u):
            return np.full(n, self.u)
        try:
            out = np.broadcast_to(as_real("the schedule's value u(t)", self.u(tt)), (n,))
        except (TypeError, ValueError) as err:
            raise ValueError(f"the schedule u(t) must return real values broadcastable to ({n},): {err}") from err
        if not np.all(np.isfinite(out)):
            raise ValueError("the schedule u(t) returned non-finite values")
        return np.clip(out, -self.u_max, self.u_max)

    def __repr__(self) -> str:
        return f"OpenLoop(u={self.u!r}, u_max={self.u_max!r})"
