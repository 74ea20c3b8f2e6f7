"""RL sweeps on Ray Tune: several seeds and/or a hyperparameter search of one trainer, on a laptop or a cluster.

``run_sweep(spec, out=..., ray_address=...)`` (the command line: ``needle-gym sweep CONFIG.yml [--ray ADDRESS]``)
runs every trial of a :class:`~needle_gym.rl.sweep_spec.SweepSpec` as a Tune function trainable around the
trainer's own parts (:func:`needle_gym.rl.train.setup`, :func:`~needle_gym.rl.train.learn`,
:func:`~needle_gym.rl.train.save`; the seeds are the trainer's config fields ``seed`` / ``eval_seed``, whose ranges
live in :mod:`needle_gym.seeds`). At every evaluation of
:class:`~needle_gym.rl.callbacks.TrackingEvalCallback` a trial calls ``tune.report`` with ``eval_rmse`` (the
tracking RMSE on the selection seeds, mm), ``best_eval_rmse``, ``mean_reward``, ``timesteps`` and a Tune
``Checkpoint`` holding the policy as it is then (model, VecNormalize, JSON: :mod:`needle_gym.controllers.policy_file`);
Tune keeps each trial's best one (``CheckpointConfig(num_to_keep=1)`` scored on the metric).

What a sweep writes under ``<out>/<name>/`` (``out`` default ``results/rl/sweeps``)::

    sweep.json                    the checked sweep file (a resume must match it)
    <Tune's experiment state, one folder per trial with its result.json and best checkpoint>
    runs/<trial_id>/              the trainer's run folder (eval_curve.csv, checkpoints/, best/, model.*)
    policies/<trial_id>.{zip,vecnormalize.pkl,json}   each trial's best checkpoint as a policy file
    trials.csv                    one row per trial: its parameters, seed, score (best metric), policy
    leaderboard.csv, leaderboard.md   per hyperparameter configuration: seeds, mean, std, 95 % t interval, range

Searchers: ``grid`` is Tune's ``BasicVariantGenerator`` over grid domains; ``random`` and ``optuna`` are
``ray.tune.search.optuna.OptunaSearch`` with Optuna's ``RandomSampler`` / ``TPESampler`` (seeded by
``search_seed``), wrapped in ``Repeater`` when a seed grid repeats each configuration. An interrupted sweep
(Ctrl-C, a killed driver) resumes with ``Tuner.restore`` when run again (``Tuner.can_restore``): finished trials
are kept, unfinished ones restart from the trainer's newest checkpoint in their run folder. Trials read and
write their folders under ``out``: on a cluster of several machines ``out`` must be a shared file system.
Ray is imported only here, when a sweep runs.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile

import numpy as np

from needle_gym.rl.sweep_spec import SweepSpec, load_sweep

__all__ = ["run_sweep", "trial_params", "leaderboard", "format_leaderboard", "DEFAULT_OUT"]

DEFAULT_OUT = os.path.join("results", "rl", "sweeps")
TRIAL_INDEX = "__trial_index__"  # ray.tune.search.repeater.TRIAL_INDEX (not imported: no Ray needed here)


def trial_params(spec: SweepSpec, config: dict) -> tuple[dict, int | None]:
    """``(params, seed)`` of a trial from its Tune ``config``: the sampled hyperparameters without the seed, and
    the run seed (from ``seed`` or, repeated by ``Repeater``, the seed grid's entry ``__trial_index__``)."""
    params = {k: v for k, v in config.items() if k in spec.space}
    seed = params.pop("seed", None)
    if spec.repeat > 1:
        seed = spec.seeds[int(config[TRIAL_INDEX])]
    return params, seed


def _trainable(config: dict, *, spec_dict: dict, sweep_dir: str) -> None:
    """One trial (a Tune function trainable): train, reporting at every evaluation (module docstring)."""
    from ray import tune

    from needle_gym.rl.train import latest_checkpoint, learn, save, setup

    spec = load_sweep(spec_dict)
    params, seed = trial_params(spec, config)
    out = os.path.join(sweep_dir, "runs", tune.get_context().get_trial_id())
    cfg = spec.train_config({**params, **({"seed": seed} if seed is not None else {})}, out=out,
                            command=f"needle-gym sweep {spec.name}")
    # a restarted trial (a resumed sweep) continues the trainer's newest checkpoint (model, VecNormalize, replay
    # buffer) in its run folder; a new trial's folder has none
    cfg = cfg.replace(resume=latest_checkpoint(os.path.join(out, "checkpoints")) is not None)
    run = setup(cfg)

    def report(cb, row):
        with tempfile.TemporaryDirectory() as d:
            selection = dict(**cb.tracking.selection(), timesteps=row["timesteps"], eval_seed=cb.eval_seed,
                             n_eval_episodes=cb.n_eval_episodes)
            cb.writer.save(cb.model, cb.model.get_env(), os.path.join(d, "model"), selection=selection)
            tune.report(dict(_metrics(row, cb.best_rmse), mean_reward=row["mean_reward"], timesteps=row["timesteps"],
                             seed=cfg.seed), checkpoint=tune.Checkpoint.from_directory(d))

    eval_cb = learn(run, on_evaluation=report)
    save(run, eval_cb)
    if not eval_cb.rows:
        _report_stored(tune, out, cfg)


def _metrics(row: dict, best: float) -> dict:
    """What a trial reports of one evaluation row and the callback's best so far (``best_rmse``: the 3-D task's
    lowest failure rate)."""
    if "success_rate" in row:  # the 3-D task (needle_gym.rl.callbacks.EvalTargeting)
        return dict(eval_success=float(row["success_rate"]), best_eval_success=1.0 - float(best),
                    obstacle_hits=int(float(row["obstacle_hits"])), targeting_error_mm=float(row["targeting_error_mm"]))
    return dict(eval_rmse=float(row["tracking_rmse_mm"]), best_eval_rmse=float(best),
                terminated=int(float(row["terminated"])))


def _report_stored(tune, out: str, cfg) -> None:
    """A restarted trial whose evaluations all ran before the restart (Tune persists its experiment state
    asynchronously, so a driver killed just after a trial finished may restart it): report the trainer's stored
    evaluation curve's last row with its best policy (``out/best``) instead of training again."""
    path = os.path.join(out, "eval_curve.csv")
    rows = list(csv.DictReader(open(path))) if os.path.exists(path) else []
    if not rows or not os.path.exists(os.path.join(out, "best", "model.zip")):
        raise ValueError(f"trial {out}: no evaluation in {cfg.n_timesteps} timesteps (eval_freq={cfg.eval_freq})")
    last = rows[-1]
    loss = [1.0 - float(r["success_rate"]) if "success_rate" in r else float(r["tracking_rmse_mm"]) for r in rows]
    tune.report(dict(_metrics(last, min(loss)), mean_reward=float(last["mean_reward"]),
                     timesteps=int(last["timesteps"]), seed=cfg.seed),
                checkpoint=tune.Checkpoint.from_directory(os.path.join(out, "best")))


def _searcher(spec: SweepSpec):
    from ray.tune.search import BasicVariantGenerator, Repeater

    if spec.search == "grid":
        return BasicVariantGenerator(random_state=spec.search_seed)
    import optuna
    from ray.tune.search.optuna import OptunaSearch

    sampler = (optuna.samplers.RandomSampler(seed=spec.search_seed) if spec.search == "random"
               else optuna.samplers.TPESampler(seed=spec.search_seed))
    alg = OptunaSearch(sampler=sampler)
    return Repeater(alg, repeat=spec.repeat, set_index=True) if spec.repeat > 1 else alg


def _param_space(spec: SweepSpec) -> dict:
    from ray import tune

    make = {"uniform": lambda a: tune.uniform(*a), "loguniform": lambda a: tune.loguniform(*a),
            "randint": lambda a: tune.randint(*a), "choice": tune.choice, "grid": tune.grid_search}
    return {k: make[next(iter(d))](next(iter(d.values()))) for k, d in spec.sampled_space().items()}


def _copy_policy(src_dir: str, stem: str) -> str:
    from needle_gym.controllers.policy_file import policy_paths

    os.makedirs(os.path.dirname(stem), exist_ok=True)
    for a, b in zip(policy_paths(os.path.join(src_dir, "model")), policy_paths(stem)):
        if os.path.exists(a):
            shutil.copyfile(a, b)
    return policy_paths(stem)[0]


def _state_keeper(sweep_dir: str):
    """A Tune callback that keeps the last readable copy of the experiment state beside it (``<file>.ok``,
    replaced atomically, checked at most every 0.2 s). Why our own: Tune writes its experiment state in place, so
    a driver killed while writing leaves an empty or cut file, and ``Tuner.restore`` then restarts the whole
    sweep from scratch (seen here with a driver killed between two trials); :func:`_repair_state` puts the copy
    back before the restore."""
    import glob
    import time

    from ray import tune

    class KeepState(tune.Callback):
        def __init__(self):
            self.last, self.seen = 0.0, {}

        def on_step_end(self, iteration, trials, **info):
            if time.monotonic() - self.last < 0.2:
                return
            self.last = time.monotonic()
            for path in glob.glob(os.path.join(sweep_dir, "experiment_state-*.json")):
                try:
                    with open(path, "rb") as f:
                        data = f.read()
                    json.loads(data)
                except (OSError, ValueError):
                    continue
                if self.seen.get(path) != data:
                    with open(path + ".ok.tmp", "wb") as f:
                        f.write(data)
                    os.replace(path + ".ok.tmp", path + ".ok")
                    self.seen[path] = data

    return KeepState()


def _repair_state(sweep_dir: str) -> list[str]:
    """Put back the last readable copy (``.ok``) of every experiment state file that does not parse; return the
    files repaired."""
    import glob

    repaired = []
    for path in glob.glob(os.path.join(sweep_dir, "experiment_state-*.json")):
        try:
            with open(path) as f:
                json.load(f)
        except (OSError, ValueError):
            if os.path.exists(path + ".ok"):
                shutil.copyfile(path + ".ok", path + ".tmp")
                os.replace(path + ".tmp", path)
                repaired.append(path)
    return repaired


def leaderboard(trials: list[dict], *, mode: str = "min") -> list[dict]:
    """Per hyperparameter configuration (``trials``' ``params``), the scores over its seeds: ``n``, ``seeds``,
    ``mean``, ``std`` (ddof 1), ``ci95`` (half-width of the t interval of the mean), ``min``, ``max``; best mean
    first (``mode``). Trials without a score (failed) are left out."""
    from scipy import stats

    groups: dict[str, dict] = {}
    for t in trials:
        if t.get("score") is None:
            continue
        key = json.dumps(t["params"], sort_keys=True, default=str)
        g = groups.setdefault(key, {"params": t["params"], "scores": [], "seeds": []})
        g["scores"].append(float(t["score"]))
        g["seeds"].append(t.get("seed"))
    rows = []
    for g in groups.values():
        pairs = sorted(zip(g["seeds"], g["scores"]), key=lambda p: (p[0] is None, p[0] or 0))
        g["seeds"] = [p[0] for p in pairs]
        s = np.asarray([p[1] for p in pairs])
        n = len(s)
        std = float(s.std(ddof=1)) if n > 1 else math.nan
        ci = float(stats.t.ppf(0.975, n - 1) * std / math.sqrt(n)) if n > 1 else math.nan
        rows.append(dict(params=g["params"], n=n, seeds=g["seeds"], mean=float(s.mean()), std=std, ci95=ci,
                         min=float(s.min()), max=float(s.max())))
    rows.sort(key=lambda r: r["mean"] if mode == "min" else -r["mean"])
    return rows


def format_leaderboard(rows: list[dict], metric: str) -> str:
    """The leaderboard as a Markdown table."""
    lines = [f"| rank | configuration | seeds | {metric} mean | std | 95 % interval | min .. max |",
             "| ---: | --- | --- | ---: | ---: | --- | --- |"]
    for i, r in enumerate(rows, 1):
        conf = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in r["params"].items())
        ci = "n/a" if math.isnan(r["ci95"]) else f"{r['mean'] - r['ci95']:.4f} .. {r['mean'] + r['ci95']:.4f}"
        std = "n/a" if math.isnan(r["std"]) else f"{r['std']:.4f}"
        lines.append(f"| {i} | {conf or '(base)'} | {', '.join(map(str, r['seeds']))} | {r['mean']:.4f} | {std} | "
                     f"{ci} | {r['min']:.4f} .. {r['max']:.4f} |")
    return "\n".join(lines)


def _write_tables(spec: SweepSpec, sweep_dir: str, trials: list[dict], rows: list[dict]) -> None:
    with open(os.path.join(sweep_dir, "trials.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial_id", "status", "params", "seed", f"best_{spec.metric}", "policy"])
        for t in trials:
            w.writerow([t["trial_id"], t["status"], json.dumps(t["params"], sort_keys=True), t["seed"], t["score"],
                        t["policy"]])
    with open(os.path.join(sweep_dir, "leaderboard.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["rank", "params", "n_seeds", "seeds", "mean", "std", "ci95", "min", "max"])
        for i, r in enumerate(rows, 1):
            w.writerow([i, json.dumps(r["params"], sort_keys=True), r["n"], " ".join(map(str, r["seeds"])),
                        r["mean"], r["std"], r["ci95"], r["min"], r["max"]])
    with open(os.path.join(sweep_dir, "leaderboard.md"), "w") as f:
        f.write(format_leaderboard(rows, spec.metric) + "\n")


def run_sweep(spec: SweepSpec | str | dict, *, out: str = DEFAULT_OUT, ray_address: str | None = None,
              num_cpus: int | None = None, callbacks: list | None = None, verbose: int = 1) -> dict:
    """Run (or resume) the sweep ``spec`` (a :class:`SweepSpec`, a path to its YAML or its dict) under
    ``<out>/<name>``; return ``{"dir", "trials", "leaderboard", "resumed"}``. ``ray_address``: a running cluster
    (``HEAD:PORT``), else a local Ray with ``num_cpus`` CPUs (default all); an already initialised Ray is used as
    it is. ``callbacks``: Tune callbacks. Raises ``ValueError`` if ``<out>/<name>`` holds another sweep."""
    import ray
    from ray import tune

    spec = spec if isinstance(spec, SweepSpec) else load_sweep(spec)
    sweep_dir = os.path.join(os.path.abspath(out), spec.name)
    stored = os.path.join(sweep_dir, "sweep.json")
    wanted = json.loads(json.dumps(spec.to_dict()))
    if os.path.exists(stored):
        with open(stored) as f:
            had = json.load(f)
        if had != wanted:
            raise ValueError(f"{sweep_dir} holds another sweep (sweep.json differs from this one); use another "
                             f"--out or name, or remove it")
    os.makedirs(sweep_dir, exist_ok=True)
    with open(stored, "w") as f:
        json.dump(wanted, f, indent=1)
    if not ray.is_initialized():
        ray.init(address=ray_address, num_cpus=None if ray_address else num_cpus, log_to_driver=verbose > 1)
    trainable = tune.with_resources(tune.with_parameters(_trainable, spec_dict=spec.to_dict(), sweep_dir=sweep_dir),
                                    {"cpu": spec.cpus_per_trial})
    resumed = tune.Tuner.can_restore(sweep_dir)
    callbacks = [_state_keeper(sweep_dir), *(callbacks or [])]  # first: later callbacks see the kept state
    if resumed:
        for path in _repair_state(sweep_dir):
            print(f"{path}: cut off (a killed driver); restored its last readable copy")
        tuner = tune.Tuner.restore(sweep_dir, trainable=trainable, resume_unfinished=True, resume_errored=True)
    else:
        tuner = tune.Tuner(
            trainable, param_space=_param_space(spec),
            tune_config=tune.TuneConfig(metric=spec.metric, mode=spec.mode, search_alg=_searcher(spec),
                                        num_samples=spec.num_samples * spec.repeat,
                                        max_concurrent_trials=spec.max_concurrent or None, reuse_actors=True),
            run_config=tune.RunConfig(
                name=spec.name, storage_path=os.path.abspath(out), callbacks=callbacks, verbose=verbose,
                checkpoint_config=tune.CheckpointConfig(num_to_keep=1, checkpoint_score_attribute=spec.metric,
                                                        checkpoint_score_order=spec.mode),
                failure_config=tune.FailureConfig(max_failures=0)))
    grid = tuner.fit()
    trials = []
    for res in grid:
        params, seed = trial_params(spec, res.config)
        trial_id = res.metrics.get("trial_id") or os.path.basename(res.path)
        score, policy = None, None
        df = res.metrics_dataframe
        if res.error is None and df is not None and spec.metric in df:
            score = float(df[spec.metric].min() if spec.mode == "min" else df[spec.metric].max())
            best = res.get_best_checkpoint(spec.metric, spec.mode)
            if best is not None:
                with best.as_directory() as d:
                    policy = _copy_policy(d, os.path.join(sweep_dir, "policies", trial_id))
        trials.append(dict(trial_id=trial_id, status="error" if res.error else "done", params=params, seed=seed,
                           score=score, policy=policy, error=None if res.error is None else str(res.error)))
    trials.sort(key=lambda t: t["trial_id"])
    rows = leaderboard(trials, mode=spec.mode)
    _write_tables(spec, sweep_dir, trials, rows)
    return dict(dir=sweep_dir, trials=trials, leaderboard=rows, resumed=resumed)
