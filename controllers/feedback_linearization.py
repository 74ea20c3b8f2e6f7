"""Input-output feedback linearisation of the bevel-tip needle (Lou, Zhang & Liang 2022, eqs. 10-14), corrected.

Reduced model (eq. 9, insertion speed u1 = 1 mm/s, nominal curvature k)::

    dx/dt = sin(beta),  dbeta/dt = k sin(gamma),  dgamma/dt = -k cos(gamma) tan(beta) + u,   y = x

The output x has relative degree 3. Its Lie derivatives give the coordinates and the law implemented here
(MODEL.md §4 and corrections C2-C5; checked with sympy and numerically in the
tests)::

    z1 = x,  z2 = sin(beta),  z3 = k cos(beta) sin(gamma)                        (eq. 10, corrected)
    dz3/dt = a + b u,  a = -k^2 sin(beta),  b = k cos(beta) cos(gamma)           (eqs. 11-12, corrected)
    u = (v - a) / b = (k^2 sin(beta) + v) / (k cos(beta) cos(gamma))             (eq. 13, corrected)

Departures from the print: eq. 10 prints ``-k cos(s2) sin(s3)`` (and "z-dot") for z3; eq. 12 prints
``b = k cos(beta) sin(gamma)``; eq. 13 prints ``(-k^2 sin(beta) + v) / (k cos(beta) sin(gamma))``, i.e. ``-k^2``
and ``sin(gamma)``. With the printed law dz3/dt is not ``v`` (the tests show it).

With the nominal k the loop becomes the triple integrator of eq. 14 (``Delta A = 0``): ``z' = A z + B v``,
``y = C z``. The outer loop ``v = r''' - K (z - [r, r', r''])`` is designed on it with python-control
(``acker``/``place`` for poles, ``lqr`` for weights), so ``e = z - [r, r', r'']`` obeys ``e' = (A - B K) e``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from .base import DEFAULT_U_MAX, K_NOMINAL, as_real, check_curvature, check_positive, check_states, check_time
from .needle import to_z
from .references import evaluate_reference

if TYPE_CHECKING:  # python-control is imported when a gain is designed (_control)
    import control

__all__ = [
    "BIG",
    "DEFAULT_POLES",
    "FeedbackLinearization",
    "FLOutput",
    "linear_model",
    "outer_loop_gain",
    "z_coordinates",
]

#: Default closed-loop poles of the outer loop, 1/s: a triple pole at -0.1. MODEL.md (O12) measured it from the paper's
#: start state [-3 mm, 4 deg, 15 deg]: settles in 60-100 s with |z3|/k < 0.3; -0.15 reaches |z3|/k = 0.93 and
#: {-0.2, -0.25, -0.3} drive gamma through 90 deg.
DEFAULT_POLES = (-0.1, -0.1, -0.1)

_A = np.diag([1.0, 1.0], k=1)  # eq. 14: triple integrator
_B = np.array([[0.0], [0.0], [1.0]])
_C = np.array([[1.0, 0.0, 0.0]])
BIG = 1e100  # bound on each outer-loop term; far beyond anything that does not saturate u anyway


#: The coordinates of eq. 10 (corrected): :func:`needle_gym.controllers.needle.to_z` under the name this module has
# always used.
z_coordinates = to_z


def _control():
    """python-control, imported when a gain is designed (its import pulls SciPy's signal and stats modules and
    matplotlib, about 1 s: more than the rest of an env's start-up, which needs no design)."""
    import control

    return control


def linear_model() -> control.StateSpace:
    """The nominal linear model of eq. 14 (``Delta A = 0``): ``z' = A z + B v``, ``y = C z = x``."""
    return _control().ss(_A, _B, _C, 0.0, inputs=["v"], outputs=["y"], states=["z1", "z2", "z3"], name="eq14")


def _check_poles(poles) -> np.ndarray:
    try:
        p = np.asarray(poles)
    except (TypeError, ValueError):
        p = None
    if p is None or p.dtype.kind not in "fiuc":  # (not bool, str or objects)
        raise ValueError(f"poles must be 3 numbers (closed-loop poles, 1/s), got poles={poles!r}")
    p = p.astype(np.complex128)
    if p.shape != (3,):
        raise ValueError(
            f"poles must be 3 closed-loop poles (one per z-state of eq. 14), got poles={poles!r} "
            f"of shape {p.shape}"
        )
    if not np.all(np.isfinite(p)):
        raise ValueError(f"poles must be finite, got poles={poles!r}")
    if np.any(p.real >= 0.0):
        raise ValueError(f"poles must all have negative real part (a stable loop), got poles={poles!r}")
    scale = max(1.0, float(np.max(np.abs(p))))
    if not np.allclose(np.sort_complex(p), np.sort_complex(p.conj()), rtol=0.0, atol=1e-12 * scale):
        raise ValueError(
            f"complex poles must come in conjugate pairs (the gain is real), got poles={poles!r}"
        )
    return p


def _check_weights(Q, R) -> tuple[np.ndarray, np.ndarray]:
    q = as_real("Q", Q)
    r = as_real("R", R)
    if q.shape != (3, 3):
        raise ValueError(f"Q must be a (3, 3) state weight on z, got shape {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"Q must be finite, got Q={Q!r}")
    if not np.allclose(q, q.T, rtol=1e-12, atol=1e-14 * max(1.0, np.max(np.abs(q)))):
        raise ValueError(f"Q must be symmetric, got Q={Q!r}")
    if np.min(np.linalg.eigvalsh(q)) < -1e-12 * max(1.0, np.max(np.abs(q))):
        raise ValueError(f"Q must be positive semidefinite, got eigenvalues {np.linalg.eigvalsh(q)!r}")
    if r.size != 1:
        raise ValueError(f"R must be a scalar (or (1, 1)) input weight on v, got shape {r.shape}")
    if not (np.isfinite(r).all() and float(r.ravel()[0]) > 0.0):
        raise ValueError(f"R must be a finite input weight > 0, got R={R!r}")
    return q, r.reshape(1, 1)


def outer_loop_gain(*, poles: Sequence[complex] | None = None, Q=None, R=None) -> tuple[np.ndarray, str]:
    """Design the gain ``K`` (shape ``(1, 3)``) of ``v = -K z`` on the triple integrator of eq. 14.

    Give either ``poles`` (3 stable closed-loop poles, 1/s; complex ones in conjugate pairs) or the LQR weights
    ``Q`` ((3, 3), symmetric PSD) and ``R`` (> 0, default 1). With neither, :data:`DEFAULT_POLES`.
    Distinct poles use ``control.place``; repeated poles use ``control.acker`` (``place`` cannot place a pole
    more than rank(B) = 1 times). Weights use ``control.lqr``. Returns ``(K, method)`` with method one of
    ``"acker"``, ``"place"``, ``"lqr"``.
    """
    if poles is not None and (Q is not None or R is not None):
        raise ValueError("give either poles or the LQR weights Q, R, not both")
    if Q is None and R is not None:
        raise ValueError(f"R was given without Q; the LQR design needs Q (3, 3), got R={R!r}")
    if Q is not None:
        q, r = _check_weights(Q, 1.0 if R is None else R)
        try:
            K, _, _ = _control().lqr(_A, _B, q, r)
        except Exception as err:  # python-control raises several types from the Riccati solver
            raise ValueError(f"control.lqr failed for Q={Q!r}, R={R!r}: {err}") from err
        K, method = np.asarray(K, dtype=np.float64).reshape(1, 3), "lqr"
        eig = np.linalg.eigvals(_A - _B @ K)
        if np.any(eig.real >= -1e-12):
            raise ValueError(
                f"Q={Q!r}, R={R!r} give a closed loop that is not asymptotically stable (eigenvalues {eig!r}); "
                "Q must weight z1 = x (the pair (A, Q^1/2) must be detectable)"
            )
        return K, method
    p = _check_poles(DEFAULT_POLES if poles is None else poles)
    scale = max(1.0, float(np.max(np.abs(p))))
    repeated = any(np.sum(np.abs(p - pi) <= 1e-9 * scale) > 1 for pi in p)
    if repeated:
        K, method = np.atleast_2d(_control().acker(_A, _B, p)), "acker"
    else:
        K, method = np.atleast_2d(_control().place(_A, _B, p)), "place"
    return np.real(np.asarray(K)).astype(np.float64).reshape(1, 3), method


class FLOutput(NamedTuple):
    """Everything :meth:`FeedbackLinearization.compute` works out, per batch row."""

    u: np.ndarray  #: (B,) applied rotation speed, rad/s (guarded and saturated)
    u_unsaturated: np.ndarray  #: (B,) the law's value before saturation (denominator already guarded)
    v: np.ndarray  #: (B,) outer-loop command, the requested dz3/dt
    z: np.ndarray  #: (B, 3) coordinates of eq. 10
    guarded: np.ndarray  #: (B,) bool, |cos(beta) cos(gamma)| was below the floor
    saturated: np.ndarray  #: (B,) bool, |u_unsaturated| > u_max


class FeedbackLinearization:
    """Feedback-linearising needle controller: corrected eq. 13 with an outer loop designed on eq. 14.

    Law (``k`` = nominal ``curvature``, never the simulator's true one)::

        z = [x, sin(beta), k cos(beta) sin(gamma)]                       (eq. 10, corrected)
        v = r''' - K (z - [r, r', r''])                                   (outer loop, eq. 14 model)
        u = clip((k^2 sin(beta) + v) / (k c), -u_max, u_max),  c = cos(beta) cos(gamma)   (eq. 13, corrected)

    The print of eq. 13 has ``-k^2`` and ``sin(gamma)`` in place of ``+k^2`` and ``cos(gamma)``; it does not
    linearise (see the module docstring).

    Arguments (keyword-only):
        curvature: nominal (or estimated) curvature k in 1/mm, > 0. Default 1/122.
        poles: 3 closed-loop poles of the outer loop in 1/s (stable; complex ones in conjugate pairs). Default
            :data:`DEFAULT_POLES` (triple pole at -0.1, designed with ``control.acker``).
        Q, R: LQR weights on z (3, 3) and v (scalar), instead of poles (``control.lqr``; R defaults to 1).
        u_max: saturation of |u| in rad/s, > 0. Default 0.5 rad/s, the environment's default ``u_max``.
        reference: callable ``reference(t) -> (..., 4)`` giving ``[r, r', r'', r''']`` of the x-reference
            (mm, mm/s, mm/s^2, mm/s^3), see :mod:`needle_gym.controllers.references`; ``None`` regulates to z = 0.
        denominator_floor: floor on ``|cos(beta) cos(gamma)|``, in (0, 1). Default 1e-2.

    Singularities and the guard: the law divides by ``c = cos(beta) cos(gamma)``, which vanishes at
    ``|beta| = 90 deg`` or ``|gamma| = 90 deg``. Where ``|c| < denominator_floor`` the denominator is replaced
    by ``sign(c) * denominator_floor`` (sign(0) taken as +1): the law then keeps the sign of the exact one but
    asks for a large, bounded |u| that the saturation cuts to ``u_max``. Each outer-loop term is also bounded,
    so for every finite state, time and reference the action is finite and ``|u| <= u_max``; non-finite states
    or times raise ``ValueError``. Inside the guarded or saturated region the loop is no longer linear
    (``compute`` reports both); keep the design away from it: ``|z3| <= k`` always, so an outer loop that
    asks for ``|z3|`` near ``k`` drives gamma towards 90 deg. From the paper's start state
    ``[-3 mm, 4 deg, 15 deg]`` the default triple pole keeps ``|z3|/k < 0.3`` (MODEL.md §4, O12; tested).

    Default ``u_max = 0.5 rad/s``: it is the environment's default (actions ``a`` in [-1, 1] map to
    ``u = u_max a``), so defaults agree end to end. It leaves a wide margin over what the default design needs
    from the paper's start state (peak |u| about 0.04 rad/s, so the loop stays exactly linear there) and over
    the drift ``k cos(gamma) tan(beta)`` of eq. 9 (below 0.5 rad/s for |beta| < 89.1 deg), while limiting the
    bevel to about one turn per 12.6 s (12.6 mm of insertion), which keeps the guarded region's bang-like
    action gentle.

    Certainty equivalence: ``ctrl(states, t, curvature=k_hat)`` evaluates the law with ``k = k_hat`` (a scalar
    or one per row, ``(B,)``, 1/mm, e.g. a filter's estimate of ``k'``) instead of the one it was built with;
    the outer-loop gain does not depend on ``k`` (it is designed on eq. 14), so this is exactly the controller
    built with ``curvature=k_hat`` (row by row).

    Assumes insertion speed u1 = 1 mm/s (the paper's setting). Stateless: no ``reset`` needed.
    """

    def __init__(
        self,
        *,
        curvature: float = K_NOMINAL,
        poles: Sequence[complex] | None = None,
        Q=None,
        R=None,
        u_max: float = DEFAULT_U_MAX,
        reference: Callable[[np.ndarray], np.ndarray] | None = None,
        denominator_floor: float = 1e-2,
    ):
        self.curvature = check_positive("curvature", curvature, "a finite nominal curvature > 0 (1/mm)")
        self.u_max = check_positive("u_max", u_max, "a finite rotation speed > 0 rad/s")
        floor = check_positive("denominator_floor", denominator_floor, "a number in (0, 1)")
        if floor >= 1.0:
            raise ValueError(f"denominator_floor must be a number in (0, 1), got denominator_floor={floor!r}")
        self.denominator_floor = floor
        if reference is not None and not callable(reference):
            raise ValueError(
                f"reference must be None or a callable reference(t) -> [r, r', r'', r'''], got {reference!r}"
            )
        self.reference = reference
        self.K, self.design_method = outer_loop_gain(poles=poles, Q=Q, R=R)
        self.K.setflags(write=False)
        self.requested_poles = None if Q is not None else _check_poles(DEFAULT_POLES if poles is None else poles)
        self.Q = None if Q is None else np.asarray(Q, dtype=np.float64)
        self.R = None if Q is None else float(np.asarray(1.0 if R is None else R).ravel()[0])

    # -- linear design, for inspection -------------------------------------------------------------------
    @property
    def A(self) -> np.ndarray:
        """State matrix of eq. 14 (nominal, ``Delta A = 0``)."""
        return _A.copy()

    @property
    def B(self) -> np.ndarray:
        """Input matrix of eq. 14."""
        return _B.copy()

    @property
    def C(self) -> np.ndarray:
        """Output matrix of eq. 14 (``y = x = z1``)."""
        return _C.copy()

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of ``A - B K`` (1/s)."""
        return np.linalg.eigvals(_A - _B @ self.K)

    def closed_loop_system(self) -> control.StateSpace:
        """The designed linear closed loop in z: ``z' = (A - B K) z + B [K, 1] [r, r', r'', r''']``, output z.

        Inputs ``r, r_d1, r_d2, r_d3`` (the reference and its derivatives), states and outputs ``z1, z2, z3``.
        With true-state feedback, nominal curvature and no guard/saturation active, the nonlinear loop's
        ``to_z(s)`` follows it exactly: ``control.forced_response(sys, T, reference(T).T, X0=z0)``
        (or ``control.initial_response(sys, T, z0)`` when regulating to 0).
        """
        Bcl = _B @ np.hstack([self.K, np.ones((1, 1))])
        return _control().ss(
            _A - _B @ self.K, Bcl, np.eye(3), np.zeros((3, 4)),
            inputs=["r", "r_d1", "r_d2", "r_d3"], outputs=["z1", "z2", "z3"], states=["z1", "z2", "z3"],
            name="fl_closed_loop",
        )

    # -- the law -----------------------------------------------------------------------------------------
    def compute(self, states: np.ndarray, t: float | np.ndarray = 0.0, curvature=None) -> FLOutput:
        """Evaluate the law for ``states`` ``(B, 3)`` at times ``t`` (scalar or ``(B,)``); see :class:`FLOutput`.

        ``curvature``: the ``k`` of the law for this call, a scalar or ``(B,)`` in 1/mm (finite, > 0); None: the
        one the controller was built with."""
        s = check_states(states)
        n = s.shape[0]
        tt = check_time(t, n)
        k = self.curvature if curvature is None else check_curvature(curvature, n)
        z = z_coordinates(s, k)
        r = np.zeros((n, 4)) if self.reference is None else evaluate_reference(self.reference, tt)
        with np.errstate(over="ignore", invalid="ignore"):
            v = self._outer_loop(z - r[:, :3], r, s, k)
        beta, gamma = s[:, 1], s[:, 2]
        c = np.cos(beta) * np.cos(gamma)
        guarded = np.abs(c) < self.denominator_floor
        c_safe = np.where(guarded, np.where(c < 0.0, -self.denominator_floor, self.denominator_floor), c)
        # eq. 13, corrected: +k^2 sin(beta) and cos(gamma) (the print has -k^2 and sin(gamma))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore", under="ignore"):
            u_raw = (k * k * np.sin(beta) + v) / (k * c_safe)
        u_raw = np.nan_to_num(u_raw, nan=0.0)  # only reachable for absurd curvatures (k * floor underflows to 0)
        u = np.clip(u_raw, -self.u_max, self.u_max)
        return FLOutput(u=u, u_unsaturated=u_raw, v=v, z=z, guarded=guarded, saturated=np.abs(u_raw) > self.u_max)

    def _outer_loop(self, err: np.ndarray, r: np.ndarray, states: np.ndarray, k) -> np.ndarray:
        """The outer loop ``v = r3 - K err`` (``err = z - [r, r', r'']`` (B, 3); ``r`` (B, 4) the reference and its
        derivatives, ``r3`` its third), each term bounded by ``BIG`` so it stays finite."""
        terms = np.nan_to_num(err * self.gain(k), nan=0.0, posinf=BIG, neginf=-BIG)
        return np.clip(r[:, 3], -BIG, BIG) - np.clip(terms, -BIG, BIG).sum(axis=1)

    def gain(self, k) -> np.ndarray:
        """The outer-loop gain the law uses at curvature ``k`` (scalar or ``(B,)``): ``K`` (1, 3), whatever ``k``
        (designed on eq. 14, which has no ``k``); :class:`~needle_gym.controllers.BoundedFeedbackLinearization` may
        schedule it."""
        return self.K

    def __call__(self, states: np.ndarray, t: float | np.ndarray = 0.0, curvature=None) -> np.ndarray:
        """Rotation speeds ``u`` (B,) in rad/s for ``states`` (B, 3) at times ``t``; ``curvature`` as in
        :meth:`compute`."""
        return self.compute(states, t, curvature).u

    def __repr__(self) -> str:
        design = (
            f"poles={tuple(np.round(self.requested_poles, 12).tolist())}"
            if self.Q is None
            else f"Q={self.Q.tolist()}, R={self.R}"
        )
        return (
            f"FeedbackLinearization(curvature={self.curvature!r}, {design}, u_max={self.u_max!r}, "
            f"reference={self.reference!r}, denominator_floor={self.denominator_floor!r})"
        )
