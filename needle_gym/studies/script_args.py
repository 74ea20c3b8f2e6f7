"""The command line the measurement scripts of MODEL.md O17 share (``scripts/curvature_crb.py``,
``scripts/curvature_bank.py``): ``--runs``, ``--ratios``, ``--seeds validation|test``, ``--out``."""

from __future__ import annotations

import argparse

import numpy as np

from ..seeds import TEST_SEEDS, VALIDATION_SEEDS

__all__ = ["parse_seeded_args"]


def parse_seeded_args(argv, *, description: str, out: str, ratios=(), runs: int = 200):
    """``(args, seeds)``: the parsed arguments and the seed range they name (``--runs`` of them from its start);
    a bad ``--runs`` or ``--ratios`` exits through ``argparse`` with a message naming it."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--runs", type=int, default=runs)
    ap.add_argument("--ratios", type=float, nargs="*", default=list(ratios))
    ap.add_argument("--seeds", choices=("validation", "test"), default="validation")
    ap.add_argument("--out", default=out)
    a = ap.parse_args(argv)
    seeds = VALIDATION_SEEDS if a.seeds == "validation" else TEST_SEEDS
    if not 1 <= a.runs <= len(seeds):
        ap.error(f"--runs must be in 1..{len(seeds)} ({a.seeds} seeds), got {a.runs}")
    bad = [r for r in a.ratios if not (np.isfinite(r) and r > 0)]
    if bad:
        ap.error(f"--ratios must be finite k'/k > 0, got {bad}")
    return a, seeds
