"""Tuning of the 3-D study's RRT row on validation seeds: ``python -m needle_gym.studies.target3d_tuning``.

The RRT's few settings (:class:`~needle_gym.controllers.rrt3d.RRTPlanner`: the replanning period, the extension's
step, the goal bias, the iterations per tree and the clearance ``margin``) are chosen by a coordinate search: from
the starting values, each setting in turn takes every value of its grid (:data:`GRID`) with the others at the best
so far, and keeps the best. One setting for both scenarios at once, ``obstacles`` and ``curvature-unknown`` (a
user does not know their scenario): each candidate runs the study's RRT row (the law with the planner, fed the
``robust-ukf`` estimate with the curvature state, :func:`needle_gym.studies.target3d.run_cell`) on the same
``n_runs`` validation seeds of each scenario, from 5000 (:data:`needle_gym.seeds.VALIDATION_SEEDS`); the test seeds
(0-4999) are never run here (checked). Objective, in this order: the pooled success rate (higher), obstacle hits
(fewer), the mean targeting error to 0.01 mm (smaller; finer differences do not tell settings apart over these
runs), the planner's time per decision (smaller: of equally good settings the cheapest).

Writes :data:`RECORD` (``target3d_tuning.json``, package data): the chosen values, their validation figures per
scenario and every evaluation. :data:`needle_gym.controllers.rrt3d.RRT_DEFAULTS` equals its ``chosen`` (tested).
"""

from __future__ import annotations

import json
import os
import subprocess
import time

from needle_gym.seeds import VALIDATION_SEEDS, check_disjoint

__all__ = ["GRID", "RECORD", "ROW", "SCENARIOS", "START", "tune", "objective", "load_record"]

_HERE = os.path.dirname(os.path.abspath(__file__))
#: the packaged record of the tuning
RECORD = os.path.join(_HERE, "target3d_tuning.json")
#: the study's row tuned
ROW = "aim-and-spin + RRT, curvature state"
#: tuned jointly on these scenarios
SCENARIOS = ("obstacles", "curvature-unknown")
#: the values each setting may take (the search visits them in this order of settings)
GRID = {"replan_every": (5, 10, 20), "step": (5.0, 10.0, 20.0), "goal_bias": (0.05, 0.2, 0.5),
        "iterations": (100, 200, 400), "margin": (0.3, 0.5, 1.0)}
#: where the search starts (the values written by hand before any tuning)
START = {"replan_every": 10, "step": 10.0, "goal_bias": 0.2, "iterations": 200, "margin": 0.5}


def objective(per_scenario: dict) -> tuple:
    """The sort key of a candidate's ``{scenario: metrics}`` (module docstring): smaller is better."""
    runs = sum(m["runs"] for m in per_scenario.values())
    success = sum(m["success_rate"] * m["runs"] for m in per_scenario.values()) / runs
    hits = sum(m["obstacle_hits"] for m in per_scenario.values())
    err = sum(m["targeting_error_mean_mm"] for m in per_scenario.values()) / len(per_scenario)
    ms = sum(m["decision_ms"] for m in per_scenario.values()) / len(per_scenario)
    return (-round(success, 6), hits, round(err, 2), ms)


def _evaluate(options: dict, n_runs: int, seed: int) -> dict:
    from needle_gym.studies.target3d import run_cell

    return {sc: run_cell(ROW, sc, "model", n_runs, seed, planner_options=options)[0] for sc in SCENARIOS}


def tune(n_runs: int = 250, seed: int = VALIDATION_SEEDS.start, path: str | None = RECORD, log=print) -> dict:
    """Run the coordinate search of the module docstring on validation seeds ``seed .. seed + n_runs - 1`` of each
    scenario and write the record to ``path`` (None: not written); returns the record."""
    seeds = range(seed, seed + n_runs)
    check_disjoint("the RRT tuning", seeds)
    if seeds.start not in VALIDATION_SEEDS or seeds[-1] not in VALIDATION_SEEDS:
        raise ValueError(f"the tuning runs on validation seeds {VALIDATION_SEEDS.start}..{VALIDATION_SEEDS.stop - 1},"
                         f" got seeds {seeds.start}..{seeds[-1]}")
    t0 = time.perf_counter()
    best = dict(START)
    done: dict = {}

    def score(opts):
        key = json.dumps(opts, sort_keys=True)
        if key not in done:
            done[key] = _evaluate(opts, n_runs, seed)
            f = done[key]
            log(f"  {key}: " + "; ".join(f"{sc} success {m['success_rate']:.3f} hits {m['obstacle_hits']} error "
                                         f"{m['targeting_error_mean_mm']:.3f} mm {m['decision_ms']:.3f} ms"
                                         for sc, m in f.items()))
        return objective(done[key])

    for name, values in GRID.items():
        scored = [(score(dict(best, **{name: v})), v) for v in values]
        best[name] = min(scored, key=lambda sv: sv[0])[1]
    chosen = done[json.dumps(best, sort_keys=True)]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_HERE, capture_output=True, text=True,
                                timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    record = dict(
        objective="pooled success rate (higher), obstacle hits (fewer), mean targeting error to 0.01 mm "
                  "(smaller), planner ms per decision (smaller), over the scenarios together",
        row=ROW, scenarios=list(SCENARIOS), filter="robust-ukf with the curvature state",
        seeds=f"validation seeds {seed}..{seed + n_runs - 1} of each scenario (no test seed used)",
        search="coordinate search from 'start' over 'grid', the settings in the grid's order",
        start=START, grid={k: list(v) for k, v in GRID.items()}, chosen=best, validation=chosen,
        evaluations=[dict(settings=json.loads(k), **v) for k, v in done.items()],
        seconds=round(time.perf_counter() - t0, 1), git_commit=commit)
    if path is not None:
        with open(path, "w") as f:
            json.dump(record, f, indent=1)
            f.write("\n")
    return record


def load_record(path: str = RECORD) -> dict:
    """The packaged record (:data:`RECORD`)."""
    with open(path) as f:
        return json.load(f)


if __name__ == "__main__":  # pragma: no cover - the tuning run itself
    import argparse

    p = argparse.ArgumentParser(description="tune the 3-D study's RRT row on validation seeds")
    p.add_argument("--runs", type=int, default=250, help="validation runs per scenario and candidate")
    p.add_argument("--out", default=RECORD, help="the record to write (default: the packaged one)")
    a = p.parse_args()
    r = tune(a.runs, path=a.out)
    print("chosen:", r["chosen"])
