"""Speed and accuracy of the MPC's solvers against IPOPT (CasADi) on the identical problem, in the same process.

``run(repeats=5)`` returns rows like :mod:`needle_gym.bench.filters`' (``name, value, unit, reference, ratio, target,
ok``). The problem is :class:`~needle_gym.controllers.MPC`'s at its defaults (30 moves of 1 s, Euler steps of
0.5 s), one decision from fixed starts (the paper's s0 for one row; 16 seeded starts for the batch). The reference is
``MPC(solver="ipopt")`` (multiple shooting, exact Hessian, solved to 1e-10; its NLP built before the timing), whose
cost is the optimum; each row also gives its plans' cost gap above it, ``max (J - J_ipopt) / J_ipopt``:

* the L-BFGS-B MPC at its defaults (30 iterations) and run long (up to 5,000 iterations, projected gradient
  1e-9), one row and 16 rows at once (time per row);
* the targets of the MPC at defaults: cost within 1e-3 of the optimum, at most 2x IPOPT's time per decision for
  one row and 1x per row for 16.
"""

from __future__ import annotations

import time

import numpy as np

from needle_gym.bench.timing import median_run
from needle_gym.controllers import MPC
from needle_gym.controllers.mpc import shooting_cost

__all__ = ["run"]

S0 = np.array([[-3.0, np.deg2rad(4.0), np.deg2rad(15.0)]])


def _starts(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-1.0, 1.0, n)])


def _timed(ctrl: MPC, s: np.ndarray, repeats: int) -> tuple[float, np.ndarray]:
    out = {}

    def once(warm: bool) -> float:
        t0 = time.perf_counter()
        out["u"] = ctrl.plan(s)
        return (time.perf_counter() - t0) * 1e3 / len(s)

    return median_run(once, repeats), out["u"]


def _gap(ctrl: MPC, s: np.ndarray, u: np.ndarray, u_opt: np.ndarray) -> float:
    ref = ctrl._ref(np.zeros(len(s)))
    k = np.full(len(s), ctrl.curvature)
    J = shooting_cost(u / ctrl.u_max, s, k, ref, **ctrl._cost_kwargs())[0]
    J_opt = shooting_cost(u_opt / ctrl.u_max, s, k, ref, **ctrl._cost_kwargs())[0]
    return float(np.max((J - J_opt) / J_opt))


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return [dict(name="MPC rows skipped: no CasADi (the mpc extra)", value=0.0, unit="-", target="-")]
    rows = []
    for label, s, limit in (("1 row", S0, 2.0), ("16 rows", _starts(4 if quick else 16), 1.0)):
        ipopt = MPC(solver="ipopt")
        ipopt.plan(s[:1])  # builds the NLP
        t_ref, u_opt = _timed(ipopt, s, repeats)
        rows.append(dict(name=f"IPOPT (CasADi), {label}, reference", value=t_ref, unit="ms per row-decision",
                         target="-", ok=True))
        for what, ctrl in (("defaults (30 iterations)", MPC()),
                           ("run long (5,000 iterations)", MPC(maxiter=5000, pgtol=1e-9))):
            t, u = _timed(ctrl, s, max(1, repeats if what.startswith("defaults") else min(repeats, 3)))
            gap = _gap(ctrl, s, u, u_opt)
            ok = (gap <= 1e-3 and t <= limit * t_ref) if what.startswith("defaults") else True
            target = f"<= {limit:g} x IPOPT, cost <= 1e-3 above" if what.startswith("defaults") else "-"
            rows.append(dict(name=f"MPC L-BFGS-B {what}, {label} (cost {gap:.2e} above the optimum)", value=t,
                             unit="ms per row-decision", reference=t_ref, ratio=t / t_ref, target=target, ok=ok))
    return rows
