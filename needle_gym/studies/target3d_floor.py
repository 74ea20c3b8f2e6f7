"""The floor under the 3-D study's targeting error for a controller fed the filter's estimate.

    python -m needle_gym.studies.target3d_floor        # -> results/target3d/floor.csv, floor.md

A run's targeting error is the distance of the true crossing point ``p`` (where the tip crosses the target's
depth) from the target's centre ``c``: ``p - c = (p - p_hat) + (p_hat - c)``, with ``p_hat`` the estimate. Whatever
the controller did, ``p_hat - c`` is known from the measurements and ``p - p_hat`` is the estimate's error. If,
given the measurements, that error is symmetric about 0 and unimodal (a Gaussian posterior, of which the filter's
estimate is the mean), Anderson's lemma gives ``E|p - c| >= E|p - p_hat|`` for every aim ``p_hat - c``: no
controller fed the estimate, model-based or a policy, has a mean targeting error below the mean terminal error
of the estimate in the target's plane. A controller that puts ``p_hat`` on ``c`` sits on the floor.

What the floor assumes, stated in the table: the filter's posterior is the right one (a policy given raw
measurements could in principle build a better estimate; the table gives the filter's consistency, the mean
normalised squared error of x and y at the end, 2 for a consistent filter); the error is taken at the run's last
control period (at most 0.1 s, 0.1 mm of insertion, past the crossing).

:func:`estimation_floor` runs the study's model-based rows (:data:`FLOOR_ROWS`) by
:func:`needle_gym.studies.target3d.run_cell` on the study's test seeds (the same runs as its table, whose figures
it reproduces) and gives per row the mean targeting error and the floor; the RL verdicts
(:mod:`needle_gym.rl.report3d`) weigh their 10 % bar against it. No tuning, training or selection reads these
seeds.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

__all__ = ["FLOOR_ROWS", "FLOOR_RUNS", "estimation_floor", "write_floor", "read_floor"]

#: the rows measured (the RL table's model-based rows, needle_gym.rl.report3d.MODEL_ROWS) and the scenarios
FLOOR_ROWS = ("aim-and-spin + arc planner, curvature state", "aim-and-spin + RRT, curvature state",
              "MPC (IPOPT), obstacles as constraints, curvature state")
FLOOR_SCENARIOS = ("obstacles", "curvature-unknown")
#: runs per row: the MPC takes ~1.5 s of IPOPT per run, so it runs on the first 200 of the study's seeds
FLOOR_RUNS = {"MPC (IPOPT), obstacles as constraints, curvature state": 200}
COLUMNS = ("scenario", "controller", "runs", "success_rate", "targeting_error_mean_mm", "floor_mm",
           "floor_ci95_mm", "targeting_over_floor", "terminal_nees_xy")


def estimation_floor(rows=FLOOR_ROWS, scenarios=FLOOR_SCENARIOS, n_runs: int = 1000, seed: int | None = None,
                     log=print) -> list[dict]:
    """One row per (scenario, controller): its success rate and mean targeting error on ``n_runs`` test seeds
    from ``seed`` (None: the study's), the floor (the estimate's mean terminal error in the target's plane over
    the runs that reached the target's depth) with its 95 % half-width, their ratio and the filter's mean
    normalised squared terminal error in x, y."""
    from needle_gym.studies.target3d import DEFAULT_SEED, ROWS, run_cell

    seed = DEFAULT_SEED if seed is None else seed
    bad = [r for r in rows if r not in ROWS or ROWS[r].obs != "estimate"]
    if bad:
        raise ValueError(f"rows must be rows of the 3-D study fed the estimate ({list(ROWS)}), got {bad}")
    out = []
    for sc in scenarios:
        for row in rows:
            n = min(n_runs, FLOOR_RUNS.get(row, n_runs))
            metrics, _ = run_cell(row, sc, "model", n, seed, per_run=True)
            per = metrics["per_run"]
            ok = np.isfinite(per["targeting_error"])
            ends = per["terminal_error_xy"][ok]
            floor = float(ends.mean())
            ci = 1.96 * ends.std(ddof=1) / math.sqrt(ends.size) if ends.size > 1 else math.nan
            out.append(dict(scenario=sc, controller=row, runs=n, success_rate=metrics["success_rate"],
                            targeting_error_mean_mm=metrics["targeting_error_mean_mm"], floor_mm=floor,
                            floor_ci95_mm=float(ci), targeting_over_floor=metrics["targeting_error_mean_mm"] / floor,
                            terminal_nees_xy=float(np.mean(per["terminal_nees_xy"][ok]))))
            r = out[-1]
            log(f"  {sc:18s} {row:55s} runs {n}, success {r['success_rate']:.3f}, error "
                f"{r['targeting_error_mean_mm']:.4f} mm, floor {r['floor_mm']:.4f} mm, "
                f"NEES {r['terminal_nees_xy']:.2f}")
    return out


def write_floor(rows: list[dict], out_dir: str = os.path.join("results", "target3d")) -> str:
    """``floor.csv`` and ``floor.md`` (headed by commit, machine and date) in ``out_dir``; returns the Markdown."""
    from needle_gym.studies.store import atomic_write, markdown_table, provenance, write_csv

    os.makedirs(out_dir, exist_ok=True)
    heads = ("scenario", "controller", "runs", "success", "targeting error mean (mm)", "floor (mm)", "+- 95 %",
             "error / floor", "terminal NEES (x, y)")
    md = ("# The floor under the 3-D targeting error\n\n" + provenance()
          + "The floor under the targeting error of any controller fed the estimate "
          "(`python -m needle_gym.studies.target3d_floor`; why it is one: the module's docstring): the estimate's "
          "mean error in the target's plane at the end of the runs that reached the target's depth, on the 3-D "
          "study's test seeds. Terminal NEES: the filter's normalised squared error in x and y, 2 on average if "
          "its sds are right.\n\n" + markdown_table(rows, list(COLUMNS), list(heads), digits=4))
    write_csv(os.path.join(out_dir, "floor.csv"), rows)
    atomic_write(os.path.join(out_dir, "floor.md"), md)
    return md


def read_floor(path: str = os.path.join("results", "target3d", "floor.csv")) -> dict:
    """``{scenario: (floor, its 95 % half-width)}`` (mm) from :func:`write_floor`'s CSV, of the row measured most
    tightly (the narrowest interval: the most runs; among equals the lowest floor); ``{}`` if it is absent. The
    floor is the filter's: the rows agree on it to within a fraction of their intervals."""
    import csv

    if not os.path.exists(path):
        return {}
    floors: dict = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            ci, floor = float(r["floor_ci95_mm"]), float(r["floor_mm"])
            best = floors.get(r["scenario"], (math.inf, math.inf))
            floors[r["scenario"]] = min(best, (ci, floor))
    return {sc: (floor, ci) for sc, (ci, floor) in floors.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m needle_gym.studies.target3d_floor", description=__doc__.split("\n")[0])
    p.add_argument("--runs", type=int, default=1000, help="test runs per row (the MPC: at most 200)")
    p.add_argument("--out", default=os.path.join("results", "target3d"))
    a = p.parse_args(argv)
    if a.runs < 2:
        p.error(f"--runs must be at least 2, got {a.runs}")
    print(write_floor(estimation_floor(n_runs=a.runs), a.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
