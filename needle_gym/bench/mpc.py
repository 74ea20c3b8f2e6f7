"""Speed and accuracy of the MPC against IPOPT (CasADi) on the identical problem, in the same process.

``run(repeats=5)`` returns rows like :mod:`needle_gym.bench.filters`' (``name, value, unit, reference, ratio, target,
ok``). The problem is :class:`~needle_gym.controllers.MPC`'s at its defaults (30 moves of 1 s, Euler steps of
0.5 s), for one row (the paper's start) and 16 rows (seeded starts). The reference is one cold IPOPT solve per row
(``MPC().plan``: multiple shooting, exact Hessian, solved to 1e-10 from zero moves; its NLP built before the
timing), whose cost is the optimum. The rows:

* the MPC at its defaults (IPOPT) as it runs in closed loop: its decisions over the first ``DECISIONS`` seconds on
  the nominal true state (after the first, each starts from the previous primal-dual solution), timed per decision
  and compared with the reference solving each decision's state cold; the cost gap is ``max (J - J_opt) / J_opt``
  over the decisions. The defaults' targets: cost within 1e-3 of the optimum, at most 2x the reference's time per
  decision for one row and 1x per row for 16;
* ``MPC(solver="lbfgs")``, the batched L-BFGS-B capped at 30 iterations and run long (up to 5,000 iterations,
  projected gradient 1e-9), one decision from the starts, with its gap above the optimum.
"""

from __future__ import annotations

import time

import numpy as np

from needle_gym.bench.timing import median_run
from needle_gym.controllers import MPC, reset_controller
from needle_gym.controllers.mpc import shooting_cost
from needle_gym.plant import kinematics

__all__ = ["run", "DECISIONS"]

S0 = np.array([[-3.0, np.deg2rad(4.0), np.deg2rad(15.0)]])
#: decisions of the closed-loop row (one per second of the loop)
DECISIONS = 10
_DT = 0.05


def _starts(n: int) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.column_stack([rng.uniform(-6, 6, n), rng.uniform(-0.2, 0.2, n), rng.uniform(-1.0, 1.0, n)])


def _cost(ctrl: MPC, s: np.ndarray, t: float, u: np.ndarray) -> np.ndarray:
    ref = ctrl._ref(np.full(len(s), t))
    return shooting_cost(u / ctrl.u_max, s, np.full(len(s), ctrl.curvature), ref, **ctrl._cost_kwargs())[0]


def _timed(ctrl: MPC, s: np.ndarray, repeats: int) -> tuple[float, np.ndarray]:
    out = {}

    def once(warm: bool) -> float:
        t0 = time.perf_counter()
        out["u"] = ctrl.plan(s)
        return (time.perf_counter() - t0) * 1e3 / len(s)

    return median_run(once, repeats), out["u"]


def _closed_loop(s0: np.ndarray, reference: MPC) -> tuple[float, float, float]:
    """The default MPC's decisions in closed loop from ``s0`` on the nominal true state: ``(median ms per
    row-decision, the reference's median ms per row-decision cold on the same states, max cost gap)``."""
    ctrl = MPC()
    reset_controller(ctrl, len(s0))
    s, t_mpc, t_ref, gap = s0.copy(), [], [], 0.0
    for i in range(int(round(DECISIONS / _DT))):
        t = i * _DT
        due = i % int(round(ctrl.period / _DT)) == 0
        t0 = time.perf_counter()
        u = ctrl(s, t)
        if due:
            t_mpc.append((time.perf_counter() - t0) * 1e3 / len(s))
            t1 = time.perf_counter()
            opt = reference.plan(s, t)
            t_ref.append((time.perf_counter() - t1) * 1e3 / len(s))
            J, J_opt = _cost(ctrl, s, t, ctrl._plan * ctrl.u_max), _cost(ctrl, s, t, opt)
            gap = max(gap, float(np.max((J - J_opt) / J_opt)))
        s = kinematics.step_reduced(s, ctrl.curvature, u, _DT, substeps=1)
    # the first decision is cold for both: the median is over the warm ones
    return float(np.median(t_mpc[1:])), float(np.median(t_ref[1:])), gap


def run(repeats: int = 5, quick: bool = False) -> list[dict]:
    rows = []
    for label, s, limit in (("1 row", S0, 2.0), ("16 rows", _starts(4 if quick else 16), 1.0)):
        ipopt = MPC()
        ipopt.plan(s[:1])  # builds the NLP
        t_ref, u_opt = _timed(ipopt, s, repeats)
        rows.append(dict(name=f"IPOPT (CasADi) cold, {label}, reference", value=t_ref, unit="ms per row-decision",
                         target="-", ok=True))
        t, t_cold, gap = _closed_loop(s, ipopt)
        rows.append(dict(name=f"MPC defaults (IPOPT) warm in closed loop, {label}, {DECISIONS} decisions "
                              f"(cost {gap:.1e} above the optimum)", value=t, unit="ms per row-decision",
                         reference=t_cold, ratio=t / t_cold, target=f"<= {limit:g} x IPOPT, cost <= 1e-3 above",
                         ok=gap <= 1e-3 and t <= limit * t_cold))
        J_opt = _cost(ipopt, s, 0.0, u_opt)
        for what, ctrl in (("L-BFGS-B, 30 iterations", MPC(solver="lbfgs")),
                           ("L-BFGS-B run long (5,000 iterations)", MPC(solver="lbfgs", maxiter=5000, pgtol=1e-9))):
            t, u = _timed(ctrl, s, max(1, min(repeats, 3)))
            g = float(np.max((_cost(ctrl, s, 0.0, u) - J_opt) / J_opt))
            rows.append(dict(name=f"MPC {what}, {label} (cost {g:.2e} above the optimum)", value=t,
                             unit="ms per row-decision", reference=t_ref, ratio=t / t_ref, target="-", ok=True))
    return rows
