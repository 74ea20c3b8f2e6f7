"""The augmented filter's estimate of k' against a bank of filters over a curvature grid (MODEL.md O17).

Does a better approximation of the posterior of ``k'`` than the augmented UKF's Gaussian one close issue 10's
curvature gaps? The bank (:func:`needle_gym.curvature_bank.curvature_bank`: 41 ``svd-ukf`` members with ``log k'``
held on a grid of +/-3 prior sd, weighted by their likelihoods) is near-exact in ``log k'``; ``svd-ukf +k'`` is the
same member filter with ``log k'`` as a Gaussian state, ``robust-ukf +k'`` the recommended preset. Rows:

* offline on ``curvature-unknown`` (the filters on the frames of FL at its default gains on the true state, the
  protocol of the sweep's estimation lines): ``k_hat`` within 5 % at 60 s, mean |gamma error| over the last 50 s;
* in the loop with the certainty-equivalence FL (CE-FL) at ``k'/k`` in ``--ratios`` and on ``curvature-unknown``:
  failed runs, final |e| (mean |x - x_ref| over the last 10 s, runs that did not fail), ``k_hat`` within 5 %.

The metrics are the sweep's (:mod:`needle_gym.studies.sweeps`); validation seeds by default.

    python scripts/curvature_bank.py [--runs 200] [--ratios 0.4 1 2.4] [--seeds validation|test] [--out ...]
"""

from __future__ import annotations

import argparse
import os

import numpy as np

from controllers import FeedbackLinearization
from needle_gym.curvature_bank import curvature_bank
from needle_gym.scenarios import get_scenario
from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS
from needle_gym.studies.metrics import summarize_runs
from needle_gym.studies.rollout import filter_offline, rollout
from needle_gym.studies.store import atomic_write, markdown_table
from needle_gym.studies.sweeps import _estimate_metrics, _loop_metrics, mismatch_scenario

FILTERS = {"svd-ukf +k'": "svd-ukf", "robust-ukf +k'": "robust-ukf", "bank of 41 svd-ukf over log k'": None}


def _filter(spec):
    return curvature_bank() if spec is None else spec


def _row(mode, scenario, name, per_run, extra, failed):
    s = summarize_runs(per_run, failed)
    return {"mode": mode, "scenario": scenario, "filter": name, "runs": s["runs"], "failed": s["failed"],
            "final": s.get("final_last10", np.nan), "within": extra.get("curvature_within_5pct", np.nan),
            "gamma": s["gamma_abs_deg"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--ratios", type=float, nargs="*", default=[0.4, 1.0, 2.4])
    ap.add_argument("--seeds", choices=("validation", "test"), default="validation")
    ap.add_argument("--out", default="results/curvature_bank")
    a = ap.parse_args(argv)
    seeds = VALIDATION_SEEDS if a.seeds == "validation" else TEST_SEEDS
    if not 1 <= a.runs <= len(seeds):
        ap.error(f"--runs must be in 1..{len(seeds)} ({a.seeds} seeds), got {a.runs}")
    bad = [r for r in a.ratios if not (np.isfinite(r) and r > 0)]
    if bad:
        ap.error(f"--ratios must be finite k'/k > 0, got {bad}")
    unknown = get_scenario("curvature-unknown")
    rows = []
    drive = rollout(FeedbackLinearization(), scenario=unknown, n_runs=a.runs, seed=seeds.start)
    for name, spec in FILTERS.items():
        est, _, diverged, k_hat, _ = filter_offline(drive, _filter(spec), estimate_curvature=True)
        per_run, extra = _estimate_metrics(est, drive, diverged, k_hat)
        rows.append(_row("offline", unknown.name, name, per_run, extra, diverged))
        print(rows[-1], flush=True)
    for sc in [mismatch_scenario(r) for r in a.ratios] + [unknown]:
        for name, spec in FILTERS.items():
            ro = rollout(FeedbackLinearization(), scenario=sc, n_runs=a.runs, seed=seeds.start, filter=_filter(spec),
                         estimate_curvature=True, curvature_feedback=True)
            failed = ro.terminated | ~np.isfinite(ro.estimate).all(axis=(1, 2))
            per_run, extra = _loop_metrics(ro, failed)
            rows.append(_row("CE-FL", sc.name, name, per_run, extra, failed))
            print(rows[-1], flush=True)
    cols = ["mode", "scenario", "filter", "runs", "failed", "final", "within", "gamma"]
    heads = ["mode", "scenario", "filter", "runs", "failed", "final abs err, last 10 s (mm)",
             "k_hat within 5 % at 60 s", "mean abs gamma err, last 50 s (deg)"]
    md = (f"# The augmented filters' k' against a bank over a curvature grid\n\n{a.seeds} seeds {seeds.start}.."
          f"{seeds.start + a.runs - 1}; `python scripts/curvature_bank.py --runs {a.runs} --ratios "
          f"{' '.join(f'{r:g}' for r in a.ratios)} --seeds {a.seeds}`.\n\n" + markdown_table(rows, cols, heads) + "\n")
    atomic_write(os.path.join(a.out, "bank.md"), md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
