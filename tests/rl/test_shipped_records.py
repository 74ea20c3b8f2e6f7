"""Every shipped policy's record is written by code, and the policy still tracks as its record says.

Per shipped policy (``controllers/policies/``): the JSON is ``needle-gym-policy/2`` with the effective settings
(``config``, equal to the settings it acts with), a git commit or an explicit "unknown", and an evaluation block
on test seeds. The regression check runs it on the first 32 of those test seeds and asks for the per-run RMSE mean
to lie inside the recorded interval, widened for the smaller sample: the record gives the mean m_N of N runs and
the half-width h_N = 1.96 s / sqrt(N) of its 95 % interval, so s = h_N sqrt(N) / 1.96; the mean of n = 32 of those
N runs (drawn without replacement) differs from m_N with standard deviation s sqrt(1/n - 1/N); the tolerance is
3.29 of those (two-sided 99.9 %). A policy that acts otherwise than it was evaluated (another action hold, a lost
normalisation, another observation) falls outside (the test below shows it for a lost normalisation).
"""

import glob
import json
import math
import os

import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.controllers.policy import PolicyController  # noqa: E402
from needle_gym.controllers.policy_file import FORMAT  # noqa: E402
from needle_gym.rl.evaluate import policy_env_kwargs  # noqa: E402
from needle_gym.rl.shipped import POLICIES_DIR  # noqa: E402
from needle_gym.seeds import TEST_SEEDS  # noqa: E402
from needle_gym.studies.evaluate import evaluate_controller  # noqa: E402

#: the 2-D env's shipped policies (the 3-D task's: tests/rl/test_shipped3d.py)
STEMS = sorted(os.path.splitext(p)[0] for p in glob.glob(os.path.join(POLICIES_DIR, "*.zip"))
               if json.load(open(os.path.splitext(p)[0] + ".json")).get("env_id") == "NeedleSteering-v0")
N_RUNS, Z = 32, 3.29


def _record(stem):
    with open(stem + ".json") as f:
        return json.load(f)


def tolerance(block, n=N_RUNS):
    """Half-width allowed for the mean of the first ``n`` runs around the recorded mean (module docstring)."""
    big = block["n_runs"]
    sd = block["policy"]["run_rmse_ci95_mm"] * math.sqrt(big) / 1.96
    return Z * sd * math.sqrt(max(1.0 / n - 1.0 / big, 0.0))


def test_there_are_eight_shipped_policies():
    assert len(STEMS) == 8, STEMS


@pytest.mark.parametrize("stem", STEMS, ids=os.path.basename)
def test_record_is_written_by_code(stem):
    meta = _record(stem)
    assert meta["format"] == FORMAT
    cfg = meta["config"]
    env = {k: v for k, v in meta["env_kwargs"].items() if k != "reference"}
    assert cfg["env_kwargs"] == env and cfg["scenario"] == env["scenario"]
    for k in ("action_repeat", "history", "history_stride", "history_reduce"):
        assert cfg[k] == meta.get(k, cfg[k]), k
    assert meta["git_commit"] or any("git_commit" in u for u in meta["provenance"]["unknown"])
    ev = meta["evaluation"]
    first, last = (int(s) for s in ev["seeds"].split(".."))
    assert ev["test_seeds"] and first == TEST_SEEDS.start and last in TEST_SEEDS and ev["n_runs"] >= 1000
    assert ev["env_kwargs"] == {k: v for k, v in env.items()} and ev["fl_gains"]["default"]
    for who in ("policy", "fl"):
        assert ev[who]["rmse_ci95_mm"] > 0 and ev[who]["run_rmse_ci95_mm"] > 0 and ev[who]["terminated"] >= 0
    assert ev["ratio_rmse"] == pytest.approx(ev["policy"]["rmse_mm"] / ev["fl"]["rmse_mm"])


def _run(stem, **env_overrides):
    pol = PolicyController.load(stem)
    return evaluate_controller(pol, n_runs=N_RUNS, seed=TEST_SEEDS.start, **{**policy_env_kwargs(pol),
                                                                             **env_overrides})


@pytest.mark.parametrize("stem", STEMS, ids=os.path.basename)
def test_policy_tracks_as_recorded(stem):
    block = _record(stem)["evaluation"]
    got = _run(stem)["run_rmse_mean_mm"]
    want, tol = block["policy"]["run_rmse_mean_mm"], tolerance(block)
    assert abs(got - want) <= tol, f"{os.path.basename(stem)}: {got:.4f} mm, recorded {want:.4f} +- {tol:.4f} mm"


def test_the_check_sees_a_policy_without_its_normalisation(monkeypatch):
    """The true-state policy acting on unnormalised observations (its VecNormalize statistics lost) is far outside
    its interval (32 runs: 14.8 mm against 0.997 mm). (The old u_max 0.01 policy held for 10 periods instead of
    its 40, what its old record claimed, was not: it acted almost the same every 0.5 s, 1.7273 against 1.7276 mm
    on 32 runs; nor was the new one without its normalisation, 1.886 against 1.892 mm.)"""
    import numpy as np

    stem = os.path.join(POLICIES_DIR, "sac_state_paper-table3")
    block = _record(stem)["evaluation"]
    load = PolicyController.load

    def load_raw(path, **kw):
        ctrl = load(path, **kw)
        ctrl.obs_mean, ctrl.obs_sd = np.zeros_like(ctrl.obs_mean), np.ones_like(ctrl.obs_sd)
        return ctrl

    monkeypatch.setattr(PolicyController, "load", staticmethod(load_raw))
    got = _run(stem)["run_rmse_mean_mm"]
    assert abs(got - block["policy"]["run_rmse_mean_mm"]) > tolerance(block)


#: a policy trained before the effective settings were recorded, as upgraded to needle-gym-policy/2 (the
#: sac_estimate_paper-table3 shipped until its retraining on training seeds; kept for the upgrade's test)
LEGACY = os.path.join(os.path.dirname(os.path.dirname(__file__)), "data", "legacy_policy", "sac_estimate_paper-table3")


def test_the_upgrade_recovers_the_effective_config_and_refuses_a_wrong_one(tmp_path):
    """Upgrading the old record again (rebuilt from the new one) gives the same config; an old record whose
    command does not match what the run left (its model's total timesteps, its own action hold) is refused."""
    assert "provenance" in _record(LEGACY)
    import shutil

    from needle_gym.controllers.policy_file import policy_paths
    from needle_gym.rl.records import downgrade_for_check, upgrade_record

    stem = LEGACY
    meta = _record(stem)
    assert meta["config"]["action_repeat"] == 10 and meta["config"]["n_timesteps"] == 120_000
    old = downgrade_for_check(meta)
    assert old["format"] == "needle-gym-policy/1" and old["training"]["hyperparams"]["n_timesteps"] == "2.0e5"
    for name, command in (("same", None), ("budget", ("--n-timesteps 120000", "--n-timesteps 200000")),
                          ("hold", ("--seed 2 ", "--seed 2 --action-repeat 20 "))):
        dst = str(tmp_path / name)
        for a, b in zip(policy_paths(stem)[:2], policy_paths(dst)[:2]):
            shutil.copy(a, b)
        rec = json.loads(json.dumps(old))
        if command:
            assert command[0] in rec["training"]["command"]
            rec["training"]["command"] = rec["training"]["command"].replace(*command)
        with open(dst + ".json", "w") as f:
            json.dump(rec, f)
        if name == "same":
            new = upgrade_record(dst, evaluate=False)
            # (records written before TrainConfig.env_id lack it: the 2-D env, its default)
            assert new["config"] == {"env_id": "NeedleSteering-v0", **meta["config"]}
            assert new["provenance"]["checks"] == meta["provenance"]["checks"]
        else:
            with pytest.raises(ValueError, match="n_timesteps" if name == "budget" else "action_repeat"):
                upgrade_record(dst, evaluate=False)


def test_write_record_only_for_the_policys_own_setting_on_test_seeds(tmp_path, capsys):
    from needle_gym.rl.cli import evaluate_main
    from needle_gym.rl.records import write_evaluation_record

    path = os.path.join(POLICIES_DIR, "sac_state_paper-table3.zip")
    before = open(path[:-4] + ".json").read()
    for extra in (["--scenario", "wide-start"], ["--seed", "5000"], ["--max-time", "5"]):
        with pytest.raises(SystemExit) as e:
            evaluate_main([path, "--write-record", *extra])
        assert e.value.code == 2 and "--write-record" in capsys.readouterr().err
    for bad in (1, 5001, 2.0, True):
        with pytest.raises(ValueError, match="n_runs"):
            write_evaluation_record(path, n_runs=bad)
    assert open(path[:-4] + ".json").read() == before


def test_write_record_rewrites_the_evaluation_block_by_code(tmp_path, capsys):
    import shutil

    from needle_gym.controllers.policy_file import policy_paths
    from needle_gym.rl.cli import evaluate_main

    src = os.path.join(POLICIES_DIR, "sac_state_paper-table3")
    dst = str(tmp_path / "pol")
    for a, b in zip(policy_paths(src), policy_paths(dst)):
        shutil.copy(a, b)
    shutil.copy(src + ".weights.npz", dst + ".weights.npz")
    assert evaluate_main([dst + ".zip", "--write-record", "--n-runs", "4"]) == 0
    ev = _record(dst)["evaluation"]
    assert ev["seeds"] == "0..3" and ev["test_seeds"] and ev["command"].endswith(f"evaluate {dst} --n-runs 4")
    pol = PolicyController.load(src)
    mine = evaluate_controller(pol, n_runs=4, seed=0, **policy_env_kwargs(pol))  # the same runs, bit for bit
    assert ev["policy"]["rmse_mm"] == mine["rmse_mm"] and ev["policy"]["terminated"] == mine["terminated"]
    assert _record(dst)["config"] == _record(src)["config"]


def test_the_policies_table_is_written_from_the_records(tmp_path):
    """``records.policies_table`` (the table in controllers/policies/README.md, which must be its output
    verbatim) quotes each record's evaluation block; the best-baseline column takes the lowest model-based row of
    the policy's own setting (its scenario and u_max, no fixed start), never an RL row."""
    import pathlib

    from needle_gym.rl.records import policies_table

    table = policies_table()
    lines = {ln.split(" | ")[0][3:-1]: ln for ln in table.splitlines()[2:]}
    assert sorted(lines) == sorted(os.path.basename(s) for s in STEMS)
    for stem in STEMS:
        ev = _record(stem)["evaluation"]
        ln = lines[os.path.basename(stem)]
        assert f" {ev['policy']['rmse_mm']:.4f} (per run {ev['policy']['run_rmse_mean_mm']:.4f} " in ln
        assert f" {ev['fl']['rmse_mm']:.4f}, {ev['fl']['terminated']}/{ev['n_runs']} terminated" in ln
    root = pathlib.Path(__file__).parents[2]
    for readme in (root / "controllers" / "policies" / "README.md",):
        assert table in readme.read_text(), f"{readme}: the policies table is not policies_table()'s output"
    csv_path = tmp_path / "baselines.csv"
    csv_path.write_text("setting,controller,rmse_mm,terminated,n_runs\n"
                        "paper-table3,FL,1.09,0,1000\npaper-table3,bounded FL,0.92,0,1000\n"
                        "paper-table3,RL: x,0.5,0,1000\nx0 = -5 mm,MPC,0.1,0,200\nu_max = 0.01,FL,1.73,0,1000\n")
    rows = {ln.split(" | ")[0][3:-1]: ln.split(" | ")[-1] for ln in
            policies_table(baselines_csv=str(csv_path)).splitlines()[2:]}
    assert rows["sac_state_paper-table3"] == "0.92, bounded FL, 0/1000 terminated |"
    assert rows["sac_state_umax0.01_paper-table3"] == "1.73, FL, 0/1000 terminated |"
    assert rows["sac_estimate_wide-start"] == "- |"
