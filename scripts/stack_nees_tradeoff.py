"""The consistency bound of the recommended stack: its NEES against its filter's process noise.

One filter must serve a plant with no process noise at all (``nominal``: the NEES band asks for ``Q`` near 0) and
one whose curvature jumps between tissue layers or drifts (``tissue-layers``, ``breathing``, a curvature far from
the prior's mean: a small ``Q`` is over-confident there). The stack's controller (the record's gains) runs in the
loop with the filter's ``Q`` scaled by each ``--scales`` factor and the curvature random walk ``log_kappa_q`` set
to each ``--log-kappa-q``: NEES (time-averaged N-run mean; consistent: 4), its band for N runs, failures and the
final |e| per cell. Validation seeds only. The stack's own ``Q_scale`` is the record's.

    python scripts/stack_nees_tradeoff.py [--runs 200] [--scales 1 0.1 0.01 0.001] [--log-kappa-q 1e-7 1e-5]
"""

from __future__ import annotations

import argparse

from needle_gym.seeds import VALIDATION_SEEDS
from needle_gym.stack import load_gains
from needle_gym.studies.consistency import chi2_band
from needle_gym.studies.script_args import write_report
from needle_gym.studies.stack_tuning import evaluate_candidate, stack_cells

CELLS = ("nominal", "paper-table3", "k'/k = 0.4", "k'/k = 2.4", "breathing", "tissue-layers", "outliers-dropouts")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 0.1, 0.01, 0.001])
    ap.add_argument("--log-kappa-q", type=float, nargs="+", default=[1e-7, 1e-5])
    ap.add_argument("--out", default="results/stack")
    a = ap.parse_args(argv)
    if not 2 <= a.runs <= len(VALIDATION_SEEDS):
        ap.error(f"--runs must be in 2..{len(VALIDATION_SEEDS)} (validation seeds), got {a.runs}")
    bad = [s for s in a.scales + a.log_kappa_q if not s >= 0]
    if bad:
        ap.error(f"--scales and --log-kappa-q must be >= 0, got {bad}")
    gains, seed = load_gains(), VALIDATION_SEEDS.start
    cells = [c for c in stack_cells() if c.name in CELLS]
    rows = []
    for q in a.log_kappa_q:
        for s in a.scales:
            row = {"Q_scale": s, "log_kappa_q": q}
            for c in cells:
                r = evaluate_candidate(dict(gains, Q_scale=s), c, a.runs, seed, {"log_kappa_q": q})
                lo, hi = chi2_band(a.runs - r["failed"], 4)
                inside = "in" if lo <= r["nees"] <= hi else "out"
                row[c.name] = f"{r['nees']:.3g} ({inside}; {r['final']:.3f} mm" + (
                    f", {r['failed']} failed)" if r["failed"] else ")")
            rows.append(row)
            print(row, flush=True)
    lo, hi = chi2_band(a.runs, 4)
    write_report(a.out, "nees_tradeoff.md", f"NEES of the recommended stack against its filter's Q ({a.runs} runs, "
                 f"validation seeds {seed}..{seed + a.runs - 1})",
                 f"Written by scripts/stack_nees_tradeoff.py. The stack's controller (pole -{gains['pole']:g} x3, rho "
                 f"{gains['rho']:g}, schedule {gains['schedule']:g}) on robust-ukf +k' with Q x Q_scale and the "
                 f"curvature random walk log_kappa_q per step. Each cell: NEES (consistent: 4; band for {a.runs} runs "
                 f"[{lo:.3g}, {hi:.3g}]), inside or outside it, the final |e| over the last 10 s and failed runs.",
                 rows, ["Q_scale", "log_kappa_q", *[c.name for c in cells]])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
