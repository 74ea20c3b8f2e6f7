"""Command lines of the RL part: training (:func:`train_main`), evaluation of a saved policy (:func:`evaluate_main`)
and sweeps on Ray Tune (:func:`sweep_main`).

``needle-gym train`` / ``needle-gym evaluate`` / ``needle-gym sweep`` call these functions
(``scripts/train_rl.py``, the old name of ``needle-gym train``, calls :func:`train_main`). They take ``argv``
(default ``sys.argv[1:]``) and return the exit status. Importing this module imports neither torch nor
stable-baselines3 nor Ray.
"""

from __future__ import annotations

import json
import os
import shlex
import sys

from needle_gym.rl.parsers import evaluate_parser, program_name, sweep_parser, train_parser

__all__ = ["train_main", "evaluate_main", "sweep_main"]


def train_main(argv=None) -> int:
    """Train from the command line (``--help`` for the options); return 0."""
    p = train_parser(program_name("train"))
    argv = sys.argv[1:] if argv is None else list(argv)
    args = p.parse_args(argv)

    from needle_gym.rl.config import ENV_ID, TrainConfig, parse_override
    from needle_gym.rl.evaluate import final_evaluation
    from needle_gym.rl.train import train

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
            args.algo, args.scenario, env_id=args.env, hyperparams_path=args.hyperparams, hp=overrides, obs=args.obs,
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
    if args.final_runs > 0 and config.env_id == ENV_ID:  # against FL: the 2-D env's comparison
        res = final_evaluation(summary["out"], n_runs=args.final_runs)
        print(json.dumps(res, indent=1))
    return 0


def evaluate_main(argv=None) -> int:
    """Evaluate a saved policy against FL from the command line (``--help``); return 0."""
    p = evaluate_parser(program_name("evaluate"))
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.n_runs < 1:
        p.error(f"--n-runs must be >= 1, got {args.n_runs}")

    from needle_gym.controllers.policy_file import policy_paths
    from needle_gym.rl.evaluate import evaluate_policy_vs_fl

    if not os.path.exists(policy_paths(args.policy)[0]):
        p.error(f"no saved policy at {args.policy!r}: {policy_paths(args.policy)[0]} is missing")
    if args.write_record:
        if args.scenario or args.max_time or args.start_state or args.seed != 0:
            p.error("--write-record records the policy's own setting on the test seeds 0..N-1: drop --scenario, "
                    "--max-time, --start-state and --seed")
        from needle_gym.rl.records import write_evaluation_record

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


def sweep_main(argv=None) -> int:
    """Run or resume a sweep from the command line (``--help``); return 0."""
    p = sweep_parser(program_name("sweep"))
    args = p.parse_args(sys.argv[1:] if argv is None else list(argv))
    if args.num_cpus is not None and args.num_cpus < 1:
        p.error(f"--num-cpus must be >= 1, got {args.num_cpus}")

    from needle_gym.rl.sweep import DEFAULT_OUT, format_leaderboard, run_sweep
    from needle_gym.rl.sweep_spec import load_sweep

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
