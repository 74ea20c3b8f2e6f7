"""The README's table of the curvature sweep ("Which filter for which situation"), written by code from the sweep's
cells into ``summary.md`` beside ``acceptance.md`` (:func:`needle_gym.studies.acceptance.write_acceptance` writes
both), so that no figure of it is typed in.

One row per situation (:data:`SITUATIONS`): the offline mean |x error| of the plain filters and of the recommended
one with the curvature state (after the jump on ``noise-jump``), then the final tracking error in the loop (mean
|x - x_ref| over the last 10 s, failed runs left out and counted) of the FL rows, the CE-BFL rows and FL on the
true state. A cell the sweep does not have is ``-``.
"""

from __future__ import annotations

import math

from .acceptance import _f, _get  # the acceptance summary's readers of a cell and its number format
from .sweeps import BFL, CONSISTENT_BFL, ORACLE, RECOMMENDED

__all__ = ["SITUATIONS", "summary_table"]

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


def _loop(cells, variant, row) -> str:
    v, failed = _get(cells, variant, row, "final_last10"), _get(cells, variant, row, "failed")
    return _f(v) + (f" ({failed:.0f} failed)" if math.isfinite(failed) and failed > 0 else "")


def summary_table(offline: dict, loop: dict) -> str:
    """The table (Markdown) from the cells ``{(variant, row): {column: value}}`` of
    :func:`~needle_gym.studies.acceptance.read_sweep`."""
    head = ("| situation | offline mean abs x error (mm): " + " / ".join(OFFLINE)
            + " | in the loop, final abs e over the last 10 s (mm, failed runs): " + " / ".join(LOOP)
            + f" | {BFL} | {CONSISTENT_BFL} | {ORACLE}: failed runs |")
    lines = [head, "|---|---|---|---|---|---|"]
    for variant, label in SITUATIONS:
        key = "x_err_after30" if variant == "noise-jump" else "mean_abs"
        off = " / ".join(_f(_get(offline, variant, r, key)) for r in OFFLINE)
        lp = " / ".join(_loop(loop, variant, r) for r in LOOP)
        oracle = _get(loop, variant, ORACLE, "failed")
        lines.append(f"| {label} | {off} | {lp} | {_loop(loop, variant, BFL)} | "
                     f"{_loop(loop, variant, CONSISTENT_BFL)} | {_f(oracle)} |")
    return "\n".join(lines) + "\n"
