"""Joint tuning of the recommended stack (``needle-gym tune-stack``): one set of gains for every condition.

The conditions a user cannot tell apart are :data:`STACK_CELLS`: the nominal and the paper's scenario, the true
curvature at ``k'/k`` in :data:`~needle_gym.studies.sweeps.RATIOS`, curvature-unknown, the far starts
(wide-start, x0 = -5 / -6 mm) and the degraded ultrasound (noise-jump, outliers-dropouts, breathing,
tissue-layers), at the default ``u_max``. Every candidate runs on all of them, on the same validation seeds
(5000.., :func:`~needle_gym.studies.tuning.validation_seeds`: never a test seed), with the stack's filter
(:func:`needle_gym.stack.stack_env_kwargs`) feeding the controller.

Objective (to minimise), stated: the worst of

* each cell's final error (mean |x - x_ref| over the last 10 s) over its target (0.03 mm with the paper's
  ultrasound, 0.05 mm with degraded ultrasound);
* on each baseline setting with a tuned reference (paper-table3, wide-start, x0 = -5 / -6 mm,
  outliers-dropouts) the pooled tracking RMSE over 1.1x the best tuned model-based controller's validation RMSE
  (:data:`~needle_gym.studies.tuning.RECORD`, the same runs and metric);

plus one for every failed run (a run that left the safe region or whose filter failed): never failing outranks
precision. NEES is reported, not optimised (never failing outranks consistency).

Search: the grid :data:`GRID` (pole magnitude x ``rho`` x ``schedule`` x ``Q_scale``) on ``n_runs`` validation
seeds, then the :data:`REFINE` best on ``refine_runs`` seeds; the best of those is chosen (:func:`choose`: ties
broken by the mean of final error over target). Every candidate's
figures and the choice are written to :data:`needle_gym.stack.RECORD` and its Markdown table.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from needle_gym.stack import RECORD, stack_controller, stack_env_kwargs
from needle_gym.studies.store import atomic_write, markdown_table

__all__ = ["StackCell", "STACK_CELLS", "GRID", "REFINE", "stack_cells", "evaluate_candidate", "objective", "choose",
           "run_stack_tuning", "TABLE"]

TABLE = os.path.splitext(RECORD)[0] + ".md"
#: the grid of the search: triple-pole magnitude (1/s), rho, schedule exponent, Q_scale
GRID = {"pole": (0.13, 0.17, 0.21, 0.26), "rho": (0.7, 0.9), "schedule": (0.0, 0.5, 1.0), "Q_scale": (0.1, 1.0)}
#: candidates of the grid evaluated again on more seeds
REFINE = 4
#: final-error targets (mm): the paper's ultrasound, degraded ultrasound
TARGET_PAPER, TARGET_DEGRADED = 0.03, 0.05
#: the price of one gain set: the stack's RMSE may be this factor over the best tuned controller of a setting
RMSE_FACTOR = 1.1


@dataclass(frozen=True)
class StackCell:
    """A condition of the stack's tables: ``name``; ``scenario`` a scenario name, ``("ratio", r)`` (paper-table3
    at ``k' = r k``, :func:`~needle_gym.studies.sweeps.mismatch_scenario`) or ``("setting", name)`` (a baseline
    setting's scenario); the final-error ``target`` (mm; None: reported only); env kwargs (``u_max``); the
    baseline setting it is (or None)."""

    name: str
    scenario: object
    target: float | None
    env_kwargs: dict = field(default_factory=dict)
    setting: str | None = None

    def build(self):
        if isinstance(self.scenario, str):
            return self.scenario
        kind, arg = self.scenario
        if kind == "ratio":
            from needle_gym.studies.sweeps import mismatch_scenario

            return mismatch_scenario(arg)
        from needle_gym.studies.settings import get_setting

        return get_setting(arg).scenario()


def stack_cells() -> list[StackCell]:
    from needle_gym.studies.sweeps import RATIOS

    cells = [StackCell("nominal", "nominal", TARGET_PAPER),
             StackCell("paper-table3", "paper-table3", TARGET_PAPER, setting="paper-table3")]
    cells += [StackCell(f"k'/k = {r:g}", ("ratio", r), TARGET_PAPER) for r in RATIOS]
    cells += [StackCell("curvature-unknown", "curvature-unknown", TARGET_PAPER),
              StackCell("wide-start", "wide-start", TARGET_PAPER, setting="wide-start"),
              StackCell("x0 = -5 mm", ("setting", "x0 = -5 mm"), TARGET_PAPER, setting="x0 = -5 mm"),
              StackCell("x0 = -6 mm", ("setting", "x0 = -6 mm"), TARGET_PAPER, setting="x0 = -6 mm")]
    cells += [StackCell(s, s, TARGET_DEGRADED, setting=s if s == "outliers-dropouts" else None)
              for s in ("noise-jump", "outliers-dropouts", "breathing", "tissue-layers")]
    cells.append(StackCell("u_max = 0.01", "paper-table3", None, {"u_max": 0.01}, setting="u_max = 0.01"))
    return cells


STACK_CELLS = tuple(c.name for c in stack_cells())


def _pooled_rmse(ro) -> float:
    """``evaluate_controller``'s pooled tracking RMSE of a rollout: every period of every run, a run charged
    ``x_limit`` for the periods after it terminated."""
    e = ro.state[:, 1:, 0] - ro.x_ref[:, 1:]
    e = np.where(ro.alive[:, 1:], e, ro.config.x_limit)
    return float(math.sqrt(np.mean(e * e)))


def evaluate_candidate(gains: dict, cell: StackCell, n_runs: int, seed: int, filter_options: dict | None = None
                       ) -> dict:
    """The stack with ``gains`` on ``cell``: the sweep's loop metrics (final error over the last 10 s, failures,
    k_hat within 5 % at 60 s, NEES) and the pooled RMSE; ``filter_options`` added to the stack's (e.g. another
    ``log_kappa_q``: ``scripts/stack_nees_tradeoff.py``)."""
    from needle_gym.studies.closed_loop import closed_loop_cell
    from needle_gym.studies.sweeps import loop_metrics

    u_max = cell.env_kwargs.get("u_max", 0.5)
    kw = stack_env_kwargs(gains["Q_scale"], u_max)
    kw.pop("obs_mode")
    filt = kw.pop("filter")
    kw["filter_options"] = {**kw["filter_options"], **(filter_options or {})}
    if "max_time" in cell.env_kwargs:
        kw["max_time"] = cell.env_kwargs["max_time"]
    s, ro = closed_loop_cell(stack_controller(gains, u_max), cell.build(), filt, n_runs, seed,
                             metrics=loop_metrics, **kw)
    return dict(cell=cell.name, final=float(s["final_last10"]), failed=int(s["failed"]), rmse=_pooled_rmse(ro),
                k5=s.get("curvature_within_5pct"), nees=float(s["nees_mean"]))


def _references() -> dict:
    """Validation RMSE (mm) of the best tuned model-based controller per baseline setting (tuned FL or bounded FL)."""
    from needle_gym.studies.tuning import load_record

    rec = load_record()["settings"]
    return {n: min(e["fl"]["rmse_mm"], e["bounded"]["rmse_mm"]) for n, e in rec.items()}


def objective(results: list[dict], cells: list[StackCell], refs: dict) -> float:
    """The module docstring's objective of one candidate's per-cell ``results``."""
    by = {c.name: c for c in cells}
    terms = []
    for r in results:
        c = by[r["cell"]]
        if c.target is not None:
            terms.append(r["final"] / c.target)
            if c.setting in refs:
                terms.append(r["rmse"] / (RMSE_FACTOR * refs[c.setting]))
    return max(terms) + sum(r["failed"] for r in results if by[r["cell"]].target is not None)


def choose(entries: list[dict], cells: list[StackCell]) -> dict:
    """The entry of least objective; among equal objectives (a cell that no candidate can bring to its target
    sets the maximum for all: u_max = 0.01) the least mean of final error / target over the cells, then the first."""
    by = {c.name: c for c in cells}

    def mean_term(e):
        return float(np.mean([r["final"] / by[r["cell"]].target for r in e["cells"] if by[r["cell"]].target]))

    return min(entries, key=lambda e: (e["objective"], mean_term(e)))


def _run(args):
    gains, cell, n_runs, seed = args
    return evaluate_candidate(gains, cell, n_runs, seed)


def _evaluate_all(cands, cells, n_runs, seed, workers):
    jobs = [(g, c, n_runs, seed) for g in cands for c in cells]
    if workers > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers) as pool:
            out = list(pool.map(_run, jobs))
    else:
        out = [_run(j) for j in jobs]
    n = len(cells)
    return [out[i * n:(i + 1) * n] for i in range(len(cands))]


#: the grid at u_max = 0.01 rad/s (a rotation rate 50x slower needs slower poles)
GRID_SLOW = {"pole": (0.03, 0.045, 0.065, 0.09), "rho": (0.7, 0.9), "schedule": (0.0, 0.5), "Q_scale": (0.1, 1.0)}
#: the u_max (rad/s) the record holds a gain set for, with its grid
U_MAX_GRIDS = {0.5: GRID, 0.01: GRID_SLOW}


def _at_u_max(cells: list[StackCell], u_max: float) -> list[StackCell]:
    """The cells at ``u_max``: the env and the controller saturate there; the RMSE reference is the baseline
    setting of that ``u_max`` (at 0.01 rad/s: ``u_max = 0.01``, which is paper-table3's)."""
    from dataclasses import replace

    if u_max == 0.5:
        return cells
    return [replace(c, env_kwargs={**c.env_kwargs, "u_max": u_max},
                    setting="u_max = 0.01" if (u_max == 0.01 and c.name == "paper-table3") else None) for c in cells]


def run_stack_tuning(n_runs: int = 100, refine_runs: int = 300, *, u_max: float = 0.5, workers: int = 2,
                     record: str = RECORD, table: str = TABLE, max_time: float | None = None, log=print) -> dict:
    """The search of the module docstring at ``u_max`` (a key of :data:`U_MAX_GRIDS`); writes its gain set into
    ``record`` (the other sets are kept) and rewrites ``table``; returns the record. ``max_time`` (s) shortens the
    episodes (smoke runs; the record says so)."""
    from needle_gym.studies.store import git_commit
    from needle_gym.studies.tuning import validation_seeds

    if u_max not in U_MAX_GRIDS:
        raise ValueError(f"u_max must be one of {list(U_MAX_GRIDS)} (the gain sets tuned), got u_max={u_max!r}")

    for name, v in (("n_runs", n_runs), ("refine_runs", refine_runs), ("workers", workers)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {name}={v!r}")
    seeds = validation_seeds(max(n_runs, refine_runs, 2))
    t0 = time.perf_counter()
    cells = _at_u_max([c for c in stack_cells() if c.target is not None], u_max)
    if max_time is not None:
        from dataclasses import replace

        cells = [replace(c, env_kwargs={**c.env_kwargs, "max_time": max_time}) for c in cells]
    refs = _references()
    grid_spec = U_MAX_GRIDS[u_max]
    cands = [dict(zip(grid_spec, v)) for v in itertools.product(*grid_spec.values())]
    log(f"stack tuning: {len(cands)} candidates x {len(cells)} cells on validation seeds {seeds.start}..")
    grid = []
    for g, res in zip(cands, _evaluate_all(cands, cells, n_runs, seeds.start, workers)):
        grid.append(dict(gains=g, objective=objective(res, cells, refs), cells=res))
        log(f"  {g}: objective {grid[-1]['objective']:.4f}")
    best = sorted(grid, key=lambda e: e["objective"])[:REFINE]
    refined = []
    for e, res in zip(best, _evaluate_all([e["gains"] for e in best], cells, refine_runs, seeds.start, workers)):
        refined.append(dict(gains=e["gains"], objective=objective(res, cells, refs), cells=res))
        log(f"  refine {e['gains']}: objective {refined[-1]['objective']:.4f} on {refine_runs} runs")
    chosen = choose(refined, cells)
    entry = {"u_max": u_max,
             "objective": "max over cells of final error / target and of RMSE / (1.1 x best tuned controller's), "
                          "plus 1 per failed run (needle_gym.studies.stack_tuning)",
             "seeds": f"validation seeds {seeds.start}..: {n_runs} per cell for the grid, {refine_runs} to refine",
             "cells": [c.name for c in cells], "references_rmse_mm": refs, "grid": grid, "refined": refined,
             "chosen": chosen["gains"], "chosen_objective": chosen["objective"], "git_commit": git_commit(),
             "seconds": round(time.perf_counter() - t0, 1), "max_time": max_time}
    sets = [e for e in (_read(record).get("sets", []) if os.path.exists(record) else []) if e["u_max"] != u_max]
    rec = {"sets": sorted(sets + [entry], key=lambda e: -e["u_max"])}
    atomic_write(record, json.dumps(rec, indent=1) + "\n")
    atomic_write(table, stack_tuning_table(rec))
    return rec


def _read(path: str) -> dict:
    with open(path) as f:
        return json.load(f)


def stack_tuning_table(rec: dict) -> str:
    """The record's refined candidates as Markdown, per gain set: gains, objective and the per-cell final error
    and failures."""
    parts = []
    for entry in rec["sets"]:
        rows = []
        for e in sorted(entry["refined"], key=lambda e: e["objective"]):
            row = {**e["gains"], "objective": e["objective"]}
            row.update({c["cell"]: f"{c['final']:.4f}" + (f" ({c['failed']} failed)" if c["failed"] else "")
                        for c in e["cells"]})
            rows.append(row)
        g = entry["chosen"]
        parts.append(
            f"### u_max = {entry['u_max']:g} rad/s\n\nStack gains tuned jointly over every condition "
            f"(`needle-gym tune-stack`; {entry['seeds']}; objective: {entry['objective']}). Chosen: pole "
            f"-{g['pole']:g} x3 at the nominal curvature, rho {g['rho']:g}, schedule {g['schedule']:g}, Q_scale "
            f"{g['Q_scale']:g} (commit {entry['git_commit'][:12]}, {entry['seconds']:.0f} s). The refined candidates, "
            "final error over the last 10 s (mm) per cell:\n\n"
            + markdown_table(rows, ["pole", "rho", "schedule", "Q_scale", "objective", *entry["cells"]]))
    return "\n\n".join(parts)
