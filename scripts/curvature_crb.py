"""How well k' can be known at t = 60 s along the trajectories each controller drives (MODEL.md §3.1, O17): the
Cramér-Rao bound of log k' (:func:`needle_gym.studies.identifiability.curvature_crb`) beside what the recommended
filter reaches, on ``curvature-unknown`` (and ``k'/k`` ratios with ``--ratios``).

Rows: FL on the true state (the offline protocol of the estimation criteria: the filter runs on its frames), and
``robust-ukf +k'`` in the loop with the certainty-equivalence FL (CE-FL) and with the certainty-equivalence bounded
FL (CE-BFL, the gains tuned for the scenario). "efficient": the fraction of runs an unbiased estimator at the
bound would have within 5 % (``log k_hat - log k' ~ N(0, sd^2)``); "filter": the fraction ``robust-ukf +k'``
has (offline on the frames of FL on the true state for the first row).

With ``--start-prior scenario`` the bound and the filter are told the scenario's start distribution (the filter
option ``start_prior``), the filter runs with the recommended stack's options and the loop row is the stack's.

    python scripts/curvature_crb.py [--runs 200] [--ratios 0.4 2.4] [--seeds validation|test]
                                    [--start-prior design|scenario] [--out ...]
"""

from __future__ import annotations

import numpy as np
from scipy.stats import norm

from needle_gym.estimation.estimator import filter_prior
from needle_gym.plant.scenarios import get_scenario
from needle_gym.stack import recommended
from needle_gym.studies.identifiability import curvature_crb
from needle_gym.studies.rollout import filter_offline, rollout
from needle_gym.studies.rows import Row, stack_row
from needle_gym.studies.script_args import parse_seeded_args, write_report
from needle_gym.studies.sweeps import CURVATURE_CHECK, mismatch_scenario

FILTER = "robust-ukf"
ROWS = (Row("FL on the true state (filter offline)"),
        Row(f"{FILTER} +k' + CE-FL", FILTER, estimate_curvature=True, curvature_feedback=True),
        Row(f"{FILTER} +k' + CE-BFL", FILTER, estimate_curvature=True, curvature_feedback=True,
            controller="bounded-fl"))


def _within(k_hat, k_true, tol):
    return float(np.mean(np.abs(k_hat / k_true - 1.0) <= tol))


def main(argv=None) -> int:
    a, seeds = parse_seeded_args(argv, description=__doc__.splitlines()[0], out="results/curvature_crb",
                                 start_prior=True)
    t_check, tol = CURVATURE_CHECK
    scenarios = [get_scenario("curvature-unknown")] + [mismatch_scenario(r) for r in a.ratios]
    stack = a.start_prior == "scenario"  # the recommended stack's filter (its options) and its own loop
    offline_opts = recommended()[0]["filter_options"] if stack else None
    rows_def = (ROWS[0], stack_row()) if stack else ROWS
    rows = []
    for sc in scenarios:
        for row in rows_def:
            kw = row.rollout_kwargs()
            ro = rollout(row.make_controller(sc), scenario=sc, n_runs=a.runs, seed=seeds.start, filter=kw.pop("filter"),
                         **kw)
            j = int(round(t_check / ro.dt))
            if ro.curvature_estimate is None:  # the offline protocol: the filter on the frames of this rollout
                k_hat = filter_offline(ro, FILTER, offline_opts, estimate_curvature=True)[3]
            else:
                k_hat = ro.curvature_estimate
            alive = ro.alive[:, j]
            P0 = filter_prior(ro.config, {"start_prior": a.start_prior}, estimate_curvature=True)[1]
            sd = curvature_crb(ro, P0=P0)[alive, j]
            eff = norm.cdf(np.log(1 + tol) / sd) - norm.cdf(np.log(1 - tol) / sd)
            rows.append({"scenario": sc.name, "drive": row.name, "runs": int(alive.sum()),
                         "sd_median": float(np.median(sd)), "sd_q10": float(np.quantile(sd, 0.1)),
                         "sd_q90": float(np.quantile(sd, 0.9)), "efficient": float(eff.mean()),
                         "filter": _within(k_hat[alive, j], ro.curvature[alive, 0], tol)})
            print(rows[-1], flush=True)
    cols = ["scenario", "drive", "runs", "sd_median", "sd_q10", "sd_q90", "efficient", "filter"]
    heads = ["scenario", "drive", "runs", f"CRB sd of log k' at {t_check:g} s: median", "q10", "q90",
             f"within {100 * tol:g} % if efficient", f"within {100 * tol:g} %: {FILTER} +k'"]
    write_report(a.out, "crb.md",
                 f"The Cramér-Rao bound of log k' at t = {t_check:g} s along each drive's trajectories",
                 f"{a.seeds} seeds {seeds.start}..{seeds.start + a.runs - 1}; runs alive at {t_check:g} s; "
                 f"`needle_gym.studies.identifiability.curvature_crb` with the start prior {a.start_prior!r}"
                 + (" and the recommended stack's filter (offline) and loop" if stack else "") + ".",
                 rows, cols, heads)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
