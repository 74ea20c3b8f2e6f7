"""Train an RL policy on NeedleSteering-v0 with stable-baselines3 (a thin CLI over needle_gym.rl).

    python scripts/train_rl.py --algo sac --obs estimate --filter asvd-ukf --seed 0
    python scripts/train_rl.py --algo ppo --obs measurement --history 10
    python scripts/train_rl.py --algo sac --obs state --out results/rl/runs/oracle --resume
    python scripts/train_rl.py --algo sac --hp learning_rate=1e-3 --hp gradient_steps=4

Hyperparameters come from needle_gym/rl/hyperparams/<algo>.yml (keyed by env id, then scenario); --hp KEY=VALUE
overrides one (VALUE parsed as YAML). Writes the model, its VecNormalize statistics and settings (model.zip,
model.vecnormalize.pkl, model.json), the best-on-eval policy (best/), checkpoints, eval_curve.csv, TensorBoard logs
and final_eval.json (the final and best policies and feedback linearisation on the same --final-runs seeds).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from controllers.history import HISTORY_REDUCE  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algo", default="sac", help="any SB3 algorithm by name (ppo, sac, td3, a2c, ...)")
    p.add_argument("--scenario", default="paper-table3")
    p.add_argument("--obs", choices=["estimate", "measurement", "state"], default=None,
                   help="estimate: a filter's estimate; measurement: raw measurements with a history; state: oracle")
    p.add_argument("--filter", default=None, help="filter preset for --obs estimate (default from the YAML)")
    p.add_argument("--history", type=int, default=None, help="stacked control-period observations")
    p.add_argument("--history-stride", type=int, default=None,
                   help="frames s control periods apart (each frame's rule: --history-reduce)")
    p.add_argument("--history-reduce", choices=list(HISTORY_REDUCE), default=None,
                   help="each frame: the last period's observation, the mean of its s periods, or means over "
                        "blocks doubling towards the past (controllers.history)")
    p.add_argument("--action-repeat", type=int, default=None, help="control periods each action is held")
    p.add_argument("--u-max", type=float, default=None, help="largest rotation speed, rad/s (env default 0.5)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--n-timesteps", type=float, default=None, help="SB3 timesteps (decisions over all envs)")
    p.add_argument("--out", default=None, help="run folder (default results/rl/runs/<algo>-<obs>-<scenario>-s<seed>)")
    p.add_argument("--eval-freq", type=float, default=None, help="timesteps between evaluations")
    p.add_argument("--n-eval-envs", type=int, default=None, help="episodes per evaluation (one per env)")
    p.add_argument("--eval-seed", type=int, default=100_000, help="fixed seed of the evaluation env")
    p.add_argument("--checkpoint-freq", type=float, default=50_000)
    p.add_argument("--init-from", default=None,
                   help="start from a saved policy's weights and observation statistics (fine-tuning)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint in --out")
    p.add_argument("--hyperparams", default=None, help="another YAML file in the same layout")
    p.add_argument("--hp", action="append", default=[], metavar="KEY=VALUE", help="override a hyperparameter")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 on a shared 2-core machine)")
    p.add_argument("--no-progress-bar", action="store_true")
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--final-runs", type=int, default=1000, help="seeded runs of the final evaluation (0: skip)")
    p.add_argument("--verbose", type=int, default=0)
    args = p.parse_args(argv)

    from needle_gym.rl.config import parse_override
    from needle_gym.rl.evaluate import final_evaluation
    from needle_gym.rl.train import train

    overrides = {}
    for item in args.hp:
        try:
            key, value = parse_override(item)
        except ValueError as e:
            p.error(str(e))
        overrides[key] = value
    command = "python scripts/train_rl.py " + " ".join(shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    summary = train(
        args.algo, scenario=args.scenario, obs=args.obs, filter=args.filter, history=args.history,
        history_stride=args.history_stride, history_reduce=args.history_reduce,
        action_repeat=args.action_repeat, u_max=args.u_max, seed=args.seed,
        n_timesteps=None if args.n_timesteps is None else int(args.n_timesteps), out=args.out,
        eval_freq=None if args.eval_freq is None else int(args.eval_freq), n_eval_envs=args.n_eval_envs,
        eval_seed=args.eval_seed, checkpoint_freq=int(args.checkpoint_freq), resume=args.resume,
        progress_bar=not args.no_progress_bar, tensorboard=not args.no_tensorboard,
        hyperparams_path=args.hyperparams, overrides=overrides, verbose=args.verbose, command=command,
        threads=args.threads, init_from=args.init_from,
    )
    print(f"trained {summary['algo']} seed {summary['seed']}: {summary['env_steps']:,} env steps "
          f"({summary['decisions']:,} decisions) in {summary['wall_s']:.0f} s -> {summary['out']}")
    if args.final_runs > 0:
        res = final_evaluation(summary["out"], n_runs=args.final_runs)
        print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
