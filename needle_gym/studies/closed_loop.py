"""Estimation and tracking together (``needle-gym closed-loop``): each estimator feeds the controller.

Rows: true-state feedback (the oracle) and each filter preset in the loop of the feedback-linearising
controller, the tuned FL and the tuned curvature-limit-aware FL on the ASVD-UKF (:data:`TUNED_ROWS`; gains of the
comparison setting that is the scenario, else paper-table3's), the recommended stack (``"recommended"``,
:func:`needle_gym.recommended`: one gain set for every scenario), plus any extra rows (e.g. trained policies);
columns: x-estimation error, tracking error, effort
and failure rate; one table per scenario. Every row of a scenario runs on the same seeds.
"""

from __future__ import annotations

import os
import time

import numpy as np

from needle_gym.studies.consistency import CONSISTENCY_HEADS, CONSISTENCY_KEYS, CONSISTENCY_NOTE, consistency_summary
from needle_gym.studies.executor import Cell, CellsFailed, Executor, Job, JobFailed, resolve_executor, run_cells
from needle_gym.studies.figures import consistency_figure, path_3d_figure, tracking_vs_depth_figure
from needle_gym.studies.metrics import per_run_errors, settling_time, summarize_runs
from needle_gym.studies.rollout import rollout
from needle_gym.studies.rows import STACK_ROW, stack_row
from needle_gym.studies.rows import Row as _Row
from needle_gym.studies.store import CellStore, atomic_write, markdown_table, write_csv, write_run_record

__all__ = ["SCENARIOS", "FILTER_ROWS", "TUNED_ROWS", "CURVATURE_ROWS", "curvature_rows", "run_closed_loop_study",
           "closed_loop_cell"]

SCENARIOS = ("paper-table3", "wide-start", "breathing", "tissue-layers", "outliers-dropouts")
FILTER_ROWS = ("ukf", "svd-ukf", "aukf", "asvd-ukf", "ekf")
#: filters that also get a certainty-equivalence row (the filter estimates k', FL uses it), where the preset
#: exists.
CURVATURE_ROWS = ("ukf", "robust-ukf")
#: the tuned model-based baselines in the loop of the ASVD-UKF (:mod:`needle_gym.studies.tuning`): on a scenario
#: that is a comparison setting (paper-table3, wide-start, outliers-dropouts) the gains tuned for it, on the others
#: (breathing, tissue-layers) paper-table3's
TUNED_ROWS = {name: _Row(name, "asvd-ukf", controller=kind)
              for name, kind in (("asvd-ukf + tuned FL", "tuned-fl"), ("asvd-ukf + bounded FL", "bounded-fl"),
                                 ("asvd-ukf + MPC", "mpc"))}
CONSISTENCY_SCENARIO = "paper-table3"  # the scenario of consistency.png
SETTLE_BAND = 0.2  # mm: |x - x_ref| band of the settling time
#: 2: the cells hold the consistency figures (NEES, NIS); 3: a filter that failed fails the run; 4: the predictive NIS
_SETTINGS_VERSION = 4


def closed_loop_cell(controller, scenario, filt, n_runs, seed, progress=False, *, metrics=None, **env_kwargs):
    """Summary of one row on one scenario, and its rollout. ``metrics(ro, failed) -> (per_run, extra)`` adds
    per-run metrics (summarised like the others) and plain values."""
    ro = rollout(controller, scenario=scenario, n_runs=n_runs, seed=seed, filter=filt, progress=progress,
                 **env_kwargs)
    diverged = _diverged(ro)
    failed = ro.terminated | diverged
    track = np.where(failed[:, None], 0.0, ro.state[:, 1:, 0] - ro.x_ref[:, 1:])
    tr = per_run_errors(track)
    per_run = {
        "track_rmse": tr["rmse"],
        "track_final": np.abs(track[:, -1]),
        "settling_time": settling_time(track, ro.dt, SETTLE_BAND),
        "effort_rms": np.sqrt(np.mean(ro.u**2, axis=1)),
    }
    if ro.estimate is not None:
        est_err = np.where(failed[:, None], 0.0, ro.estimate[:, 1:, 0] - ro.state[:, 1:, 0])
        e = per_run_errors(est_err)
        per_run["est_rmse"], per_run["est_mean_abs"] = e["rmse"], e["mean_abs"]
    extra = {}
    if metrics is not None:
        more, extra = metrics(ro, failed)
        per_run.update(more)
    summary = summarize_runs(per_run, failed)
    summary.update(extra)
    summary["terminated"] = int(ro.terminated.sum())
    summary["diverged"] = int(diverged.sum())
    if ro.nees is not None:
        summary.update(consistency_summary(ro.nees, ro.nis, dim_x=ro.nees_dof, dim_z=ro.nis_dof, ok=~failed,
                                           dt=ro.dt))
    return summary, ro


def curvature_rows() -> dict:
    """``{name: Row}`` of the certainty-equivalence rows the study adds."""
    from needle_gym import filters
    from needle_gym.studies.rows import Row

    return {f"{f} +k' + CE-FL": Row(f"{f} +k' + CE-FL", f, estimate_curvature=True, curvature_feedback=True)
            for f in CURVATURE_ROWS if f in filters.list_filters()}


def _row_def(row, scenario=None) -> tuple:
    """A :class:`~needle_gym.studies.rows.Row` as ``(controller, filter, rollout kwargs)`` on ``scenario`` (the
    tuned rows take that scenario's gains); tuples pass."""
    from needle_gym.studies.rows import Row

    if not isinstance(row, Row):
        return row
    kw = row.rollout_kwargs()
    return row.make_controller(scenario), kw.pop("filter"), kw


def _diverged(ro) -> np.ndarray:
    """``(R,)``: the in-loop filter failed (``Rollout.filter_failed``: a row it marked diverged, an estimate that
    is not finite, an invalid ``k_hat``); all False for true-state feedback."""
    if ro.filter_failed is None:
        return np.zeros(ro.state.shape[0], dtype=bool)
    return ro.filter_failed


def _cell_job(ctrl, scenario, filt, n_runs, seed, kw, figures):
    """A cell: the summary of :func:`closed_loop_cell`; with ``figures`` also :func:`_figure_data` of its rollout."""
    s, ro = closed_loop_cell(ctrl, scenario, filt, n_runs, seed, False, **kw)
    return (s, _figure_data(ro)) if figures else s


def _figure_job(ctrl, scenario, filt, n_runs, seed, kw):
    """The figures' data of a cell taken from the store (its rollout run again)."""
    return _figure_data(closed_loop_cell(ctrl, scenario, filt, n_runs, seed, False, **kw)[1])


def _figure_data(ro) -> dict:
    """What the figures draw of a row's rollout: the RMS tracking error against depth, run 0's path, the NEES."""
    ok = ~(ro.terminated | _diverged(ro))  # the runs the tables keep
    e = ro.state[ok, :, 0] - ro.x_ref[ok, :]
    nees = None if ro.nees is None else (ro.nees[ok], ro.nees_dof)
    return dict(curve=(ro.depth[ok].mean(axis=0), np.sqrt(np.mean(e**2, axis=0))),
                path=(ro.state[0, :, 0], ro.lateral[0], ro.depth[0]), nees=nees, t=ro.t)


def run_closed_loop_study(out_dir: str = "results/closed_loop", *, n_runs: int = 200, seed: int = 0,
                          scenarios=SCENARIOS, extra_rows: dict | None = None, resume: bool = True,
                          progress: bool = False, figures: bool = True, max_time: float | None = None,
                          executor: Executor | None = None, ray_address: str | None = None, log=print) -> dict:
    """All rows x scenarios into ``out_dir`` (``closed_loop.md``, ``closed_loop.csv``, figures).

    ``extra_rows``: ``{name: (controller, filter or None, env_kwargs)}`` or ``{name: Row}``
    (:class:`~needle_gym.studies.rows.Row`) added after the built-in rows (true-state FL, each of
    :data:`FILTER_ROWS` + FL, :func:`curvature_rows`, :data:`TUNED_ROWS`). The cells run on ``executor``
    (:mod:`~needle_gym.studies.executor`; default in this process) or, with ``ray_address``, as Ray tasks on that
    cluster (a controller must then pickle); the results are the same bit for bit. ``progress``: a bar counting
    finished cells.
    """
    ex, owned = resolve_executor(executor, ray_address)
    try:
        return _closed_loop_study(out_dir, n_runs, seed, scenarios, extra_rows, resume, progress, figures,
                                  max_time, ex, log)
    finally:
        if owned:
            ex.close()


def _closed_loop_study(out_dir, n_runs, seed, scenarios, extra_rows, resume, progress, figures, max_time, ex,
                       log) -> dict:
    from needle_gym.controllers import FeedbackLinearization

    t0 = time.perf_counter()
    store = CellStore(out_dir, resume=resume)
    rows_def = {"oracle (true state) + FL": (FeedbackLinearization(), None, {})}
    for f in FILTER_ROWS:
        rows_def[f"{f} + FL"] = (FeedbackLinearization(), f, {})
    rows_def.update(curvature_rows())
    rows_def.update(TUNED_ROWS)
    rows_def[STACK_ROW] = stack_row()
    rows_def.update(extra_rows or {})
    cells, args = [], []
    for scenario in scenarios:
        for name, row in rows_def.items():
            ctrl, filt, kw = _row_def(row, scenario)
            kw = dict(kw, max_time=max_time) if max_time is not None else kw
            settings = dict(study="closed-loop", v=_SETTINGS_VERSION, scenario=scenario, row=name, filter=filt,
                            controller=repr(ctrl), env=kw, n_runs=n_runs, seed=seed)
            args.append((ctrl, scenario, filt, n_runs, seed, kw))
            cells.append(Cell(settings, Job(_cell_job, (*args[-1], figures)), split=figures))
    results, figdata = run_cells(store, cells, ex, progress=progress)
    if figures:
        missing = [i for i, d in enumerate(figdata) if d is None]
        for i, d in zip(missing, ex.run([Job(_figure_job, args[i]) for i in missing])):
            if isinstance(d, JobFailed):
                raise CellsFailed([(dict(cells[i].settings, figure_data=True), d.error)])
            figdata[i] = d
    all_rows, md = [], []
    for j, scenario in enumerate(scenarios):
        table, part = [], range(j * len(rows_def), (j + 1) * len(rows_def))
        for name, i in zip(rows_def, part):
            s = results[i]
            row = dict(scenario=scenario, row=name, **s)
            table.append(row)
            all_rows.append(row)
            log(f"  {scenario:18s} {name:28s} track RMSE {s['track_rmse']:.4f} mm, "
                f"est RMSE {s.get('est_rmse', float('nan')):.4f} mm, failed {s['failed']}/{s['runs']}")
        md.append(_markdown(scenario, table, n_runs))
        if figures:
            _scenario_figures(out_dir, scenario, scenario == scenarios[0],
                              {name: figdata[i] for name, i in zip(rows_def, part)})
    atomic_write(os.path.join(out_dir, "closed_loop.md"), "\n".join(md))
    write_csv(os.path.join(out_dir, "closed_loop.csv"), all_rows)
    meta = dict(n_runs=n_runs, seed=seed, seconds=time.perf_counter() - t0, cells_computed=store.computed,
                cells_reused=store.reused)
    write_run_record(out_dir, **meta)
    return dict(markdown="\n".join(md), rows=all_rows, **meta)


def _scenario_figures(out_dir, scenario, first: bool, data: dict) -> None:
    """The tracking-vs-depth figure of ``scenario``, the 3-D paths (the ``first`` scenario) and the NEES
    (:data:`CONSISTENCY_SCENARIO`), from ``{row: _figure_data(...)}``."""
    grid = next(iter(data.values()))["curve"][0]
    tracking_vs_depth_figure(os.path.join(out_dir, f"tracking_vs_depth_{scenario}.png"), grid,
                             {k: v["curve"][1] for k, v in data.items()}, f"tracking error, {scenario}")
    if first:
        path_3d_figure(os.path.join(out_dir, "needle_path_3d.png"),
                       {k: v["path"] for k, v in data.items() if k.startswith(("oracle", "asvd", "ukf "))},
                       f"needle path, run 0, {scenario}")
    nees = {k: v["nees"] for k, v in data.items() if v["nees"] is not None}
    if scenario == CONSISTENCY_SCENARIO and nees:
        consistency_figure(os.path.join(out_dir, "consistency.png"), list(data.values())[-1]["t"], nees,
                           f"NEES of the filters in the loop of FL, {scenario}")


def _markdown(scenario, rows, n_runs) -> str:
    cols = ["row", "est_rmse", "track_rmse", "track_rmse_lo", "track_rmse_hi", "track_final", "settling_time_median",
            "effort_rms", "failure_rate", *CONSISTENCY_KEYS]
    heads = ["row", "est. RMSE x (mm)", "track RMSE (mm)", "95% lo", "95% hi", "final |e| (mm)",
             f"settling (s, median, {SETTLE_BAND} mm)", "effort RMS u (rad/s)", "failure rate", *CONSISTENCY_HEADS]
    return f"### {scenario} ({n_runs} runs per row)\n\n{CONSISTENCY_NOTE}\n\n" + markdown_table(rows, cols, heads)
