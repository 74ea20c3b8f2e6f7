"""Learning curves over training seeds, and shipping a trained policy.

    python -m needle_gym.rl.report curves results/rl/runs/sac-estimate-paper-table3-s{0,1,2} --out results/rl/sac
    python -m needle_gym.rl.report ship results/rl/runs/sac-estimate-paper-table3-s0/best/model DEST

``curves`` merges each run's ``eval_curve.csv`` into ``<out>_curves.csv`` (one row per evaluation and seed) and
plots eval tracking RMSE against env steps and wall time (``<out>_curves.png``, if matplotlib is installed);
it prints the final / best RMSE per seed and their spread. ``ship`` copies a policy's three files
(.zip, .vecnormalize.pkl, .json) to ``DEST.*`` and writes ``DEST.md`` from its settings
(the shipped policies' folder: ``controllers/policies/`` in a checkout, package data when installed).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import sys

__all__ = ["read_curve", "curves", "ship", "select_seed", "SELECTION_RUNS"]

#: the selection seeds that choose among training seeds: the second half of needle_gym.seeds.SELECTION_SEEDS (the
#: first half holds the eval callback's episodes, which chose each seed's checkpoint)
SELECTION_RUNS = (100_500, 500)


def read_curve(run: str) -> list[dict]:
    with open(os.path.join(run, "eval_curve.csv")) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def curves(runs: list[str], out: str, fl_rmse: float | None = None) -> dict:
    """Merge the runs' eval curves into ``out_curves.csv`` / ``.png``; return per-seed final and best figures."""
    rows, per = [], {}
    for run in runs:
        c = read_curve(run)
        with open(os.path.join(run, "train_summary.json")) as f:
            s = json.load(f)
        for r in c:
            rows.append({"run": os.path.basename(os.path.normpath(run)), "seed": s["seed"], **r})
        per[run] = dict(seed=s["seed"], final_eval_rmse_mm=c[-1]["tracking_rmse_mm"],
                        best_eval_rmse_mm=min(r["tracking_rmse_mm"] for r in c), env_steps=s["env_steps"],
                        decisions=s["decisions"], wall_s=s["wall_s"])
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + "_curves.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
        for run in runs:
            c = read_curve(run)
            lab = f"seed {per[run]['seed']}"
            axes[0].plot([r["env_steps"] / 1e6 for r in c], [r["tracking_rmse_mm"] for r in c], label=lab)
            axes[1].plot([r["wall_s"] / 60 for r in c], [r["tracking_rmse_mm"] for r in c], label=lab)
        for ax, xl in zip(axes, ("env steps (millions of 0.05 s periods)", "wall time (min)")):
            if fl_rmse:
                ax.axhline(fl_rmse, color="k", ls="--", lw=1, label="FL (same filter)")
                ax.axhline(1.1 * fl_rmse, color="grey", ls=":", lw=1, label="1.1 x FL")
            ax.set_xlabel(xl)
            ax.set_ylabel("eval tracking RMSE (mm)")
            ax.set_ylim(0, 4)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out + "_curves.png", dpi=110)
        plt.close(fig)
    except ImportError:  # pragma: no cover
        pass
    fin = [p["final_eval_rmse_mm"] for p in per.values()]
    best = [p["best_eval_rmse_mm"] for p in per.values()]
    summary = dict(per_seed=per, final_mean=statistics.mean(fin), final_sd=statistics.pstdev(fin),
                   final_min=min(fin), final_max=max(fin), best_mean=statistics.mean(best),
                   best_sd=statistics.pstdev(best), best_min=min(best), best_max=max(best))
    with open(out + "_spread.json", "w") as f:
        json.dump(summary, f, indent=1)
    return summary


def ship(stem: str, dest: str, note: str = "") -> None:
    """Copy ``stem.{zip,vecnormalize.pkl,json,weights.npz}`` to ``dest.*`` (the record's ``network.file`` renamed
    with it) and write ``dest.md`` describing its training."""
    from needle_gym.controllers.policy_data import network_path
    from needle_gym.controllers.policy_file import SHIPPED_DIR, policy_paths, read_policy
    from needle_gym.rl.config import ENV_ID

    os.makedirs(os.path.dirname(os.path.abspath(dest)), exist_ok=True)
    rec = read_policy(stem)
    meta = rec.meta
    for src, dst in zip(policy_paths(stem) + (network_path(stem),), policy_paths(dest) + (network_path(dest),)):
        if os.path.exists(src):
            shutil.copy(src, dst)
    if meta.get("network"):
        meta = dict(meta, network=dict(meta["network"], file=os.path.basename(network_path(dest))))
        with open(dest + ".json", "w") as f:
            json.dump(meta, f, indent=1)
    tr = meta["training"]
    sel = meta.get("selection")
    lines = [
        f"# {os.path.basename(dest)}", "",
        f"{rec.algo} policy for `{meta['env_id']}`, env settings `{json.dumps(rec.env_kwargs)}`, "
        f"action held for {rec.action_repeat} control periods, history {rec.history}.", "",
        f"- command: `{tr['command']}`",
        f"- training seed: {tr['seed']}",
        f"- env steps ({'0.1' if meta['env_id'] != ENV_ID else '0.05'} s periods): {tr['env_steps']:,} "
        f"({tr['decisions']:,} decisions over {tr['n_envs']} envs)",
        f"- wall time: {tr['wall_s']:.0f} s ({tr['threads']} torch thread, 2-core machine shared with others)",
        f"- versions: stable-baselines3 {tr['sb3']}, torch {tr['torch']}",
    ] + ([f"- code: git commit {meta['git_commit']}"] if meta.get("git_commit") else [])
    if sel and "eval_success_rate" in sel:  # the 3-D task's selection (needle_gym.rl.callbacks.EvalTargeting)
        lines.append(f"- selected as the best eval success rate ({100 * sel['eval_success_rate']:.1f} %, "
                     f"{sel['eval_obstacle_hits']} obstacle hits, targeting error "
                     f"{sel['eval_targeting_error_mm']:.3f} mm) at {sel['timesteps']:,} decisions on "
                     f"{sel['n_eval_episodes']} fixed eval episodes (seeds from {sel['eval_seed']}, selection seeds)")
    elif sel:
        lines.append(f"- selected as the lowest eval tracking RMSE ({sel['eval_tracking_rmse_mm']:.3f} mm) at "
                     f"{sel['timesteps']:,} decisions on {sel['n_eval_episodes']} fixed eval episodes "
                     f"(seed {sel['eval_seed']}, disjoint from the 1,000 test seeds 0..999)")
    if note:
        lines += ["", note]
    shipped = os.path.dirname(os.path.abspath(dest)) == os.path.abspath(SHIPPED_DIR)
    where = os.path.basename(dest) if shipped else os.path.relpath(dest) + ".zip"
    lines += ["", f"Load: `needle_gym.controllers.policy.PolicyController.load(\"{where}\")`.", ""]
    with open(dest + ".md", "w") as f:
        f.write("\n".join(lines))


def select_seed(runs: list[str], dest: str | None = None, *, n_test: int = 1000, n_select: int | None = None) -> dict:
    """Pick one training seed of a setting by validation and evaluate every seed on the test seeds.

    Each run's checkpoint is its ``best/model`` (chosen by the eval callback on its selection seeds). Each is run
    on :data:`SELECTION_RUNS` (the policy alone; ``n_select``: fewer of them) and on test seeds
    ``0 .. n_test - 1`` with FL (default gains, fed as :func:`~needle_gym.rl.evaluate.fl_feed` says: the same
    filter, or the true state for a true-state policy; FL run once for the setting); its evaluation
    block is written into ``best/model.json`` (:mod:`needle_gym.rl.records`). The seed with the lowest
    selection RMSE is shipped to ``dest`` (if given, :func:`ship`) with a note giving every seed's figures and
    the mean and spread over seeds. Returns the table.
    """
    from needle_gym.controllers.policy import PolicyController
    from needle_gym.controllers.policy_file import write_evaluation
    from needle_gym.rl.evaluate import evaluation_block, fl_feed, policy_env_kwargs
    from needle_gym.seeds import SELECTION_SEEDS, TEST_SEEDS
    from needle_gym.studies.evaluate import evaluate_controller, fl_controller

    s0, n_sel = SELECTION_RUNS
    n_sel = n_sel if n_select is None else int(n_select)
    assert s0 in SELECTION_SEEDS and s0 + n_sel - 1 in SELECTION_SEEDS and n_test <= len(TEST_SEEDS)
    rows, fl, kw0 = [], None, None
    for run in runs:
        stem = os.path.join(run, "best", "model")
        pol = PolicyController.load(stem)
        kw = policy_env_kwargs(pol)
        # the figures of a run already evaluated the same way (same runs, same model file) are read back
        cache_path, key = os.path.join(run, "best", "select_eval.json"), [s0, n_sel, n_test, kw,
                                                                           "fl fed " + fl_feed(kw)[0]]
        cache = {}
        if os.path.exists(cache_path) and os.path.getmtime(cache_path) > os.path.getmtime(stem + ".zip"):
            with open(cache_path) as f:
                cache = json.load(f)
            cache = cache if cache.get("key") == key else {}
        if kw0 is None:
            kw0 = kw
            fl_mode, fl_kw = fl_feed(kw)  # FL fed as in the policy's record (evaluate_policy_vs_fl)
            fl = cache.get("fl") or evaluate_controller(fl_controller(kw.get("u_max", 0.5)), n_runs=n_test,
                                                        seed=TEST_SEEDS.start, obs_mode=fl_mode, **fl_kw)
        if kw != kw0:
            raise ValueError(f"{run}: env settings {kw} differ from the first run's {kw0}")
        sel = cache.get("sel") or evaluate_controller(pol, n_runs=n_sel, seed=s0, **kw)
        test = cache.get("test") or evaluate_controller(pol, n_runs=n_test, seed=TEST_SEEDS.start, **kw)
        with open(cache_path, "w") as f:
            json.dump(dict(key=key, sel=sel, test=test, fl=fl), f, indent=1)
        res = dict(policy=test, fl=fl, ratio_rmse=test["rmse_mm"] / fl["rmse_mm"], env_kwargs=kw,
                   fl_obs=fl_mode, fl_kwargs={})
        write_evaluation(stem, evaluation_block(res, command=f"python -m needle_gym.rl.report select {run}"))
        with open(os.path.join(run, "train_summary.json")) as f:
            trained = json.load(f)
        rows.append(dict(run=run, seed=trained["seed"], selection_rmse_mm=sel["rmse_mm"],
                         selection_terminated=sel["terminated"], test_rmse_mm=test["rmse_mm"],
                         test_rmse_ci95_mm=test["rmse_ci95_mm"], test_terminated=test["terminated"],
                         ratio_to_fl=res["ratio_rmse"], env_steps=trained.get("env_steps"),
                         wall_s=trained.get("wall_s")))
    best = min(rows, key=lambda r: r["selection_rmse_mm"])
    t = [r["test_rmse_mm"] for r in rows]
    summary = dict(rows=rows, chosen_seed=best["seed"], fl_test_rmse_mm=fl["rmse_mm"],
                   fl_test_terminated=fl["terminated"], test_mean_mm=statistics.mean(t),
                   test_sd_mm=statistics.stdev(t) if len(t) > 1 else 0.0, test_min_mm=min(t), test_max_mm=max(t),
                   selection_seeds=f"{s0}..{s0 + n_sel - 1}", test_seeds=f"0..{n_test - 1}")
    if dest:
        note = _seeds_note(rows, best, summary, n_sel, n_test, fl, fl_mode)
        ship(os.path.join(best["run"], "best", "model"), dest, note=note)
        write_evaluation(dest, summary, key="training_seeds")
    return summary


def _seeds_note(rows, best, summary, n_sel: int, n_test: int, fl: dict, fl_mode: str) -> str:
    """The shipped policy's note: every training seed's selection and test figures, their mean and spread, FL."""
    lines = [f"Training seeds {', '.join(str(r['seed']) for r in rows)} (env i of seed s starts at "
             "`needle_gym.seeds.training_seed(s) + i`), each seed's checkpoint its `best/model` (the eval "
             "callback's 16 episodes, selection seeds from 100000); the seed shipped is the one with the lowest "
             f"RMSE on the selection seeds {summary['selection_seeds']}, not the test seeds. Written by "
             "`needle_gym.rl.report.select_seed`.", "",
             f"| seed | selection RMSE (mm), terminated | test RMSE {summary['test_seeds']} (mm, 95 % CI), "
             "terminated | x FL |", "|---|---|---|---|"]
    for r in rows:
        b = "**" if r is best else ""
        lines.append(f"| {b}{r['seed']}{b} | {r['selection_rmse_mm']:.4f}, {r['selection_terminated']}/{n_sel} | "
                     f"{r['test_rmse_mm']:.4f} +- {r['test_rmse_ci95_mm']:.4f}, {r['test_terminated']}/{n_test} "
                     f"| {r['ratio_to_fl']:.3f} |")
    spread = (f"Over the {len(rows)} seeds on the test seeds: mean {summary['test_mean_mm']:.4f} mm, sd "
              f"{summary['test_sd_mm']:.4f} mm, range {summary['test_min_mm']:.4f} .. "
              f"{summary['test_max_mm']:.4f} mm. " if len(rows) > 1 else "One training seed. ")
    lines += ["", spread + f"FL (default gains, fed {'the true state' if fl_mode == 'state' else 'the same filter'}"
              f"): {fl['rmse_mm']:.4f} mm, {fl['terminated']}/{n_test} terminated."]
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("curves")
    c.add_argument("runs", nargs="+")
    c.add_argument("--out", required=True)
    c.add_argument("--fl-rmse", type=float, default=None)
    s = sub.add_parser("ship")
    s.add_argument("stem")
    s.add_argument("dest")
    s.add_argument("--note", default="")
    c = sub.add_parser("select")
    c.add_argument("runs", nargs="+")
    c.add_argument("--ship", default=None, metavar="DEST")
    c.add_argument("--n-test", type=int, default=1000)
    a = p.parse_args(argv)
    if a.cmd == "curves":
        print(json.dumps(curves(a.runs, a.out, a.fl_rmse), indent=1))
    elif a.cmd == "select":
        print(json.dumps(select_seed(a.runs, a.ship, n_test=a.n_test), indent=1))
    else:
        ship(a.stem, a.dest, a.note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
