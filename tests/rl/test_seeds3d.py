"""Seed ranges on the 3-D task (``tests/test_seeds.py``'s check for the 3-D trainer and its seed selection).

The native 3-D batch's seeding (``NeedleTarget3DVectorEnv._seed``, where every seeded reset ends up) is recorded
during a tiny PPO run and a seed selection over two runs: training envs draw only from ``training_seed(run_seed)
..``, the eval callback's env only from SELECTION_SEEDS, the seed selection from its own selection runs (past the
callback's episodes) and the table from the test seeds 2000..; nothing else is ever reset, seeded or not. The same
check on the old seeding (env i at ``run_seed + i``) reports the test seeds it used.
"""

import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.seeds import SELECTION_SEEDS, TEST_SEEDS, TRAINING_SEED_STRIDE, training_seed  # noqa: E402

N_ENVS, N_EVAL = 4, 3


def _seeding_log(monkeypatch):
    """``(num_envs, first seed or None)`` of every seeding of a native 3-D batch (env i: that seed + i)."""
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    log, orig = [], NeedleTarget3DVectorEnv._seed

    def recording(self, seed):
        log.append((self.num_envs, None if seed is None else int(seed)))
        return orig(self, seed)

    monkeypatch.setattr(NeedleTarget3DVectorEnv, "_seed", recording)
    return log


def _tiny_run(out, run_seed):
    from needle_gym.rl.config import TARGET3D_ID, TrainConfig
    from needle_gym.rl.train import train

    train(TrainConfig.build("ppo", "obstacles", env_id=TARGET3D_ID, seed=run_seed, n_timesteps=64, eval_freq=32,
                            n_eval_envs=N_EVAL, checkpoint_freq=64, out=out, progress_bar=False, tensorboard=False,
                            hp={"n_envs": N_ENVS, "n_steps": 8, "batch_size": 32, "n_epochs": 1},
                            env_extra={"max_time": 3.0}))  # 3 decisions an episode: many restarts


def violations(log, run_seed):
    bad = []
    train = range(training_seed(run_seed), training_seed(run_seed) + TRAINING_SEED_STRIDE)
    for n, s in log:
        if s is None:
            bad.append(f"unseeded reset of {n} envs")
            continue
        own = train if n == N_ENVS else SELECTION_SEEDS if n == N_EVAL else None
        seeds = range(s, s + n)
        bad += [f"{n} envs: seed {x} not in {own}" for x in seeds if own is None or x not in own]
        bad += [f"{n} envs: test seed {x}" for x in seeds if x in TEST_SEEDS]
    return bad


def test_3d_training_and_selection_draw_only_their_seeds(tmp_path, monkeypatch):
    from needle_gym.rl.report3d import SELECTION_RUNS3D, select_seed3d
    from needle_gym.studies.target3d import DEFAULT_SEED

    log = _seeding_log(monkeypatch)
    runs = [str(tmp_path / f"s{s}") for s in (0, 1)]
    for run, run_seed in zip(runs, (0, 1)):
        log.clear()
        _tiny_run(run, run_seed)
        assert violations(log, run_seed) == []
        assert {n for n, _ in log} == {N_ENVS, N_EVAL} and sum(n == N_EVAL for n, _ in log) >= 2
        assert {s for n, s in log if n == N_EVAL} == {SELECTION_SEEDS.start}  # the same episodes every time
        assert {s for n, s in log if n == N_ENVS} == {training_seed(run_seed)}
    # the seed selection: its selection runs inside SELECTION_SEEDS past the callback's, its table on test seeds
    log.clear()
    out = select_seed3d(runs, str(tmp_path / "shipped"), n_select=5, n_test=6)
    assert sorted(log) == [(5, SELECTION_RUNS3D[0])] * 2 + [(6, DEFAULT_SEED)] * 2
    assert SELECTION_RUNS3D[0] >= SELECTION_SEEDS.start + 64 and SELECTION_RUNS3D[0] + 199 in SELECTION_SEEDS
    assert DEFAULT_SEED + 999 in TEST_SEEDS and out["test_seeds"] == f"{DEFAULT_SEED}..{DEFAULT_SEED + 5}"
    assert out["chosen_seed"] in (0, 1) and len(out["rows"]) == 2


def test_the_old_seeding_fails_the_check(tmp_path, monkeypatch):
    """SB3's constructor seeds env i with ``run_seed + i`` (a test seed) unless the trainer re-seeds."""
    from needle_gym.rl import config as config_mod

    log = _seeding_log(monkeypatch)
    monkeypatch.setattr(config_mod.TrainConfig, "train_env_seed", property(lambda self: self.seed))
    monkeypatch.setattr(config_mod, "check_disjoint", lambda *a, **k: None)
    _tiny_run(str(tmp_path / "old"), 3)
    bad = violations(log, 3)
    assert "4 envs: test seed 3" in bad and "4 envs: test seed 6" in bad
