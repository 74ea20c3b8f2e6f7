"""The 2-D env with the curvature unknown: the shipped policies beside the recommended stack and the tuned baselines.

    python -m needle_gym.rl.table2d sac_stack-estimate_curvature-unknown sac_measurement_curvature-unknown

:func:`write_table2d` runs, on the test seeds ``0 .. n_runs - 1`` of the policies' scenario (``curvature-unknown``:
radius of curvature 50-300 mm, the controllers told the nominal), every model-based row of
:func:`model_row_controllers` and
each shipped policy (its shipped seed, on its own env settings), and takes each policy's training seeds from its
record (``training_seeds``, written by :func:`needle_gym.rl.report.select_seed`: every seed's test figures on the
same seeds, its training env-steps and wall time). It writes ``table2d.md`` / ``.csv`` (atomically) with a verdict
sentence per policy written by code: whether the mean over training seeds beats the best model-based row (the
fewest terminated runs, then the lowest tracking RMSE) by at least 10 % on the tracking RMSE with no more
terminated runs.
"""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["SCENARIO", "model_row_controllers", "model_rows", "write_table2d", "verdict2d"]

#: the scenario of the 2-D policies with the curvature unknown
SCENARIO = "curvature-unknown"


def model_row_controllers() -> dict:
    """``{row: (controller, env kwargs)}``: the baselines page's rows (:func:`~needle_gym.studies.baselines.
    builtin_rows`, one home) on this scenario: the recommended stack (its own filter with the curvature state, one
    gain set for every scenario) and FL at its default gains, then the tuned FL and bounded FL with the gains of the
    comparison setting :func:`~needle_gym.studies.tuning.setting_for_scenario` gives this scenario (paper-table3's:
    none was tuned on it), each fed the baselines' ASVD-UKF (:meth:`~needle_gym.studies.settings.Setting.env`)."""
    from needle_gym.studies.baselines import builtin_rows
    from needle_gym.studies.rows import STACK_ROW
    from needle_gym.studies.settings import Setting, get_setting
    from needle_gym.studies.tuning import setting_for_scenario

    rows, here = builtin_rows(), Setting(SCENARIO, SCENARIO)
    gains = setting_for_scenario(SCENARIO)
    feed = {k: v for k, v in here.env().items() if k != "scenario"}
    stack, stack_env = rows[STACK_ROW](here)
    out = {STACK_ROW: (stack, {**feed, **stack_env}),
           "FL, default (-0.1 x3)": (rows["FL, default (-0.1 x3)"](here), feed)}
    for row in ("FL, tuned", "bounded FL, tuned"):
        out[f"{row} ({gains}'s gains)"] = (rows[row](get_setting(gains)), feed)
    return out


_METRICS = ("rmse_mm", "run_rmse_ci95_mm", "terminated", "final_abs_err_mm", "n_runs")


def model_rows(n_runs: int, seed: int, store) -> list[dict]:
    """Each model-based row's metrics on the test seeds (cells kept in ``store``)."""
    from needle_gym.studies.evaluate import evaluate_controller

    out = []
    for name, (ctrl, kw) in model_row_controllers().items():
        key = dict(study="table2d", row=name, controller=repr(ctrl), env=kw, scenario=SCENARIO, n_runs=n_runs,
                   seed=seed)
        r = store.get_or_compute(key, lambda c=ctrl, k=kw: evaluate_controller(c, n_runs=n_runs, seed=seed,
                                                                               scenario=SCENARIO, **k))
        out.append(dict(controller=name, **{k: r[k] for k in _METRICS}))
    return out


def verdict2d(name: str, seeds: dict, model: list[dict]) -> str:
    """Does the mean over training seeds beat the best model-based row by >= 10 % on the tracking RMSE with no
    more terminated runs (module docstring)?"""
    ref = min(model, key=lambda r: (r["terminated"], r["rmse_mm"]))
    rows = seeds["rows"]
    mean_rmse = seeds["test_mean_mm"]
    mean_term = sum(r["test_terminated"] for r in rows) / len(rows)
    ok = mean_rmse <= 0.9 * ref["rmse_mm"] and mean_term <= ref["terminated"]
    return (f"**{name}: over {len(rows)} training seeds the mean {'beats' if ok else 'does NOT beat'} the best "
            f"model-based controller ({ref['controller']}) by >= 10 % on the tracking RMSE with no more terminated "
            f"runs**: {mean_rmse:.4f} +- {seeds['test_sd_mm']:.4f} mm (sd over seeds) against {ref['rmse_mm']:.4f} "
            f"mm; terminated {mean_term:.1f} against {ref['terminated']} of {ref['n_runs']}.")


def write_table2d(names: list[str], out_dir: str = "results/rl", n_runs: int = 1000, seed: int = 0,
                  log=print) -> dict:
    """The table of the module docstring for the shipped policies ``names`` into ``out_dir``."""
    from needle_gym.controllers.policy import PolicyController
    from needle_gym.controllers.policy_file import read_policy
    from needle_gym.rl.evaluate import policy_env_kwargs
    from needle_gym.seeds import TEST_SEEDS
    from needle_gym.studies.evaluate import evaluate_controller
    from needle_gym.studies.store import CellStore, atomic_write, markdown_table, provenance, write_csv

    if not (seed in TEST_SEEDS and seed + n_runs - 1 in TEST_SEEDS):
        raise ValueError(f"the table runs on test seeds {TEST_SEEDS.start}..{TEST_SEEDS.stop - 1}, got seeds "
                         f"{seed}..{seed + n_runs - 1}")
    store = CellStore(os.path.join(out_dir, "table2d_cells"))
    model = model_rows(n_runs, seed, store)
    rows = [dict(r, kind="model-based", seeds="-", compute="-") for r in model]
    verdicts = []
    for name in names:
        rec = read_policy(name).meta
        ts = rec.get("training_seeds")
        if not ts or ts.get("test_seeds") != f"{seed}..{seed + n_runs - 1}":
            raise ValueError(f"{name}: its record has no training seeds evaluated on test seeds {seed}.."
                             f"{seed + n_runs - 1} (python -m needle_gym.rl.report select ... --ship)")
        pol = PolicyController.load(name)
        kw = policy_env_kwargs(pol)
        if kw.get("scenario") != SCENARIO:
            raise ValueError(f"{name} was trained on scenario {kw.get('scenario')!r}, this table is {SCENARIO!r}")
        r = store.get_or_compute(dict(study="table2d", policy=name, digest=pol.weights_digest(), env=kw,
                                      n_runs=n_runs, seed=seed),
                                 lambda p=pol, k=kw: evaluate_controller(p, n_runs=n_runs, seed=seed, **k))
        per = ", ".join(f"{s['seed']}: {s['test_rmse_mm']:.4f} ({s['test_terminated']})" for s in ts["rows"])
        steps = [s.get("env_steps") for s in ts["rows"]]
        wall = [s.get("wall_s") for s in ts["rows"]]
        compute = (f"{sum(steps) / len(steps):,.0f} env-steps, {sum(wall) / len(wall):.0f} s per seed"
                   if all(v is not None for v in steps + wall) else "-")
        rows.append(dict(controller=f"{name} (seed {ts['chosen_seed']} shipped)", kind="policy",
                         **{k: r[k] for k in _METRICS},
                         seeds=f"mean {ts['test_mean_mm']:.4f} sd {ts['test_sd_mm']:.4f}; {per}", compute=compute))
        verdicts.append(verdict2d(name, ts, model))
        log(verdicts[-1])
    cols = ["controller", "kind", "rmse_mm", "run_rmse_ci95_mm", "terminated", "final_abs_err_mm", "seeds", "compute"]
    heads = ["controller", "kind", "tracking RMSE (mm)", "per-run RMSE 95 % CI (mm)", "terminated", "final |e| (mm)",
             "training seeds' test RMSE (terminated)", "training compute"]
    md = ("# RL policies on the 2-D env with the curvature unknown\n\n" + provenance()
          + f"Scenario `{SCENARIO}` (radius of curvature 50-300 mm), test seeds {seed}.."
          f"{seed + n_runs - 1} for every row; the model-based rows as on the baselines page (the recommended "
          "stack its own filter, the others the env's ASVD-UKF), each policy on the env settings it was trained on; "
          "a terminated run is charged x_limit for its remaining periods. Written by "
          "`python -m needle_gym.rl.table2d`.\n\n"
          + markdown_table(rows, cols, heads) + "\n\n" + "\n\n".join(verdicts) + "\n")
    os.makedirs(out_dir, exist_ok=True)
    atomic_write(os.path.join(out_dir, "table2d.md"), md)
    write_csv(os.path.join(out_dir, "table2d.csv"), rows)
    return dict(rows=rows, verdicts=verdicts, markdown=md)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("names", nargs="+", help="shipped policies trained on the scenario")
    p.add_argument("--out", default="results/rl")
    p.add_argument("--runs", type=int, default=1000)
    a = p.parse_args(argv)
    res = write_table2d(a.names, a.out, a.runs)
    print(res["markdown"])
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
