"""Command lines of the RL part: training (:func:`train_main`), evaluation of a saved policy (:func:`evaluate_main`)
and sweeps on Ray Tune (:func:`sweep_main`).

``needle-gym train`` / ``needle-gym evaluate`` / ``needle-gym sweep`` call these functions
(``scripts/train_rl.py``, the old name of ``needle-gym train``, calls :func:`train_main`). They take ``argv``
(default ``sys.argv[1:]``) and return the exit status. Importing this module imports neither torch nor
stable-baselines3 nor Ray.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

from controllers.history import HISTORY_REDUCE
from controllers.observation import OBS_MODES

__all__ = ["train_main", "evaluate_main", "sweep_main", "train_parser", "evaluate_parser", "sweep_parser"]

TRAIN_DESCRIPTION = """Train an RL policy on NeedleSteering-v0 with stable-baselines3 (needle_gym.rl.train).

examples:
  %(prog)s --algo sac --obs estimate --filter asvd-ukf --seed 0
  %(prog)s --algo ppo --obs measurement --history 10
  %(prog)s --algo sac --obs state --out results/rl/runs/oracle --resume
  %(prog)s --algo sac --hp learning_rate=1e-3 --hp gradient_steps=4

Hyperparameters come from needle_gym/rl/hyperparams/<algo>.yml (rl-zoo's format, one entry for every
scenario); --hp KEY=VALUE overrides one (VALUE parsed as YAML); the options below override the YAML's env
settings. Timesteps count SB3 timesteps = decisions summed over envs (one decision = --action-repeat control
periods of 0.05 s).

Writes into --out: the model, its VecNormalize statistics and settings (model.zip, model.vecnormalize.pkl,
model.json: the effective settings, the git commit and, after the final evaluation, its results), the
best-on-eval policy (best/), checkpoints, eval_curve.csv, TensorBoard logs and final_eval.json (the final and
best policies and feedback linearisation on the same --final-runs seeds).
"""

EVALUATE_DESCRIPTION = """Evaluate a saved policy against feedback linearisation on the same seeded runs
(needle_gym.rl.evaluate).

examples:
  %(prog)s policies/sac_estimate_paper-table3.zip --n-runs 100
  %(prog)s results/rl/runs/sac-state-paper-table3-s0/model --scenario wide-start --json eval.json

Both controllers run the policy's env settings (obs_mode, filter, u_max, ...; the scenario it was trained on
unless --scenario), FL with its default gains at the policy's u_max, fed the same filter's estimate (estimate and
measurement policies) or the true state (state policies). Prints the tracking RMSE of both (mm, pooled over all
periods of all runs), their ratio, terminations, and the per-run RMSE mean with its 95 %% interval.
"""


def _prog(sub: str) -> str:
    """The program name for usage lines and the recorded command: ``python scripts/x.py``, ``needle-gym <sub>``."""
    p = sys.argv[0] if sys.argv and sys.argv[0] else "needle-gym"
    if p.endswith(".py"):
        return f"python {p}"
    base = os.path.basename(p)
    return f"{base} {sub}" if base == "needle-gym" else base


def train_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of :func:`train_main`."""
    from .config import field_default as d

    p = argparse.ArgumentParser(prog=prog, description=TRAIN_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("--algo", default=d("algo").lower(),
      help=f"any SB3 algorithm by name (ppo, sac, td3, a2c, ...; default: {d('algo').lower()})")
    a("--scenario", default=d("scenario"),
      help=f"scenario of the env (default: {d('scenario')})")
    a("--obs", choices=list(OBS_MODES), default=None,
      help="estimate: a filter's estimate; measurement: raw measurements with a history; state: oracle "
           "(default from the YAML: estimate)")
    a("--filter", default=None, help="filter preset for --obs estimate (default from the YAML: asvd-ukf)")
    a("--history", type=int, default=None, help="stacked control-period observations (default from the YAML: 1, "
                                                "10 for --obs measurement)")
    a("--history-stride", type=int, default=None,
      help="frames s control periods apart (each frame's rule: --history-reduce; default 1)")
    a("--history-reduce", choices=list(HISTORY_REDUCE), default=None,
      help="each frame: the last period's observation, the mean of its s periods, or means over blocks doubling "
           "towards the past (controllers.history; default last)")
    a("--action-repeat", type=int, default=None, help="control periods each action is held (default from the "
                                                      "YAML: 10)")
    a("--u-max", type=float, default=None, help="largest rotation speed, rad/s (env default 0.5)")
    a("--seed", type=int, default=None, help="seed of the model and of the run (training env i starts at "
                                             f"needle_gym.seeds.training_seed(seed) + i; default {d('seed')})")
    a("--n-timesteps", type=float, default=None, help="SB3 timesteps (decisions over all envs; default from the "
                                                      "YAML)")
    a("--out", default=None, help="run folder (default results/rl/runs/<algo>-<obs>-<scenario>-s<seed>)")
    a("--eval-freq", type=float, default=None, help="timesteps between evaluations (default from the YAML)")
    a("--n-eval-envs", type=int, default=None, help="episodes per evaluation, one per env (default from the YAML)")
    a("--eval-seed", type=int, default=None,
      help=f"fixed seed of the evaluation env, inside needle_gym.seeds.SELECTION_SEEDS (default {d('eval_seed')})")
    a("--checkpoint-freq", type=float, default=None, help="timesteps between checkpoints (default from the YAML, "
                                                          f"else {d('checkpoint_freq')})")
    a("--init-from", default=None,
      help="start from a saved policy's weights and observation statistics (fine-tuning)")
    a("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    a("--hyperparams", default=None, help="another YAML file in the same layout")
    a("--hp", action="append", default=[], metavar="KEY=VALUE", help="override a hyperparameter (repeatable)")
    a("--threads", type=int, default=None, help=f"torch threads (default {d('threads')}: a shared 2-core machine)")
    a("--no-progress-bar", action="store_true", help="no progress bar")
    a("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    a("--final-runs", type=int, default=1000, help="seeded runs of the final evaluation (0: skip; default 1000)")
    a("--verbose", type=int, default=None, help=f"SB3 verbosity (0, 1, 2; default {d('verbose')})")
    return p


def train_main(argv=None) -> int:
    """Train from the command line (``--help`` for the options); return 0."""
    p = train_parser(_prog("train"))
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)

    from .config import TrainConfig, parse_override
    from .evaluate import final_evaluation
    from .train import train

    overrides = {}
    for item in args.hp:
        try:
            key, value = parse_override(item)
        except ValueError as e:
            p.error(str(e))
        overrides[key] = value
    command = p.prog + " " + " ".join(shlex.quote(a) for a in argv)
    try:
        config = TrainConfig.build(
            args.algo, args.scenario, hyperparams_path=args.hyperparams, hp=overrides, obs=args.obs,
            filter=args.filter, history=args.history, history_stride=args.history_stride,
            history_reduce=args.history_reduce, action_repeat=args.action_repeat, u_max=args.u_max, seed=args.seed,
            n_timesteps=args.n_timesteps, out=args.out, eval_freq=args.eval_freq, n_eval_envs=args.n_eval_envs,
            eval_seed=args.eval_seed, checkpoint_freq=args.checkpoint_freq, resume=args.resume,
            progress_bar=not args.no_progress_bar, tensorboard=not args.no_tensorboard, verbose=args.verbose,
            command=command, threads=args.threads, init_from=args.init_from)
    except (TypeError, ValueError) as e:
        p.error(str(e))
    summary = train(config)
    print(f"trained {summary['algo']} seed {summary['seed']}: {summary['env_steps']:,} env steps "
          f"({summary['decisions']:,} decisions) in {summary['wall_s']:.0f} s -> {summary['out']}")
    if args.final_runs > 0:
        res = final_evaluation(summary["out"], n_runs=args.final_runs)
        print(json.dumps(res, indent=1))
    return 0


def evaluate_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of :func:`evaluate_main`."""
    p = argparse.ArgumentParser(prog=prog, description=EVALUATE_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("policy", help="a saved policy: its .zip, .json or stem (e.g. policies/sac_estimate_paper-table3.zip)")
    a("--n-runs", type=int, default=1000, help="seeded runs per controller (default 1000)")
    a("--seed", type=int, default=0, help="run i uses seed + i (default 0)")
    a("--scenario", default=None, help="evaluate on this scenario instead of the policy's own")
    a("--max-time", type=float, default=None, help="episode length, s (default: the env's, 100 s)")
    a("--start-state", type=float, nargs=3, default=None, metavar=("X", "BETA", "GAMMA"),
      help="start every run here ([x mm, beta rad, gamma rad]; default: the scenario's draws)")
    a("--json", default=None, metavar="PATH", help="also write the full results to PATH")
    a("--write-record", "--write-evaluation", dest="write_record", action="store_true",
      help="store the evaluation block in the policy's JSON (controllers.policy_file; needle_gym.rl.records): "
           "only for the policy's own setting on test seeds 0..N-1 (no --scenario, --max-time, --start-state, "
           "--seed)")
    return p


def evaluate_main(argv=None) -> int:
    """Evaluate a saved policy against FL from the command line (``--help``); return 0."""
    p = evaluate_parser(_prog("evaluate"))
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.n_runs < 1:
        p.error(f"--n-runs must be >= 1, got {args.n_runs}")

    from controllers.policy_file import policy_paths

    from .evaluate import evaluate_policy_vs_fl

    if not os.path.exists(policy_paths(args.policy)[0]):
        p.error(f"no saved policy at {args.policy!r}: {policy_paths(args.policy)[0]} is missing")
    if args.write_record:
        if args.scenario or args.max_time or args.start_state or args.seed != 0:
            p.error("--write-record records the policy's own setting on the test seeds 0..N-1: drop --scenario, "
                    "--max-time, --start-state and --seed")
        from .records import write_evaluation_record

        block = write_evaluation_record(args.policy, n_runs=args.n_runs)
        print(json.dumps({k: block[k] for k in ("seeds", "policy", "fl", "ratio_rmse")}, indent=1, default=float))
        return 0
    env = {k: v for k, v in (("scenario", args.scenario), ("max_time", args.max_time)) if v is not None}
    res = evaluate_policy_vs_fl(args.policy, n_runs=args.n_runs, seed=args.seed, start_state=args.start_state,
                                **env)
    pol, fl = res["policy"], res["fl"]
    print(f"{args.policy}: {args.n_runs} runs, seeds {args.seed}..{args.seed + args.n_runs - 1}, "
          f"policy on {res['env_kwargs'].get('obs_mode')}, FL on {res['fl_obs']}")
    for name, r in (("policy", pol), ("FL", fl)):
        print(f"  {name:6s} rmse {r['rmse_mm']:.4f} mm  run rmse {r['run_rmse_mean_mm']:.4f} "
              f"+- {r['run_rmse_ci95_mm']:.4f} mm  terminated {r['terminated']}")
    print(f"  ratio (policy / FL) {res['ratio_rmse']:.4f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1, default=float)
    return 0


SWEEP_DESCRIPTION = """Train several seeds and/or search hyperparameters with Ray Tune (needle_gym.rl.sweep).

examples:
  %(prog)s needle_gym/rl/sweeps/example.yml                   # a local Ray on this machine's CPUs
  %(prog)s my_sweep.yml --ray 10.0.0.1:6379                   # a running cluster (ray start --head ...)
  %(prog)s my_sweep.yml --num-cpus 2 --out results/rl/sweeps

The sweep file (keys: needle_gym/rl/sweep_spec.py; a complete one: needle_gym/rl/sweeps/example.yml) gives the
trainer's base settings, the search space, the searcher (random, grid, optuna) and the metric. Each trial reports
its evaluation tracking RMSE at every evaluation with a checkpoint of its policy. Writes into --out/<name>/:
Tune's experiment, runs/<trial>/ (the trainer's run folders), policies/<trial>.* (each trial's best checkpoint as
a policy file), trials.csv, leaderboard.csv and leaderboard.md (mean and spread over seeds per configuration).
Run the same command again to resume an interrupted sweep (Tuner.restore).
"""


def sweep_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of :func:`sweep_main`."""
    p = argparse.ArgumentParser(prog=prog, description=SWEEP_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("config", help="the sweep's YAML file")
    a("--ray", default=None, metavar="ADDRESS", help="a running Ray cluster, HEAD:PORT (default: start a local Ray)")
    a("--num-cpus", type=int, default=None, help="CPUs of the local Ray (default: all; ignored with --ray)")
    a("--out", default=None, help="parent folder of the sweep's folder (default results/rl/sweeps)")
    a("--verbose", type=int, default=1, choices=(0, 1, 2, 3), help="Tune's verbosity (default 1)")
    return p


def sweep_main(argv=None) -> int:
    """Run or resume a sweep from the command line (``--help``); return 0."""
    p = sweep_parser(_prog("sweep"))
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.num_cpus is not None and args.num_cpus < 1:
        p.error(f"--num-cpus must be >= 1, got {args.num_cpus}")

    from .sweep import DEFAULT_OUT, format_leaderboard, run_sweep
    from .sweep_spec import load_sweep

    try:
        spec = load_sweep(args.config)
    except ValueError as e:
        p.error(f"{args.config}: {e}")
    res = run_sweep(spec, out=args.out or DEFAULT_OUT, ray_address=args.ray, num_cpus=args.num_cpus,
                    verbose=args.verbose)
    done = sum(t["status"] == "done" for t in res["trials"])
    print(f"{spec.name}: {done} of {len(res['trials'])} trials finished{' (resumed)' if res['resumed'] else ''}"
          f" -> {res['dir']}")
    for t in res["trials"]:
        if t["status"] != "done":
            print(f"  trial {t['trial_id']} {t['params']} seed {t['seed']} failed: {t['error']}")
    print(format_leaderboard(res["leaderboard"], spec.metric))
    return 0 if done == len(res["trials"]) else 1
