"""Speed of the batched filters on the needle model, against FilterPy's UKF in the same process.

``run(repeats=5)`` returns a list of dicts ``{name, value, unit, reference, ratio, limit, target, ok}``:

* ``value``: median over ``repeats`` runs of the time per *filter-step* (one predict + update of one
  filter; for a batch, the batch-step time divided by ``B``), in microseconds. The sigma-point filters run on the
  compiled kernel (``compiled=`` :func:`needle_gym.estimation.compiled_model.needle_compiled_model`, issue 26): one
  filter (``B = 1``) as in an env, Python floats in; 10 000 filters as the package runs them by default (the
  generic code, vectorised over the rows, with the model's compiled ``fx_batch``: ``COMPILED_MAX_ROWS`` leaves such
  a batch to it) on one of numba's threads and on all of them (``numba.get_num_threads()``, 2 here), with the
  kernel allowed past its row cap and the generic code on the NumPy model beside them (informative);
* ``reference``: the same median for FilterPy's ``UnscentedKalmanFilter`` (``MerweScaledSigmaPoints`` with the
  paper's alpha = 1, beta = 1, kappa = 0), one filter, on the same model callables - FilterPy calls ``fx`` once
  per sigma point on a ``(3,)`` state, which :func:`needle_gym.estimation.model.needle_models` serves in Python
  floats (the fastest form for one point). Each row's figures and FilterPy's are timed in turn
  (:func:`~needle_gym.bench.timing.medians_in_turn`): the row's reference is FilterPy's median of those runs;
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

from needle_gym.bench.timing import medians_in_turn
from needle_gym.estimation.model import default_filter_setup, needle_models

__all__ = ["run", "main"]

S0 = np.array([-3.0, np.deg2rad(4.0), np.deg2rad(15.0)])


def _inputs(B: int, T: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    us = 0.2 * np.sin(0.01 * np.arange(T))[:, None] + 0.05 * rng.normal(size=(T, B))
    ys = S0[0] + 0.05 * np.arange(T)[:, None] * 0.05 * np.sin(S0[1]) + 0.14 * rng.normal(size=(T, B))
    return us, ys


def _filterpy_once(steps: int):
    """``once(warm)``: microseconds per step of FilterPy's UKF over ``steps`` steps (a fresh filter each run)."""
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

    return once


def _ours_once(name: str, B: int, steps: int, scalar_io: bool, compiled: bool = True,
               estimate_curvature: bool = False, threads: int | None = None, on_kernel: bool = False):
    """``once(warm)``: microseconds per filter-step of ``B`` filters of preset ``name`` over ``steps`` steps (a
    fresh filter each run); ``threads``: numba's threads during the run; ``on_kernel``: the kernel allowed past
    ``COMPILED_MAX_ROWS`` (which by default leaves such a batch to the generic code and the model's ``fx_batch``)."""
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

    def timed() -> float:
        f = filters.make_filter(name, fx, hx, x0, d["P0"], d["Q"], d["R"], **opts)
        t0 = time.perf_counter()
        for t in range(steps):
            f.step(ys_in[t], us_in[t])
        return (time.perf_counter() - t0) / steps / B * 1e6

    def once(warm: bool) -> float:
        if threads is None:
            return timed()
        import numba

        from needle_gym.filters import kernel

        before = numba.get_num_threads()
        numba.set_num_threads(threads)
        try:
            with kernel.allow_rows(B if on_kernel else 0):
                return timed()
        finally:
            numba.set_num_threads(before)

    return once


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
    filterpy = _filterpy_once(n_ref)

    def in_turn(**ours) -> dict:  # the figures of ``ours`` (by name) and FilterPy's ("ref"), timed in turn
        return medians_in_turn({"ref": filterpy, **ours}, repeats)

    out, first_ref = [], None
    b1 = [(f"{name} B=1 step (compiled kernel) vs FilterPy UKF", 0.05, dict(name=name))
          for name in ("ukf", "svd-ukf", "aukf", "asvd-ukf", "robust-ukf")]
    b1 += [("robust-ukf + curvature state (n=4) B=1 step vs FilterPy UKF", 0.05,
            dict(name="robust-ukf", estimate_curvature=True)),
           ("ekf B=1 step (generic code) vs FilterPy UKF", None, dict(name="ekf")),
           ("asvd-ukf B=1 step, generic NumPy code (no kernel)", None, dict(name="asvd-ukf", compiled=False))]
    for label, limit, kw in b1:
        r = in_turn(ours=_ours_once(B=1, steps=n_one, scalar_io=True, **kw))
        first_ref = r["ref"] if first_ref is None else first_ref
        out.append(_entry(label, r["ours"], r["ref"], limit))
    nt = numba.get_num_threads()
    for name, aug, limit in (("ukf", False, 0.0038), ("asvd-ukf", False, 0.005), ("robust-ukf", False, 0.005),
                             ("robust-ukf", True, None)):
        label = f"{name}{' + curvature state (n=4)' if aug else ''} B=10000"
        kw = dict(name=name, B=10_000, steps=n_big, scalar_io=False, estimate_curvature=aug)
        r = in_turn(one=_ours_once(threads=1, **kw), two=_ours_once(threads=nt, **kw),
                    kern=_ours_once(threads=1, on_kernel=True, **kw), gen=_ours_once(compiled=False, **kw))
        out.append(_entry(f"{label}, default (generic code + compiled model), 1 thread, vs FilterPy UKF", r["one"],
                          r["ref"], limit))
        out.append(_entry(f"{label}, default, {nt} threads, vs 1 thread", r["two"], r["one"], 1.0,
                          versus="1 thread"))
        out.append(_entry(f"{label}, compiled kernel (past its row cap), 1 thread, vs FilterPy UKF", r["kern"],
                          r["ref"], None))
        out.append(_entry(f"{label}, generic NumPy code (NumPy model), vs FilterPy UKF", r["gen"], r["ref"], None))
    out.append(_entry("FilterPy UKF B=1 step (reference, timed in turn with the first row)", first_ref, first_ref,
                      None))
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
