"""The table of the curvature sweep ("Which filter for which situation"), written by code from the sweep's cells
into ``summary.md`` (:func:`write_summary`, which ``needle-gym sweep-curvature`` calls), so that no figure of it is
typed in.

One row per situation (:data:`SITUATIONS`): the offline mean |x error| of the plain filters and of the recommended
one with the curvature state (after the jump on ``noise-jump``), then the final tracking error in the loop (mean
|x - x_ref| over the last 10 s, failed runs left out and counted) of the FL rows, the CE-BFL rows, the recommended
stack and FL on the true state. A cell the sweep does not have is ``-``.
"""

from __future__ import annotations

import csv
import json
import math
import os

from needle_gym.studies.rows import STACK_ROW
from needle_gym.studies.store import as_number, atomic_write, provenance
from needle_gym.studies.sweeps import BFL, CONSISTENT_BFL, ORACLE, RECOMMENDED

__all__ = ["SITUATIONS", "summary_table", "read_sweep", "write_summary"]

#: (variant of the sweep, the label of its row)
SITUATIONS = (("paper-table3", "paper-table3 (curvature ±5 %)"),
              ("k'/k = 0.4", "true k' = 0.4 k (radius 305 mm)"),
              ("k'/k = 2.4", "true k' = 2.4 k (radius 51 mm)"),
              ("curvature-unknown", "curvature-unknown (radius 50-300 mm)"),
              ("noise-jump", "noise-jump (x error after 30 s)"),
              ("outliers-dropouts", "outliers-dropouts"),
              ("wide-start", "wide-start (x0 ~ N(-3, 1.5²) mm)"))
OFFLINE = ("ukf", "asvd-ukf", RECOMMENDED, f"{RECOMMENDED} +k'")
LOOP = ("ukf + FL", "asvd-ukf + FL", f"{RECOMMENDED} + FL", f"{RECOMMENDED} +k' + CE-FL")


def read_sweep(directory: str) -> tuple[dict, dict, dict]:
    """``(offline, loop, meta)``: ``{(variant, row): {column: value}}`` of ``sweep_offline.csv`` and
    ``sweep_loop.csv`` (numbers as floats; an absent file gives ``{}``) and ``run.json`` (``{}`` if absent)."""
    out = []
    for mode in ("offline", "loop"):
        path = os.path.join(directory, f"sweep_{mode}.csv")
        cells = {}
        if os.path.exists(path):
            with open(path, newline="") as f:
                for r in csv.DictReader(f):
                    cells[(r["variant"], r["row"])] = {k: (v if k in ("variant", "row") else as_number(v))
                                                       for k, v in r.items()}
        out.append(cells)
    path = os.path.join(directory, "run.json")
    meta = {}
    if os.path.exists(path):
        with open(path) as f:
            meta = json.load(f)
    return out[0], out[1], meta


def _get(cells, variant, row, key) -> float:
    v = cells.get((variant, row), {}).get(key, math.nan)
    return v if isinstance(v, float) else as_number(v)


def _f(v, digits=3) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}g}"


def _loop(cells, variant, row) -> str:
    v, failed = _get(cells, variant, row, "final_last10"), _get(cells, variant, row, "failed")
    return _f(v) + (f" ({failed:.0f} failed)" if math.isfinite(failed) and failed > 0 else "")


def summary_table(offline: dict, loop: dict) -> str:
    """The table (Markdown) from the cells ``{(variant, row): {column: value}}`` of
    :func:`read_sweep`."""
    head = ("| situation | offline mean abs x error (mm): " + " / ".join(OFFLINE)
            + " | in the loop, final abs e over the last 10 s (mm, failed runs): " + " / ".join(LOOP)
            + f" | {BFL} | {CONSISTENT_BFL} | {STACK_ROW} | {ORACLE}: failed runs |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for variant, label in SITUATIONS:
        key = "x_err_after30" if variant == "noise-jump" else "mean_abs"
        off = " / ".join(_f(_get(offline, variant, r, key)) for r in OFFLINE)
        lp = " / ".join(_loop(loop, variant, r) for r in LOOP)
        oracle = _get(loop, variant, ORACLE, "failed")
        lines.append(f"| {label} | {off} | {lp} | {_loop(loop, variant, BFL)} | "
                     f"{_loop(loop, variant, CONSISTENT_BFL)} | {_loop(loop, variant, STACK_ROW)} | {_f(oracle)} |")
    return "\n".join(lines) + "\n"


def write_summary(directory: str = "results/curvature_sweep") -> str:
    """Read the sweep's result files in ``directory`` and write ``directory/summary.md``; returns its text
    (``ValueError`` naming the directory if it holds no sweep)."""
    offline, loop, meta = read_sweep(directory)
    if not offline and not loop:
        raise ValueError(f"directory must hold the sweep's sweep_offline.csv / sweep_loop.csv, got {directory!r}")
    runs = meta.get("n_runs", "?")
    text = (f"# The curvature sweep, summarised ({runs} runs per cell)\n\n{provenance()}Written by "
            f"`needle_gym.studies.sweep_summary` from `sweep_offline.csv` and `sweep_loop.csv`.\n\n"
            + summary_table(offline, loop))
    if meta.get("cut"):
        text += f"\nCells cut by the sweep's time budget ({len(meta['cut'])}): " + "; ".join(meta["cut"]) + "\n"
    atomic_write(os.path.join(directory, "summary.md"), text)
    return text
