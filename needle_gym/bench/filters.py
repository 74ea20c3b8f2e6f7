"""Speed of the batched filters on the needle model, against FilterPy's UKF in the same process.

``run(repeats=5)`` returns a list of dicts ``{name, value, unit, reference, ratio, limit, target, ok}``:

* ``value``: median over ``repeats`` runs of the time per *filter-step* (one predict + update of one
  filter; for a batch, the batch-step time divided by ``B``), in microseconds. The sigma-point filters run on the
  compiled kernel (``compiled=`` :func:`needle_gym.estimation.compiled_model.needle_compiled_model`, issue 26): one
  filter (``B = 1``) as in an env, Python floats in; 10 000 filters on one of numba's threads and on all of them
  (``numba.get_num_threads()``, 2 here; the kernel allowed past ``COMPILED_MAX_ROWS``, which by default leaves such
  a batch to the generic code), the generic NumPy code's figures beside them (informative);
* ``reference``: the same median for FilterPy's ``UnscentedKalmanFilter`` (``MerweScaledSigmaPoints`` with the
  paper's alpha = 1, beta = 1, kappa = 0), one filter, on the same model callables - FilterPy calls ``fx`` once
  per sigma point on a ``(3,)`` state, which :func:`needle_gym.estimation.model.needle_models` serves in Python
  floats (the fastest form for one point);
* ``ratio = value / reference`` and ``limit``: the largest acceptable ratio (issue 26: every preset at ``B = 1``
  <= 0.05 x FilterPy; at ``B = 10 000`` on one thread the UKF <= 0.0038 x, the ASVD-UKF and robust-ukf <= 0.005 x;
  on two threads faster than on one: the one-thread figure is that row's reference, limit 1; ``None`` for
  entries that are only informative);
* ``target``: the limit as text (``"<= 0.05 x FilterPy UKF"``, ``"-"`` without one) and ``ok``: whether it was
  met (``ratio <= limit``; True for informative entries), as in :mod:`needle_gym.bench.env`.

Timings use :func:`time.perf_counter`; every configuration is warmed up first (the kernel compiled or loaded from
numba's cache). Run from the command line: ``python -m needle_gym.bench.filters [repeats]``.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from needle_gym.bench.timing import median_run
from needle_gym.estimation.model import default_filter_setup, needle_models

__all__ = ["run", "main"]

S0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])


def _inputs(B: int, T: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    us = 0.2 * np.sin(0.01 * np.arange(T))[:, None] + 0.05 * rng.normal(size=(T, B))
    ys = S0[0] + 0.05 * np.arange(T)[:, None] * 0.05 * np.sin(S0[1]) + 0.14 * rng.normal(size=(T, B))
    return us, ys


def _time_filterpy(steps: int, repeats: int) -> float:
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    fx, hx = needle_models()
    d = default_filter_setup()
    us, ys = _inputs(1, steps)
    pts = MerweScaledSigmaPoints(3, alpha=1.0, beta=1.0, kappa=0.0)
    u_arr = [np.array([u]) for u in us[:, 0]]
    y_arr = [np.array([y]) for y in ys[:, 0]]

    def once(warm: bool) -> float:
        ukf = UnscentedKalmanFilter(dim_x=3, dim_z=1, dt=0.05, hx=hx, fx=lambda s, dt, u: fx(s, u), points=pts)
        ukf.x, ukf.P, ukf.Q, ukf.R = S0.copy(), d["P0"].copy(), d["Q"].copy(), d["R"].copy()
        t0 = time.perf_counter()
        for t in range(steps):
            ukf.predict(u=u_arr[t])
            ukf.update(y_arr[t])
        return (time.perf_counter() - t0) / steps * 1e6

    return median_run(once, repeats)


def _time_ours(name: str, B: int, steps: int, repeats: int, scalar_io: bool, compiled: bool = True,
               estimate_curvature: bool = False, threads: int | None = None) -> float:
    from needle_gym import filters
    from needle_gym.plant.kinematics import K_NOMINAL

    fx, hx = needle_models(estimate_curvature=estimate_curvature)
    d = default_filter_setup(estimate_curvature=estimate_curvature)
    rng = np.random.default_rng(1)
    x0 = S0 + rng.normal(size=(B, 3)) * [0.1, 0.01, 0.02]
    if estimate_curvature:  # [x, beta, gamma, log k'] (the curvature state), the prior at the nominal
        x0 = np.concatenate([x0, np.full((B, 1), np.log(K_NOMINAL))], axis=1)
    us, ys = _inputs(B, steps)
    if scalar_io:  # what an environment with one filter passes: Python floats
        us_in = [float(u) for u in us[:, 0]]
        ys_in = [float(y) for y in ys[:, 0]]
    else:
        us_in, ys_in = list(us), list(ys)
    opts = {}
    if compiled and name != "ekf":
        from needle_gym.estimation.compiled_model import needle_compiled_model

        opts["compiled"] = needle_compiled_model()

    def once(warm: bool) -> float:
        f = filters.make_filter(name, fx, hx, x0, d["P0"], d["Q"], d["R"], **opts)
        t0 = time.perf_counter()
        for t in range(steps):
            f.step(ys_in[t], us_in[t])
        return (time.perf_counter() - t0) / steps / B * 1e6

    if threads is None:
        return median_run(once, repeats)
    import numba

    from needle_gym.filters import kernel

    before, most = numba.get_num_threads(), kernel.COMPILED_MAX_ROWS
    numba.set_num_threads(threads)
    kernel.COMPILED_MAX_ROWS = max(most, B)  # the kernel's figure past its default largest batch
    try:
        return median_run(once, repeats)
    finally:
        numba.set_num_threads(before)
        kernel.COMPILED_MAX_ROWS = most


def _entry(name, value, reference, limit, unit="us per filter-step", versus="FilterPy UKF"):
    # unrounded: ``ok`` is the stored ratio against the limit (a ratio rounded to the limit read as met and missed)
    ratio = value / reference
    return {
        "name": name,
        "value": value,
        "unit": unit,
        "reference": reference,
        "ratio": ratio,
        "limit": limit,
        "target": "-" if limit is None else f"<= {limit:g} x {versus}",
        "ok": True if limit is None else bool(ratio <= limit),
    }


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    """Medians of ``repeats`` timed runs (after one warm-up run each); see the module docstring. ``quick``:
    fewer steps per run (a smoke run, noisier)."""
    import numba

    n_ref, n_one, n_big = (60, 100, 2) if quick else (300, 1000, 5)
    ref = _time_filterpy(n_ref, repeats)
    out = []
    for name in ("ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf"):
        v = _time_ours(name, 1, n_one, repeats, scalar_io=True)
        out.append(_entry(f"{name} B=1 step (compiled kernel) vs FilterPy UKF", v, ref, 0.05))
    v = _time_ours("robust-ukf", 1, n_one, repeats, scalar_io=True, estimate_curvature=True)
    out.append(_entry("robust-ukf + curvature state (n=4) B=1 step vs FilterPy UKF", v, ref, 0.05))
    v = _time_ours("ekf", 1, n_one, repeats, scalar_io=True)
    out.append(_entry("ekf B=1 step (generic code) vs FilterPy UKF", v, ref, None))
    v = _time_ours("asvd-ukf", 1, n_one, repeats, scalar_io=True, compiled=False)
    out.append(_entry("asvd-ukf B=1 step, generic NumPy code (no kernel)", v, ref, None))
    nt = numba.get_num_threads()
    for name, aug, limit in (("ukf", False, 0.0038), ("asvd-ukf", False, 0.005), ("robust-ukf", False, 0.005),
                             ("robust-ukf", True, None)):
        label = f"{name}{' + curvature state (n=4)' if aug else ''} B=10000"
        one = _time_ours(name, 10_000, n_big, repeats, scalar_io=False, estimate_curvature=aug, threads=1)
        out.append(_entry(f"{label}, compiled kernel, 1 thread, vs FilterPy UKF", one, ref, limit))
        two = _time_ours(name, 10_000, n_big, repeats, scalar_io=False, estimate_curvature=aug, threads=nt)
        out.append(_entry(f"{label}, compiled kernel, {nt} threads, vs 1 thread", two, one, 1.0,
                          versus="1 thread"))
        gen = _time_ours(name, 10_000, n_big, repeats, scalar_io=False, estimate_curvature=aug, compiled=False)
        out.append(_entry(f"{label}, generic NumPy code, vs FilterPy UKF", gen, ref, None))
    out.append(_entry("FilterPy UKF B=1 step (reference)", ref, ref, None))
    return out


def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    repeats = int(argv[0]) if argv else 5
    for e in run(repeats):
        ok = "" if e["limit"] is None else ("  OK" if e["ok"] else "  MISSED")
        tgt = "" if e["limit"] is None else f" (target {e['target']})"
        print(f"{e['name']:50s} {e['value']:9.3f} {e['unit']}  ref {e['reference']:8.2f}  "
              f"ratio {e['ratio']:.4f}{tgt}{ok}")


if __name__ == "__main__":
    main()
