"""RL sweeps on Ray Tune (needle_gym.rl.sweep): a real two-node Ray cluster on 127.0.0.1 in a loopback-only
namespace (tests/support/ray_namespace.py), no mocks; and the sweep file's checks (needle_gym.rl.sweep_spec, no Ray)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
from ray_namespace import SKIP_REASON, register_driver

from needle_gym.rl.sweep import leaderboard
from needle_gym.rl.sweep_spec import EXAMPLE, load_sweep

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: two trials (run seeds 0 and 1) of a tiny SAC on true states: 200 decisions, two evaluations on 2 episodes of
#: 20 s each, a trainer checkpoint every 100 decisions
TINY = {"base": {"algo": "sac", "obs": "state", "scenario": "paper-table3", "n_timesteps": 200, "n_envs": 2,
                 "n_eval_envs": 2, "eval_freq": 100, "checkpoint_freq": 100, "env_kwargs": {"max_time": 20.0}},
        "space": {"seed": {"grid": [0, 1]}}, "search": "grid", "metric": "eval_rmse", "mode": "min"}

DRIVER = r'''
import json, os, subprocess, sys, textwrap, time
T0 = time.monotonic()
from needle_gym.rl.sweep import run_sweep
SPEC, OUT = json.loads(os.environ["SWEEP_SPEC"]), os.environ["SWEEP_OUT"]
address = os.environ["RAY_ADDRESS"]

def summary(res):
    return {k: res[k] for k in ("dir", "trials", "leaderboard", "resumed")}

# 1. a two-trial sweep on both nodes
res = run_sweep({**SPEC, "name": "two"}, out=OUT, ray_address=address, verbose=0)
print("RESULT two " + json.dumps(summary(res)), flush=True)
print("TIME two %.1f" % (time.monotonic() - T0), flush=True)

# 2. the same sweep one trial at a time, its driver killed (os._exit) a few seconds after the first trial finished,
#    then resumed by a new driver
KILLED = textwrap.dedent("""
    import json, os, signal
    from ray import tune
    from needle_gym.rl.sweep import run_sweep
    SPEC, OUT = json.loads(os.environ["SWEEP_SPEC"]), os.environ["SWEEP_OUT"]

    class InterruptAfterFirst(tune.Callback):
        # Ctrl-C (SIGINT) to the driver once the first trial finished: Tune stops and saves its state
        done = None
        def on_trial_complete(self, iteration, trials, trial, **info):
            if self.done is None:
                print("FIRST " + trial.trial_id, flush=True)
                self.done = trial.trial_id
                os.kill(os.getpid(), signal.SIGINT)
    res = run_sweep({**SPEC, "name": "resume", "max_concurrent": 1}, out=OUT, ray_address=os.environ["RAY_ADDRESS"],
                    callbacks=[InterruptAfterFirst()], verbose=0)
    print("STORED " + json.dumps({t["trial_id"]: t["status"] for t in res["trials"]}), flush=True)
    print("INTERRUPTED", flush=True)
""")



p = subprocess.run([sys.executable, "-c", KILLED], capture_output=True, text=True)
print("TIME killed %.1f" % (time.monotonic() - T0), flush=True)
print("KILLED rc=%d %s" % (p.returncode, p.stdout.replace(chr(10), " | ")), flush=True)
first = [w[len("FIRST "):] for w in p.stdout.splitlines() if w.startswith("FIRST ")]
d = os.path.join(OUT, "resume")
before = {}
for t in first:
    with open(os.path.join(d, "runs", t, "eval_curve.csv")) as f:
        before[t] = f.read()
print("BEFORE " + json.dumps(before), flush=True)
res = run_sweep({**SPEC, "name": "resume", "max_concurrent": 1}, out=OUT, ray_address=address, verbose=0)
print("RESULT resume " + json.dumps(summary(res)), flush=True)
import glob  # the stored experiment states, oldest first (for a failure's message)
states = []
for f in sorted(glob.glob(os.path.join(d, "experiment_state-*.json")), key=os.path.getmtime):
    try:
        with open(f) as fh:
            states.append([(json.loads(x[0])["trial_id"], json.loads(x[0])["status"])
                           for x in json.load(fh)["trial_data"]])
    except ValueError as e:
        states.append(f"{f}: {e}")
print("STATES " + json.dumps(states), flush=True)
print("TIME resume %.1f" % (time.monotonic() - T0), flush=True)
'''


def _env(folder) -> dict:
    return {"PYTHONPATH": ROOT, "SWEEP_SPEC": json.dumps(TINY), "SWEEP_OUT": str(folder)}


register_driver("rl-sweep", DRIVER, _env, timeout=420)  # run on the suite's shared cluster (fixture ray_cluster)


def _results(stdout: str) -> dict:
    out = {}
    for line in stdout.splitlines():
        for tag in ("RESULT two ", "RESULT resume ", "BEFORE ", "STATES "):
            if line.startswith(tag):
                out[tag.strip()] = json.loads(line[len(tag):])
        if line.startswith("KILLED "):
            out["KILLED"] = line
    return out


def _check_sweep(res: dict, resumed=()) -> None:
    """Two finished trials (seeds 0, 1) with a policy file each whose selection is the trial's best score, and
    a leaderboard of one configuration whose mean and spread are those of the two scores."""
    from needle_gym.controllers.policy_file import policy_paths, read_policy

    trials = res["trials"]
    assert [t["status"] for t in trials] == ["done", "done"], [t["error"] for t in trials]
    assert sorted(t["seed"] for t in trials) == [0, 1]
    for t in trials:
        assert all(os.path.exists(p) for p in policy_paths(t["policy"])), t["policy"]
        rec = read_policy(t["policy"])
        assert rec.meta["selection"]["eval_tracking_rmse_mm"] == pytest.approx(t["score"], rel=1e-12)
        assert rec.meta["config"]["seed"] == t["seed"]
        with open(os.path.join(res["dir"], "runs", t["trial_id"], "eval_curve.csv")) as f:
            rmse = [float(r.split(",")[4]) for r in f.read().splitlines()[1:]]
        # the trainer's own curve; a trial stopped and resumed from its checkpoint may evaluate a step twice, and
        # an evaluation whose report was in flight at the stop is not Tune's: its score is one of the curve's
        assert len(rmse) >= 2 and min(abs(t["score"] - r) for r in rmse) <= 1e-12 * t["score"]
        if t["trial_id"] not in resumed:
            assert t["score"] == pytest.approx(min(rmse), rel=1e-12)
    (row,) = res["leaderboard"]
    scores = np.array([t["score"] for t in trials])
    assert row["n"] == 2 and sorted(row["seeds"]) == [0, 1]
    assert row["mean"] == pytest.approx(scores.mean()) and row["std"] == pytest.approx(abs(scores[0] - scores[1])
                                                                                      / math.sqrt(2))
    with open(os.path.join(res["dir"], "leaderboard.md")) as f:
        assert f"{row['mean']:.4f}" in f.read()


@pytest.mark.ray
@pytest.mark.skipif(SKIP_REASON is not None, reason=SKIP_REASON or "")
def test_sweep_on_two_node_cluster_finishes_and_resumes(ray_cluster):
    proc, _ = ray_cluster["rl-sweep"]
    got = _results(proc.stdout)
    assert proc.returncode == 0 and "RESULT resume" in got, proc.stdout[-3000:] + proc.stderr[-5000:]
    two = got["RESULT two"]
    assert not two["resumed"]
    _check_sweep(two)
    # the interrupted sweep: Ctrl-C to its driver after the first trial, a new driver restored it
    assert "INTERRUPTED" in got["KILLED"], got["KILLED"]
    res = got["RESULT resume"]
    assert res["resumed"]
    assert len(res["trials"]) == 2, (got["KILLED"], got.get("STATES"), proc.stdout[-4000:])
    (first,) = got["BEFORE"]
    _check_sweep(res, resumed=[t["trial_id"] for t in res["trials"] if t["trial_id"] != first])
    with open(os.path.join(res["dir"], "runs", first, "eval_curve.csv")) as f:
        assert f.read() == got["BEFORE"][first]  # the finished trial did not run again
    (rj,) = [os.path.join(r, "result.json") for r, _, fs in os.walk(res["dir"]) if first in os.path.basename(r)
             and "result.json" in fs]
    with open(rj) as f:
        assert len(f.read().splitlines()) == 2  # its two evaluations, reported once


def test_example_sweep_reads():
    spec = load_sweep(EXAMPLE)
    assert spec.search == "random" and spec.seeds == (0, 1, 2) and spec.repeat == 3
    assert set(spec.sampled_space()) == {"learning_rate"}
    cfg = spec.train_config({"learning_rate": 3e-4, "seed": 2}, out="x")
    assert cfg.seed == 2 and cfg.hyperparams["learning_rate"] == 3e-4 and cfg.obs_mode == "estimate"


@pytest.mark.parametrize("change, words", [
    ({"space": {"lr": {"uniform": [1, 2]}}}, ["'lr'"]),
    ({"space": {"learning_rate": {"loguniform": [0, 1e-3]}}}, ["space.learning_rate.loguniform", "[0, 0.001]"]),
    ({"space": {"learning_rate": {"uniform": [1e-3, 1e-4]}}}, ["low < high"]),
    ({"space": {"learning_rate": 1e-3}}, ["space.learning_rate", "0.001", "base"]),
    ({"space": {"learning_rate": {"grid": [1e-3, 1e-4]}}, "search": "optuna"}, ["space.learning_rate", "grid"]),
    ({"space": {"seed": {"grid": [0, -1]}}}, ["space.seed", "-1"]),
    ({"search": "bayes"}, ["search", "'bayes'"]),
    ({"search": "grid", "num_samples": 3}, ["num_samples", "3"]),
    ({"metric": "rmse"}, ["metric", "'rmse'"]),
    ({"mode": "low"}, ["mode", "'low'"]),
    ({"surprise": 1}, ["'surprise'"]),
    ({"base": {"out": "x"}}, ["base.out"]),
    ({"base": {"obs": "pixels"}}, ["obs", "'pixels'"]),
    ({"base": {"eval_freq": 500, "n_timesteps": 200}}, ["base.eval_freq", "500"]),
    ({"cpus_per_trial": 0}, ["cpus_per_trial", "0"]),
])
def test_bad_sweep_file_names_the_key_and_value(change, words):
    data = json.loads(json.dumps(TINY))
    data["space"] = {}
    for k, v in change.items():
        data[k] = {**data[k], **v} if k == "base" else v
    with pytest.raises(ValueError) as e:
        load_sweep(data)
    for w in words:
        assert w in str(e.value), (w, str(e.value))


def test_leaderboard_groups_seeds_of_a_configuration():
    trials = [dict(params={"lr": 1e-3}, seed=s, score=v) for s, v in ((0, 2.0), (1, 4.0), (2, 3.0))]
    trials += [dict(params={"lr": 1e-4}, seed=0, score=1.0), dict(params={"lr": 1e-4}, seed=1, score=None)]
    a, b = leaderboard(trials, mode="min")
    assert b["params"] == {"lr": 1e-3} and b["n"] == 3 and b["mean"] == 3.0 and b["std"] == 1.0
    assert b["ci95"] == pytest.approx(4.302652729911275 / math.sqrt(3))  # t_{0.975, 2}
    assert a["params"] == {"lr": 1e-4} and a["n"] == 1 and math.isnan(a["std"])
    assert [r["params"] for r in leaderboard(trials, mode="max")] == [{"lr": 1e-3}, {"lr": 1e-4}]


def test_cli_sweep_rejects_a_bad_file_naming_the_key(tmp_path, capsys):
    from needle_gym.cli import main

    bad = tmp_path / "bad.yml"
    bad.write_text("base: {algo: sac}\nspace: {learning_rate: {loguniform: [1.0e-3, 1.0e-4]}}\n")
    with pytest.raises(SystemExit) as e:
        main(["sweep", str(bad)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "space.learning_rate.loguniform" in err and "[0.001, 0.0001]" in err and "low < high" in err
    with pytest.raises(SystemExit):
        main(["sweep", "--help"])
    assert "Tuner.restore" in capsys.readouterr().out


def test_importing_the_sweep_modules_imports_no_ray():
    import subprocess
    import sys

    code = ("import sys, needle_gym.rl.sweep, needle_gym.rl.sweep_spec, needle_gym.rl.cli; "
            "print(sorted(m for m in sys.modules if m == 'ray' or m.startswith('ray.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": ROOT}).stdout
    assert out.strip() == "[]", out


def test_a_cut_experiment_state_is_put_back_from_its_last_readable_copy(tmp_path):
    """Tune writes its experiment state in place; a driver killed meanwhile leaves a cut file (seen: empty), from
    which Tuner.restore would restart the whole sweep. The sweep's callback keeps the last readable copy and
    _repair_state puts it back (no Ray process: the callback is called directly)."""
    pytest.importorskip("ray.tune")
    from needle_gym.rl.sweep import _repair_state, _state_keeper

    path = tmp_path / "experiment_state-2026-01-01_00-00-00.json"
    good = json.dumps({"trial_data": [["{}", "{}"]], "runner_data": {}, "stats": {}})
    path.write_text(good)
    keeper = _state_keeper(str(tmp_path))
    keeper.on_step_end(iteration=0, trials=[])
    path.write_text(good[: len(good) // 2])  # cut while being written
    keeper.last = 0.0
    keeper.on_step_end(iteration=1, trials=[])  # an unreadable state is not kept
    assert _repair_state(str(tmp_path)) == [str(path)]
    assert path.read_text() == good
    assert _repair_state(str(tmp_path)) == []  # a readable state is left alone
