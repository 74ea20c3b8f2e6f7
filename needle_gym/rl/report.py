"""Learning curves over training seeds, and shipping a trained policy.

    python -m needle_gym.rl.report curves results/rl/runs/sac-estimate-paper-table3-s{0,1,2} --out results/rl/sac
    python -m needle_gym.rl.report ship results/rl/runs/sac-estimate-paper-table3-s0/best/model policies/NAME

``curves`` merges each run's ``eval_curve.csv`` into ``<out>_curves.csv`` (one row per evaluation and seed) and
plots eval tracking RMSE against env steps and wall time (``<out>_curves.png``, if matplotlib is installed);
it prints the final / best RMSE per seed and their spread. ``ship`` copies a policy's three files
(.zip, .vecnormalize.pkl, .json) to ``policies/NAME.*`` and writes ``policies/NAME.md`` from its settings.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import statistics
import sys

__all__ = ["read_curve", "curves", "ship"]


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
    """Copy ``stem.{zip,vecnormalize.pkl,json}`` to ``dest.*`` and write ``dest.md`` describing its training."""
    from controllers.policy_file import policy_paths, read_policy

    os.makedirs(os.path.dirname(os.path.abspath(dest)), exist_ok=True)
    rec = read_policy(stem)
    meta = rec.meta
    for src, dst in zip(policy_paths(stem), policy_paths(dest)):
        if os.path.exists(src):
            shutil.copy(src, dst)
    tr = meta["training"]
    sel = meta.get("selection")
    lines = [
        f"# {os.path.basename(dest)}", "",
        f"{rec.algo} policy for `{meta['env_id']}`, env settings `{json.dumps(rec.env_kwargs)}`, "
        f"action held for {rec.action_repeat} control periods, history {rec.history}.", "",
        f"- command: `{tr['command']}`",
        f"- training seed: {tr['seed']}",
        f"- env steps (0.05 s periods): {tr['env_steps']:,} ({tr['decisions']:,} decisions over {tr['n_envs']} envs)",
        f"- wall time: {tr['wall_s']:.0f} s ({tr['threads']} torch thread, 2-core machine shared with others)",
        f"- versions: stable-baselines3 {tr['sb3']}, torch {tr['torch']}",
    ] + ([f"- code: git commit {meta['git_commit']}"] if meta.get("git_commit") else [])
    if sel:
        lines.append(f"- selected as the lowest eval tracking RMSE ({sel['eval_tracking_rmse_mm']:.3f} mm) at "
                     f"{sel['timesteps']:,} decisions on {sel['n_eval_episodes']} fixed eval episodes "
                     f"(seed {sel['eval_seed']}, disjoint from the 1,000 test seeds 0..999)")
    if note:
        lines += ["", note]
    lines += ["", "Load: `controllers.policy.PolicyController.load(\"" + os.path.relpath(dest) + ".zip\")`.", ""]
    with open(dest + ".md", "w") as f:
        f.write("\n".join(lines))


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
    a = p.parse_args(argv)
    if a.cmd == "curves":
        print(json.dumps(curves(a.runs, a.out, a.fl_rmse), indent=1))
    else:
        ship(a.stem, a.dest, a.note)
    return 0


if __name__ == "__main__":
    sys.exit(main())
