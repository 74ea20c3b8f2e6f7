"""The reduced needle model (``s = [x, beta, gamma]``, ``y = x``) as batched callables for :mod:`needle_gym.filters`.

:func:`needle_models` returns ``(fx, hx)`` with the calling convention of :class:`needle_gym.filters.SigmaPointFilter`:
``fx(x, u)`` takes sigma points ``x`` of shape ``(..., 3)`` and the input ``u`` of shape ``(..., 1)``
broadcastable against ``x[..., :1]`` (the filter passes ``(B, k, 3)`` and ``(B, 1, 1)``), and returns the
states one sample later, same shape as ``x``; ``hx`` is the sensor's measurement function
:attr:`needle_gym.plant.ultrasound.Ultrasound.hx` (``x[..., :1]``): the measurement model has its one home there.

``fx`` is one zero-order-hold step (``substeps`` steps) of the classical Runge-Kutta scheme of
:func:`needle_gym.plant.kinematics.rk4` applied to :func:`needle_gym.plant.kinematics.reduced_rates` (eq. 9), whose
literal array form is :func:`needle_gym.plant.kinematics.step_reduced` (some eighty small NumPy calls, about 45 us for
the 7 sigma points of one filter). ``fx`` has two kernels, chosen by the number of points:

* up to 16 points (one filter): the same arithmetic in Python floats, one stage loop (~9 us for 7 points)
  with the literal form's floating-point operations in its order, so the two agree bit for bit (tested);
* more points: a fused NumPy form on a component-stacked ``(3, N)`` array (about fifty calls whatever ``N``)
  that evaluates sine and cosine through the tangent of the half angle, ``sin = 2t/(1+t^2)``,
  ``cos = (1-t^2)/(1+t^2)``, ``t = tan(angle/2)`` (and ``tan beta = 2t/(1-t^2)`` for the
  ``cos gamma sin beta / cos beta`` term): NumPy vectorises ``tan`` (SIMD) but not ``sin``/``cos`` in float64,
  so this is more than twice as fast for a large batch; it agrees with the literal form to about one ulp (the
  tests check 1e-14 for ``|beta| < 1.3``, away from the model's singularity at 90 deg). It is a different
  evaluation of the rates, not a copy of the literal form: the batched filters' numbers (the studies) are its.

**Curvature as a state** (``estimate_curvature=True``, MODEL.md §3.1): the state is ``[x, beta, gamma, log k']``
``(..., 4)``; ``fx`` propagates the first three by the same two kernels with ``k' = exp(state[3])`` per point
(``np.exp`` in both, so the two kernels see the same ``k'``; ``log k'`` clipped to radius 10 mm ... 10 m) and
keeps ``log k'`` (a random walk: its variance enters only through ``Q``, :data:`DEFAULT_LOG_KAPPA_Q`); ``hx`` is
the sensor's ``x[..., :1]``.
The prior on ``log k'`` is ``N(log k, DEFAULT_LOG_KAPPA_SD0^2)`` (:func:`default_filter_setup`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from itertools import repeat

import numpy as np

from needle_gym.plant.kinematics import K_NOMINAL
from needle_gym.plant.ultrasound import Ultrasound

__all__ = ["needle_models", "default_filter_setup", "DEFAULT_Q_DIAG", "DEFAULT_ANGLE_SD0", "DEFAULT_LOG_KAPPA_SD0",
           "DEFAULT_LOG_KAPPA_Q", "LOG_KAPPA_MIN", "LOG_KAPPA_MAX", "check_model_args"]

#: Default process-noise variances per filter step (dt = 0.05 s) of ``[x (mm^2), beta (rad^2), gamma (rad^2)]``;
#: see :func:`default_filter_setup` for the reasoning.
DEFAULT_Q_DIAG = (1e-6, 1e-7, 1e-6)
#: Default initial standard deviations of ``beta`` and ``gamma`` (rad): 2 deg and 5 deg.
DEFAULT_ANGLE_SD0 = (np.deg2rad(2.0), np.deg2rad(5.0))
#: Prior sd of ``log k'`` (curvature as a state): +/-2 sd around ``log(1/122)`` is radius 50-300 mm (MODEL.md §3.1).
DEFAULT_LOG_KAPPA_SD0 = 0.45
#: Random-walk variance of ``log k'`` per filter step (dt = 0.05 s); see :func:`default_filter_setup`.
DEFAULT_LOG_KAPPA_Q = 1e-7

#: The augmented model's curvature is ``exp(log k')`` with ``log k'`` clipped to radius 10 mm ... 10 m: a sigma
#: point far out in ``log k'`` (a covariance inflated by an adaptive factor) then still moves like a needle.
LOG_KAPPA_MIN, LOG_KAPPA_MAX = math.log(1e-4), math.log(1e-1)
#: Up to this many points ``fx`` runs in Python floats (measured crossover with the NumPy form: ~20).
_SCALAR_MAX_POINTS = 16
#: Points per strip of the NumPy form for more than ``_ONE_STRIP_MAX`` points: temporaries of a few tens of kB stay
#: in cache and are reused by malloc (whole-batch temporaries of a large batch cost page faults on every call).
#: Up to ``_ONE_STRIP_MAX`` points (e.g. the 7168 sigma points of 1024 filters) one strip is faster.
_CHUNK = 4096
_ONE_STRIP_MAX = 8192


def check_model_args(dt, kappa, substeps):
    """ValueError naming ``dt``, ``kappa`` or ``substeps`` for a value the model cannot take."""
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be a finite time step > 0 s, got dt={dt!r}")
    if not np.isfinite(kappa):
        raise ValueError(f"kappa must be a finite curvature in 1/mm, got kappa={kappa!r}")
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f"substeps must be an integer >= 1, got substeps={substeps!r}")


def needle_models(
    dt: float = 0.05, kappa: float = K_NOMINAL, substeps: int = 1, *, estimate_curvature: bool = False
) -> tuple[Callable[[np.ndarray, np.ndarray | None], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
    """Process and measurement functions of the reduced needle model for the batched filters.

    Parameters
    ----------
    dt : sample time in s (the paper's 0.05 s).
    kappa : curvature the filter assumes, 1/mm (nominal 1/122; the plant's true curvature is unknown to it).
        Unused with ``estimate_curvature`` (the curvature is then the state's; its prior mean is ``log kappa``).
    substeps : RK4 substeps per sample (1 is accurate to ~1e-12 mm here: the rates change slowly).
    estimate_curvature : the augmented model (module docstring, MODEL.md §3.1): state ``[x, beta, gamma,
        log k']`` ``(..., 4)``, eq. 9 with ``k' = exp(state[..., 3])`` per point, ``log k'`` held (random walk).

    Returns
    -------
    fx(x, u) -> x_next : ``x`` ``(..., 3)`` (``(..., 4)`` with ``estimate_curvature``); ``u`` the bevel
        rotation speed in rad/s, ``(..., 1)`` (or ``None`` for zero), broadcast against ``x[..., :1]``.
    hx(x) -> y : ``x[..., :1]`` (the tip x-position in mm), a view: :attr:`needle_gym.plant.ultrasound.Ultrasound.hx`
        (any state dimension).

    The filters' compiled kernel takes the same model as numba code:
    :func:`needle_gym.estimation.compiled_model.needle_compiled_model` (tested equal to ``fx``).
    """
    check_model_args(dt, kappa, substeps)
    n = 4 if estimate_curvature else 3
    n_sub = int(substeps)
    h = dt / n_sub
    kappa = float(kappa)
    # 0-d arrays: a NumPy binary op with a 0-d array is cheaper than one with a Python float.
    c_h4 = np.array(0.25 * h)  # stage offsets of the half angles: (h/2) / 2 and h / 2
    c_h2 = np.array(0.5 * h)
    c_h6 = np.array(h / 6.0)
    c_two = np.array(2.0)
    c_half = np.array(0.5)
    c_one = np.array(1.0)
    c_k = np.array(kappa)
    c_2k = np.array([[2.0], [2.0 * kappa]])

    def rates(Ah, u, N, c_2k, c_k):
        # Ah = half stage angles (beta/2, gamma/2), (2, N). Through t = tan(angle/2), exact to ~1 ulp (also at
        # +/- pi): sin = 2t / (1 + t^2), cos = (1 - t^2) / (1 + t^2), tan = 2t / (1 - t^2). Returns
        # reduced_rates (u1 = 1): [sin b, k sin g, u - k cos g tan b]; c_2k = [2, 2k], c_k = k: (2, 1) and () for
        # one k, (2, N) and (N,) for one k per point (the augmented model).
        t = np.tan(Ah)
        t2 = t * t
        den = t2 + c_one
        t *= c_2k  # [2 t_b, 2 k t_g]
        r = np.empty((3, N))
        np.divide(t, den, out=r[:2])  # [sin b, k sin g]
        kc = c_one - t2[1]
        kc *= t[0]  # (1 - t_g^2) 2 t_b
        d = c_one - t2[0]
        d *= den[1]  # (1 - t_b^2) (1 + t_g^2)
        kc /= d  # cos g tan b
        kc *= c_k
        np.subtract(u, kc, out=r[2])
        return r

    def rk4_block(Z, ut, Zo, N, c_2k, c_k):
        # Z, Zo: (3, N) rows x, beta, gamma
        for _ in range(n_sub):
            Ah = Z[1:] * c_half  # halving commutes with rounding: these are the stage angles / 2 exactly
            k1 = rates(Ah, ut, N, c_2k, c_k)
            S = k1[1:] * c_h4
            S += Ah
            k2 = rates(S, ut, N, c_2k, c_k)
            S = k2[1:] * c_h4
            S += Ah
            k3 = rates(S, ut, N, c_2k, c_k)
            S = k3[1:] * c_h2
            S += Ah
            k4 = rates(S, ut, N, c_2k, c_k)
            k2 += k3
            k2 *= c_two
            k1 += k4
            k1 += k2
            k1 *= c_h6  # h/6 (k1 + 2 k2 + 2 k3 + k4)
            np.add(Z, k1, out=Zo)
            Z = Zo

    h6 = h / 6.0
    stages = ((1.0, 0.5 * h), (2.0, 0.5 * h), (2.0, h), (1.0, 0.0))  # (weight of the stage, next offset)

    def fx_points(flat: list, us, ks) -> list:
        # rk4(reduced_rates) (u1 = 1) on points of Python floats, the j-th input of the iterable us and curvature of
        # ks for point j: one stage loop with the generic form's operations in its order (k1 + 2 k2 + 2 k3 + k4
        # summed from -0.0: exact)
        sin_, cos_, c6 = math.sin, math.cos, h6  # locals: faster than closure cells
        out: list = []
        put = out.extend
        it = iter(flat)
        for x0, b0, g0, uu, k in zip(it, it, it, us, ks):
            for _ in range(n_sub):
                b, g = b0, g0
                dx = db = dg = -0.0
                for w, c in stages:
                    sb = sin_(b)
                    rb, rg = k * sin_(g), uu - k * cos_(g) * sb / cos_(b)
                    dx += w * sb
                    db += w * rb
                    dg += w * rg
                    b, g = b0 + c * rb, g0 + c * rg
                x0, b0, g0 = x0 + c6 * dx, b0 + c6 * db, g0 + c6 * dg
            put((x0, b0, g0))
        return out

    def aug_points(flat: list, us) -> list:
        # the augmented model on flat point-major 4-states: the 3-state kernel with k' = exp(log k') per point
        lk = flat[3::4]
        flat3 = list(flat)
        del flat3[3::4]
        out3 = fx_points(flat3, us, np.exp(np.clip(lk, LOG_KAPPA_MIN, LOG_KAPPA_MAX)).tolist())
        out = list(flat)
        out[0::4], out[1::4], out[2::4] = out3[0::3], out3[1::3], out3[2::3]
        return out

    points = aug_points if estimate_curvature else lambda flat, us: fx_points(flat, us, repeat(kappa))
    names = "[x, beta, gamma, log k']" if estimate_curvature else "[x, beta, gamma]"

    def fx(x: np.ndarray, u: np.ndarray | None = None) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        shape = x.shape
        if shape[-1:] != (n,):
            raise ValueError(f"fx: x must have shape (..., {n}) = {names}, got shape {shape}")
        lead = shape[:-1]
        N = math.prod(lead)
        if N <= _SCALAR_MAX_POINTS:  # a few points (one filter): Python floats beat ~35 NumPy calls
            if u is None:
                us = [0.0] * N
            else:
                u = np.asarray(u, dtype=np.float64)
                us = [u.item()] * N if u.size == 1 else np.broadcast_to(u[..., 0], lead).ravel().tolist()
            return np.array(points(x.ravel().tolist(), us)).reshape(shape)
        xt = x.T
        if x.ndim >= 2 and xt.flags.c_contiguous and not x.flags.c_contiguous:
            # batch-last memory (the filters' layout for large batches): work on it in place, same layout out
            Z = xt.reshape(n, N)
            out_t = np.empty(xt.shape)
            Zo = out_t.reshape(n, N)
            out = out_t.T
            transpose = True
        else:
            Z = x.reshape(N, n).T  # (n, N): rows x, beta, gamma (, log k')
            out = np.empty(shape)
            Zo = out.reshape(N, n).T
            transpose = False
        if u is None:
            ut = np.zeros(N)
        else:
            uu = np.asarray(u, dtype=np.float64)[..., 0]
            ut = np.empty(xt.shape[1:] if transpose else lead)
            if transpose:
                uu = uu.reshape((1,) * (len(lead) - uu.ndim) + uu.shape).T
            ut[...] = uu
            ut = ut.reshape(N)
        chunk = N if N <= _ONE_STRIP_MAX else _CHUNK
        if estimate_curvature:
            Zo[3] = Z[3]  # log k': a random walk, its noise is in Q
            ks = np.exp(np.clip(Z[3], LOG_KAPPA_MIN, LOG_KAPPA_MAX))
            k2s = np.empty((2, N))
            k2s[0] = 2.0
            np.multiply(ks, 2.0, out=k2s[1])
        for i0 in range(0, N, chunk):  # strips: temporaries stay small (cache-resident, no page faults)
            i1 = min(i0 + chunk, N)
            kk = (k2s[:, i0:i1], ks[i0:i1]) if estimate_curvature else (c_2k, c_k)
            rk4_block(Z[:3, i0:i1], ut[i0:i1], Zo[:3, i0:i1], i1 - i0, *kk)
        return out

    return fx, Ultrasound.hx


def default_filter_setup(
    R0: float = 0.02,
    *,
    q_diag: tuple[float, float, float] = DEFAULT_Q_DIAG,
    angle_sd0: tuple[float, float] = DEFAULT_ANGLE_SD0,
    estimate_curvature: bool = False,
    log_kappa_sd0: float = DEFAULT_LOG_KAPPA_SD0,
    log_kappa_q: float = DEFAULT_LOG_KAPPA_Q,
) -> dict[str, np.ndarray]:
    """Noise and initial covariances the environment's filters use by default: ``{"Q", "P0", "R"}``.

    ``R = [[R0]]``: the measurement-noise variance in mm^2 (the paper's 0.02, i.e. sd 0.141 mm, MODEL.md O1).

    ``Q = diag(1e-6, 1e-7, 1e-6)`` per step of 0.05 s - the paper gives none. The kinematic model is exact
    for a constant known curvature, so ``Q`` stands for what the model leaves out, sized per step:

    * ``x``: sd 1e-3 mm (~4.5 um over 1 s of random walk) for tip deflection and tissue motion; small
      against the measurement sd (0.14 mm), so ``x`` is still smoothed over many frames;
    * ``beta``: sd 3.2e-4 rad, the largest drift a curvature change of +75 % between tissue layers (MODEL.md O2,
      real-world ranges) produces in one step, ``0.75 k u1 dt = 0.75 / 122 * 0.05 ~ 3e-4`` rad
      (``dbeta/dt = dk sin(gamma)``, ``|sin| <= 1``); also keeps ``P`` of the unmeasured angles from
      collapsing, which is what makes a UKF over-confident under curvature error;
    * ``gamma``: sd 1e-3 rad, a bevel-rotation error of 0.02 rad/s (shaft torsion/lag) over one step.

    ``P0 = diag(R0, (2 deg)^2, (5 deg)^2)``: ``x`` known to one measurement, ``beta`` from the insertion guide,
    the bevel angle ``gamma`` less well.

    With ``estimate_curvature`` (state ``[x, beta, gamma, log k']``, MODEL.md §3.1) ``Q`` and ``P0`` are
    ``(4, 4)``, block-diagonal with:

    * ``P0[3, 3] = log_kappa_sd0^2`` (default sd 0.45): the prior ``log k' ~ N(log k, 0.45^2)`` puts +/-2 sd
      at radius ``122 exp(-/+0.9)`` = 50-300 mm, the range reported for needles in tissue (MODEL.md
      "Scenarios"); the mean (``log k``, the nominal) is the caller's
      (:func:`needle_gym.estimation.estimator.filter_prior`);
    * ``Q[3, 3] = log_kappa_q`` (default 1e-7 per step, sd 3.2e-4 in ``log k'``): the curvature is nearly
      constant over one run, so the random walk is small: 1.4 % over 100 s (2000 steps), 0.7 % over 25 s;
      it keeps the filter from growing over-confident in ``k'`` and lets it follow a slow change
      (MODEL.md O17 for the measurements behind the value).
    """
    if not (np.isfinite(R0) and R0 > 0):
        raise ValueError(f"R0 must be a finite measurement-noise variance > 0 (mm^2), got R0={R0!r}")
    q = np.asarray(q_diag, dtype=np.float64)
    if q.shape != (3,) or not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"q_diag must be 3 finite variances >= 0, got q_diag={q_diag!r}")
    a = np.asarray(angle_sd0, dtype=np.float64)
    if a.shape != (2,) or not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise ValueError(f"angle_sd0 must be 2 finite standard deviations > 0 (rad), got angle_sd0={angle_sd0!r}")
    q_diag0, p_diag0 = [*q.tolist()], [float(R0), a[0] ** 2, a[1] ** 2]
    if estimate_curvature:
        for name, v, ok in (("log_kappa_sd0", log_kappa_sd0, log_kappa_sd0 > 0), ("log_kappa_q", log_kappa_q,
                                                                                  log_kappa_q >= 0)):
            if not (np.isfinite(v) and ok):
                raise ValueError(f"{name} must be a finite number {'> 0' if name.endswith('sd0') else '>= 0'}, "
                                 f"got {name}={v!r}")
        q_diag0.append(float(log_kappa_q))
        p_diag0.append(float(log_kappa_sd0) ** 2)
    return {
        "Q": np.diag(q_diag0) if estimate_curvature else np.diag(q),
        "P0": np.diag(p_diag0),
        "R": Ultrasound(variance=float(R0)).R,
    }
