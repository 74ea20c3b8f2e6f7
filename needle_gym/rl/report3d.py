"""The 3-D task's policies: choosing a training seed, shipping it, and the one table beside the model-based rows.

    python -m needle_gym.rl.report3d select results/rl3d/runs/ppo-estimate-obstacles-s{0,1,2} \
        --ship controllers/policies/ppo_estimate_target3d-obstacles
    python -m needle_gym.rl.report3d table ppo_estimate_target3d-obstacles ... --out results/rl3d

:func:`select_seed3d`: each run's checkpoint is its ``best/model`` (the eval callback's choice on its selection
seeds, :data:`needle_gym.seeds.SELECTION_SEEDS` from 100000); each is run on :data:`SELECTION_RUNS3D` (other
selection seeds) and on the study's test seeds (2000-2999, :data:`needle_gym.studies.target3d.DEFAULT_SEED`) by
:func:`~needle_gym.rl.evaluate3d.evaluate_policy3d`; the seed with the best selection figures
(:func:`~needle_gym.rl.evaluate3d.outcome_key`: success, then hits, then error) is shipped with its record's
``evaluation`` (its test figures) and ``training_seeds`` (every seed's selection and test figures, training env
steps and wall time, the mean and sd over seeds) blocks, all written here.

:func:`write_table3d`: per setting (a shipped policy's name), the policy over its training seeds (mean and sd), its
shipped seed, and the model-based rows of the same scenario from the study's table (``results/target3d/
target3d.csv``: the aim-and-spin law with the arc planner and the curvature state, the MPC, the RRT), with the
compute each needed (a row the study's table lacks: run here on the same seeds by the study's ``run_cell``, kept
in ``results/rl3d/model_rows.csv``), and a verdict sentence per setting written by code: whether the mean over
training seeds beats the best model-based row by at least 10 % on the main figure (the success rate; where the
best row succeeds in 99 % of runs or more, leaving no room for 10 %, the targeting error) with no more failed runs.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import statistics
import sys

__all__ = ["SELECTION_RUNS3D", "MODEL_ROWS", "select_seed3d", "model_rows", "write_table3d", "verdict"]

#: (first seed, runs) choosing among training seeds: selection seeds past the eval callback's (100000..100063)
SELECTION_RUNS3D = (100_200, 200)
#: the model-based rows of the study's table the policies are set beside (the best of them is the reference)
MODEL_ROWS = ("aim-and-spin + arc planner, curvature state", "MPC (IPOPT), obstacles as constraints, curvature state",
              "aim-and-spin + RRT, curvature state")
_FIGS = ("success_rate", "obstacle_hits", "targeting_error_mean_mm")


def _mean_sd(values) -> tuple[float, float]:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return math.nan, math.nan
    return statistics.mean(v), statistics.stdev(v) if len(v) > 1 else 0.0


def select_seed3d(runs: list[str], dest: str | None = None, *, n_select: int | None = None, n_test: int = 1000,
                  test_seed: int | None = None) -> dict:
    """Evaluate each run's ``best/model`` on the selection and test runs, ship the best on selection (module
    docstring) to ``dest`` (if given); return the summary (``rows``, ``chosen_seed``, means and sds)."""
    from needle_gym.controllers.policy_file import git_commit, write_evaluation
    from needle_gym.rl.evaluate3d import METRICS3D, evaluate_policy3d, outcome_key
    from needle_gym.rl.report import ship
    from needle_gym.seeds import SELECTION_SEEDS, TEST_SEEDS, check_disjoint
    from needle_gym.studies.target3d import DEFAULT_SEED

    s0, n_sel = SELECTION_RUNS3D[0], SELECTION_RUNS3D[1] if n_select is None else int(n_select)
    t0 = DEFAULT_SEED if test_seed is None else int(test_seed)
    if s0 not in SELECTION_SEEDS or s0 + n_sel - 1 not in SELECTION_SEEDS:
        raise ValueError(f"n_select={n_sel}: the selection runs {s0}..{s0 + n_sel - 1} must lie in SELECTION_SEEDS")
    check_disjoint("select_seed3d selection runs", range(s0, s0 + n_sel))
    if t0 not in TEST_SEEDS or t0 + n_test - 1 not in TEST_SEEDS:
        raise ValueError(f"test_seed={t0}, n_test={n_test}: the test runs must lie in TEST_SEEDS")
    rows, kw0 = [], None
    for run in runs:
        stem = os.path.join(run, "best", "model")
        with open(os.path.join(run, "train_summary.json")) as f:
            summary = json.load(f)
        with open(stem + ".json") as f:
            kw = json.load(f)["env_kwargs"]
        if kw0 is not None and kw != kw0:
            raise ValueError(f"{run}: env settings {kw} differ from the first run's {kw0}")
        kw0 = kw
        sel = evaluate_policy3d(stem, n_runs=n_sel, seed=s0)
        test = evaluate_policy3d(stem, n_runs=n_test, seed=t0)
        rows.append(dict(run=run, seed=summary["seed"], selection={k: sel[k] for k in METRICS3D},
                         test={k: test[k] for k in METRICS3D}, env_steps=summary["env_steps"],
                         decisions=summary["decisions"], wall_s=summary["wall_s"]))
    best = min(rows, key=lambda r: outcome_key(r["selection"]))
    out = dict(rows=rows, chosen_seed=best["seed"], selection_seeds=f"{s0}..{s0 + n_sel - 1}",
               test_seeds=f"{t0}..{t0 + n_test - 1}", written_by="needle_gym.rl.report3d.select_seed3d")
    for k in _FIGS:
        out[f"test_{k}_mean"], out[f"test_{k}_sd"] = _mean_sd(r["test"][k] for r in rows)
    for k in ("env_steps", "wall_s"):
        out[f"{k}_mean"], out[f"{k}_sd"] = _mean_sd(r[k] for r in rows)
    if dest:
        ship(os.path.join(best["run"], "best", "model"), dest,
             note=f"Chosen among training seeds {[r['seed'] for r in rows]} on selection seeds "
                  f"{out['selection_seeds']}; its and every seed's test figures ({out['test_seeds']}): the record's "
                  "`evaluation` and `training_seeds` blocks and `results/rl3d/table.md` (needle_gym.rl.report3d).")
        block = dict(best["test"], seeds=out["test_seeds"], n_runs=n_test, test_seeds=True, env_kwargs=kw0,
                     git_commit=git_commit(), command="python -m needle_gym.rl.report3d select " + " ".join(runs))
        write_evaluation(dest, block)
        write_evaluation(dest, out, key="training_seeds")
    return out


def _read_rows(csv_path: str, scenario: str) -> list[dict]:
    if not os.path.exists(csv_path):
        return []
    with open(csv_path) as f:
        rows = [r for r in csv.DictReader(f) if r["scenario"] == scenario and r["curvature_ratio"] == "model"
                and r["controller"] in MODEL_ROWS]
    return [dict(controller=r["controller"], runs=int(r["runs"]), success_rate=float(r["success_rate"]),
                 obstacle_hits=int(r["obstacle_hits"]), targeting_error_mean_mm=float(r["targeting_error_mean_mm"]),
                 decision_ms=float(r["decision_ms"]), source=os.path.basename(csv_path)) for r in rows]


def model_rows(scenario: str, model_csv: str, cache_csv: str) -> list[dict]:
    """The :data:`MODEL_ROWS` of ``scenario`` on the test seeds from ``DEFAULT_SEED``: from the study's table
    ``model_csv``; a row it lacks is run here by the study's own :func:`~needle_gym.studies.target3d.run_cell` on
    the same seeds (its runs: the study's ``ROW_RUNS``, else 1,000) and kept in ``cache_csv``."""
    from needle_gym.studies.store import write_csv
    from needle_gym.studies.target3d import DEFAULT_SEED, ROW_RUNS, ROW_SCENARIOS, ROWS, run_cell

    rows = _read_rows(model_csv, scenario)
    cached = _read_rows(cache_csv, scenario)
    for name in MODEL_ROWS:
        if name not in ROWS or scenario not in ROW_SCENARIOS.get(name, (scenario,)) \
                or any(r["controller"] == name for r in rows):
            continue
        hit = [r for r in cached if r["controller"] == name]
        if not hit:
            m, _ = run_cell(name, scenario, "model", ROW_RUNS.get(name, 1000), DEFAULT_SEED)
            new = dict(controller=name, scenario=scenario, curvature_ratio="model", **m)
            old = list(csv.DictReader(open(cache_csv))) if os.path.exists(cache_csv) else []
            write_csv(cache_csv, old + [new])
            hit = _read_rows(cache_csv, scenario)
            hit = [r for r in hit if r["controller"] == name]
        rows += hit
    return rows


def verdict(name: str, ts: dict, model: list[dict], floor: tuple | None = None) -> str:
    """The sentence for one setting: does the mean over training seeds beat the best model-based row by >= 10 %
    on the main figure with no more failed runs (module docstring)? And is that bar within reach at all: a success
    rate above 100 % is not; nor is a mean targeting error below ``floor = (mm, 95 % half-width)``, the estimate's
    own terminal error (:mod:`needle_gym.studies.target3d_floor`; None: not measured)."""
    from needle_gym.rl.evaluate3d import outcome_key

    ref = min(model, key=outcome_key)
    n = ts["rows"][0]["test"]["runs"]
    p, e = ts["test_success_rate_mean"], ts["test_targeting_error_mean_mm_mean"]
    fail_p, fail_ref = (1 - p) * n, (1 - ref["success_rate"]) * n  # failed runs of n (the MPC: scaled from 100)
    if ref["success_rate"] >= 0.99:
        main, better = "targeting error", math.isfinite(e) and e <= 0.9 * ref["targeting_error_mean_mm"]
        fig = f"{e:.3f} mm against {ref['targeting_error_mean_mm']:.3f} mm"
    else:
        main, better = "success rate", p >= 1.1 * ref["success_rate"]
        fig = f"{100 * p:.1f} % against {100 * ref['success_rate']:.1f} %"
    ok = better and fail_p <= fail_ref
    head = "beats" if ok else "does NOT beat"
    return (f"**{name}: over {len(ts['rows'])} training seeds the mean {head} the best model-based controller "
            f"({ref['controller']}) by >= 10 % on the {main} with no more failures**: {fig}; failed runs "
            f"{fail_p:.0f} against {fail_ref:.0f} of {n} (success {100 * p:.1f} % +- "
            f"{100 * ts['test_success_rate_sd']:.1f} against {100 * ref['success_rate']:.1f} %)."
            + _reach(main, ref, floor))


def _reach(main: str, ref: dict, floor: tuple | None) -> str:
    """Whether the 10 % bar of :func:`verdict` can be reached at all by a controller fed the estimate."""
    if main == "success rate":
        bar = 1.1 * ref["success_rate"]
        return f" The bar, {100 * bar:.1f} % success, is out of reach (above 100 %)." if bar > 1 else ""
    if floor is None or not math.isfinite(floor[0]):
        return ""
    (f, ci), bar = floor, 0.9 * ref["targeting_error_mean_mm"]
    if bar < f - ci:
        where = "below it: no controller fed this estimate reaches the bar"
    elif bar <= f + ci:
        where = "within its 95 % interval: a controller fed this estimate would have to sit on the floor"
    else:
        where = "above it: the bar is within reach of a controller fed this estimate"
    return (f" The bar, {bar:.4f} mm, against the floor under any controller fed this estimate (its mean terminal "
            f"error, `results/target3d/floor.csv`), {f:.4f} +- {ci:.4f} mm: {where}.")


def write_table3d(names: list[str], out_dir: str = "results/rl3d",
                  model_csv: str = "results/target3d/target3d.csv",
                  floor_csv: str = "results/target3d/floor.csv") -> dict:
    """``out_dir/table.md`` and ``table.csv`` (module docstring) for the shipped policies ``names``; the verdicts
    weigh the bar against the floor of ``floor_csv`` (:mod:`needle_gym.studies.target3d_floor`) where it exists."""
    from needle_gym.controllers.policy_file import read_policy
    from needle_gym.studies.store import atomic_write, markdown_table, provenance, write_csv
    from needle_gym.studies.target3d_floor import read_floor

    floors = read_floor(floor_csv)

    table, verdicts = [], []
    for name in names:
        meta = read_policy(name).meta
        ts, scenario = meta["training_seeds"], meta["env_kwargs"]["scenario"]
        chosen = next(r for r in ts["rows"] if r["seed"] == ts["chosen_seed"])
        base = dict(setting=name, scenario=scenario, obs=meta["env_kwargs"]["obs_mode"])
        table.append(dict(base, controller=f"{meta['algo']}, mean +- sd over seeds "
                                           f"{[r['seed'] for r in ts['rows']]}",
                          runs=chosen["test"]["runs"],
                          success_rate=f"{ts['test_success_rate_mean']:.3f} +- {ts['test_success_rate_sd']:.3f}",
                          obstacle_hits=f"{ts['test_obstacle_hits_mean']:.1f} +- {ts['test_obstacle_hits_sd']:.1f}",
                          targeting_error_mean_mm=f"{ts['test_targeting_error_mean_mm_mean']:.3f} +- "
                                                  f"{ts['test_targeting_error_mean_mm_sd']:.3f}",
                          training=f"{ts['env_steps_mean']:,.0f} env-steps, {ts['wall_s_mean'] / 60:.1f} +- "
                                   f"{ts['wall_s_sd'] / 60:.1f} min",
                          decision_ms=chosen["test"]["decision_ms"]))
        for r in ts["rows"]:
            t = r["test"]
            tag = " (shipped)" if r is chosen else ""
            table.append(dict(base, controller=f"{meta['algo']} seed {r['seed']}{tag}", runs=t["runs"],
                              success_rate=t["success_rate"], obstacle_hits=t["obstacle_hits"],
                              targeting_error_mean_mm=t["targeting_error_mean_mm"],
                              training=f"{r['env_steps']:,} env-steps, {r['wall_s'] / 60:.1f} min",
                              decision_ms=t["decision_ms"]))
        model = model_rows(scenario, model_csv, os.path.join(out_dir, "model_rows.csv"))
        for m in model:
            table.append(dict(base, obs="estimate (robust-ukf + curvature)", **m,
                              training=f"none (model-based; {m['source']})"))
        verdicts.append(verdict(name, ts, model, floors.get(scenario)) if model
                        else f"**{name}**: no model-based rows in {model_csv}.")
    cols = ["setting", "controller", "runs", "success_rate", "obstacle_hits", "targeting_error_mean_mm", "training",
            "decision_ms"]
    heads = ["setting", "controller", "runs", "success", "obstacle hits", "targeting error (mm)",
             "training (env-steps, wall)", "time per decision (ms)"]
    md = ("# RL policies on the 3-D task beside the model-based controllers\n\n" + provenance()
          + "Test seeds 2000-2999 (the study's `DEFAULT_SEED`; each row's runs in its column), written by "
          "`python -m needle_gym.rl.report3d table`. Policies: each training seed's checkpoint chosen on selection "
          "seeds 100000-100063, the shipped seed on 100200-100399; training wall time on 1 torch thread, a 2-core "
          "machine shared with other jobs. Time per decision (per control period of 0.1 s): the batch's call time "
          "over its live envs for the policies (their records), over every env called for the model-based rows (the "
          "study's table: a finished env runs its next episode).\n\n"
          + markdown_table(table, cols, heads, digits=4) + "\n"
          + "\n\n".join(verdicts) + "\n")
    os.makedirs(out_dir, exist_ok=True)
    atomic_write(os.path.join(out_dir, "table.md"), md)
    write_csv(os.path.join(out_dir, "table.csv"), table)
    return dict(rows=table, verdicts=verdicts)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("select")
    s.add_argument("runs", nargs="+")
    s.add_argument("--ship", default=None, metavar="DEST")
    s.add_argument("--n-test", type=int, default=1000)
    t = sub.add_parser("table")
    t.add_argument("names", nargs="+")
    t.add_argument("--out", default="results/rl3d")
    t.add_argument("--model-csv", default="results/target3d/target3d.csv")
    a = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)  # as the trainer's default: a shared 2-core machine (more threads only thrash)
    if a.cmd == "select":
        res = select_seed3d(a.runs, a.ship, n_test=a.n_test)
        print(json.dumps({k: v for k, v in res.items() if k != "rows"}, indent=1))
        for r in res["rows"]:
            print(r["seed"], "selection", {k: r["selection"][k] for k in _FIGS}, "test",
                  {k: r["test"][k] for k in _FIGS}, f"{r['env_steps']:,} env-steps {r['wall_s']:.0f} s")
    else:
        print("\n".join(write_table3d(a.names, a.out, a.model_csv)["verdicts"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
