"""The argument parsers of the RL command lines (``needle-gym train``, ``evaluate``, ``sweep``): their one home, read
by the commands (:mod:`needle_gym.rl.cli`) and by the records that parse a recorded command again
(:func:`needle_gym.rl.records.recover_config`). Importing this module imports neither torch nor
stable-baselines3 nor Ray."""

from __future__ import annotations

import argparse
import os
import sys

from needle_gym.controllers.history import HISTORY_REDUCE
from needle_gym.controllers.observation import OBS_MODES

__all__ = ["program_name", "train_parser", "evaluate_parser", "sweep_parser"]


TRAIN_DESCRIPTION = """Train an RL policy on NeedleSteering-v0 or NeedleTarget3D-v0 with stable-baselines3
(needle_gym.rl.train).

examples:
  %(prog)s --algo sac --obs estimate --filter asvd-ukf --seed 0
  %(prog)s --env NeedleTarget3D-v0 --algo ppo --scenario curvature-unknown --seed 1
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
  %(prog)s sac_estimate_paper-table3 --n-runs 100
  %(prog)s results/rl/runs/sac-state-paper-table3-s0/model --scenario wide-start --json eval.json

Both controllers run the policy's env settings (obs_mode, filter, u_max, ...; the scenario it was trained on
unless --scenario), FL with its default gains at the policy's u_max, fed the same filter's estimate (estimate and
measurement policies) or the true state (state policies). Prints the tracking RMSE of both (mm, pooled over all
periods of all runs), their ratio, terminations, and the per-run RMSE mean with its 95 %% interval.
"""


def program_name(sub: str) -> str:
    """The program name for usage lines and the recorded command: ``python scripts/x.py``, ``needle-gym <sub>``."""
    p = sys.argv[0] if sys.argv and sys.argv[0] else "needle-gym"
    if p.endswith(".py"):
        return f"python {p}"
    base = os.path.basename(p)
    return f"{base} {sub}" if base == "needle-gym" else base


def train_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of :func:`train_main`."""
    from needle_gym.rl.config import field_default as d
    from needle_gym.rl.zoo_format import DEFAULT_SCENARIO, ENV_ID, ENV_IDS

    p = argparse.ArgumentParser(prog=prog, description=TRAIN_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("--algo", default=d("algo").lower(),
      help=f"any SB3 algorithm by name (ppo, sac, td3, a2c, ...; default: {d('algo').lower()})")
    a("--env", default=ENV_ID, choices=list(ENV_IDS),
      help=f"the env (its entry in the YAML; default: {ENV_ID})")
    a("--scenario", default=None,
      help="scenario of the env (default: " + ", ".join(f"{k} for {v}" for v, k in DEFAULT_SCENARIO.items()) + ")")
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
           "towards the past (needle_gym.controllers.history; default last)")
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
    a("--no-progress-bar", "--quiet", dest="no_progress_bar", action="store_true",
      help="no progress bar (default: one when stderr is a terminal)")
    a("--no-tensorboard", action="store_true", help="no TensorBoard logs")
    a("--final-runs", type=int, default=1000, help="seeded runs of the final evaluation against FL (0: skip; default "
                                                 "1000; NeedleSteering-v0 only: the 3-D task's is "
                                                 "needle_gym.rl.report3d's, beside the model-based rows)")
    a("--verbose", type=int, default=None, help=f"SB3 verbosity (0, 1, 2; default {d('verbose')})")
    return p


def evaluate_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of :func:`evaluate_main`."""
    p = argparse.ArgumentParser(prog=prog, description=EVALUATE_DESCRIPTION,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    a = p.add_argument
    a("policy", help="a saved policy: its .zip, .json or stem, or a shipped policy's name "
                     "(e.g. sac_estimate_paper-table3)")
    a("--n-runs", type=int, default=1000, help="seeded runs per controller (default 1000)")
    a("--seed", type=int, default=0, help="run i uses seed + i (default 0)")
    a("--scenario", default=None, help="evaluate on this scenario instead of the policy's own")
    a("--max-time", type=float, default=None, help="episode length, s (default: the env's, 100 s)")
    a("--start-state", type=float, nargs=3, default=None, metavar=("X", "BETA", "GAMMA"),
      help="start every run here ([x mm, beta rad, gamma rad]; default: the scenario's draws)")
    a("--json", default=None, metavar="PATH", help="also write the full results to PATH")
    a("--write-record", "--write-evaluation", dest="write_record", action="store_true",
      help="store the evaluation block in the policy's JSON (needle_gym.controllers.policy_file; "
           "needle_gym.rl.records): "
           "only for the policy's own setting on test seeds 0..N-1 (no --scenario, --max-time, --start-state, "
           "--seed)")
    return p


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
