"""The curvature-mismatch sweep (``needle-gym sweep-curvature``): every filter, offline and in the loop, at true
curvatures ``k' = r k`` for ``r = k'/k`` in :data:`RATIOS` (radius of curvature 305 ... 51 mm against the nominal
122 mm), plus the named scenarios of :data:`EXTRA_SCENARIOS`; and the recommended filter (:data:`RECOMMENDED`)
in the loop on every other scenario of :func:`needle_gym.list_scenarios` (the "never fails in the loop on any
scenario" claim of issue 10).

A study row is a small declarative record, :class:`Row`: the filter preset and its options, whether the filter
estimates the curvature (``estimate_curvature``), the controller and whether it gets the estimated curvature
(``curvature_feedback``: certainty-equivalence feedback linearisation). :func:`offline_cell` and
:func:`loop_cell` turn a row into the rollout calls of :mod:`needle_gym.studies.rollout`; the kwargs
``estimate_curvature`` / ``curvature_feedback`` are passed only when a row sets them. The filter and the
controller are always told the scenario's NOMINAL k; only the plant's true curvature is ``r k``.

Offline (the estimation study's protocol, :mod:`~needle_gym.studies.estimation_study`): the needle is driven by
FL on the true state, every filter runs on the same recorded measurements. In the loop: the row's controller
on the row's filter (plus FL on the true state). Per cell (the same seeds for every row of a variant): x error,
mean |gamma error| over the last 50 s (deg), mean |x error| from t = 30 s on (``x_err_after30``: the
noise-jump scenario's "after the jump"), NEES/NIS (:mod:`~needle_gym.studies.consistency`), failures; in
the loop also the final tracking error (mean |x - x_ref| over the last 10 s); for a filter with a curvature
estimate also the fraction of runs whose estimate is within 5 % of the true k' at t = 60 s. A "last s"
window longer than half a (shortened) episode is cut to its second half.
"""

from __future__ import annotations

import math
import os
import time

import numpy as np

from needle_gym.studies.closed_loop import closed_loop_cell
from needle_gym.studies.consistency import CONSISTENCY_KEYS, CONSISTENCY_NOTE
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout
from needle_gym.studies.executor import Cell, Executor, Job, resolve_executor, run_cells
from needle_gym.studies.rows import CONTROLLERS, STACK_ROW, Row, stack_row
from needle_gym.studies.store import CellStore, atomic_write, markdown_table, write_csv, write_run_record

__all__ = ["RATIOS", "EXTRA_SCENARIOS", "CONTROLLERS", "Row", "mismatch_scenario", "RECOMMENDED", "ORACLE",
           "ORACLE_CE", "ORACLE_BFL", "BFL", "CONSISTENT", "CONSISTENT_BFL", "CONSISTENT_OPTIONS",
           "offline_rows",
           "recommended_loop_rows", "loop_rows", "offline_cell", "loop_cell", "loop_metrics", "run_curvature_sweep"]

#: k'/k of the sweep (issue 10): radius of curvature 50-300 mm against the nominal 122 mm.
RATIOS = (0.4, 0.7, 1.0, 1.5, 2.4)
#: named scenarios swept as well (every row, offline and in the loop).
EXTRA_SCENARIOS = ("paper-table3", "nominal", "curvature-unknown", "noise-jump", "outliers-dropouts")
#: the recommended preset: in the loop on every scenario of :func:`needle_gym.list_scenarios` as well.
RECOMMENDED = "robust-ukf"
#: the loop rows of FL on the true state (the oracle of every loop row) and of FL on the true state fed the plant's
#: true k' (the oracle of the certainty-equivalence rows)
ORACLE = "oracle (true state) + FL"
ORACLE_CE = "oracle (true state, true k') + CE-FL"
ORACLE_BFL = "oracle (true state, true k') + CE-BFL"  # the same for the curvature-limit-aware FL (tuned gains)
#: the loop row of the recommended filter estimating k' under the certainty-equivalence curvature-limit-aware FL
BFL = f"{RECOMMENDED} +k' + CE-BFL"
#: the recommended filter's curvature state made consistent: all of Q x 0.01 (MODEL.md O17, chosen on validation
#: seeds by ``scripts/curvature_q_tradeoff.py``); its rows are ``"<RECOMMENDED> +k' Q x 0.01"`` offline and with
#: ``+ CE-BFL`` in the loop (with CE-FL it fails at k'/k = 0.4, O17)
CONSISTENT_OPTIONS = (("Q_scale", 0.01),)
CONSISTENT = f"{RECOMMENDED} +k' Q x 0.01"
CONSISTENT_BFL = f"{CONSISTENT} + CE-BFL"
FINAL_WINDOW = 10.0  # s: the final tracking error is the mean |x - x_ref| over the last 10 s
GAMMA_WINDOW = 50.0  # s: mean |gamma error| over the last 50 s
CURVATURE_CHECK = (60.0, 0.05)  # the curvature estimate within 5 % of k' at t = 60 s
AFTER_TIME = 30.0  # s: x error from t = 30 s on (noise-jump: the variance x25 from t = 30 s)
#: 2: the cells hold x_err_after30; 3: a filter that failed in the loop fails the run; 4: the predictive NIS
_SETTINGS_VERSION = 4


def mismatch_scenario(ratio: float, base: str = "paper-table3"):
    """``base`` with the true curvature ``k' = ratio * k`` at every step (the filter and the controller are
    still told k): ``uncertainty.Scaled(ratio)``."""
    from needle_gym.plant import curvature as uncertainty
    from needle_gym.plant.scenarios import get_scenario

    r = float(ratio)
    if not (math.isfinite(r) and r > 0):
        raise ValueError(f"ratio must be a finite k'/k > 0, got ratio={ratio!r}")
    model = uncertainty.Scaled(r)
    sc = get_scenario(base)
    return sc.with_(name=f"{base} k'/k={r:g}", description=f"{sc.description}; true curvature {r:g} x nominal",
                    curvature=model, assumed=tuple(dict.fromkeys(sc.assumed + ("curvature",))))


def offline_rows(filter_names, curvature: bool = True) -> list[Row]:
    """Each filter; with ``curvature`` also each filter estimating k', and the recommended filter (if among
    ``filter_names``) with its curvature state made consistent (:data:`CONSISTENT`)."""
    rows = [Row(f, f) for f in filter_names]
    if curvature:
        rows += [Row(f"{f} +k'", f, estimate_curvature=True) for f in filter_names]
        if RECOMMENDED in filter_names:
            rows.append(Row(CONSISTENT, RECOMMENDED, filter_options=CONSISTENT_OPTIONS, estimate_curvature=True))
    return rows


def loop_rows(filter_names, curvature: bool = True) -> list[Row]:
    """The recommended stack (:func:`~needle_gym.studies.rows.stack_row`, whatever ``filter_names``), FL on the
    true state, FL and the curvature-limit-aware FL on the true state fed the true k'
    (:data:`ORACLE_CE`, :data:`ORACLE_BFL`: what certainty equivalence would reach with perfect information), each
    filter + nominal-curvature FL; with ``curvature`` also each filter estimating k' with the nominal FL and with
    the certainty-equivalence FL (``CE-FL``), and the recommended filter (:data:`RECOMMENDED`, if among
    ``filter_names``) estimating k' with the certainty-equivalence
    curvature-limit-aware FL, with the default Q and with :data:`CONSISTENT`'s (``CE-BFL``:
    :class:`needle_gym.controllers.BoundedFeedbackLinearization` with the gains tuned for the row's scenario,
    :func:`~needle_gym.studies.tuning.setting_for_scenario`), which separates the filter's failures from FL's own
    at its curvature limit."""
    rows = [Row(ORACLE), Row(ORACLE_CE, curvature_feedback=True),
            Row(ORACLE_BFL, curvature_feedback=True, controller="bounded-fl"), stack_row()]
    rows += [Row(f"{f} + FL", f) for f in filter_names]
    if curvature:
        rows += [Row(f"{f} +k' + FL", f, estimate_curvature=True) for f in filter_names]
        rows += [Row(f"{f} +k' + CE-FL", f, estimate_curvature=True, curvature_feedback=True) for f in filter_names]
        if RECOMMENDED in filter_names:
            rows.append(Row(BFL, RECOMMENDED, estimate_curvature=True, curvature_feedback=True,
                            controller="bounded-fl"))
            rows.append(Row(CONSISTENT_BFL, RECOMMENDED, filter_options=CONSISTENT_OPTIONS,
                            estimate_curvature=True, curvature_feedback=True, controller="bounded-fl"))
    return rows


def recommended_loop_rows(name: str = RECOMMENDED) -> list[Row]:
    """The loop rows of the recommended filter alone (on the scenarios the full rows do not cover), with the
    recommended stack: FL on
    the true state (with the nominal and with the true k', the latter also under CE-BFL), the filter + FL, with
    k' + FL, with k' + CE-FL and with k' + CE-BFL (default Q and :data:`CONSISTENT`'s)."""
    return [r for r in loop_rows([name]) if r.filter in (None, name) or r.name == STACK_ROW]


def _priority(row: Row, mode: str) -> int:
    """Order of the cells: 0 the recommended filter, the UKF (its reference) and FL on the true state; 1 the
    ASVD-UKF (the paper's); 2 the other filters; 3 the other filters' curvature state with the nominal FL."""
    if row.filter in (None, RECOMMENDED, "ukf"):
        return 0
    if row.filter == "asvd-ukf":
        return 1
    return 3 if mode == "loop" and row.estimate_curvature and not row.curvature_feedback else 2


def _settings(scenario, mode: str, row: Row, n_runs: int, seed: int, max_time) -> dict:
    """The key of a cell in the :class:`~needle_gym.studies.store.CellStore`."""
    sc_key = scenario if isinstance(scenario, str) else repr(scenario)
    return dict(study="curvature-sweep", v=_SETTINGS_VERSION, scenario=sc_key, n_runs=n_runs, seed=seed,
                max_time=max_time, mode=mode, row=row.settings())


def _window(T1: int, dt: float, seconds: float) -> slice:
    """Steps of the last ``seconds`` (at most the second half of the steps 1..T)."""
    return slice(max(T1 - int(round(seconds / dt)), T1 // 2, 1), T1)


def _curvature_estimate(est: np.ndarray, ro, k_hat=None) -> np.ndarray | None:
    """``(R, T+1)`` estimated k' (1/mm): ``k_hat`` (the offline filter's), else ``ro.curvature_estimate`` if the
    rollout has it, else ``exp`` of the 4th state (log k') of a 4-dimensional estimate; None for a filter
    without a curvature state."""
    k = k_hat if k_hat is not None else getattr(ro, "curvature_estimate", None)
    if k is not None:
        return np.asarray(k)
    if est is not None and est.shape[-1] >= 4:
        return np.exp(est[..., 3])
    return None


def _after(T1: int, dt: float, t0: float) -> slice:
    """Steps with ``t >= t0`` (the second half of the steps 1..T in an episode not longer than ``t0``)."""
    k = int(round(t0 / dt))
    return slice(max(k if k < T1 else T1 // 2, 1), T1)


def _estimate_metrics(est, ro, failed, k_hat=None) -> tuple[dict, dict]:
    """Per-run gamma error (deg, last 50 s), x error from t = 30 s on and, with a curvature estimate, the
    5 %-at-60 s hit rate."""
    T1 = ro.state.shape[1]
    w = _window(T1, ro.dt, GAMMA_WINDOW)
    g = np.where(failed[:, None], 0.0, est[:, w, 2] - ro.state[:, w, 2])
    a = _after(T1, ro.dt, AFTER_TIME)
    x = np.where(failed[:, None], 0.0, est[:, a, 0] - ro.state[:, a, 0])
    per_run = {"gamma_abs_deg": np.degrees(np.mean(np.abs(g), axis=1)), "x_err_after30": np.mean(np.abs(x), axis=1)}
    out = {}
    k_hat = _curvature_estimate(est, ro, k_hat)
    if k_hat is not None:
        t_check, tol = CURVATURE_CHECK
        k = min(int(round(t_check / ro.dt)), T1 - 1)
        rel = np.abs(k_hat[:, k] / ro.curvature[:, k - 1] - 1.0)
        per_run["curvature_rel_err"] = np.where(failed, 0.0, rel)
        ok = ~failed
        out["curvature_within_5pct"] = float(np.mean(rel[ok] <= tol)) if ok.any() else math.nan
    return per_run, out


def offline_cell(ro, row: Row) -> dict:
    """One offline row on a recorded rollout: the estimation cell (x error, NEES/NIS) plus the gamma error and
    the curvature metrics."""
    def metrics(est, failed, k_hat):
        return _estimate_metrics(est, ro, failed, k_hat)

    return estimation_cell(ro, row.filter, row.options, metrics=metrics, **row.offline_kwargs())[0]


def loop_metrics(ro, failed):
    """The loop cells' per-run metrics of a rollout (``closed_loop_cell``'s ``metrics``): the final |x - x_ref|
    over the last 10 s and, with a filter in the loop, the estimation metrics of :func:`offline_cell`'s."""
    w = _window(ro.state.shape[1], ro.dt, FINAL_WINDOW)
    e = np.where(failed[:, None], 0.0, ro.state[:, w, 0] - ro.x_ref[:, w])
    per_run, extra = {"final_last10": np.mean(np.abs(e), axis=1)}, {}
    if ro.estimate is not None:
        more, extra = _estimate_metrics(ro.estimate, ro, failed)
        per_run.update(more)
    return per_run, extra


def loop_cell(row: Row, scenario, n_runs: int, seed: int, progress: bool = False, **env_kwargs) -> dict:
    """One row in the loop: :func:`~needle_gym.studies.closed_loop.closed_loop_cell` plus the final tracking
    error over the last 10 s, the gamma error and the curvature metrics. A CE-FL row also reports
    ``k_hat_invalid``: the runs whose k_hat was ever not a finite number > 0 (the FL got the nominal there)."""
    kw = row.rollout_kwargs()
    filt = kw.pop("filter")
    s, ro = closed_loop_cell(row.make_controller(scenario), scenario, filt, n_runs, seed, progress,
                             metrics=loop_metrics, **kw, **env_kwargs)
    if row.curvature_feedback and row.filter is not None:
        s["k_hat_invalid"] = int(ro.curvature_fallback.sum())
    return s


def _variants(ratios, scenarios, base):
    from needle_gym.plant.scenarios import list_scenarios

    missing = [s for s in scenarios if s not in list_scenarios()]
    if missing:
        raise ValueError(f"scenarios must be among {list_scenarios()}, got {missing}")
    return [(f"k'/k = {r:g}", mismatch_scenario(r, base)) for r in ratios] + [(s, s) for s in scenarios]


def run_curvature_sweep(out_dir: str = "results/curvature_sweep", *, n_runs: int = 200, seed: int = 0,
                        ratios=RATIOS, filter_names=None, scenarios=EXTRA_SCENARIOS, base: str = "paper-table3",
                        offline: bool = True, in_loop: bool = True, all_scenarios: bool = True,
                        resume: bool = True, progress: bool = False, max_time: float | None = None,
                        budget: float | None = None, executor: Executor | None = None,
                        ray_address: str | None = None, log=print) -> dict:
    """The sweep into ``out_dir``: ``sweep_offline.md/.csv`` and ``sweep_loop.md/.csv`` (one row per variant
    and row), ``run.json``. ``filter_names``: default every preset of :func:`needle_gym.filters.list_filters`.
    ``scenarios``: named scenarios (every row); ``all_scenarios``: also :func:`recommended_loop_rows` in the
    loop on every other scenario of :func:`needle_gym.list_scenarios` (when the recommended filter is among
    ``filter_names``). The cells run in the order of :func:`_priority` (the recommended filter's first); with
    ``budget`` (s) no new cell starts after that wall time: the rest is cut (listed in ``run.json``) and the
    tables hold the cells computed (cells already in the store are never cut). The cells run on ``executor``
    (:mod:`~needle_gym.studies.executor`; default in this process) or, with ``ray_address``, as Ray tasks on
    that cluster; the results are the same bit for bit."""
    from needle_gym import filters
    from needle_gym.plant.scenarios import list_scenarios

    t0 = time.perf_counter()
    names = list(filters.list_filters() if filter_names is None else filter_names)
    variants = _variants(ratios, scenarios, base)
    full = len(variants)
    if all_scenarios and in_loop and RECOMMENDED in names:
        variants += [(s, s) for s in list_scenarios() if s not in scenarios]
    store = CellStore(out_dir, resume=resume)
    cells = _sweep_cells(variants, full, names, offline, in_loop)
    order = sorted(range(len(cells)), key=lambda c: (_priority(cells[c][4], cells[c][3]), c))
    jobs = _sweep_jobs(cells, order, n_runs, seed, max_time)
    deadline = None if budget is None else t0 + budget
    ex, owned = resolve_executor(executor, ray_address)
    try:
        outcome = run_cells(store, jobs, ex, progress=progress, deadline=deadline)[0]
    finally:
        if owned:
            ex.close()
    results, cut = _sweep_results(cells, order, outcome, budget, log)
    files = []
    for mode, rows in results.items():
        if rows:
            atomic_write(os.path.join(out_dir, f"sweep_{mode}.md"), _markdown(mode, rows, n_runs, base))
            write_csv(os.path.join(out_dir, f"sweep_{mode}.csv"), rows)
            files += [f"sweep_{mode}.md", f"sweep_{mode}.csv"]
    meta = dict(n_runs=n_runs, seed=seed, ratios=list(ratios), filters=names, scenarios=list(scenarios),
                recommended_scenarios=[label for label, _ in variants[full:]], seconds=time.perf_counter() - t0,
                cells_computed=store.computed, cells_reused=store.reused, cut=cut, files=files)
    write_run_record(out_dir, **meta)
    return dict(meta, **results)


def _sweep_cells(variants, full: int, names, offline: bool, in_loop: bool) -> list[tuple]:
    """``(variant index, label, scenario, mode, row)`` of every cell, in table order: the offline rows on the
    first ``full`` variants, the loop rows on those and the recommended rows on the rest."""
    cells = []
    for i, (label, scenario) in enumerate(variants):
        if offline and i < full:
            cells += [(i, label, scenario, "offline", row) for row in offline_rows(names)]
        if in_loop:
            cells += [(i, label, scenario, "loop", row) for row in (loop_rows(names) if i < full
                                                                    else recommended_loop_rows())]
    return cells


def _sweep_jobs(cells, order, n_runs: int, seed: int, max_time) -> list[Cell]:
    """The store's cells in the order ``order``: an offline cell filters the variant's one oracle rollout."""
    env = {} if max_time is None else {"max_time": max_time}
    rollouts, jobs = {}, []
    for c in order:
        i, label, scenario, mode, row = cells[c]
        if mode == "offline":
            if i not in rollouts:
                rollouts[i] = Job(oracle_rollout, (scenario, n_runs, seed), env)
            jobs.append(Cell(_settings(scenario, mode, row, n_runs, seed, max_time), Job(offline_cell,
                                                                                        (rollouts[i], row))))
        else:
            jobs.append(Cell(_settings(scenario, mode, row, n_runs, seed, max_time),
                             Job(loop_cell, (row, scenario, n_runs, seed, False), env)))
    return jobs


def _sweep_results(cells, order, outcome, budget, log) -> tuple[dict, list[str]]:
    """``({"offline": rows, "loop": rows}, cut)`` in table order from the cells' outcomes (None: cut)."""
    done, cut = {}, []
    for c, s in zip(order, outcome):
        _, label, _, mode, row = cells[c]
        if s is None:
            cut.append(f"{mode} {label} {row.name}")
            continue
        done[c] = s
        if mode == "offline":
            log(f"  offline {label:16s} {row.name:18s} mean |x err| {s['mean_abs']:.4f} mm, "
                f"|gamma err| {s['gamma_abs_deg']:.2f} deg, NEES {s['nees_mean']:.3g}, failed {s['failed']}")
        else:
            log(f"  loop    {label:16s} {row.name:26s} final |e| {s['final_last10']:.4f} mm, "
                f"failed {s['failed']}/{s['runs']}")
    for x in cut:
        log(f"  cut (not computed within the budget of {budget:g} s): {x}")
    results = {"offline": [], "loop": []}
    for c, (_, label, _, mode, row) in enumerate(cells):
        if c in done:
            results[mode].append(dict(variant=label, row=row.name, **done[c]))
    return results, cut


def _markdown(mode: str, rows: list[dict], n_runs: int, base: str) -> str:
    if mode == "offline":
        cols = ["variant", "row", "mean_abs", "mean_abs_lo", "mean_abs_hi", "rmse", "gamma_abs_deg",
                "x_err_after30", "curvature_within_5pct", "failed", *CONSISTENCY_KEYS]
        heads = ["variant", "filter", "mean abs x err (mm)", "95% lo", "95% hi", "RMSE x (mm)",
                 "mean abs gamma err, last 50 s (deg)", "mean abs x err, t >= 30 s (mm)", "k_hat within 5 % at 60 s",
                 "failed runs",
                 "NEES", "NEES in 95% band", "NIS", "NIS in 95% band"]
        what = "every filter offline on the same trajectories (FL on the true state drives the needle)"
    else:
        cols = ["variant", "row", "final_last10", "final_last10_lo", "final_last10_hi", "track_rmse", "est_mean_abs",
                "gamma_abs_deg", "x_err_after30", "curvature_within_5pct", "failure_rate", "failed",
                "k_hat_invalid", *CONSISTENCY_KEYS]
        heads = ["variant", "row", "final abs err, last 10 s (mm)", "95% lo", "95% hi", "track RMSE (mm)",
                 "mean abs x err (mm)", "mean abs gamma err, last 50 s (deg)", "mean abs x err, t >= 30 s (mm)",
                 "k_hat within 5 % at 60 s", "failure rate", "failed runs", "CE-FL runs with an invalid k_hat", "NEES",
                 "NEES in 95% band", "NIS", "NIS in 95% band"]
        what = "each filter in the loop of feedback linearisation (CE-FL: given the estimated curvature)"
    return (f"### Curvature mismatch, {what}\n\n{n_runs} runs per cell, the same seeds in every row; {base} with "
            f"the true curvature k' = (k'/k) x nominal, filters and controller told the nominal. {CONSISTENCY_NOTE}"
            "\n\n" + markdown_table(rows, cols, heads))
