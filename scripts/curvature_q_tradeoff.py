"""The process-noise trade-off of the curvature-estimating filter (MODEL.md O17): ``Q`` scaled by ``s``.

Offline (FL on the true state drives the needle, the filter on the recorded frames) on ``nominal`` and
``paper-table3``: mean |x error| and the time-averaged NEES (consistent: 4); in the loop (``robust-ukf +k'``
with the certainty-equivalence FL) at ``k'/k`` = 0.4, 1 and 2.4: the final |e| (last 10 s) and the failures.
Validation seeds only (``needle_gym.seeds.VALIDATION_SEEDS``), so the default ``Q`` can be chosen on it.

    python scripts/curvature_q_tradeoff.py [--runs 200] [--scales 1 0.1 0.01 x*0.01 beta,gamma*0.01] [--out ...]
"""

from __future__ import annotations

import argparse

from needle_gym.estimation.model import default_filter_setup
from needle_gym.seeds import VALIDATION_SEEDS
from needle_gym.studies.estimation_study import oracle_rollout
from needle_gym.studies.rows import Row
from needle_gym.studies.script_args import write_report
from needle_gym.studies.sweeps import loop_cell, mismatch_scenario, offline_cell

FILTER = "robust-ukf"


_BLOCKS = {"x": 0, "beta": 1, "gamma": 2, "logk": 3}


def _options(spec: str) -> dict:
    """``"0.1"``: all of Q x 0.1 (``Q_scale``); ``"x,beta*0.01"``: those diagonal entries of the default Q
    (:func:`needle_gym.estimation.model.default_filter_setup`) x 0.01."""
    if "*" not in spec:
        s = float(spec)
        return {} if s == 1.0 else {"Q_scale": s}
    names, factor = spec.split("*")
    bad = [b for b in names.split(",") if b not in _BLOCKS]
    if bad:
        raise SystemExit(f"--scales: unknown Q block(s) {bad} in {spec!r}; allowed: {list(_BLOCKS)}")
    Q = default_filter_setup(estimate_curvature=True)["Q"].copy()
    for b in names.split(","):
        Q[_BLOCKS[b], _BLOCKS[b]] *= float(factor)
    return {"Q": tuple(tuple(float(v) for v in r) for r in Q)}


def _row(spec: str, loop: bool) -> Row:
    return Row(f"{FILTER} +k' Q {spec}", FILTER, filter_options=_options(spec), estimate_curvature=True,
               curvature_feedback=loop)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--scales", nargs="+", default=["1", "0.1", "0.01"],
                    help="a factor of all of Q, or BLOCKS*FACTOR, BLOCKS among x,beta,gamma,logk (x,beta*0.01)")
    ap.add_argument("--out", default="results/curvature_q")
    a = ap.parse_args(argv)
    if not 1 <= a.runs <= len(VALIDATION_SEEDS):
        ap.error(f"--runs must be in 1..{len(VALIDATION_SEEDS)} (validation seeds), got {a.runs}")
    seed, rows = VALIDATION_SEEDS.start, []
    for sc in ("nominal", "paper-table3"):
        ro = oracle_rollout(sc, a.runs, seed)
        for s in a.scales:
            c = offline_cell(ro, _row(s, False))
            rows.append(dict(variant=sc, Q=s, mean_abs_x_mm=c["mean_abs"], nees=c["nees_mean"],
                             nees_in_band=c["nees_in_band"], final_mm="", failed=c["failed"]))
            print(rows[-1], flush=True)
    for r in (0.4, 1.0, 2.4):
        for s in a.scales:
            c = loop_cell(_row(s, True), mismatch_scenario(r), a.runs, seed)
            rows.append(dict(variant=f"k'/k = {r:g}, CE-FL", Q=s, mean_abs_x_mm=c["est_mean_abs"], nees="",
                             nees_in_band="", final_mm=c["final_last10"], failed=c["failed"]))
            print(rows[-1], flush=True)
    heads = ["variant", "Q", "mean_abs_x_mm", "nees", "nees_in_band", "final_mm", "failed"]
    write_report(a.out, "q_tradeoff.md", f"Q of {FILTER} +k' scaled ({a.runs} runs, validation seeds {seed}.."
                 f"{seed + a.runs - 1})", "Written by scripts/curvature_q_tradeoff.py. Offline rows: FL on the true "
                 "state drives the needle; loop rows: certainty-equivalence FL on the filter. NEES consistent: 4.",
                 rows, heads)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
