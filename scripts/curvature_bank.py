"""The augmented filter's estimate of k' against a bank of filters over a curvature grid (MODEL.md O17).

Does a better approximation of the posterior of ``k'`` than the augmented UKF's Gaussian one close issue 10's
curvature gaps? The bank (:func:`needle_gym.estimation.curvature_bank.curvature_bank`: 41 ``svd-ukf`` members with
``log k'`` held on a grid of +/-3 prior sd, weighted by their likelihoods) is near-exact in ``log k'``; ``svd-ukf +k'``
is the same member filter with ``log k'`` as a Gaussian state, ``robust-ukf +k'`` the recommended preset. Rows:

* offline on ``curvature-unknown`` (the filters on the frames of FL at its default gains on the true state, the
  protocol of the sweep's estimation lines): ``k_hat`` within 5 % at 60 s, mean |gamma error| over the last 50 s;
* in the loop with the certainty-equivalence FL (CE-FL) at ``k'/k`` in ``--ratios`` and on ``curvature-unknown``:
  failed runs, final |e| (mean |x - x_ref| over the last 10 s, runs that did not fail), ``k_hat`` within 5 %.

The metrics are the sweep's (:mod:`needle_gym.studies.sweeps`); validation seeds by default.

    python scripts/curvature_bank.py [--runs 200] [--ratios 0.4 1 2.4] [--seeds validation|test] [--out ...]
"""

from __future__ import annotations

import numpy as np

from needle_gym.controllers import FeedbackLinearization
from needle_gym.estimation.curvature_bank import curvature_bank
from needle_gym.plant.scenarios import get_scenario
from needle_gym.studies.closed_loop import closed_loop_cell
from needle_gym.studies.estimation_study import estimation_cell
from needle_gym.studies.rollout import rollout
from needle_gym.studies.script_args import parse_seeded_args, write_report
from needle_gym.studies.sweeps import _estimate_metrics, loop_metrics, mismatch_scenario

FILTERS = {"svd-ukf +k'": "svd-ukf", "robust-ukf +k'": "robust-ukf", "bank of 41 svd-ukf over log k'": None}


def _filter(spec):
    return curvature_bank() if spec is None else spec


def _row(mode, scenario, name, s):
    return {"mode": mode, "scenario": scenario, "filter": name, "runs": s["runs"], "failed": s["failed"],
            "final": s.get("final_last10", np.nan), "within": s.get("curvature_within_5pct", np.nan),
            "gamma": s["gamma_abs_deg"]}


def main(argv=None) -> int:
    a, seeds = parse_seeded_args(argv, description=__doc__.splitlines()[0], out="results/curvature_bank",
                                 ratios=(0.4, 1.0, 2.4))
    unknown = get_scenario("curvature-unknown")
    rows = []
    drive = rollout(FeedbackLinearization(), scenario=unknown, n_runs=a.runs, seed=seeds.start)

    def metrics(est, failed, k_hat):  # the sweep's estimation metrics (k_hat at 60 s, gamma error) on this drive
        return _estimate_metrics(est, drive, failed, k_hat)

    for name, spec in FILTERS.items():
        s, _ = estimation_cell(drive, _filter(spec), metrics=metrics, estimate_curvature=True)
        rows.append(_row("offline", unknown.name, name, s))
        print(rows[-1], flush=True)
    for sc in [mismatch_scenario(r) for r in a.ratios] + [unknown]:
        for name, spec in FILTERS.items():
            s, _ = closed_loop_cell(FeedbackLinearization(), sc, _filter(spec), a.runs, seeds.start,
                                    metrics=loop_metrics, estimate_curvature=True, curvature_feedback=True)
            rows.append(_row("CE-FL", sc.name, name, s))
            print(rows[-1], flush=True)
    cols = ["mode", "scenario", "filter", "runs", "failed", "final", "within", "gamma"]
    heads = ["mode", "scenario", "filter", "runs", "failed", "final abs err, last 10 s (mm)",
             "k_hat within 5 % at 60 s", "mean abs gamma err, last 50 s (deg)"]
    write_report(a.out, "bank.md", "The augmented filters' k' against a bank over a curvature grid",
                 f"{a.seeds} seeds {seeds.start}..{seeds.start + a.runs - 1}; `python scripts/curvature_bank.py "
                 f"--runs {a.runs} --ratios {' '.join(f'{r:g}' for r in a.ratios)} --seeds {a.seeds}`.",
                 rows, cols, heads)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
