"""Reproduction of the paper's Tables 1-4 and Figs. 2-8 (``needle-gym reproduce``).

Each table row is a cell: one filter on one scenario, ``n_runs`` seeds, the same seeds for every cell. The
paper's printed values stand in adjacent columns. Its third column, "均方误差" (mean square error), cannot be
the mean square of the same errors (Table 1: 0.0017 < 0.0538^2 — MODEL.md C17), so we print both our RMSE and our
MSE beside it and say which it resembles in REPRODUCTION.md.
"""

from __future__ import annotations

import os
import time

from needle_gym.studies.consistency import CONSISTENCY_HEADS, CONSISTENCY_KEYS, CONSISTENCY_NOTE
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout
from needle_gym.studies.executor import Cell, CellsFailed, Executor, Job, JobFailed, resolve_executor, run_cells
from needle_gym.studies.figures import error_figure, estimate_figure, states_figure
from needle_gym.studies.store import CellStore, atomic_write, markdown_table, write_csv, write_run_record

__all__ = ["TABLES", "SENSITIVITY", "FIGURE_ESTIMATES", "run_paper_study"]

# (label, scenario, filter, paper (max, mean, "mean square error"))
TABLES = {
    "table1": ("UKF estimation errors under curvature deviations", [
        ("0%", "nominal", "ukf", (0.0617, 0.0538, 0.0017)),
        ("±2%", "paper-table1-2pct", "ukf", (0.1892, 0.1008, 0.0051)),
        ("±5%", "paper-table1-5pct", "ukf", (0.2245, 0.1242, 0.0207)),
    ]),
    "table2": ("UKF estimation errors under measurement-noise deviations", [
        ("0%", "nominal", "ukf", (0.1144, 0.0946, 0.0051)),
        ("±5%", "paper-table2-5pct", "ukf", (0.1697, 0.1422, 0.0125)),
        ("±10%", "paper-table2-10pct", "ukf", (0.2053, 0.1738, 0.0206)),
    ]),
    "table3": ("Estimation errors of three filters (curvature ±5 %, noise ±5 %)", [
        ("ASVD-UKF", "paper-table3", "asvd-ukf", (0.1582, 0.0576, 0.0017)),
        ("AUKF", "paper-table3", "aukf", (0.2300, 0.1199, 0.0087)),
        ("UKF", "paper-table3", "ukf", (0.3915, 0.3335, 0.0872)),
    ]),
    "table4": ("UKF and SVD-UKF without uncertainty", [
        ("UKF", "paper-table4", "ukf", (0.0647, 0.0548, 0.0017)),
        ("SVD-UKF", "paper-table4", "svd-ukf", (0.0376, 0.0268, 0.0005)),
    ]),
}

#: Sensitivity of Table 3's conclusion (mean error ASVD-UKF < AUKF < UKF) to what the paper leaves open:
#: (label, scenario override or None, filter options applied to all three filters). A scenario override may
#: also change what drives the needle (``"drive": "open-loop"``: u = 0 instead of feedback linearisation).
SENSITIVITY = [
    ("as in Table 3 (our defaults)", None, {}),
    ("needle driven open loop (u = 0), not by feedback linearisation", {"drive": "open-loop"}, {}),
    ("curvature: new value every step", {"curvature": ("PerStep", 5.0)}, {}),
    ("curvature: slow drift (OU, tau 20 s)", {"curvature": ("Drift", 5.0)}, {}),
    ("Q x 10", None, {"Q_scale": 10.0}),
    ("Q x 0.1", None, {"Q_scale": 0.1}),
    ("Q x 0.01", None, {"Q_scale": 0.01}),
    ("Q = 0 (no process noise: the paper never mentions Q)", None, {"Q_scale": 0.0}),
    ("P0 x 10", None, {"P0_scale": 10.0}),
    ("P0 x 0.1", None, {"P0_scale": 0.1}),
    ("initial estimate off by +1 mm in x", None, {"x0_offset": (1.0, 0.0, 0.0)}),
    ("rho: literal reading (1.22 in place of sqrt(n+lambda))", None, {"spread": "literal", "rho": 1.22}),
    ("adaptive factor: Yang's timing", None, {"timing": "yang"}),
    ("adaptive factor: the print's inflation (1/sqrt(alpha))", None, {"inflation": "paper"}),
    ("Sage-Husa b = 0.95", None, {"b": 0.95}),
    ("Sage-Husa b = 0.99", None, {"b": 0.99}),
]

_SETTINGS_VERSION = 3  # 2: the cells hold the consistency figures (NEES, NIS); 3: the predictive NIS
#: The paper's literal reading of eq. 25 (MODEL.md C6): rho = 1.22 in place of sqrt(n + lambda).
LITERAL_RHO = {"spread": "literal", "rho": 1.22}


def _scenario_variant(name: str, change):
    from needle_gym.plant import curvature as uncertainty
    from needle_gym.plant.scenarios import get_scenario

    sc = get_scenario(name)
    if not change or "curvature" not in change:
        return sc
    kind, pct = change["curvature"]
    model = uncertainty.Drift(pct, tau=20.0) if kind == "Drift" else getattr(uncertainty, kind)(pct)
    return sc.with_(name=f"{name}+{kind}", curvature=model)


def _applicable(filter_name: str, options: dict) -> dict:
    """Options that a preset understands (adaptive options only for the adaptive SVD-UKF, b for Sage-Husa)."""
    out = dict(options)
    if filter_name != "asvd-ukf":
        out.pop("timing", None)
        out.pop("inflation", None)
    if filter_name == "ukf":
        out.pop("b", None)
    return out


def run_paper_study(out_dir: str = "results/paper", *, n_runs: int = 1000, seed: int = 0, sweep_runs: int = 300,
                    resume: bool = True, progress: bool = False, figures: bool = True, max_time: float | None = None,
                    executor: Executor | None = None, ray_address: str | None = None, log=print) -> dict:
    """Tables 1-4 (Markdown + CSV), Figs. 2-8 (PNG) and the sensitivity sweep into ``out_dir``.

    ``max_time`` shortens the episodes (None: the scenarios' 100 s; tests use a second or two). The cells run on
    ``executor`` (:mod:`~needle_gym.studies.executor`; default in this process) or, with ``ray_address``, as
    Ray tasks on that cluster; the tables and figures are the same bit for bit. ``progress``: a bar counting
    finished cells."""
    ex, owned = resolve_executor(executor, ray_address)
    try:
        return _paper_study(out_dir, n_runs, seed, sweep_runs, resume, progress, figures, max_time, ex, log)
    finally:
        if owned:
            ex.close()


def _summary(ro, runs: int, filt: str, options, keep_estimate: bool = False):
    """A cell: :func:`estimation_cell` of ``filt`` on the first ``runs`` runs of ``ro``; with ``keep_estimate``
    also the estimate (for the figures)."""
    summary, est = estimation_cell(ro.head(runs), filt, options)
    return (summary, est) if keep_estimate else summary


def _estimate(ro, runs: int, filt: str):
    """The estimate alone (a figure's, of a cell taken from the store)."""
    return estimation_cell(ro.head(runs), filt)[1]


def _paper_study(out_dir, n_runs, seed, sweep_runs, resume, progress, figures, max_time, ex, log) -> dict:
    t_start = time.perf_counter()
    store = CellStore(out_dir, resume=resume)
    rollout_job = _RolloutJobs(max(n_runs, sweep_runs), seed, max_time)
    cells, rows_def, n_table = _paper_cells(rollout_job, n_runs, seed, sweep_runs, figures, max_time)
    results, aux = run_cells(store, cells, ex, progress=progress)

    estimates = {key: a for c, a in zip(cells, aux) if c.split and a is not None
                 for key in [(c.settings["scenario"], c.settings["filter"])]}
    all_rows, tables_md = _write_tables(out_dir, rows_def, results, n_runs, sweep_runs, log)
    sweep = _sensitivity(results[n_table:], log)
    atomic_write(os.path.join(out_dir, "sensitivity.md"), _sweep_markdown(sweep, sweep_runs))
    write_csv(os.path.join(out_dir, "sensitivity.csv"), sweep)

    figs = []
    if figures:
        missing = sorted(FIGURE_ESTIMATES - set(estimates))
        jobs = [Job(_estimate, (rollout_job(sc), n_runs, f)) for sc, f in missing]
        for key, est in zip(missing, ex.run(jobs)):
            if isinstance(est, JobFailed):
                raise CellsFailed([(dict(figure_estimate=key, n_runs=n_runs, seed=seed), est.error)])
            estimates[key] = est
        figs = _figures(out_dir, lambda sc: ex.get(rollout_job(sc)).head(n_runs), estimates)
    elapsed = time.perf_counter() - t_start
    meta = dict(n_runs=n_runs, seed=seed, sweep_runs=sweep_runs, seconds=elapsed, cells_computed=store.computed,
                cells_reused=store.reused, figures=[os.path.basename(f) for f in figs])
    write_run_record(out_dir, **meta)
    return dict(meta, tables=tables_md, rows=all_rows, sweep=sweep, figure_paths=figs)


class _RolloutJobs:
    """``jobs(scenario, drive="fl")``: the one job of runs 0..most-1 of the scenario under ``drive``; the cells
    of that scenario and drive take heads of it."""

    def __init__(self, most: int, seed: int, max_time):
        self.most, self.seed, self.max_time, self.jobs = most, seed, max_time, {}

    def __call__(self, scenario, drive: str = "fl") -> Job:
        key = (scenario if isinstance(scenario, str) else scenario.name, drive)
        if key not in self.jobs:
            self.jobs[key] = Job(oracle_rollout, (scenario, self.most, self.seed),
                                 dict(drive=drive, max_time=self.max_time))
        return self.jobs[key]


def _paper_cells(rollout_job, n_runs, seed, sweep_runs, figures, max_time):
    """``(cells, rows_def, n_table)``: two cells per table row (the paper's reading and the literal rho, C6) and
    the sensitivity sweep's cells after the first ``n_table``."""
    cells, rows_def, keep = [], [], set()
    for table, (_, rows) in TABLES.items():
        for label, scenario, filt, paper in rows:
            settings = dict(study="paper", v=_SETTINGS_VERSION, table=table, row=label, scenario=scenario,
                            filter=filt, n_runs=n_runs, seed=seed, max_time=max_time)
            split = figures and (scenario, filt) in FIGURE_ESTIMATES and (scenario, filt) not in keep
            if split:
                keep.add((scenario, filt))
            cells.append(Cell(settings, Job(_summary, (rollout_job(scenario), n_runs, filt, None, split)), split))
            cells.append(Cell(dict(settings, n_runs=sweep_runs, options=LITERAL_RHO),
                              Job(_summary, (rollout_job(scenario), sweep_runs, filt, LITERAL_RHO))))
            rows_def.append((table, label, scenario, filt, paper))
    n_table = len(cells)
    for label, change, options in SENSITIVITY:
        scenario = _scenario_variant("paper-table3", change)
        drive = (change or {}).get("drive", "fl")
        for filt in ("asvd-ukf", "aukf", "ukf"):
            opts = _applicable(filt, options)
            settings = dict(study="paper-sweep", v=_SETTINGS_VERSION, variant=label, filter=filt, options=opts,
                            scenario=repr(scenario), drive=drive, n_runs=sweep_runs, seed=seed, max_time=max_time)
            cells.append(Cell(settings, Job(_summary, (rollout_job(scenario, drive), sweep_runs, filt, opts))))
    return cells, rows_def, n_table


def _write_tables(out_dir, rows_def, results, n_runs, sweep_runs, log):
    """Tables 1-4 (Markdown each, one CSV) from the table cells' results; ``(rows, {table: markdown})``."""
    all_rows, tables_md, by_table = [], {}, {}
    for k, (table, label, scenario, filt, paper) in enumerate(rows_def):
        s, lit = results[2 * k], results[2 * k + 1]
        row = dict(table=table, row=label, scenario=scenario, filter=filt,
                   **{key: v for key, v in s.items() if key not in CONSISTENCY_KEYS},
                   literal_max=lit["max"], literal_mean_abs=lit["mean_abs"], literal_mse=lit["mse"],
                   paper_max=paper[0], paper_mean=paper[1], paper_msq=paper[2],
                   **{key: s[key] for key in CONSISTENCY_KEYS})
        by_table.setdefault(table, []).append(row)
        all_rows.append(row)
        log(f"  {table} {label:9s} {filt:9s} mean |e| = {s['mean_abs']:.4f} mm "
            f"[{s['mean_abs_lo']:.4f}, {s['mean_abs_hi']:.4f}] (paper {paper[1]})")
    for table, (title, _) in TABLES.items():
        md = tables_md[table] = _table_markdown(title, by_table[table], n_runs, sweep_runs)
        atomic_write(os.path.join(out_dir, f"{table}.md"), md)
    write_csv(os.path.join(out_dir, "tables.csv"), all_rows)
    return all_rows, tables_md


def _table_markdown(title: str, rows: list[dict], n_runs: int, sweep_runs: int) -> str:
    cols = ["row", "max", "mean_abs", "mean_abs_lo", "mean_abs_hi", "rmse", "mse", "failed", "literal_max",
            "literal_mean_abs", "paper_max", "paper_mean", "paper_msq", *CONSISTENCY_KEYS]
    heads = ["", "max (mm)", "mean abs (mm)", "95% lo", "95% hi", "RMSE (mm)", "MSE (mm²)", "failed runs",
             "max, ρ literal", "mean abs, ρ literal", "paper max", "paper mean", "paper 均方误差", *CONSISTENCY_HEADS]
    return (f"### {title}\n\n{n_runs} runs per row; per-run metrics of the x-estimation error over steps 1..T, "
            f"averaged over runs (95 % t-interval of the mean absolute error). 'ρ literal': the same filter with "
            f"the paper's literal eq. 25 (ρ = 1.22 in place of sqrt(n+λ)), first {sweep_runs} runs. "
            + CONSISTENCY_NOTE + "\n\n" + markdown_table(rows, cols, heads))


def _sensitivity(results: list[dict], log) -> list[dict]:
    """The sweep's rows from its cells' results (:data:`SENSITIVITY` x ASVD-UKF, AUKF, UKF, in that order)."""
    out = []
    for k, (label, _, _) in enumerate(SENSITIVITY):
        means = dict(zip(("asvd-ukf", "aukf", "ukf"), results[3 * k:3 * k + 3]))
        order = means["asvd-ukf"]["mean_abs"] < means["aukf"]["mean_abs"] < means["ukf"]["mean_abs"]
        row = dict(variant=label, **{f"{f}_mean_abs": means[f]["mean_abs"] for f in means},
                   **{f"{f}_failed": means[f]["failed"] for f in means}, paper_order_holds=order,
                   **{f"{f}_{k}": means[f][k] for f in means for k in CONSISTENCY_KEYS})
        out.append(row)
        log(f"  sweep {label:55s} " + " ".join(f"{f}={means[f]['mean_abs']:.4f}" for f in means)
            + f"  order holds: {order}")
    return out


def _sweep_markdown(rows, runs) -> str:
    cols = ["variant", "asvd-ukf_mean_abs", "aukf_mean_abs", "ukf_mean_abs", "paper_order_holds"]
    heads = ["variant", "ASVD-UKF mean abs (mm)", "AUKF", "UKF", "ASVD-UKF < AUKF < UKF"]
    for f, name in (("asvd-ukf", "ASVD-UKF"), ("aukf", "AUKF"), ("ukf", "UKF")):
        cols += [f"{f}_nees_mean", f"{f}_nees_in_band"]
        heads += [f"{name} NEES", f"{name} NEES in band"]
    return (f"### Sensitivity of Table 3 to what the paper leaves open\n\n{runs} runs per cell, paper-table3 "
            "unless the variant changes it. " + CONSISTENCY_NOTE + " NIS: sensitivity.csv.\n\n"
            + markdown_table(rows, cols, heads))


#: the (scenario, filter) estimates that Figs. 2-8 draw (:func:`_figures`)
FIGURE_ESTIMATES = frozenset({("nominal", "ukf"), ("paper-table1-2pct", "ukf"), ("paper-table2-5pct", "ukf"),
                              ("paper-table2-10pct", "ukf"), ("paper-table3", "ukf"), ("paper-table3", "aukf"),
                              ("paper-table3", "asvd-ukf"), ("paper-table4", "ukf"), ("paper-table4", "svd-ukf")})


def _figures(out_dir, get_rollout, estimates) -> list[str]:
    """Figs. 2-8 from the rollouts (``get_rollout(scenario)``: its first n_runs runs) and ``estimates``
    (:data:`FIGURE_ESTIMATES`)."""
    def est(scenario, filt):
        return estimates[(scenario, filt)]

    figs = []
    p = lambda name: os.path.join(out_dir, name)  # noqa: E731
    t = get_rollout("nominal").t
    truth = lambda sc: get_rollout(sc).state[:, :, 0]  # noqa: E731
    def pair(sc, filt):
        return est(sc, filt)[:, :, 0], truth(sc)

    # Fig. 2: UKF with and without +/-2 % curvature deviation; Fig. 3: with noise-statistics deviations
    figs.append(estimate_figure(p("fig2_ukf_curvature.png"), t,
                                {"UKF, 0 %": pair("nominal", "ukf"), "UKF, ±2 %": pair("paper-table1-2pct", "ukf")},
                                "Fig. 2: UKF, curvature deviation"))
    figs.append(estimate_figure(p("fig3_ukf_noise.png"), t,
                                {"UKF, 0 %": pair("nominal", "ukf"), "UKF, ±5 %": pair("paper-table2-5pct", "ukf"),
                                 "UKF, ±10 %": pair("paper-table2-10pct", "ukf")},
                                "Fig. 3: UKF, noise-statistics deviation"))
    ro3 = get_rollout("paper-table3")
    for num, filt, name in [(4, "ukf", "UKF"), (5, "aukf", "AUKF"), (6, "asvd-ukf", "ASVD-UKF")]:
        figs.append(states_figure(p(f"fig{num}_{filt}_states.png"), t, ro3.state, est("paper-table3", filt),
                                  f"Fig. {num}: {name} on paper-table3 (curvature ±5 %, noise ±5 %)"))
    figs.append(error_figure(p("fig7_errors.png"), t,
                             {n: est("paper-table3", f)[:, :, 0] - ro3.state[:, :, 0]
                              for n, f in [("UKF", "ukf"), ("AUKF", "aukf"), ("ASVD-UKF", "asvd-ukf")]},
                             "Fig. 7: estimation errors of three filters"))
    figs.append(estimate_figure(p("fig8_ukf_svdukf.png"), t,
                                {"UKF": pair("paper-table4", "ukf"), "SVD-UKF": pair("paper-table4", "svd-ukf")},
                                "Fig. 8: UKF and SVD-UKF without uncertainty"))
    return figs
