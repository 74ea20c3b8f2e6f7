"""What the measurement scripts of MODEL.md O17 share: the command line of ``scripts/curvature_crb.py`` and
``scripts/curvature_bank.py`` (``--runs``, ``--ratios``, ``--seeds validation|test``, ``--out``) and, for every
script under ``scripts/``, the report file: a title, a paragraph, a table (:func:`write_report`)."""

from __future__ import annotations

import argparse
import os

import numpy as np

from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS
from needle_gym.studies.store import atomic_write, markdown_table, provenance

__all__ = ["parse_seeded_args", "write_report"]


def parse_seeded_args(argv, *, description: str, out: str, ratios=(), runs: int = 200, start_prior: bool = False):
    """``(args, seeds)``: the parsed arguments and the seed range they name (``--runs`` of them from its start);
    a bad ``--runs`` or ``--ratios`` exits through ``argparse`` with a message naming it."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--runs", type=int, default=runs)
    ap.add_argument("--ratios", type=float, nargs="*", default=list(ratios))
    ap.add_argument("--seeds", choices=("validation", "test"), default="validation")
    ap.add_argument("--out", default=out)
    if start_prior:
        ap.add_argument("--start-prior", choices=("design", "scenario"), default="design",
                        help="the filter option start_prior of the bound and the filter")
    a = ap.parse_args(argv)
    seeds = VALIDATION_SEEDS if a.seeds == "validation" else TEST_SEEDS
    if not 1 <= a.runs <= len(seeds):
        ap.error(f"--runs must be in 1..{len(seeds)} ({a.seeds} seeds), got {a.runs}")
    bad = [r for r in a.ratios if not (np.isfinite(r) and r > 0)]
    if bad:
        ap.error(f"--ratios must be finite k'/k > 0, got {bad}")
    return a, seeds


def write_report(out_dir: str, name: str, title: str, intro: str, rows: list[dict], cols, heads=None) -> str:
    """Write ``out_dir/name`` (whole or not at all): ``# title``, the paragraph ``intro`` and the Markdown table of
    ``rows`` (:func:`~needle_gym.studies.store.markdown_table`); print it and return its text."""
    md = f"# {title}\n\n{provenance()}{intro}\n\n" + markdown_table(rows, cols, heads) + "\n"
    atomic_write(os.path.join(out_dir, name), md)
    print(md)
    return md
