"""The baselines table (``needle-gym baselines``): per comparison setting, the model-based controllers on test seeds.

Rows per setting (:mod:`needle_gym.studies.settings`): the recommended stack (:func:`needle_gym.recommended`, its
own filter and one gain set for every setting, at the setting's ``u_max``), FL at its default gains (triple pole
-0.1), the tuned FL and the tuned curvature-limit-aware FL (:func:`~needle_gym.studies.tuning.tuned_controller`,
tuned on validation seeds only), then any ``extra_rows`` (``{name: callable(setting) -> controller}``, e.g. MPC or
policies). Every row runs :func:`~needle_gym.studies.evaluate.evaluate_controller` on test seeds ``seed .. seed +
n_runs - 1`` (default 0..999), fed the setting's estimate (the env's ASVD-UKF; the stack its own), so every row of
a setting sees the same runs; an extra row's callable may return None for a setting it does not apply to (the
shipped policies of another ``u_max``).
Columns: pooled tracking RMSE (a terminated run charged ``x_limit`` for its remaining periods), the mean per-run
RMSE with its 95 % interval, terminations, final |e| (mean over the last 10 s). Finished cells are kept
(:class:`~needle_gym.studies.store.CellStore`), the table is written atomically as ``baselines.md`` and ``.csv``.
"""

from __future__ import annotations

import os
import time

from needle_gym.seeds import TEST_SEEDS
from needle_gym.studies.rows import STACK_ROW
from needle_gym.studies.settings import FILTER, get_setting, list_settings
from needle_gym.studies.store import CellStore, atomic_write, markdown_table, provenance, write_csv, write_run_record

__all__ = ["ROW_RUNS", "builtin_rows", "run_baselines"]

_METRICS = ("rmse_mm", "run_rmse_mean_mm", "run_rmse_ci95_mm", "terminated", "final_abs_err_mm", "n_runs")


#: rows that run on fewer seeds (the first ``n`` of the table's): MPC costs about 100x FL per step
ROW_RUNS = {"MPC": 200}


def builtin_rows() -> dict:
    """``{name: callable(setting) -> controller or (controller, env_kwargs)}``: the recommended stack (with its
    own filter: env kwargs over the setting's), default FL, tuned FL, tuned bounded FL, MPC."""
    from needle_gym.studies.evaluate import fl_controller
    from needle_gym.studies.mpc_eval import mpc_for_setting
    from needle_gym.studies.tuning import tuned_controller

    return {
        STACK_ROW: _stack,
        "FL, default (-0.1 x3)": lambda s: fl_controller(s.u_max),
        "FL, tuned": lambda s: tuned_controller(s.name, "fl"),
        "bounded FL, tuned": lambda s: tuned_controller(s.name, "bounded"),
        "MPC": lambda s: mpc_for_setting(s.name),
    }


def _stack(setting):
    """The recommended stack on ``setting``: its controller and its own filter (not the setting's)."""
    from needle_gym.stack import recommended

    env_kwargs, ctrl = recommended(setting.u_max)
    return ctrl, env_kwargs


def _evaluate(ctrl, setting, n_runs, seed, env=None):
    from needle_gym.studies.evaluate import evaluate_controller

    return evaluate_controller(ctrl, n_runs=n_runs, seed=seed, **{**setting.env(), **(env or {})})


def run_baselines(out_dir: str = "results/baselines", *, n_runs: int = 1000, seed: int = 0, settings=None,
                  extra_rows: dict | None = None, resume: bool = True, builtin: bool = True, log=print) -> dict:
    """Every row on every setting into ``out_dir``; returns ``{"rows", "markdown", "seconds"}``. ``builtin=False``:
    only the ``extra_rows`` (e.g. the policy rows again after a retraining; the model-based rows' cells do not
    change)."""
    if not (seed in TEST_SEEDS and seed + n_runs - 1 in TEST_SEEDS):
        raise ValueError(f"the baselines run on test seeds {TEST_SEEDS.start}..{TEST_SEEDS.stop - 1}, got seeds "
                         f"{seed}..{seed + n_runs - 1}")
    names = list(settings or list_settings())
    rows_def = {**(builtin_rows() if builtin else {}), **(extra_rows or {})}
    store = CellStore(out_dir, resume=resume)
    t0 = time.perf_counter()
    rows = []
    for name in names:
        setting = get_setting(name)
        for row, make in rows_def.items():
            ctrl = make(setting)
            if ctrl is None:  # the row does not apply to this setting (e.g. a policy of another u_max)
                continue
            ctrl, env = ctrl if isinstance(ctrl, tuple) else (ctrl, None)
            n = min(n_runs, ROW_RUNS.get(row, n_runs))
            key = dict(study="baselines", setting=name, row=row, controller=repr(ctrl), n_runs=n, seed=seed)
            if env:
                key["env"] = env
            r = store.get_or_compute(key, lambda c=ctrl, s=setting, n=n, e=env: _evaluate(c, s, n, seed, e))
            rows.append(dict(setting=name, controller=row, **{k: r[k] for k in _METRICS},
                             wall_s=r.get("wall_s", float("nan")), design=repr(ctrl)))
            log(f"  {name:18s} {row:26s} RMSE {r['rmse_mm']:.4f} mm, terminated {r['terminated']}/{n}")
    for r in rows:
        r["ci"] = f"{r['run_rmse_mean_mm']:.4f} +/- {r['run_rmse_ci95_mm']:.4f}"
        r["term"] = f"{r['terminated']}/{r['n_runs']}"
    cols = ["setting", "controller", "rmse_mm", "ci", "term", "final_abs_err_mm"]
    heads = ["setting", "controller", "tracking RMSE (mm)", "per-run RMSE (mm, 95 % CI)", "terminated",
             "final |e| (mm)"]
    md = (provenance() + f"Baselines on test seeds {seed}..{seed + n_runs - 1} (rows with fewer runs: the first ones, "
          f"{ROW_RUNS}), every controller fed the env's {FILTER} but `{STACK_ROW}` (its own filter) "
          "(a terminated run is charged x_limit for its remaining periods); written by `needle-gym baselines`.\n\n"
          + markdown_table(rows, cols, heads))
    atomic_write(os.path.join(out_dir, "baselines.md"), md)
    write_csv(os.path.join(out_dir, "baselines.csv"), [{k: v for k, v in r.items() if k not in ("ci", "term")}
                                                       for r in rows])
    seconds = time.perf_counter() - t0
    write_run_record(out_dir, n_runs=n_runs, seed=seed, seconds=seconds, cells_computed=store.computed,
                     cells_reused=store.reused)
    return dict(rows=rows, markdown=md, seconds=seconds)
