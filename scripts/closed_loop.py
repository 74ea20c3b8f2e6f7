"""Estimation and tracking together: each filter (and the oracle) in the loop of the feedback-linearising
controller, on the paper's scenario and the harder ones, into results/closed_loop/.

    python scripts/closed_loop.py [--runs 200] [--seed 0] [--out results/closed_loop] [--no-policies]
                                  [--no-resume] [--no-figures] [--progress]
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from needle_gym.studies.closed_loop import run_closed_loop_study  # noqa: E402


def _policy_rows():
    """Rows for the shipped RL policies, if they and the RL extra are there."""
    try:
        from needle_gym.rl.shipped import closed_loop_rows
    except ImportError:
        return {}
    return closed_loop_rows()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=200, help="Monte Carlo runs per row and scenario")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/closed_loop")
    p.add_argument("--no-policies", action="store_true", help="leave out the shipped RL policies")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--progress", action="store_true")
    a = p.parse_args(argv)
    if a.runs < 2:
        p.error(f"--runs must be >= 2, got {a.runs}")
    extra = {} if a.no_policies else _policy_rows()
    r = run_closed_loop_study(a.out, n_runs=a.runs, seed=a.seed, extra_rows=extra, resume=not a.no_resume,
                              progress=a.progress, figures=not a.no_figures)
    print()
    print(r["markdown"])
    print(f"closed-loop study: {r['seconds']:.1f} s, results in {a.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
