"""The reduced needle model as numba-jitted code for the filters' compiled kernel (``compiled=`` of
:class:`needle_gym.filters.SigmaPointFilter`, the hook :mod:`needle_gym.filters.kernel`).

:func:`fx` is the batched NumPy form of :func:`needle_gym.estimation.model.needle_models` for one point: one
zero-order-hold step (``substeps`` steps) of the classical Runge-Kutta scheme applied to the reduced rates of eq. 9
(u1 = 1), ``[sin b, k sin g, u - k cos g tan b]``, with sine, cosine and the tangent through ``t = tan(angle/2)``
(``sin = 2t/(1+t^2)``, ``cos = (1-t^2)/(1+t^2)``, ``tan = 2t/(1-t^2)``) in the NumPy form's order of operations,
so the two agree to an ulp of ``tan`` (numba's is the C library's, NumPy's its own SIMD one; tested to 1e-14).
It is a second form of the model because numba compiles scalar code, not NumPy's array calls; the formulas'
home stays :mod:`~needle_gym.estimation.model`. With 4 states (the curvature state, MODEL.md §3.1) the curvature
is ``exp(log k')`` of the point, ``log k'`` clipped as there, and ``log k'`` is held. :func:`hx` is the sensor's
``x[0]`` (:attr:`needle_gym.plant.ultrasound.Ultrasound.hx`).

``theta = [h, substeps, kappa]`` (``h = dt / substeps``): one compiled kernel serves every scenario, time step and
state dimension (3 or 4). :data:`steps` and :data:`steps_parallel` are the kernel's drivers over the rows
(:mod:`needle_gym.filters.compiled`); both are compiled on first use and cached on disk (``cache=True``: numba's
cache beside this file, or, where the package's folder is read-only, in the user's cache directory, or in
``NUMBA_CACHE_DIR``). Importing this module compiles nothing; :func:`warm_cache` (``needle-gym compile``) compiles a
driver into the cache ahead of its first use, e.g. right after installing (about 10 s for :data:`steps` on this
2-core machine; the first env step otherwise pays it).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from needle_gym.estimation.model import LOG_KAPPA_MAX, LOG_KAPPA_MIN, check_model_args
from needle_gym.filters import compiled as C
from needle_gym.filters.kernel import CompiledModel, keyed_cache
from needle_gym.plant.kinematics import K_NOMINAL

__all__ = ["fx", "hx", "steps", "steps_parallel", "needle_compiled_model", "CHUNK", "DRIVERS", "warm_cache"]

#: Rows per task of :data:`steps_parallel` (numba's threads take the chunks).
CHUNK = 64
_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def _rates(hb, hg, u, k):
    """eq. 9's reduced rates (u1 = 1) at the half angles ``hb = beta/2``, ``hg = gamma/2`` (module docstring)."""
    tb = math.tan(hb)
    tg = math.tan(hg)
    tb2, tg2 = tb * tb, tg * tg
    denb, deng = tb2 + 1.0, tg2 + 1.0
    t0, t1 = tb * 2.0, tg * (k * 2.0)
    kc = (1.0 - tg2) * t0
    kc /= (1.0 - tb2) * deng
    kc *= k
    return t0 / denb, t1 / deng, u - kc


@_jit
def fx(x, u, theta, out):
    """One sample of the model for one point ``x`` (3 or 4 states) with input ``u``; writes ``out``."""
    h, k = theta[0], theta[2]
    if x.shape[0] == 4:
        k = math.exp(min(max(x[3], LOG_KAPPA_MIN), LOG_KAPPA_MAX))
        out[3] = x[3]
    h4, h2, h6 = 0.25 * h, 0.5 * h, h / 6.0
    z0, z1, z2 = x[0], x[1], x[2]
    for _ in range(int(theta[1])):
        ab, ag = z1 * 0.5, z2 * 0.5
        a0, a1, a2 = _rates(ab, ag, u, k)
        b0, b1, b2 = _rates(a1 * h4 + ab, a2 * h4 + ag, u, k)
        c0, c1, c2 = _rates(b1 * h4 + ab, b2 * h4 + ag, u, k)
        d0, d1, d2 = _rates(c1 * h2 + ab, c2 * h2 + ag, u, k)
        z0 = z0 + ((a0 + d0) + (b0 + c0) * 2.0) * h6
        z1 = z1 + ((a1 + d1) + (b1 + c1) * 2.0) * h6
        z2 = z2 + ((a2 + d2) + (b2 + c2) * 2.0) * h6
    out[0], out[1], out[2] = z0, z1, z2


@_jit
def hx(x, theta):
    """The tip's x-position (the sensor's measurement function)."""
    return x[0]


@keyed_cache
@_jit
def steps(mode, inp, Q, uy, prm, theta, out, lo, hi):
    """Rows ``lo..hi-1`` of one step on one thread (:mod:`needle_gym.filters.kernel`): the generic algebra of
    :mod:`needle_gym.filters.compiled` around this model's calls (the model is called here, not handed to it: numba
    caches only functions whose callees are globals)."""
    n = Q.shape[1]
    X, Xf, M, A, V, m, Y, Pxy = C.scratch(n)
    k = 2 * n + 1
    bad = 0
    for i in range(lo, hi):
        C.begin_row(i, inp, out, n)
        ok = True
        if mode & 1:
            r = C.predict_points(i, inp, prm, out, X, M, A, V, m)
            if r == 1:
                for j in range(k):
                    fx(X[j], uy[i, 1], theta, Xf[j])
                ok = C.predict_moments(i, inp, Q, prm, out, Xf, M, A, V, m)
            ok = ok and r != 0
            if ok:
                C.end_predict(i, out, mode, n)
        if ok and mode & 2:
            src = out if mode & 1 else inp
            C.prior_points(i, src, prm, X, A, m)
            for j in range(k):
                Y[j] = hx(X[j], theta)
            ok = C.update(i, src, uy, prm, out, A, m, Y, Pxy)
        if not ok:
            C.fail_row(i, out, n)
            bad += 1
    return bad


@keyed_cache
@numba.njit(cache=True, error_model="numpy", parallel=True)
def steps_parallel(mode, inp, Q, uy, prm, theta, out, lo, hi):
    """Rows ``lo..hi-1`` of one step in chunks of :data:`CHUNK` rows on numba's threads."""
    nc = (hi - lo + CHUNK - 1) // CHUNK
    bad = np.zeros(nc, dtype=np.int64)
    for c in prange(nc):
        a = lo + c * CHUNK
        bad[c] = steps(mode, inp, Q, uy, prm, theta, out, a, min(hi, a + CHUNK))
    return bad.sum()


def needle_compiled_model(dt: float = 0.05, kappa: float = K_NOMINAL, substeps: int = 1) -> CompiledModel:
    """The :class:`needle_gym.filters.kernel.CompiledModel` of ``needle_models(dt, kappa, substeps)`` (either state
    dimension: the filter's ``n`` says which)."""
    check_model_args(dt, kappa, substeps)
    theta = np.array([dt / int(substeps), int(substeps), float(kappa)])
    return CompiledModel(steps=steps, steps_parallel=steps_parallel, theta=theta,
                         rebuild=(needle_compiled_model, (float(dt), float(kappa), int(substeps))))


#: the kernel's drivers, by name (:func:`warm_cache`)
DRIVERS = ("steps", "steps_parallel")


def warm_cache(driver: str = "steps") -> float:
    """Compile ``driver`` (a name of :data:`DRIVERS`) into numba's disk cache now, as its first use would: one step
    of an ASVD-UKF batch through the filters' own call (one row for :data:`steps`; for :data:`steps_parallel`,
    ``PARALLEL_MIN_ROWS`` rows with the kernel allowed past ``COMPILED_MAX_ROWS``). Every preset, state dimension
    and batch calls a driver with the same argument types, so one signature serves them all. Returns the seconds
    it took (a fraction of one when the cache already held it)."""
    import time

    from needle_gym import filters
    from needle_gym.estimation.model import default_filter_setup, needle_models
    from needle_gym.filters import kernel

    if driver not in DRIVERS:
        raise ValueError(f"driver must be one of {DRIVERS}, got driver={driver!r}")
    B = 1 if driver == "steps" else kernel.PARALLEL_MIN_ROWS
    fx_np, hx_np = needle_models()
    d = default_filter_setup()
    x0 = np.tile([-3.0, 0.07, 0.26], (B, 1))
    y, u = (-3.0, 0.1) if B == 1 else (np.full(B, -3.0), np.full(B, 0.1))
    with kernel.allow_rows(B):
        f = filters.make_filter("asvd-ukf", fx_np, hx_np, x0, d["P0"], d["Q"], d["R"], compiled=needle_compiled_model())
        t0 = time.perf_counter()
        f.step(y, u)
        took = time.perf_counter() - t0
    if not globals()[driver].signatures:
        raise RuntimeError(f"the filter's step did not run the compiled driver {driver!r}")
    return took
