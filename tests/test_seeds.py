"""Seed ranges (needle_gym.seeds): disjoint, and a real training run draws only from its own ranges.

The training check instruments the native env's seeding (``NeedleSteeringVectorEnv._seed``, where every seeded
reset of every env ends up) during a tiny SAC run, then asserts: the training envs were seeded only from
``training_seed(run_seed) ..``, the eval env only from SELECTION_SEEDS, and no env was ever reset unseeded or
with a test seed. The same check on a run with the old seeding (env i at ``run_seed + i``: what SB3's
constructor does when the trainer does not re-seed) must report the test seeds it used.
"""

import itertools

import pytest

from needle_gym import seeds as S
from needle_gym.seeds import check_disjoint, training_seed

SELECTION_SEEDS, TEST_SEEDS, VALIDATION_SEEDS = S.SELECTION_SEEDS, S.TEST_SEEDS, S.VALIDATION_SEEDS
TRAINING_SEED_STRIDE = S.TRAINING_SEED_STRIDE


def _training_range(run_seed):
    return range(training_seed(run_seed), training_seed(run_seed) + TRAINING_SEED_STRIDE)


def test_ranges_are_disjoint():
    ranges = {"test": TEST_SEEDS, "validation": VALIDATION_SEEDS, "selection": SELECTION_SEEDS,
              **{f"training {r}": _training_range(r) for r in range(20)}}
    for (a, ra), (b, rb) in itertools.combinations(ranges.items(), 2):
        assert not set(ra) & set(rb), (a, b)
    assert TEST_SEEDS.start == 0 and 999 in TEST_SEEDS  # the 1,000 test seeds of the tables
    with pytest.raises(ValueError, match="reserved range 0..4999"):
        check_disjoint("x", [6000, 7])
    check_disjoint("x", [5000, 100_000, training_seed(0)])
    for bad in (-1, 1.0, True, "0"):
        with pytest.raises(ValueError, match="run_seed"):
            training_seed(bad)


def test_config_refuses_eval_seeds_outside_selection():
    pytest.importorskip("stable_baselines3")
    from needle_gym.rl.config import TrainConfig

    assert TrainConfig.build("sac", out="x").eval_seed in SELECTION_SEEDS
    for eval_seed, n in ((0, 16), (5000, 16), (SELECTION_SEEDS.stop - 8, 16)):
        with pytest.raises(ValueError, match="checkpoint-selection seeds"):
            TrainConfig.build("sac", out="x", eval_seed=eval_seed, n_eval_envs=n)


def _seeding_log(monkeypatch):
    """Record ``(env id, num_envs, seeds or None)`` of every seeding of a native env."""
    from needle_gym.envs.vector import NeedleSteeringVectorEnv

    log, orig = [], NeedleSteeringVectorEnv._seed

    def recording(self, seeds, idx):  # seeds: one per env (None: keep that env's generator), idx: the envs reset
        n = self.num_envs
        got = [seeds[i] for i in idx.tolist()]
        log.append((id(self), n, None if all(s is None for s in got) else [None if s is None else int(s)
                                                                             for s in got]))
        return orig(self, seeds, idx)

    monkeypatch.setattr(NeedleSteeringVectorEnv, "_seed", recording)
    return log


def _tiny_run(out, run_seed):
    from needle_gym.rl.config import TrainConfig
    from needle_gym.rl.train import train

    # 5 s episodes (10 decisions): every env ends and restarts episodes several times
    train(TrainConfig.build("sac", obs="state", seed=run_seed, n_timesteps=480, eval_freq=240, n_eval_envs=3,
                            checkpoint_freq=480, out=out, progress_bar=False, tensorboard=False,
                            hp={"learning_starts": 100, "n_envs": 4, "batch_size": 32},
                            env_extra={"max_time": 5.0}))


def seed_violations(log, run_seed, n_envs=4, n_eval=3):
    """What went wrong in ``log``: unseeded resets, test seeds, training / eval seeds outside their ranges."""
    bad = []
    for _, n, seeds in log:
        if seeds is None:
            bad.append(f"unseeded reset of {n} envs")
            continue
        own = _training_range(run_seed) if n == n_envs else SELECTION_SEEDS if n == n_eval else None
        bad += [f"{n} envs: seed {s} not in {own}" for s in seeds if own is None or s not in own]
        bad += [f"{n} envs: test seed {s}" for s in seeds if s in TEST_SEEDS]
    return bad


def test_training_and_selection_draw_only_their_seeds(tmp_path, monkeypatch):
    pytest.importorskip("stable_baselines3")
    log = _seeding_log(monkeypatch)
    _tiny_run(str(tmp_path / "run"), run_seed=3)
    assert {n for _, n, _ in log} == {4, 3}
    assert sum(n == 3 for _, n, _ in log) >= 2  # every evaluation (two) re-seeds the eval env
    assert seed_violations(log, 3) == []
    train_seeds = {s for _, n, seeds in log if n == 4 for s in seeds}
    assert train_seeds == set(range(training_seed(3), training_seed(3) + 4))


def test_the_old_seeding_fails_the_check(tmp_path, monkeypatch):
    """The trainer before issue 11: SB3's constructor seeded env i with ``run_seed + i``, a test seed."""
    pytest.importorskip("stable_baselines3")
    from needle_gym.rl import config as config_mod

    log = _seeding_log(monkeypatch)
    monkeypatch.setattr(config_mod.TrainConfig, "train_env_seed", property(lambda self: self.seed))
    monkeypatch.setattr(config_mod, "check_disjoint", lambda *a, **k: None)
    _tiny_run(str(tmp_path / "old"), run_seed=3)
    bad = seed_violations(log, 3)
    assert "4 envs: test seed 3" in bad and "4 envs: test seed 6" in bad


def test_seed_selection_uses_selection_seeds_and_ships_the_winner(tmp_path, monkeypatch):
    """``report.select_seed`` over two tiny runs: every env it builds for choosing is seeded inside
    SELECTION_SEEDS (after the eval callback's episodes), every env for the table on test seeds; the run with the
    lower selection RMSE is shipped, with the table and each run's evaluation block written by code."""
    pytest.importorskip("stable_baselines3")
    import json

    from needle_gym.rl.report import SELECTION_RUNS, select_seed

    runs = [str(tmp_path / f"s{s}") for s in (0, 1)]
    for run, s in zip(runs, (0, 1)):
        _tiny_run(run, run_seed=s)
    log = _seeding_log(monkeypatch)
    out = select_seed(runs, str(tmp_path / "shipped"), n_test=6, n_select=5)
    firsts = sorted({seeds[0] for _, _, seeds in log})
    assert firsts == [TEST_SEEDS.start, SELECTION_RUNS[0]] and SELECTION_RUNS[0] - SELECTION_SEEDS.start >= 16
    assert all(len(seeds) in (5, 6) and (seeds[-1] in TEST_SEEDS) == (len(seeds) == 6) for _, _, seeds in log)
    best = min(out["rows"], key=lambda r: r["selection_rmse_mm"])
    assert out["chosen_seed"] == best["seed"]
    shipped = json.load(open(str(tmp_path / "shipped.json")))
    assert shipped["config"]["seed"] == best["seed"] and shipped["evaluation"]["seeds"] == "0..5"
    assert f"| **{best['seed']}** |" in open(str(tmp_path / "shipped.md")).read()
    # FL is fed as in every other record of the policy (the true state for a true-state policy)
    from needle_gym.rl.evaluate import evaluate_policy_vs_fl

    ref = evaluate_policy_vs_fl(str(tmp_path / "shipped"), n_runs=6)
    assert shipped["evaluation"]["fl_obs"] == ref["fl_obs"] == "state"
    assert shipped["evaluation"]["fl"]["rmse_mm"] == ref["fl"]["rmse_mm"]
