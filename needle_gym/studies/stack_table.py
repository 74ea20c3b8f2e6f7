"""The recommended stack beside the best row of every cell (``needle-gym stack``): ``results/stack/stack.md``/``.csv``.

Cells: :func:`~needle_gym.studies.stack_tuning.stack_cells` (every condition of the tuning, and ``u_max = 0.01``),
the stack (:func:`needle_gym.recommended`) on ``n_runs`` test seeds each (default 1,000, seeds 0..999, the seeds of
the sweep and of the baselines table). Per cell: the stack's final |e| (mean over the last 10 s), pooled tracking
RMSE, failed runs, k_hat within 5 % of k' at 60 s, the NEES (time-averaged N-run mean) and its 95 % band for N
runs (:func:`~needle_gym.studies.consistency.chi2_band`), and beside it the best other row of the same cell on the
same seeds:

* from the curvature sweep (``sweep_loop.csv`` of ``needle-gym sweep-curvature``, ``sweep_dir``), the row with the
  fewest failed runs, then the lowest final |e|, among the rows that feed an estimate (the oracle rows, fed the
  true state, are left out);
* from the baselines table (``baselines.csv`` of ``needle-gym baselines``, ``baselines_dir``) on its settings, the
  tuned model-based row with the lowest pooled RMSE (FL tuned, bounded FL tuned, MPC: each tuned for that
  setting), with its RMSE ratio.

A cell whose source file is missing says so ("not measured"); nothing is typed in. The verdicts against the
targets (0 failed runs; final |e| <= 0.03 mm with the paper's ultrasound, <= 0.05 mm with degraded; RMSE <= 1.1x
the best tuned row; k_hat within 5 % in >= 90 % on curvature-unknown; NEES inside its band on nominal and
paper-table3, <= 2n elsewhere) are columns of the table, computed from the figures.
"""

from __future__ import annotations

import csv
import math
import os
import time

from needle_gym.seeds import TEST_SEEDS
from needle_gym.studies.executor import Cell, Job, resolve_executor, run_cells
from needle_gym.studies.rows import STACK_ROW
from needle_gym.studies.stack_tuning import RMSE_FACTOR
from needle_gym.studies.store import (
    CellStore,
    as_number,
    atomic_write,
    markdown_table,
    provenance,
    write_csv,
    write_run_record,
)

__all__ = ["run_stack_table", "stack_cell", "best_sweep_row", "best_baseline_row", "TUNED_BASELINES"]

#: the rows of the baselines table that are tuned per setting (the stack's RMSE reference)
TUNED_BASELINES = ("FL, tuned", "bounded FL, tuned", "MPC")
_VERSION = 1
#: the stack filter's state dimension ([x, beta, gamma, log k']): the NEES's dof
STACK_DIM = 4


def stack_cell(name: str, n_runs: int, seed: int, max_time=None) -> dict:
    """The stack on the cell ``name`` of :func:`~needle_gym.studies.stack_tuning.stack_cells`."""
    from dataclasses import replace

    from needle_gym.stack import load_gains
    from needle_gym.studies.consistency import chi2_band
    from needle_gym.studies.stack_tuning import evaluate_candidate, stack_cells

    cell = next(c for c in stack_cells() if c.name == name)
    if max_time is not None:
        cell = replace(cell, env_kwargs={**cell.env_kwargs, "max_time": max_time})
    r = evaluate_candidate(load_gains(cell.env_kwargs.get("u_max", 0.5)), cell, n_runs, seed)
    lo, hi = chi2_band(n_runs - r["failed"], STACK_DIM)
    return dict(r, nees_lo=float(lo), nees_hi=float(hi), runs=n_runs)


def _read_csv(path: str) -> list[dict] | None:
    if not os.path.exists(path):
        return None
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def best_sweep_row(rows: list[dict] | None, variant: str, exclude: str) -> dict | None:
    """The best non-oracle loop row of ``variant`` in the sweep's rows (fewest failed, then lowest final |e|)."""
    if rows is None:
        return None
    cand = [r for r in rows if r["variant"] == variant and r["row"] != exclude and not r["row"].startswith("oracle")
            and math.isfinite(as_number(r["final_last10"]))]
    if not cand:
        return None
    return min(cand, key=lambda r: (as_number(r["failed"]), as_number(r["final_last10"])))


def best_baseline_row(rows: list[dict] | None, setting: str) -> dict | None:
    """The tuned row (:data:`TUNED_BASELINES`) of ``setting`` with the lowest pooled RMSE in the baselines rows."""
    if rows is None:
        return None
    cand = [r for r in rows if r["setting"] == setting and r["controller"] in TUNED_BASELINES]
    return min(cand, key=lambda r: as_number(r["rmse_mm"])) if cand else None


def _verdicts(cell, s: dict, base: dict | None) -> dict:
    """The targets of the module docstring for one cell (True/False; None where a target does not apply)."""
    out = {"no_failure": s["failed"] == 0,
           "final_ok": None if cell.target is None else s["final"] <= cell.target}
    out["rmse_ok"] = None if base is None else s["rmse"] <= RMSE_FACTOR * as_number(base["rmse_mm"])
    out["k5_ok"] = (s["k5"] >= 0.9) if cell.name == "curvature-unknown" else None
    if cell.name in ("nominal", "paper-table3"):
        out["nees_ok"] = s["nees_lo"] <= s["nees"] <= s["nees_hi"]
    else:
        out["nees_ok"] = s["nees"] <= 2 * STACK_DIM
    return out


def run_stack_table(out_dir: str = "results/stack", *, n_runs: int = 1000, seed: int = 0,
                    sweep_dir: str = "results/curvature_sweep", baselines_dir: str = "results/baselines",
                    resume: bool = True, progress: bool = False, max_time: float | None = None,
                    executor=None, ray_address: str | None = None, log=print) -> dict:
    """The table of the module docstring into ``out_dir``; returns ``{"rows", "markdown", "seconds"}``."""
    from needle_gym.studies.stack_tuning import stack_cells

    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or n_runs < 2:
        raise ValueError(f"n_runs must be an int >= 2, got n_runs={n_runs!r}")
    if not (seed in TEST_SEEDS and seed + n_runs - 1 in TEST_SEEDS):
        raise ValueError(f"the stack's table runs on test seeds {TEST_SEEDS.start}..{TEST_SEEDS.stop - 1}, got seeds "
                         f"{seed}..{seed + n_runs - 1}")
    t0 = time.perf_counter()
    from needle_gym.stack import RECORD

    with open(RECORD) as f:
        record = f.read()
    cells = stack_cells()
    store = CellStore(out_dir, resume=resume)
    jobs = [Cell(dict(study="stack", v=_VERSION, cell=c.name, n_runs=n_runs, seed=seed, max_time=max_time,
                      gains=record), Job(stack_cell, (c.name, n_runs, seed, max_time))) for c in cells]
    ex, owned = resolve_executor(executor, ray_address)
    try:
        results = run_cells(store, jobs, ex, progress=progress)[0]
    finally:
        if owned:
            ex.close()
    sweep = _read_csv(os.path.join(sweep_dir, "sweep_loop.csv"))
    baselines = _read_csv(os.path.join(baselines_dir, "baselines.csv"))
    rows = []
    for c, s in zip(cells, results):
        best = best_sweep_row(sweep, c.name, STACK_ROW)
        base = best_baseline_row(baselines, c.setting) if c.setting else None
        row = dict(cell=c.name, target=c.target, **{k: s[k] for k in ("runs", "final", "rmse", "failed", "k5",
                                                                          "nees", "nees_lo", "nees_hi")})
        row["best_row"] = best["row"] if best else ("not measured" if sweep is None else "-")
        row["best_final"] = as_number(best["final_last10"]) if best else math.nan
        row["best_failed"] = as_number(best["failed"]) if best else math.nan
        row["best_k5"] = as_number(best.get("curvature_within_5pct")) if best else math.nan
        row["best_nees"] = as_number(best.get("nees_mean")) if best else math.nan
        row["base_row"] = base["controller"] if base else ("not measured" if c.setting and baselines is None
                                                           else "-")
        row["base_rmse"] = as_number(base["rmse_mm"]) if base else math.nan
        row["rmse_ratio"] = s["rmse"] / row["base_rmse"] if base else math.nan
        row.update(_verdicts(c, s, base))
        rows.append(row)
        log(f"  {c.name:18s} final {s['final']:.4f} mm, RMSE {s['rmse']:.3f} mm, failed {s['failed']}/{n_runs}, "
            f"NEES {s['nees']:.2f}")
    md = _markdown(rows, n_runs, seed)
    atomic_write(os.path.join(out_dir, "stack.md"), md)
    write_csv(os.path.join(out_dir, "stack.csv"), rows)
    seconds = time.perf_counter() - t0
    write_run_record(out_dir, n_runs=n_runs, seed=seed, seconds=seconds, cells_computed=store.computed,
                     cells_reused=store.reused)
    return dict(rows=rows, markdown=md, seconds=seconds)


def _markdown(rows, n_runs, seed) -> str:
    def mark(v):
        return "-" if v is None else ("yes" if v else "**no**")

    table = []
    for r in rows:
        t = dict(r)
        t["nees_band"] = f"{r['nees']:.3g} [{r['nees_lo']:.3g}, {r['nees_hi']:.3g}]"
        for k in ("no_failure", "final_ok", "rmse_ok", "k5_ok", "nees_ok"):
            t[k] = mark(r[k])
        table.append(t)
    cols = ["cell", "final", "rmse", "failed", "k5", "nees_band", "best_row", "best_final", "best_failed",
            "best_k5", "best_nees", "base_row", "base_rmse", "rmse_ratio", "no_failure", "final_ok", "rmse_ok",
            "k5_ok", "nees_ok"]
    heads = ["cell", "stack: final abs e, last 10 s (mm)", "track RMSE (mm)", "failed runs",
             "k_hat within 5 % at 60 s", "NEES [95 % band]", "best sweep row", "its final (mm)", "its failed",
             "its k_hat within 5 %", "its NEES", "best tuned baseline", "its RMSE (mm)", "stack RMSE / it",
             "0 failed", "final <= target", "RMSE <= 1.1x", "k_hat >= 90 %", "NEES ok"]
    return (f"### The recommended stack beside the best row of every cell\n\n{provenance()}{n_runs} test runs per cell "
            f"(seeds "
            f"{seed}..{seed + n_runs - 1}, the same in every row); written by `needle-gym stack`. Targets: final "
            "|e| <= 0.03 mm with the paper's ultrasound, <= 0.05 mm with degraded ultrasound (noise-jump, "
            "outliers-dropouts, breathing, tissue-layers; u_max = 0.01 reported); RMSE <= 1.1x the best tuned "
            "baseline of the setting; k_hat within 5 % at 60 s in >= 90 % of curvature-unknown runs; NEES inside "
            "its band on nominal and paper-table3, <= 2n = 8 elsewhere. Best sweep row: the fewest failed runs, "
            "then the lowest final |e|, among the sweep's rows fed an estimate (each tuned or untuned as that "
            "row says).\n\n" + markdown_table(rows=table, columns=cols, headers=heads))
