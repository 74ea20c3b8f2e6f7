"""The trainer on the 3-D task: a tiny PPO run on NeedleTarget3D-v0 saves a policy that loads by path and acts as in
its training env; its evaluation on seeded runs is the study's; the eval env's selection metric is the success rate."""

import json
import os

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.controllers.policy import PolicyController  # noqa: E402
from needle_gym.rl.config import TARGET3D_ID, TrainConfig  # noqa: E402
from needle_gym.rl.evaluate3d import evaluate_policy3d  # noqa: E402
from needle_gym.rl.train import train  # noqa: E402

#: 8 s episodes (80 periods of 0.1 s: 8 decisions of 10), the target out of reach: every run times out
TINY = dict(env_id=TARGET3D_ID, obs="estimate", n_timesteps=128, eval_freq=64, n_eval_envs=3, checkpoint_freq=128,
            progress_bar=False, tensorboard=False, hp={"n_envs": 4, "n_steps": 16, "batch_size": 64, "n_epochs": 2},
            env_extra={"max_time": 8.0})


def tiny_config(out, **kw):
    return TrainConfig.build("ppo", "obstacles", out=out, **{**TINY, **kw})


@pytest.fixture(scope="module")
def run3d(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("rl3d") / "run")
    summary = train(tiny_config(out))
    return out, summary


def test_tiny_run_saves_and_records_the_3d_settings(run3d):
    out, summary = run3d
    assert summary["decisions"] == 128 and summary["env_steps"] == 1280 and summary["env_id"] == TARGET3D_ID
    meta = json.load(open(os.path.join(out, "model.json")))
    assert meta["env_id"] == TARGET3D_ID and "reference" not in meta["env_kwargs"]
    assert meta["env_kwargs"] == {"obs_mode": "estimate", "filter": "robust-ukf", "estimate_curvature": True,
                                  "scenario": "obstacles", "max_time": 8.0}
    assert len(meta["obs_names"]) == 24 and meta["obs_names"][-2:] == ["kappa_ratio", "sd_log_kappa"]
    assert TrainConfig(**meta["config"]).env_id == TARGET3D_ID
    rows = [json.loads(json.dumps(r)) for r in summary["eval_curve"]]
    assert [r["timesteps"] for r in rows] == [64, 128]
    assert all(r["episodes"] == 3 and 0.0 <= r["success_rate"] <= 1.0 for r in rows)
    best = json.load(open(os.path.join(out, "best", "model.json")))["selection"]
    assert {"eval_success_rate", "eval_obstacle_hits", "eval_targeting_error_mm"} <= set(best)


def test_policy_loads_by_path_and_acts_as_in_its_training_env(run3d):
    """The loaded policy (data only) on the native env = the SB3 model in its own training chain (the adapter,
    action repeat 10, VecNormalize) on the same seeds."""
    from stable_baselines3 import PPO

    from needle_gym.rl.train import make_training_env

    out, _ = run3d
    pol = PolicyController.load(os.path.join(out, "model"))
    assert pol.env_id == TARGET3D_ID and pol.uses_observations and pol.action_shape == (2,)
    with pytest.raises(ValueError, match="act\\(obs\\)"):
        pol(np.zeros((2, 3)), 0.0)
    cfg = TrainConfig(**json.load(open(os.path.join(out, "model.json")))["config"])
    venv = make_training_env(cfg, n_envs=3, seed=100_500, training=False)
    venv.obs_rms = type(venv.obs_rms)(shape=pol.obs_mean.shape)
    venv.obs_rms.mean, venv.obs_rms.var = pol.obs_mean, pol.obs_sd ** 2 - 1e-8
    model = PPO.load(os.path.join(out, "model.zip"), device="cpu")
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    env = NeedleTarget3DVectorEnv(3, **pol.trained_env_kwargs)
    obs, _ = env.reset(seed=100_500)
    pol.reset(3)
    x = venv.reset()
    for _ in range(3):  # three decisions of 10 periods
        want, _ = model.predict(x, deterministic=True)
        for _ in range(10):
            a = pol.act(obs)
            obs, *_ = env.step(a)
        np.testing.assert_allclose(a, np.clip(want, [-1, 0], [1, 1]), rtol=1e-5, atol=1e-6)
        x, *_ = venv.step(want)
    venv.close()


def test_evaluation_on_seeded_runs(run3d):
    out, _ = run3d
    m1 = evaluate_policy3d(os.path.join(out, "model"), n_runs=4, seed=2000)
    m2 = evaluate_policy3d(PolicyController.load(os.path.join(out, "model")), n_runs=4, seed=2000)
    assert {k: v for k, v in m1.items() if k != "decision_ms"} == {k: v for k, v in m2.items() if k != "decision_ms"}
    assert m1["runs"] == 4 and m1["success_rate"] == 0.0 and m1["reached"] == 0  # 8 s: the target is deeper
    with pytest.raises(ValueError, match="n_runs"):
        evaluate_policy3d(os.path.join(out, "model"), n_runs=0)


def test_bad_env_id_is_refused(tmp_path):
    with pytest.raises(ValueError, match="env_id must be one of"):
        TrainConfig.build("ppo", env_id="NeedleTarget4D-v0", out=str(tmp_path))
    cfg = TrainConfig.build("ppo", env_id=TARGET3D_ID, out=str(tmp_path))
    assert cfg.scenario == "obstacles" and cfg.action_repeat == 10
    meas = TrainConfig.build("ppo", env_id=TARGET3D_ID, obs="measurement", out=str(tmp_path))
    assert meas.history == 6 and "estimate_curvature" not in meas.env_kwargs and "filter" not in meas.env_kwargs


def test_a_3d_sweep_reports_the_success_rate(tmp_path):
    """A sweep of the 3-D task (needle_gym.rl.sweep on Ray Tune): its file names the env, its trials report the
    success rate on the selection seeds, and a 2-D metric is refused with the allowed ones named."""
    from needle_gym.rl.sweep import _metrics
    from needle_gym.rl.sweep_spec import load_sweep

    base = {"algo": "ppo", "env_id": TARGET3D_ID, "n_timesteps": 256, "eval_freq": 128}
    spec = load_sweep({"base": base, "space": {"learning_rate": {"grid": [3e-4, 1e-3]}}, "search": "grid",
                       "metric": "best_eval_success"})
    cfg = spec.train_config({"learning_rate": 1e-3}, out=str(tmp_path))
    assert cfg.env_id == TARGET3D_ID and cfg.scenario == "obstacles" and cfg.hyperparams["learning_rate"] == 1e-3
    assert spec.mode == "max"
    with pytest.raises(ValueError, match="eval_success"):
        load_sweep({"base": base, "metric": "eval_rmse"})
    row = dict(success_rate=0.25, obstacle_hits=1, targeting_error_mm=2.5)
    assert _metrics(row, 0.6) == dict(eval_success=0.25, best_eval_success=0.4, obstacle_hits=1,
                                      targeting_error_mm=2.5)
