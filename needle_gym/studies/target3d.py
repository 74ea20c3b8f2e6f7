"""The 3-D targeting study (``needle-gym target3d``): each controller on each 3-D scenario and curvature ratio.

Every cell runs ``n_runs`` episodes of :class:`~needle_gym.target3d.vector.NeedleTarget3DVectorEnv` on test seeds
``seed .. seed + n_runs - 1`` (run i: seed + i, the same for every row), each to its end, and records success (the
tip crosses the target's depth inside the target sphere), obstacle hits, leaving the workspace, the targeting error
(the crossing point's distance from the target's centre), the path length, the estimation error of the tip position
(mean over the run's periods) and the controller's wall time per decision (the batch's call time over its envs: an
amortised figure, a batch of one costs more). Rows (:data:`ROWS`): the straight insertion (no steering: how often
the straight path hits), the aim-and-spin law aimed at the target (obstacle-blind: the naive path), the law with the
arc planner (:class:`~needle_gym.controllers.aim_and_spin.ArcPlanner`, replanning every 1 s from the estimate), the
same with the curvature state in the filter (its ``k_hat`` feeds the law and the planner), the planner on the true
state (an oracle), and model-predictive control with the obstacles as constraints
(:class:`~needle_gym.controllers.mpc3d.TargetMPC`, IPOPT, the curvature state's ``k_hat``; on three scenarios,
:data:`ROW_SCENARIOS`: 1-2 s of IPOPT per run), and the law following an RRT over duty-cycled arcs
(:class:`~needle_gym.controllers.rrt3d.RRTPlanner`, Patil et al. 2014, replanned every 2 s from the estimate with the
curvature state's ``k_hat``). The law's, the arc planner's, the RRT's and the MPC's settings are their defaults,
tuned on validation seeds by :mod:`needle_gym.studies.target3d_tuning`, never on test seeds. Curvature
ratios: each scenario's own model (``model``), and on ``obstacles`` a fixed ratio ``k'/k``
(:class:`~needle_gym.plant.curvature.Scaled`) the controllers are not told. Results: ``target3d.md`` / ``.csv``,
figures ``target3d_paths.png`` and ``target3d_mismatch.png``.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass

import numpy as np

from needle_gym.seeds import TEST_SEEDS
from needle_gym.studies.executor import Cell, CellsFailed, Executor, Job, JobFailed, resolve_executor, run_cells
from needle_gym.studies.store import (
    CellStore,
    atomic_write,
    markdown_table,
    provenance,
    write_csv,
    write_run_record,
)

__all__ = ["ROWS", "ROW_RUNS", "DEFAULT_SEED", "Row3D", "run_target3d_study", "run_cell", "controller_of",
           "DEFAULT_SCENARIOS", "DEFAULT_RATIOS"]

_SETTINGS_VERSION = 3
DEFAULT_SCENARIOS = ("open", "obstacles", "curvature-unknown", "tissue-layers", "outliers-dropouts")
#: the curvature ratios k'/k of the mismatch sweep (on ``obstacles``)
DEFAULT_RATIOS = (0.5, 0.75, 1.5, 2.0)
FILTER = "robust-ukf"
#: the first test seed of the table: seeds 0-1999 (test seeds) ran while the controllers were written and debugged,
#: so the table runs on 2000-2999, which nothing else touched
DEFAULT_SEED = 2000


@dataclass(frozen=True)
class Row3D:
    """A controller of the study: ``law`` (``"straight"``, ``"aim"`` or ``"mpc"``, the
    :class:`~needle_gym.controllers.mpc3d.TargetMPC` with the obstacles as its constraints), ``planner`` (route
    past obstacles: ``True`` the arc planner, ``"rrt"`` the RRT; the repr of the rows before the RRT, a key of
    their stored cells, is unchanged), ``obs`` (``"estimate"``: fed the filter's estimate; ``"state"``: the true
    pose), ``curvature_state`` (the filter estimates ``log k'`` and the law and planner use its ``k_hat``; else
    they use the nominal ``k``)."""

    law: str
    planner: bool | str = False
    obs: str = "estimate"
    curvature_state: bool = False

    def env_kwargs(self) -> dict:
        kw = dict(obs_mode=self.obs)
        if self.obs == "estimate":
            kw.update(filter=FILTER, estimate_curvature=self.curvature_state)
        return kw


ROWS: dict[str, Row3D] = {
    "straight (no steering)": Row3D("straight", obs="state"),
    "aim-and-spin, obstacle-blind": Row3D("aim"),
    "aim-and-spin + arc planner": Row3D("aim", planner=True),
    "aim-and-spin + arc planner, curvature state": Row3D("aim", planner=True, curvature_state=True),
    "oracle: planner on the true state": Row3D("aim", planner=True, obs="state"),
    "MPC (IPOPT), obstacles as constraints, curvature state": Row3D("mpc", curvature_state=True),
    "aim-and-spin + RRT, curvature state": Row3D("aim", planner="rrt", curvature_state=True),
}
#: rows run on the first runs of the cell's seeds only, ``{row: runs}`` (none since the MPC's warm start)
ROW_RUNS: dict[str, int] = {}
#: rows run on some scenarios only (and in no curvature-ratio sweep)
MPC_ROW = "MPC (IPOPT), obstacles as constraints, curvature state"
ROW_SCENARIOS = {MPC_ROW: ("open", "obstacles", "curvature-unknown")}
#: the rows of the mismatch sweep
SWEEP_ROWS = ("aim-and-spin, obstacle-blind", "aim-and-spin + arc planner",
              "aim-and-spin + arc planner, curvature state", "aim-and-spin + RRT, curvature state")


def _scenario(name: str, ratio):
    from needle_gym.plant.curvature import Scaled
    from needle_gym.target3d.scenarios import get_scenario3d

    sc = get_scenario3d(name)
    return sc if ratio == "model" else sc.with_(curvature=Scaled(float(ratio)))


def _planner(spec: Row3D, options: dict | None):
    from needle_gym.controllers.aim_and_spin import ArcPlanner
    from needle_gym.controllers.rrt3d import RRTPlanner

    if options and not spec.planner:
        raise ValueError(f"planner_options are a planner's settings: the row {spec!r} has none, got {options!r}")
    if spec.planner == "rrt":
        return RRTPlanner(**(options or {}))
    return ArcPlanner(**(options or {})) if spec.planner else None


def controller_of(spec: Row3D, env, planner_options: dict | None = None, law_options: dict | None = None,
                  mpc_options: dict | None = None):
    """``act(info) -> actions (N, 2)``: the row's controller on the env's info (the estimate or the true pose, and
    the curvature it is told: the nominal or the curvature state's ``k_hat``). Settings other than the defaults
    (the tuning's candidates, :mod:`needle_gym.studies.target3d_tuning`): ``planner_options`` of the row's planner
    (:class:`~needle_gym.controllers.aim_and_spin.ArcPlanner` or :class:`~needle_gym.controllers.rrt3d.RRTPlanner`),
    ``law_options`` of the :class:`~needle_gym.controllers.aim_and_spin.AimAndSpin` law every steering row ends in,
    ``mpc_options`` of the MPC row's :class:`~needle_gym.controllers.mpc3d.TargetMPC`."""
    from needle_gym.controllers.aim_and_spin import AimAndSpin

    if mpc_options and spec.law != "mpc":
        raise ValueError(f"mpc_options are the MPC's settings: the row {spec!r} has none, got {mpc_options!r}")
    k_nom = env.config.scenario.kappa
    law = AimAndSpin(u_max=env.config.u_max, **(law_options or {}))
    planner = _planner(spec, planner_options)
    if spec.law == "mpc":
        from needle_gym.controllers.mpc3d import TargetMPC

        mpc = TargetMPC(dt=env.config.dt, steer=law, **(mpc_options or {}))

    def act(info):
        if spec.law == "straight":
            return np.tile([0.0, 1.0], (env.num_envs, 1))
        pose = info["state"] if spec.obs == "state" else info["estimate"][:, :6]
        k_hat = k_nom
        if spec.curvature_state:
            k_hat = np.exp(np.clip(info["estimate"][:, 6], math.log(1e-4), math.log(0.1)))
        if spec.law == "mpc":
            return mpc(pose, info["target"], info["obstacles"], k_hat)
        aim = info["target"] if planner is None else planner(pose, info["target"], info["obstacles"], k_hat)
        return law(pose, aim, k_hat)

    return act


def controller_settings(spec: Row3D) -> dict:
    """The default settings of the row's controllers (its law, planner, MPC), part of its cells' keys."""
    from dataclasses import fields

    from needle_gym.controllers.aim_and_spin import AimAndSpin, ArcPlanner
    from needle_gym.controllers.mpc3d import TargetMPC
    from needle_gym.controllers.rrt3d import RRTPlanner

    def defaults(cls, skip=()):
        return {f.name: f.default for f in fields(cls) if f.name not in skip and not f.name.startswith("_")
                and isinstance(f.default, (int, float, str, bool, tuple))}

    if spec.law == "straight":
        return {}
    out = {"law": defaults(AimAndSpin, ("u_max",))}
    if spec.planner == "rrt":
        out["rrt"] = defaults(RRTPlanner)
    elif spec.planner:
        out["arc"] = defaults(ArcPlanner)
    if spec.law == "mpc":
        out["mpc"] = defaults(TargetMPC, ("dt",))
    return out


def run_cell(row: str, scenario: str, ratio, n_runs: int, seed: int, max_time=None, keep_paths: int = 0,
             planner_options: dict | None = None, law_options: dict | None = None, mpc_options: dict | None = None,
             per_run: bool = False):
    """``(metrics, paths)`` of one cell (module docstring); ``paths``: the first ``keep_paths`` runs' tip paths
    ``(steps, 3)`` with their target and obstacles, for the figures; ``planner_options``, ``law_options``,
    ``mpc_options``: of :func:`controller_of`. ``per_run``: ``metrics["per_run"]`` holds each run's
    ``targeting_error`` (NaN: it did not reach the target's depth), ``success`` and, on the estimate, the filter's
    error at the run's last period in the target's plane (``terminal_error_xy``, mm) and its normalised square
    with the filter's own sds of x and y (``terminal_nees_xy``; 2 on average for a consistent filter)."""
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    spec = ROWS[row]
    kw = spec.env_kwargs()
    if max_time is not None:
        kw["max_time"] = max_time
    env = NeedleTarget3DVectorEnv(n_runs, scenario=_scenario(scenario, ratio), **kw)
    _, info = env.reset(seed=seed)
    act = controller_of(spec, env, planner_options, law_options, mpc_options)
    N = n_runs
    done = np.zeros(N, dtype=bool)
    out = {k: np.zeros(N, dtype=bool) for k in ("success", "obstacle_hit", "out_of_workspace", "reached")}
    err = np.full(N, math.nan)
    length = np.zeros(N)
    est_sum, est_n = np.zeros(N), np.zeros(N)
    end_xy, end_nees = np.full(N, math.nan), np.full(N, math.nan)
    paths = [[info["state"][i, :3].copy()] for i in range(keep_paths)]
    decide = 0.0
    decisions = 0
    while not done.all():
        t0 = time.perf_counter()
        a = act(info)
        decide += time.perf_counter() - t0
        decisions += N  # every row the controller was called for (a finished row's env runs its next episode)
        prev = info["state"][:, :3]
        _, _, term, trunc, info = env.step(a)
        live = ~done
        length[live] += np.linalg.norm(info["state"][live, :3] - prev[live], axis=1)
        if "estimate" in info:
            e = np.linalg.norm(info["estimate"][:, :3] - info["state"][:, :3], axis=1)
            est_sum[live] += e[live]
            est_n[live] += 1
            if per_run:  # the error in the target's plane at the period each run ends (kept once it ends)
                d = info["estimate"][:, :2] - info["state"][:, :2]
                end_xy[live], end_nees[live] = np.hypot(d[:, 0], d[:, 1])[live], np.sum(
                    (d / info["estimate_sd"][:, :2]) ** 2, axis=1)[live]
        for i in range(keep_paths):
            if live[i]:
                paths[i].append(info["state"][i, :3].copy())
        fin = (term | trunc) & live
        for k in out:
            out[k][fin] = info[k][fin]
        err[fin] = info["targeting_error"][fin]
        done |= term | trunc
    metrics = _metrics(out, err, length, est_sum, est_n, 1e3 * decide / max(decisions, 1))
    if per_run:
        metrics["per_run"] = dict(targeting_error=err, success=out["success"], terminal_error_xy=end_xy,
                                  terminal_nees_xy=end_nees)
    figs = [dict(path=np.array(p), target=env.target[i].copy(), obstacles=env.obstacles[i].copy(),
                 success=bool(out["success"][i])) for i, p in enumerate(paths)]
    return metrics, figs


def _metrics(out: dict, err, length, est_sum, est_n, decision_ms: float) -> dict:
    """A cell's figures from its runs' outcomes (:func:`run_cell`)."""
    reached = err[np.isfinite(err)]
    return dict(runs=len(err), success_rate=float(out["success"].mean()), obstacle_hits=int(out["obstacle_hit"].sum()),
                out_of_workspace=int(out["out_of_workspace"].sum()),
                targeting_error_mean_mm=float(reached.mean()) if reached.size else math.nan,
                targeting_error_p95_mm=float(np.percentile(reached, 95)) if reached.size else math.nan,
                path_length_mm=float(length.mean()),
                estimation_error_mm=float(np.mean(est_sum / np.maximum(est_n, 1))) if est_n.any() else math.nan,
                decision_ms=decision_ms)


def _cells(scenarios, ratios, rows, n_runs, seed, max_time, keep_paths):
    cells = []
    for sc in scenarios:
        for row in rows:
            if sc in ROW_SCENARIOS.get(row, (sc,)):
                cells.append((row, sc, "model"))
    if "obstacles" in scenarios:
        for ratio in ratios:
            for row in rows:
                if row in SWEEP_ROWS:
                    cells.append((row, "obstacles", float(ratio)))
    out = []
    for row, sc, ratio in cells:
        n = min(n_runs, ROW_RUNS.get(row, n_runs))
        # keep_paths=0: a stored cell holds no paths (they are handed back, not stored), so a cell is the same with
        # or without figures (a run with figures reruns the first runs of the cells it draws, alone)
        settings = dict(study="target3d", v=_SETTINGS_VERSION, row=row, spec=repr(ROWS[row]), scenario=sc,
                        ratio=ratio, n_runs=n, seed=seed, max_time=max_time, keep_paths=0)
        settings.update(controller_settings(ROWS[row]))  # a new tuning recomputes the cells of its rows
        out.append(Cell(settings, Job(run_cell, (row, sc, ratio, n, seed, max_time, keep_paths)), split=True))
    return out


def run_target3d_study(out_dir: str = "results/target3d", *, n_runs: int = 1000, seed: int = DEFAULT_SEED,
                       scenarios=DEFAULT_SCENARIOS, ratios=DEFAULT_RATIOS, rows=None, resume: bool = True,
                       progress: bool = False, figures: bool = True, max_time: float | None = None,
                       executor: Executor | None = None, ray_address: str | None = None, log=print) -> dict:
    """Every row x scenario (x curvature ratio on ``obstacles``) into ``out_dir`` (module docstring); the cells run
    on ``executor`` or as Ray tasks on ``ray_address``, with the same numbers."""
    if not (seed in TEST_SEEDS and seed + n_runs - 1 in TEST_SEEDS):
        raise ValueError(f"the 3-D study runs on test seeds {TEST_SEEDS.start}..{TEST_SEEDS.stop - 1}, got seeds "
                         f"{seed}..{seed + n_runs - 1}")
    rows = list(rows or ROWS)
    bad = [r for r in rows if r not in ROWS]
    if bad:
        raise ValueError(f"rows must be among {list(ROWS)}, got {bad}")
    t0 = time.perf_counter()
    store = CellStore(out_dir, resume=resume)
    keep = 8 if figures else 0
    cells = _cells(list(scenarios), ratios, rows, n_runs, seed, max_time, keep)
    ex, owned = resolve_executor(executor, ray_address)
    try:
        results, aux = run_cells(store, cells, ex, progress=progress)
        if figures:
            # a cell read from the store has no paths: its first runs again, alone (env i of a batch is the env
            # seeded seed + i whatever the batch's size)
            missing = [i for i, d in enumerate(aux) if d is None and _wants_figure(cells[i].settings)]
            jobs = [Job(run_cell, (*cells[i].job.args[:3], keep, *cells[i].job.args[4:])) for i in missing]
            for i, d in zip(missing, ex.run(jobs)):
                if isinstance(d, JobFailed):
                    raise CellsFailed([(dict(cells[i].settings, figure_data=True), d.error)])
                aux[i] = d[1]
    finally:
        if owned:
            ex.close()
    table = []
    for cell, r in zip(cells, results):
        s = cell.settings
        table.append(dict(controller=s["row"], scenario=s["scenario"], curvature_ratio=s["ratio"], **r))
        log(f"  {s['scenario']:18s} {str(s['ratio']):5s} {s['row']:44s} success {r['success_rate']:.3f}, hits "
            f"{r['obstacle_hits']}, error {r['targeting_error_mean_mm']:.3f} mm")
    md = _markdown(table, n_runs, seed)
    atomic_write(os.path.join(out_dir, "target3d.md"), md)
    write_csv(os.path.join(out_dir, "target3d.csv"), table)
    if figures:
        from needle_gym.studies.target3d_figures import mismatch_figure, paths_figure

        paths = {c.settings["row"]: d for c, d in zip(cells, aux) if _wants_figure(c.settings) and d is not None}
        paths_figure(os.path.join(out_dir, "target3d_paths.png"), paths)
        mismatch_figure(os.path.join(out_dir, "target3d_mismatch.png"), table)
    meta = dict(n_runs=n_runs, seed=seed, seconds=time.perf_counter() - t0, cells_computed=store.computed,
                cells_reused=store.reused)
    write_run_record(out_dir, **meta)
    return dict(markdown=md, rows=table, **meta)


def _wants_figure(settings: dict) -> bool:
    return settings["scenario"] == "obstacles" and settings["ratio"] == "model"


def _markdown(table, n_runs, seed) -> str:
    cols = ["scenario", "curvature_ratio", "controller", "runs", "success_rate", "obstacle_hits", "out_of_workspace",
            "targeting_error_mean_mm", "targeting_error_p95_mm", "path_length_mm", "estimation_error_mm",
            "decision_ms"]
    heads = ["scenario", "k'/k", "controller", "runs", "success", "obstacle hits", "left workspace",
             "targeting error mean (mm)", "p95 (mm)", "path (mm)", "tip estimation error (mm)",
             "decision (ms per env, batched)"]
    fewer = f" (rows with fewer runs: the first ones, {ROW_RUNS})" if ROW_RUNS else ""
    return (provenance() + f"Test seeds {seed}..{seed + n_runs - 1}, the same for every row{fewer}; the MPC on "
            f"{', '.join(ROW_SCENARIOS[MPC_ROW])} only; the controllers' settings tuned on validation seeds "
            "(`python -m needle_gym.studies.target3d_tuning`); the filter "
            f"`{FILTER}` on the full pose (rows fed the estimate); written by `needle-gym target3d`. Success: the tip "
            "crosses the target's depth inside the target sphere (radius 1.5 mm); the targeting error is taken over "
            "the runs that reached the depth. `k'/k`: `model` is the scenario's own curvature model, a number a "
            "fixed ratio the controllers are not told.\n\n" + markdown_table(table, cols, heads, digits=3))
