"""Policy records written by code: the evaluation block of a saved policy, and the upgrade of the older records.

    python -m needle_gym.rl.records evaluate sac_estimate_wide-start               # (re)write its evaluation
    python -m needle_gym.rl.records upgrade path/to/OLD_POLICY                    # needle-gym-policy/1 -> /2
    needle-gym evaluate NAME --write-record                                       # the same as ``evaluate``
    python -m needle_gym.rl.records table [--baselines results/baselines/baselines.csv]  # the policies' table

:func:`write_evaluation_record` evaluates a policy and feedback linearisation (default gains, the policy's
``u_max``, fed the same filter) on the first ``n_runs`` test seeds (``needle_gym.seeds.TEST_SEEDS``, 1,000 by
default) in the policy's own setting and stores :func:`~needle_gym.rl.evaluate.evaluation_block` in its JSON.

:func:`upgrade_record` turns a ``needle-gym-policy/1`` file (written by the trainer before the effective settings
were recorded: its ``training.hyperparams`` is the YAML entry, not what ran) into ``needle-gym-policy/2``:

* ``config``: the run's effective :class:`~needle_gym.rl.config.TrainConfig`, rebuilt by the same code path as
  training (``TrainConfig.build``) from the recorded command line and the recorded YAML entry;
* ``provenance.checks``: each setting of that config compared with what the run itself left: the SB3 model's
  saved data (seed, n_envs, total timesteps, the algorithm's arguments, the observation space's size, the
  TensorBoard folder), the VecNormalize statistics (clip, gamma, normalised rewards) and the JSON's own
  top-level acting settings (``env_kwargs``, ``action_repeat``, history). Any mismatch raises ``ValueError``;
  what no file of the run holds is listed under ``provenance.unknown`` (the git commit: null);
* ``provenance.yaml_entry``: the YAML entry the old record kept under ``training.hyperparams`` (the run's
  defaults before its command line; kept so the upgrade can be checked again, :func:`downgrade_for_check`);
* ``training.train_env_seeds``: how the old trainer seeded its envs (env i at ``seed + i``, test seeds);
* ``evaluation``: written again by :func:`write_evaluation_record`.

The acting settings (what :class:`~needle_gym.controllers.policy_file.PolicyFile` reads) are not changed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shlex
import sys
import tempfile

from needle_gym.controllers.policy_file import FORMAT, PolicyFile, policy_paths, read_normalization, write_evaluation
from needle_gym.seeds import TEST_SEEDS

__all__ = ["write_evaluation_record", "recover_config", "upgrade_record", "downgrade_for_check", "policies_table",
           "main"]


def write_evaluation_record(path: str, *, n_runs: int = 1000) -> dict:
    """Evaluate the policy at ``path`` and FL on test seeds ``0 .. n_runs - 1`` in its own setting; write the
    ``evaluation`` block into its JSON; return the block."""
    from needle_gym.rl.evaluate import evaluate_policy_vs_fl, evaluation_block

    if isinstance(n_runs, bool) or not isinstance(n_runs, int) or not 2 <= n_runs <= len(TEST_SEEDS):
        raise ValueError(f"n_runs must be an int in 2..{len(TEST_SEEDS)} (test seeds), got n_runs={n_runs!r}")
    res = evaluate_policy_vs_fl(path, n_runs=n_runs, seed=TEST_SEEDS.start)
    stem = policy_paths(path)[0][: -len(".zip")]
    block = evaluation_block(res, command=f"python -m needle_gym.rl.records evaluate {stem} --n-runs {n_runs}")
    write_evaluation(path, block)
    return block


def _recorded_argv(command: str) -> list[str]:
    """The arguments after the program (``... scripts/train_rl.py`` or ``needle-gym train``) of a command."""
    words = shlex.split(command)
    for i, w in enumerate(words):
        if w.endswith("train_rl.py") or w == "train":
            return words[i + 1:]
    raise ValueError(f"cannot find the training program in the recorded command {command!r}")


def recover_config(meta: dict) -> dict:
    """The effective ``TrainConfig`` (as a dict) of the run that wrote the old record ``meta``: its recorded
    command line parsed by today's ``needle-gym train`` parser, the YAML entry it recorded, built by
    ``TrainConfig.build`` (as training does)."""
    import yaml

    from needle_gym.rl.config import TrainConfig, parse_override, zoo_file_data
    from needle_gym.rl.parsers import train_parser

    tr = meta["training"]
    args = train_parser().parse_args(_recorded_argv(tr["command"]))
    with tempfile.TemporaryDirectory() as d:
        hp_path = os.path.join(d, f"{args.algo}.yml")
        with open(hp_path, "w") as f:
            yaml.safe_dump(zoo_file_data(tr["hyperparams"], args.env), f)
        config = TrainConfig.build(
            args.algo, args.scenario, env_id=args.env, hyperparams_path=hp_path,
            hp=dict(parse_override(h) for h in args.hp),
            obs=args.obs, filter=args.filter, history=args.history, history_stride=args.history_stride,
            history_reduce=args.history_reduce, action_repeat=args.action_repeat, u_max=args.u_max, seed=args.seed,
            n_timesteps=args.n_timesteps, out=args.out, eval_freq=args.eval_freq, n_eval_envs=args.n_eval_envs,
            eval_seed=args.eval_seed, checkpoint_freq=args.checkpoint_freq, resume=args.resume,
            progress_bar=not args.no_progress_bar, tensorboard=not args.no_tensorboard, verbose=args.verbose,
            command=tr["command"], threads=args.threads, init_from=args.init_from)
    return config.replace(hyperparams_path=None).to_dict()


def _checks(meta: dict, cfg: dict, stem: str) -> dict:
    """``{setting: "value (source)"}`` for each setting of ``cfg`` that a file of the run confirms;
    ``ValueError`` on a mismatch."""
    from stable_baselines3.common.save_util import load_from_zip_file

    data, _, _ = load_from_zip_file(policy_paths(stem)[0], device="cpu", print_system_info=False)
    hp = cfg["hyperparams"]
    out = {}

    def check(name, recorded, effective, source):
        if recorded != effective:
            raise ValueError(f"{stem}: {name} is {recorded!r} in {source} but {effective!r} in the recovered config")
        out[name] = f"{effective!r} ({source})"

    zip_src = "the SB3 model's saved data"
    check("seed", data["seed"], cfg["seed"], zip_src)
    check("n_envs", data["n_envs"], cfg["n_envs"], zip_src)
    check("n_timesteps", data["_total_timesteps"], cfg["n_timesteps"], zip_src + " (_total_timesteps)")
    check("decisions at this checkpoint", data["num_timesteps"], meta["training"]["decisions"], zip_src)
    for k in ("buffer_size", "batch_size", "learning_starts", "tau", "gamma", "gradient_steps", "learning_rate",
              "ent_coef"):
        if k in hp:
            check(k, data[k], hp[k], zip_src)
    check("net_arch", data["policy_kwargs"].get("net_arch"), hp.get("policy_kwargs", {}).get("net_arch"), zip_src)
    if data.get("tensorboard_log"):
        check("out", os.path.dirname(os.path.normpath(data["tensorboard_log"])), os.path.normpath(cfg["out"]),
              zip_src + " (tensorboard_log)")
    width = cfg["history"] * len(meta["obs_names"])
    check("observation size (history x frame)", tuple(data["observation_space"].shape), (width,), zip_src)
    vn = read_normalization(stem)
    if vn is not None:
        import pickle

        with open(policy_paths(stem)[1], "rb") as f:
            raw = pickle.load(f)  # noqa: S301 (our own VecNormalize.save)
        src = "the VecNormalize statistics"
        for k in ("norm_obs", "norm_reward", "clip_obs", "gamma"):
            check(f"normalize.{k}", getattr(raw, k), cfg["normalize"].get(k, getattr(raw, k)), src)
    src = "the record's own acting settings"
    env = {k: v for k, v in meta["env_kwargs"].items() if k != "reference"}
    check("env_kwargs", env, cfg["env_kwargs"], src)
    for k in ("action_repeat", "history", "history_stride", "history_reduce"):
        check(k, PolicyFile.from_meta(meta).__getattribute__(k), cfg[k], src)
    check("threads", meta["training"]["threads"], cfg["threads"], "the record's training block")
    check("command", meta["training"]["command"], cfg["command"], "the record's training block")
    if meta.get("selection"):
        check("eval_seed", meta["selection"]["eval_seed"], cfg["eval_seed"], "the record's selection block")
        check("n_eval_envs", meta["selection"]["n_eval_episodes"], cfg["n_eval_envs"], "the record's selection block")
    return out


def upgrade_record(path: str, *, n_runs: int = 1000, evaluate: bool = True) -> dict:
    """Rewrite the ``needle-gym-policy/1`` JSON of the policy at ``path`` as ``needle-gym-policy/2`` (see the
    module docstring); with ``evaluate`` also write its evaluation block. Return the new JSON dict."""
    from needle_gym.controllers.policy_file import write_json

    stem = policy_paths(path)[0][: -len(".zip")]
    meta_path = policy_paths(path)[2]
    with open(meta_path) as f:
        meta = json.load(f)
    if meta.get("format") == FORMAT:
        raise ValueError(f"{meta_path} is already {FORMAT}")
    before = PolicyFile.from_meta(meta)
    cfg = recover_config(meta)
    checks = _checks(meta, cfg, stem)
    tr = dict(meta["training"])
    yaml_entry = tr.pop("hyperparams")
    n = cfg["n_envs"]
    tr["train_env_seeds"] = (f"env i of {n} started at seed + i = {cfg['seed']}..{cfg['seed'] + n - 1}: test seeds "
                             "(the trainer before issue 11; needle_gym.seeds.training_seed since)")
    new = {k: v for k, v in meta.items() if k not in ("evaluation", "training")}
    new.update(format=FORMAT, config=cfg, git_commit=None, training=tr, evaluation=None, provenance=dict(
        how="upgraded from needle-gym-policy/1 by needle_gym.rl.records.upgrade_record: config rebuilt with "
            "TrainConfig.build from training.command and the YAML entry recorded in training.hyperparams",
        checks=checks, yaml_entry=yaml_entry,
        unknown=["git_commit (the old record did not keep it)", "the training code's version beyond sb3/torch",
                 "eval_freq, the training reward (scale, floor), policy, train_freq: from the recorded command line "
                 "and YAML entry only (no file of the run confirms them)",
                 "checkpoint_freq, verbose: today's defaults (no file of the run holds them; neither changes what is "
                 "learnt)"]))
    if PolicyFile.from_meta(new) != dataclasses.replace(before, format=FORMAT):
        raise ValueError(f"{meta_path}: the upgrade would change the acting settings")
    write_json(meta_path, new)
    if evaluate:
        write_evaluation_record(stem, n_runs=n_runs)
    with open(meta_path) as f:
        return json.load(f)


def downgrade_for_check(meta: dict) -> dict:
    """The ``needle-gym-policy/1`` record an upgraded ``meta`` came from (its settings, training block and YAML
    entry; no config, commit or evaluation): :func:`upgrade_record` of it must give ``meta``'s config again."""
    from needle_gym.controllers.policy_file import READABLE_FORMATS

    prov = meta["provenance"]
    old = {k: v for k, v in meta.items() if k not in ("config", "git_commit", "provenance", "evaluation")}
    tr = {k: v for k, v in meta["training"].items() if k != "train_env_seeds"}
    old.update(format=READABLE_FORMATS[0], training={**tr, "hyperparams": prov["yaml_entry"]}, evaluation=None)
    return old


def _observations(meta: dict) -> str:
    kw, mode = meta["env_kwargs"], meta["env_kwargs"].get("obs_mode", "estimate")
    what = {"state": "true state (oracle)", "estimate": f"{str(kw.get('filter', '')).upper()} estimate"}.get(
        mode, f"raw measurements (no filter), {meta['history']} frames, stride {meta.get('history_stride', 1)}, "
              f"{meta.get('history_reduce', 'last')}")
    return f"{what}; action held {meta['action_repeat']} periods"


def _best_baseline(rows: list[dict], meta: dict) -> str:
    """The lowest-RMSE model-based row of the baselines table on the policy's own setting (its scenario, no
    fixed start, its u_max)."""
    from needle_gym.studies.settings import SETTINGS

    kw = meta["env_kwargs"]
    own = [s.name for s in SETTINGS.values() if s.scenario_name == kw.get("scenario", "paper-table3")
           and s.x0 is None and s.u_max == float(kw.get("u_max", 0.5))]
    cand = [r for r in rows if r["setting"] in own and not r["controller"].startswith("RL")]
    if not cand:
        return "-"
    b = min(cand, key=lambda r: float(r["rmse_mm"]))
    return f"{float(b['rmse_mm']):.4g}, {b['controller']}, {b['terminated']}/{b['n_runs']} terminated"


def policies_table(policies_dir: str | None = None, baselines_csv: str | None = None) -> str:
    """The Markdown table of the shipped policies (controllers/policies/README.md) from their records alone:
    observations, setting, the evaluation block's test-seed RMSE (pooled, per-run mean with its 95 % interval,
    terminations), the training seeds (``training_seeds``: each seed's test RMSE, their mean and sd, the seed
    shipped; chosen on selection seeds), default FL in the same comparison; with ``baselines_csv`` (written by
    ``needle-gym baselines``) also the best model-based row of the policy's own setting."""
    import csv
    import glob

    from needle_gym.envs.settings import DEFAULT_FILTER
    from needle_gym.rl.config import ENV_ID
    from needle_gym.rl.shipped import POLICIES_DIR

    rows = []
    if baselines_csv:
        with open(baselines_csv) as f:
            rows = list(csv.DictReader(f))
    heads = ["policy", "observations", "setting", "tracking RMSE (mm), test seeds", "training seeds (test RMSE)",
             "default FL, same seeds"] + (["best model-based baseline (same seeds)"] if baselines_csv else [])
    lines = ["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
    for path in sorted(glob.glob(os.path.join(policies_dir or POLICIES_DIR, "*.json"))):
        with open(path) as f:
            meta = json.load(f)
        if meta.get("env_id", ENV_ID) != ENV_ID:  # the 3-D task's: their table is needle_gym.rl.report3d's
            continue
        ev, kw = meta["evaluation"], meta["env_kwargs"]
        p, fl = ev["policy"], ev["fl"]
        ts = meta.get("training_seeds")
        if ts:
            seeds = " / ".join(f"{'**' if r['seed'] == ts['chosen_seed'] else ''}{r['seed']}: {r['test_rmse_mm']:.3f}"
                               f"{'**' if r['seed'] == ts['chosen_seed'] else ''}" for r in ts["rows"])
            seeds += (f"; mean {ts['test_mean_mm']:.3f}, sd {ts['test_sd_mm']:.3f}" if len(ts["rows"]) > 1 else "")
        else:
            seeds = f"{meta['training']['seed']} (" + ("training seeds" if meta["training"].get("train_env_seeds")
                                                         is None else "first episodes on test seeds") + ")"
        fed = "true state" if ev["fl_obs"] == "state" else f"{kw.get('filter', DEFAULT_FILTER).upper()} estimate"
        cells = [f"`{os.path.basename(path)[:-5]}`", _observations(meta),
                 f"{ev['scenario']}, u_max {float(kw.get('u_max', 0.5)):g}",
                 f"{p['rmse_mm']:.4f} (per run {p['run_rmse_mean_mm']:.4f} ± {p['run_rmse_ci95_mm']:.4f}), "
                 f"{p['terminated']}/{ev['n_runs']} terminated, seeds {ev['seeds']}", seeds,
                 f"{fl['rmse_mm']:.4f}, {fl['terminated']}/{ev['n_runs']} terminated (fed the {fed})"]
        if baselines_csv:
            cells.append(_best_baseline(rows, meta))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("cmd", choices=("evaluate", "upgrade", "table"))
    p.add_argument("policies", nargs="*", help="policy stems (evaluate, upgrade); table: the folder "
                                                    "(default: the shipped policies)")
    p.add_argument("--n-runs", type=int, default=1000)
    p.add_argument("--baselines", default=None, help="table: baselines.csv of needle-gym baselines")
    a = p.parse_args(argv)
    if a.cmd == "table":
        print(policies_table(a.policies[0] if a.policies else None, a.baselines), end="")
        return 0
    for pol in a.policies:
        if a.cmd == "upgrade":
            meta = upgrade_record(pol, n_runs=a.n_runs)
            block = meta["evaluation"]
        else:
            block = write_evaluation_record(pol, n_runs=a.n_runs)
        print(pol, json.dumps({k: block[k] for k in ("seeds", "policy", "fl", "ratio_rmse")}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
