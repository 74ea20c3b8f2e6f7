"""A short training run end to end: train, save, reload, act deterministically, refuse the wrong observations."""

import json
import math
import os
import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.controllers import Controller  # noqa: E402
from needle_gym.controllers.policy import PolicyController  # noqa: E402
from needle_gym.envs.vector import NeedleSteeringVectorEnv  # noqa: E402
from needle_gym.rl.config import TrainConfig, load_hyperparams, parse_override, split_hyperparams  # noqa: E402
from needle_gym.rl.train import latest_checkpoint, train  # noqa: E402
from needle_gym.studies.evaluate import evaluate_controller  # noqa: E402


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("rl") / "run")
    summary = train(TrainConfig.build("sac", obs="state", n_timesteps=1200, eval_freq=600, n_eval_envs=2,
                                      checkpoint_freq=600, out=out, progress_bar=False, tensorboard=False,
                                      hp={"learning_starts": 200, "n_envs": 4, "batch_size": 64},
                                      env_extra={"max_time": 20.0}))
    assert summary["decisions"] == 1200 and summary["env_steps"] == 12000
    return out


def test_training_saves_everything(run_dir):
    for f in ("model.zip", "model.vecnormalize.pkl", "model.json", "eval_curve.csv", "best/model.zip",
              "best/model.vecnormalize.pkl", "train_summary.json"):
        assert os.path.exists(os.path.join(run_dir, f)), f
    with open(os.path.join(run_dir, "model.json")) as f:
        meta = json.load(f)
    assert meta["env_kwargs"]["obs_mode"] == "state" and meta["action_repeat"] == 10
    assert meta["training"]["env_steps"] == 12000 and meta["training"]["seed"] == 0
    # the effective settings as run (TrainConfig), through the one policy-file module
    assert meta["format"] == "needle-gym-policy/2" and "git_commit" in meta and meta["evaluation"] is None
    assert meta["config"]["n_envs"] == 4 and meta["config"]["env_kwargs"]["max_time"] == 20.0
    assert TrainConfig(**meta["config"]).history == meta["history"] == 1
    assert os.path.getsize(os.path.join(run_dir, "model.zip")) < 1_000_000
    assert latest_checkpoint(os.path.join(run_dir, "checkpoints"))[3] == 1200


def test_reload_acts_deterministically_both_ways(run_dir):
    pol = PolicyController.load(os.path.join(run_dir, "model.zip"))
    assert isinstance(pol, Controller) and not pol.uses_observations and pol.u_max == 0.5
    kw = dict(n_runs=4, seed=3, obs_mode="state", max_time=20.0)
    r1, r2 = evaluate_controller(pol, **kw), evaluate_controller(pol, **kw)
    assert r1["rmse_mm"] == r2["rmse_mm"]
    # Controller protocol (states, t) and act(obs) on the env's own observations give the same actions
    env = NeedleSteeringVectorEnv(3, obs_mode="state", max_time=20.0)
    obs, info = env.reset(seed=0)
    pa, pb = PolicyController.load(run_dir + "/model"), PolicyController.load(run_dir + "/model.json")
    pa.reset(3), pb.reset(3)
    for _ in range(25):
        a = pa.act(obs)
        u = pb(info["state"], info["t"])
        np.testing.assert_allclose(u, 0.5 * a, rtol=1e-6, atol=1e-7)
        assert np.all(np.abs(a) <= 1.0)
        obs, _, _, _, info = env.step(a[:, None])


def test_wrong_observation_mode_is_refused(run_dir, tmp_path):
    with pytest.raises(ValueError, match="obs_mode='state'.*obs_mode='measurement'"):
        PolicyController.load(os.path.join(run_dir, "model.zip"), obs_mode="measurement")
    with pytest.raises(ValueError, match="expects 6 observation components"):
        PolicyController.load(os.path.join(run_dir, "model.zip"), obs_dim=5)
    # settings that do not match the saved network (a state model relabelled as a measurement model)
    bad = tmp_path / "bad"
    for ext in (".zip", ".vecnormalize.pkl", ".json", ".weights.npz"):
        shutil.copy(os.path.join(run_dir, "model" + ext), str(bad) + ext)
    meta = json.loads(open(str(bad) + ".json").read())
    meta["env_kwargs"]["obs_mode"] = "measurement"
    with open(str(bad) + ".json", "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match=r"observation shape \(6,\) does not match"):
        PolicyController.load(str(bad) + ".zip")
    pol = PolicyController.load(os.path.join(run_dir, "model.zip"))
    with pytest.raises(ValueError, match="shape"):
        pol.act(np.zeros((2, 5), np.float32))
    with pytest.raises(ValueError, match="no saved policy"):
        PolicyController.load(str(tmp_path / "missing.zip"))


def test_resume_continues_from_checkpoint(run_dir):
    from needle_gym.rl.train import learn, save, setup

    cfg = TrainConfig.build("sac", obs="state", n_timesteps=1600, eval_freq=400, n_eval_envs=2,
                            checkpoint_freq=400, out=run_dir, resume=True, progress_bar=False, tensorboard=False,
                            hp={"learning_starts": 200, "n_envs": 4, "batch_size": 64}, env_extra={"max_time": 20.0})
    run = setup(cfg)
    # it starts from the fixture's last checkpoint (1200 decisions), not from scratch: a silent retrain would start
    # at 0 with fresh weights
    assert run.resumed and run.start_steps == 1200 and run.model.num_timesteps == 1200
    s = save(run, learn(run))
    assert s["decisions"] == 1600


def test_hyperparams_layout():
    for algo in ("ppo", "sac"):
        setup, kwargs = split_hyperparams(load_hyperparams(algo, "paper-table3"))
        assert setup["env_kwargs"]["action_repeat"] == 10 and setup["normalize"]["norm_obs"]
        assert math.isclose(kwargs["gamma"], 0.99)
    with pytest.raises(ValueError, match="no hyperparameter file"):
        load_hyperparams("nope")


def test_hp_overrides_read_yaml_and_numbers_without_a_dot():
    assert parse_override("learning_rate=1e-4") == ("learning_rate", 1e-4)  # YAML 1.1 alone gives "1e-4"
    assert parse_override("gradient_steps=4") == ("gradient_steps", 4)
    assert parse_override("policy_kwargs={net_arch: [128, 128]}") == ("policy_kwargs", {"net_arch": [128, 128]})
    assert parse_override("ent_coef=auto") == ("ent_coef", "auto")
    for bad in ("learning_rate", "=3", "learning_rate="):
        with pytest.raises(ValueError, match="KEY=VALUE"):
            parse_override(bad)
    with pytest.raises(ValueError, match="not a YAML value"):
        parse_override("policy_kwargs=[1,")


def test_warm_start_copies_weights_entropy_and_obs_statistics(run_dir):
    import torch
    from stable_baselines3 import SAC

    from needle_gym.rl.train import _warm_start, make_training_env

    stem = os.path.join(run_dir, "model")
    config = TrainConfig.build("sac", obs="estimate", env_extra={"max_time": 20.0}, out="unused")
    config = config.replace(normalize={"norm_obs": True, "norm_reward": False}, reward=None)
    env = make_training_env(config, n_envs=2, seed=0)
    fresh = SAC("MlpPolicy", env, seed=1, device="cpu", learning_starts=10, policy_kwargs={"net_arch": [64, 64]})
    _warm_start(fresh, env, stem + ".zip")
    saved = SAC.load(stem + ".zip", device="cpu")
    for a, b in zip(fresh.policy.state_dict().values(), saved.policy.state_dict().values()):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(fresh.log_ent_coef, saved.log_ent_coef)
    pol = PolicyController.load(stem)
    np.testing.assert_allclose(env.obs_rms.mean, pol.obs_mean)
    _warm_start(fresh, env, stem + ".zip", history=(1, 1, "last"))  # the saved policy's own frames: accepted
    with pytest.raises(ValueError, match="history_reduce"):
        _warm_start(fresh, env, stem + ".zip", history=(1, 4, "mean"))
    env.close()
