"""Regenerate the paper's Tables 1-4 and Figs. 2-8, and the sensitivity sweep, into results/paper/.

    python scripts/reproduce_paper.py [--runs 1000] [--seed 0] [--sweep-runs 300] [--out results/paper]
                                      [--no-resume] [--no-figures] [--progress]

An interrupted run resumes from the cells it finished (``--no-resume`` recomputes everything).
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from needle_gym.studies.paper import run_paper_study  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=1000, help="Monte Carlo runs per table cell (paper: 50)")
    p.add_argument("--seed", type=int, default=0, help="run i uses seed + i")
    p.add_argument("--sweep-runs", type=int, default=300, help="runs per cell of the sensitivity sweep")
    p.add_argument("--out", default="results/paper")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--progress", action="store_true", help="progress bars")
    a = p.parse_args(argv)
    for name in ("runs", "sweep_runs"):
        if getattr(a, name) < 2:
            p.error(f"--{name.replace('_', '-')} must be >= 2, got {getattr(a, name)}")
    r = run_paper_study(a.out, n_runs=a.runs, seed=a.seed, sweep_runs=a.sweep_runs, resume=not a.no_resume,
                        progress=a.progress, figures=not a.no_figures)
    print()
    for md in r["tables"].values():
        print(md)
    print(f"paper reproduction: {r['seconds']:.1f} s ({r['cells_computed']} cells computed, {r['cells_reused']} "
          f"reused), results in {a.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
