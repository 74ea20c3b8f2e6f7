"""The reduced needle model as numba-jitted code for the filters' compiled kernel (``compiled=`` of
:class:`needle_gym.filters.SigmaPointFilter`, the hook :mod:`needle_gym.filters.kernel`).

:func:`fx_points` is the batched NumPy form of :func:`needle_gym.estimation.model.needle_models` for points held
as columns: one zero-order-hold step (``substeps`` steps) of the classical Runge-Kutta scheme applied to the
reduced rates of eq. 9 (u1 = 1), ``[sin b, k sin g, u - k cos g tan b]``, with sine, cosine and the tangent
through ``t = tan(angle/2)`` (``sin = 2t/(1+t^2)``, ``cos = (1-t^2)/(1+t^2)``, ``tan = 2t/(1-t^2)``) in the NumPy
form's order of operations, so the two agree to an ulp of ``tan`` (:func:`tan`: Cephes' rational form, the C
library's beyond its range; NumPy's is its own SIMD one; tested to 1e-14). It is a second form of the model
because numba compiles scalar code, not NumPy's array calls; the formulas' home stays
:mod:`~needle_gym.estimation.model`. With 4 states (the curvature state, MODEL.md §3.1) the curvature is
``exp(log k')`` of the point, ``log k'`` clipped as there, and ``log k'`` is held. :func:`hx` is the sensor's
``x[0]`` (:attr:`needle_gym.plant.ultrasound.Ultrasound.hx`).

``theta = [h, substeps, kappa]`` (``h = dt / substeps``): one compiled kernel serves every scenario, time step and
state dimension (3 or 4). :data:`steps` and :data:`steps_parallel` are the kernel's drivers over the rows
(:mod:`needle_gym.filters.compiled`), calling :func:`fx_points` on each row's sigma points; :func:`fx_batch` (the
model's ``fx_batch``, which the generic filter code calls where the kernel does not apply: batches over
``COMPILED_MAX_ROWS`` rows) runs it on a whole batch of points through :data:`points` or :data:`points_parallel`
(10,000 rows of 7 points: 0.11 us per row against 0.35 us for NumPy's form, measured here). Every driver is
compiled on first use and cached on disk (``cache=True``: numba's cache beside this file, or, where the package's
folder is read-only, in the user's cache directory, or in ``NUMBA_CACHE_DIR``). Importing this module compiles
nothing; :func:`warm_cache` (``needle-gym compile``) compiles a driver into the cache ahead of its first use, e.g.
right after installing (13-17 s for :data:`steps` on this 2-core machine, 1-2 s for the others; the first env step
otherwise pays it).
"""

from __future__ import annotations

import functools
import math

import numba
import numpy as np
from numba import prange

from needle_gym.estimation.model import LOG_KAPPA_MAX, LOG_KAPPA_MIN, check_model_args
from needle_gym.filters import compiled as C
from needle_gym.filters.kernel import CompiledModel, keyed_cache
from needle_gym.plant.kinematics import K_NOMINAL

__all__ = ["tan", "fx_points", "hx", "steps", "steps_parallel", "points", "points_parallel", "fx_batch",
           "needle_compiled_model", "CHUNK", "POINTS_CHUNK", "POINTS_PARALLEL", "DRIVERS", "warm_cache"]

#: Rows per task of :data:`steps_parallel` (numba's threads take the chunks).
CHUNK = 64
#: Points per task of :data:`points_parallel`, and the fewest points :func:`fx_batch` gives numba's threads.
POINTS_CHUNK = 4096
POINTS_PARALLEL = 2 * POINTS_CHUNK
_jit = numba.njit(cache=True, error_model="numpy")


#: Cephes' rational approximation of ``tan`` on ``|x| <= pi/4`` (S. L. Moshier, Cephes Math Library, ``tan.c``:
#: ``tan x = x + x^3 P(x^2) / Q(x^2)``), numerator and (monic) denominator coefficients, highest power first
_TAN_P = (-1.30936939181383777646e4, 1.15351664838587416140e6, -1.79565251976484877988e7)
_TAN_Q = (1.36812963470692954678e4, -1.32089234440210967447e6, 2.50083801823357915839e7, -5.38695755929454629881e7)
_PI_4 = math.pi / 4
_inline = numba.njit(cache=True, error_model="numpy", inline="always")


@_inline
def _tan_pi4(x):
    """Cephes' form of ``tan x``, valid where ``|x| <= pi/4``: arithmetic only, so a loop of it vectorises."""
    p0, p1, p2 = _TAN_P
    q1, q2, q3, q4 = _TAN_Q
    zz = x * x
    return x + x * (zz * ((p0 * zz + p1) * zz + p2) / ((((zz + q1) * zz + q2) * zz + q3) * zz + q4))


@_jit
def tan(x):
    """``tan x`` within an ulp of NumPy's (tested): :func:`_tan_pi4` where ``|x| <= pi/4`` (the half angles of
    every state the env allows: |gamma| <= 80 deg), the C library's ``tan`` elsewhere. Written here because
    numba's ``math.tan`` is that library's scalar call (13 ns a call here, against 3.7 ns for this form and 2.1 ns
    for NumPy's SIMD loop, which numba cannot call per point; numba's SVML path needs an llvmlite built with Intel's
    SVML patch, which PyPI's is not), and it is most of the model's cost (8 calls per point and step)."""
    return _tan_pi4(x) if abs(x) <= _PI_4 else math.tan(x)


@_inline
def _rates(hb, hg, u, k, exact):
    """eq. 9's reduced rates (u1 = 1) at the half angles ``hb = beta/2``, ``hg = gamma/2`` (module docstring);
    ``exact`` False: :func:`_tan_pi4` (the caller checks the range)."""
    if exact:
        tb, tg = tan(hb), tan(hg)
    else:
        tb, tg = _tan_pi4(hb), _tan_pi4(hg)
    tb2, tg2 = tb * tb, tg * tg
    denb, deng = tb2 + 1.0, tg2 + 1.0
    t0, t1 = tb * 2.0, tg * (k * 2.0)
    kc = (1.0 - tg2) * t0
    kc /= (1.0 - tb2) * deng
    kc *= k
    return t0 / denb, t1 / deng, u - kc


@_inline
def _rk4(z0, z1, z2, u, k, h, exact):
    """One classical Runge-Kutta step of length ``h`` from ``(x, beta, gamma) = (z0, z1, z2)``, and the largest
    half angle whose tangent it took."""
    h4, h2, h6 = 0.25 * h, 0.5 * h, h / 6.0
    ab, ag = z1 * 0.5, z2 * 0.5
    a0, a1, a2 = _rates(ab, ag, u, k, exact)
    sb, sg = a1 * h4 + ab, a2 * h4 + ag
    b0, b1, b2 = _rates(sb, sg, u, k, exact)
    tb, tg = b1 * h4 + ab, b2 * h4 + ag
    c0, c1, c2 = _rates(tb, tg, u, k, exact)
    vb, vg = c1 * h2 + ab, c2 * h2 + ag
    d0, d1, d2 = _rates(vb, vg, u, k, exact)
    top = max(max(max(abs(ab), abs(ag)), max(abs(sb), abs(sg))), max(max(abs(tb), abs(tg)), max(abs(vb), abs(vg))))
    return (z0 + ((a0 + d0) + (b0 + c0) * 2.0) * h6, z1 + ((a1 + d1) + (b1 + c1) * 2.0) * h6,
            z2 + ((a2 + d2) + (b2 + c2) * 2.0) * h6, top)


@_jit
def _pass(Z, U, theta, O, lo, hi, exact):
    """:func:`fx_points` with :func:`tan` (``exact``) or :func:`_tan_pi4`; returns how many steps took a finite half
    angle outside ``|x| <= pi/4`` (a NaN angle gives NaN in either form, counted or not). (The point index is
    unsigned: with a signed one of unknown sign numba checks every access for a negative index, and the loop no
    longer vectorises: 7x slower.)"""
    n = Z.shape[0]
    h, k = theta[0], theta[2]
    a, b = np.uint64(lo), np.uint64(hi)
    outside = 0
    for c in range(n):
        for j in range(a, b):
            O[c, j] = Z[c, j]
    if n == 4:  # the curvature of each point, held in O's last row during the steps
        for j in range(a, b):
            O[3, j] = math.exp(min(max(Z[3, j], LOG_KAPPA_MIN), LOG_KAPPA_MAX))
    for _ in range(int(theta[1])):
        for j in range(a, b):
            kj = O[3, j] if n == 4 else k
            O[0, j], O[1, j], O[2, j], top = _rk4(O[0, j], O[1, j], O[2, j], U[j], kj, h, exact)
            outside += not top <= _PI_4
    if n == 4:
        for j in range(a, b):
            O[3, j] = Z[3, j]
    return outside


@_jit
def fx_points(Z, U, theta, O, lo, hi):
    """One sample of the model for the points ``lo..hi-1`` of ``Z`` (``(n, N)`` C-ordered, a state per column; 3 or
    4 states) with inputs ``U`` ``(N,)``: writes those columns of ``O`` (shaped as ``Z``). Columns of a state keep
    a loop over the points free of calls, so it vectorises (a strided layout would not: 8x slower); where a half
    angle leaves ``|x| <= pi/4`` the points are taken again with the library's ``tan`` there (equal to the first
    pass at every other point)."""
    if _pass(Z, U, theta, O, lo, hi, False):
        _pass(Z, U, theta, O, lo, hi, True)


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
    Z, O, U = np.empty((n, k)), np.empty((n, k)), np.empty(k)  # the row's points as columns (_through_columns)
    bad = 0
    for i in range(lo, hi):
        C.begin_row(i, inp, out, n)
        ok = True
        if mode & 1:
            r = C.predict_points(i, inp, prm, out, X, M, A, V, m)
            if r == 1:
                U[:] = uy[i, 1]
                _through_columns(X, U, theta, Xf, 0, k, Z, O)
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


@_inline
def _through_columns(X, U, theta, out, lo, hi, Z, O):
    """:func:`fx_points` on the points ``lo..hi-1`` of ``X`` (``(N, n)``, a state per row) into the same rows of
    ``out``, through the columns ``Z``, ``O`` (``(n, >= hi - lo)``, work arrays)."""
    n = X.shape[1]
    a, b = np.uint64(lo), np.uint64(hi)
    for j in range(a, b):
        for c in range(n):
            Z[c, j - a] = X[j, c]
    fx_points(Z, U[lo:hi], theta, O, 0, hi - lo)
    for j in range(a, b):
        for c in range(n):
            out[j, c] = O[c, j - a]


@_jit
def _chunk(X, U, theta, out, lo, hi):
    """:func:`_through_columns` with work arrays of its own."""
    n, m = X.shape[1], hi - lo
    _through_columns(X, U, theta, out, lo, hi, np.empty((n, m)), np.empty((n, m)))


@_jit
def points(X, U, theta, out):
    """:func:`fx_points` on every point (``X``, ``out``: ``(N, n)``), on one thread, in chunks of
    :data:`POINTS_CHUNK` points (the chunk's columns stay in the cache; columns of every point cost 2.4x)."""
    N = X.shape[0]
    for a in range(0, N, POINTS_CHUNK):
        _chunk(X, U, theta, out, a, min(N, a + POINTS_CHUNK))


@numba.njit(cache=True, error_model="numpy", parallel=True)
def points_parallel(X, U, theta, out):
    """:func:`points` with the chunks on numba's threads."""
    N = X.shape[0]
    for c in prange((N + POINTS_CHUNK - 1) // POINTS_CHUNK):
        a = c * POINTS_CHUNK
        _chunk(X, U, theta, out, a, min(N, a + POINTS_CHUNK))


def fx_batch(theta: np.ndarray, x: np.ndarray, u: np.ndarray | None) -> np.ndarray:
    """``fx(x, u)`` of :func:`needle_gym.estimation.model.needle_models` (``x (..., n)``, ``u (..., 1)`` or None,
    broadcast against ``x[..., :1]``) on :func:`fx_points`, over numba's threads from :data:`POINTS_PARALLEL` points
    on: the model's compiled form for a batch of points (:attr:`~needle_gym.filters.kernel.CompiledModel.fx_batch`)."""
    n = x.shape[-1]
    X = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, n)
    if not X.flags.writeable:  # (a read-only array is another type to numba: a second compiled signature)
        X = X.copy()
    U = np.zeros(x.shape[:-1])
    if u is not None:
        U[...] = np.asarray(u, dtype=np.float64)[..., 0]
    U = U.reshape(X.shape[0])
    out = np.empty_like(X)
    (points_parallel if X.shape[0] >= POINTS_PARALLEL else points)(X, U, theta, out)
    return out.reshape(x.shape)


def needle_compiled_model(dt: float = 0.05, kappa: float = K_NOMINAL, substeps: int = 1) -> CompiledModel:
    """The :class:`needle_gym.filters.kernel.CompiledModel` of ``needle_models(dt, kappa, substeps)`` (either state
    dimension: the filter's ``n`` says which)."""
    check_model_args(dt, kappa, substeps)
    theta = np.array([dt / int(substeps), int(substeps), float(kappa)])
    return CompiledModel(steps=steps, steps_parallel=steps_parallel, theta=theta,
                         fx_batch=functools.partial(fx_batch, theta),
                         rebuild=(needle_compiled_model, (float(dt), float(kappa), int(substeps))))


#: the compiled drivers, by name (:func:`warm_cache`): the kernel's, then the batch model's
DRIVERS = ("steps", "steps_parallel", "points", "points_parallel")


def warm_cache(driver: str = "steps") -> float:
    """Compile ``driver`` (a name of :data:`DRIVERS`) into numba's disk cache now, as its first use would: one step
    of an ASVD-UKF batch through the filters' own call, of one row for :data:`steps`; of ``PARALLEL_MIN_ROWS`` rows
    with the kernel allowed past ``COMPILED_MAX_ROWS`` for :data:`steps_parallel`; of one row more than
    ``COMPILED_MAX_ROWS`` (the generic code with :func:`fx_batch`) for :data:`points`, and of enough rows for
    :data:`POINTS_PARALLEL` points for :data:`points_parallel`. Every preset, state dimension and batch calls a
    driver with the same argument types, so one signature serves them all. Returns the seconds it took (a
    fraction of one when the cache already held it)."""
    import time

    from needle_gym import filters
    from needle_gym.estimation.model import default_filter_setup, needle_models
    from needle_gym.filters import kernel

    if driver not in DRIVERS:
        raise ValueError(f"driver must be one of {DRIVERS}, got driver={driver!r}")
    B = {"steps": 1, "steps_parallel": kernel.PARALLEL_MIN_ROWS, "points": kernel.COMPILED_MAX_ROWS + 1,
         "points_parallel": -(-POINTS_PARALLEL // 7)}[driver]  # (7 points per row for 3 states)
    fx_np, hx_np = needle_models()
    d = default_filter_setup()
    x0 = np.tile([-3.0, 0.07, 0.26], (B, 1))
    y, u = (-3.0, 0.1) if B == 1 else (np.full(B, -3.0), np.full(B, 0.1))
    with kernel.allow_rows(B if driver.startswith("steps") else 0):
        f = filters.make_filter("asvd-ukf", fx_np, hx_np, x0, d["P0"], d["Q"], d["R"], compiled=needle_compiled_model())
        t0 = time.perf_counter()
        f.step(y, u)
        took = time.perf_counter() - t0
    if not globals()[driver].signatures:
        raise RuntimeError(f"the filter's step did not run the compiled driver {driver!r}")
    return took
