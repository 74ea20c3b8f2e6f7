"""TrainConfig (the YAML merged with the overrides, checked) and the training / evaluation command lines."""

import json
import os

import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.rl.cli import evaluate_main, train_main  # noqa: E402
from needle_gym.rl.config import TrainConfig  # noqa: E402
from needle_gym.rl.shipped import POLICIES_DIR  # noqa: E402


def test_build_merges_the_yaml_and_the_choices():
    c = TrainConfig.build("sac", seed=3)
    assert c.algo == "SAC" and c.scenario == "paper-table3" and c.seed == 3
    assert c.env_kwargs == {"obs_mode": "estimate", "filter": "asvd-ukf", "scenario": "paper-table3"}
    assert (c.action_repeat, c.history, c.history_stride, c.history_reduce) == (10, 1, 1, "last")
    assert (c.n_envs, c.n_timesteps, c.eval_freq, c.n_eval_envs) == (8, 200_000, 10_000, 16)
    assert c.normalize == {"norm_obs": True, "norm_reward": False, "clip_obs": 10.0, "gamma": 0.99}
    assert c.reward == {"scale": 0.01, "floor": -100.0} and c.policy == "MlpPolicy"
    assert c.out == os.path.join("results", "rl", "runs", "sac-estimate-paper-table3-s3")
    assert c.hyperparams["ent_coef"] == "auto" and "n_envs" not in c.hyperparams
    assert c.algo_kwargs()["policy_kwargs"] == {"net_arch": [64, 64]}
    # raw measurements: the YAML's measurement history, no filter settings
    m = TrainConfig.build("ppo", obs="measurement", u_max=0.1, history_stride=4, history_reduce="mean",
                          hp={"n_envs": 4, "learning_rate": "lin_1e-3"}, n_timesteps=1e4, out="x")
    assert m.env_kwargs == {"obs_mode": "measurement", "scenario": "paper-table3", "u_max": 0.1}
    assert (m.history, m.history_stride, m.history_reduce, m.n_envs, m.n_timesteps) == (10, 4, "mean", 4, 10_000)
    assert m.hyperparams["learning_rate"] == "lin_1e-3" and m.algo_kwargs()["learning_rate"](0.5) == 5e-4
    assert TrainConfig(**m.to_dict()) == m


@pytest.mark.parametrize("kwargs, err, match", [
    (dict(obs="pixels"), ValueError, "obs must be one of"),
    (dict(hp={"n_envs": 0}), ValueError, "n_envs must be an integer >= 1"),
    (dict(action_repeat=0), ValueError, "action_repeat"),
    (dict(history_reduce="max"), ValueError, "history_reduce"),
    (dict(history=30, history_stride=10, history_reduce="geometric"), ValueError, "window of"),
    (dict(hp={"normalize": {"norm_obs": True, "scale": 2}}), ValueError, "normalize: unknown keys"),
    (dict(hp={"reward": {"scale": 1, "cap": 2}}), ValueError, "reward: unknown keys"),
    (dict(hp={"reward": 3}), TypeError, "reward must be a dict"),
    (dict(n_timesteps="many"), ValueError, "n_timesteps must be a number"),
    (dict(seed=-1), ValueError, "seed must be an integer >= 0"),
    (dict(n_steps_total=3), TypeError, "unknown settings"),
])
def test_bad_settings_are_refused_by_name(kwargs, err, match):
    with pytest.raises(err, match=match):
        TrainConfig.build("sac", out="x", **kwargs)


def test_bad_algorithms_are_refused():
    with pytest.raises(ValueError, match="no hyperparameter file"):
        TrainConfig.build("nope")
    with pytest.raises(ValueError, match="algo must name an SB3 algorithm"):
        TrainConfig(algo="NOPE", out="x")
    with pytest.raises(ValueError, match="out must be a run folder"):
        TrainConfig()


def test_help_of_both_command_lines(capsys):
    for main, words in ((train_main, ("--hp KEY=VALUE", "--history-reduce", "--resume", "--final-runs")),
                        (evaluate_main, ("policy", "--n-runs", "--write-evaluation"))):
        with pytest.raises(SystemExit) as e:
            main(["--help"])
        assert e.value.code == 0
        text = capsys.readouterr().out
        assert all(w in text for w in words), text
    with pytest.raises(SystemExit) as e:
        train_main(["--hp", "learning_rate"])
    assert e.value.code == 2 and "KEY=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        train_main(["--obs", "state", "--hp", "n_envs=0"])
    assert e.value.code == 2 and "n_envs" in capsys.readouterr().err


def test_training_command_line_writes_the_effective_settings_and_the_evaluation(tmp_path, capsys):
    out = str(tmp_path / "run")
    assert train_main(["--algo", "sac", "--obs", "state", "--n-timesteps", "400", "--hp", "n_envs=4",
                       "--hp", "learning_starts=100", "--hp", "batch_size=32", "--eval-freq", "400",
                       "--n-eval-envs", "2", "--final-runs", "2", "--no-progress-bar", "--no-tensorboard",
                       "--out", out]) == 0
    with open(os.path.join(out, "model.json")) as f:
        meta = json.load(f)
    assert meta["format"] == "needle-gym-policy/2"
    cfg = meta["config"]
    assert cfg["n_envs"] == 4 and cfg["n_timesteps"] == 400 and cfg["out"] == out and cfg["algo"] == "SAC"
    assert cfg["hyperparams"]["learning_starts"] == 100 and "--hp n_envs=4" in cfg["command"]
    assert "git_commit" in meta
    with open(os.path.join(out, "final_eval.json")) as f:
        final = json.load(f)["final"]
    ev = meta["evaluation"]
    assert ev["seeds"] == "0..1" and ev["policy_obs"] == "state" and ev["fl_obs"] == "state"
    assert ev["policy"]["rmse_mm"] == final["policy"]["rmse_mm"] and ev["ratio_rmse"] == final["ratio_rmse"]
    assert json.load(open(os.path.join(out, "best", "model.json")))["selection"]["timesteps"] == 400


def test_evaluate_command_line_on_a_shipped_policy(tmp_path, capsys):
    path = os.path.join(POLICIES_DIR, "sac_state_paper-table3.zip")
    before = open(path[:-4] + ".json").read()
    res_path = str(tmp_path / "eval.json")
    assert evaluate_main([path, "--n-runs", "2", "--max-time", "5", "--json", res_path]) == 0
    text = capsys.readouterr().out
    assert "ratio (policy / FL)" in text and "seeds 0..1" in text
    res = json.load(open(res_path))
    assert res["policy"]["n_runs"] == 2 and res["policy"]["steps"] == 100 and res["fl_obs"] == "state"
    assert open(path[:-4] + ".json").read() == before  # the shipped file is not rewritten
    with pytest.raises(SystemExit):
        evaluate_main([str(tmp_path / "missing.zip")])


def test_eval_tracking_charges_terminations_like_the_closed_loop_evaluation():
    """The training's eval tracking RMSE (EvalTracking over the first episode of each env) equals
    evaluate_controller's pooled RMSE for the same actions on the same seeds: a run that terminates is charged
    x_limit for every remaining period."""
    import numpy as np

    from needle_gym.rl.callbacks import EvalTracking
    from needle_gym.rl.vec_env import make_sb3_vec_env
    from needle_gym.studies.evaluate import evaluate_controller

    acts = np.array([1.0, 0.05, -1.0], np.float32)

    class Constant:
        uses_observations = True

        def reset(self, batch_size):
            pass

        def act(self, obs):
            return acts

    ref = evaluate_controller(Constant(), n_runs=3, seed=7, obs_mode="state", max_time=10.0)
    assert 1 <= ref["terminated"] < 3
    venv = make_sb3_vec_env(3, obs_mode="state", max_time=10.0)
    cfg = venv.unwrapped.config
    tr = EvalTracking(venv, max_steps=cfg.max_steps, x_limit=cfg.x_limit, dt=cfg.dt)
    tr.seed(7)
    tr.reset()
    for _ in range(cfg.max_steps + 5):  # past the end: second episodes are not counted
        tr.step(acts[:, None])
    assert tr.terminated == ref["terminated"] and tr.periods == 3 * cfg.max_steps
    assert np.isclose(tr.rmse, ref["rmse_mm"], rtol=1e-12)
    tr.reset()
    assert (tr.sq, tr.periods, tr.terminated) == (0.0, 0, 0)


def test_the_command_line_module_imports_no_torch():
    import subprocess
    import sys

    code = ("import sys, needle_gym.rl.cli; bad = [m for m in ('stable_baselines3', 'torch') if m in sys.modules]; "
            "sys.exit(str(bad) if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_build_takes_n_envs_as_a_setting_over_the_yaml():
    assert TrainConfig.build("sac", out="x").n_envs == 8  # the YAML's
    assert TrainConfig.build("sac", n_envs=4, out="x").n_envs == 4
    assert TrainConfig.build("sac", n_envs=4, hp={"n_envs": 2}, out="x").n_envs == 4  # a setting beats the YAML


def _yaml(tmp_path, text):
    path = tmp_path / "hp.yml"
    path.write_text("NeedleSteering-v0:\n" + "".join(f"  {line}\n" for line in text.splitlines()))
    return str(path)


def test_checkpoint_freq_in_the_yaml_is_a_setting_not_an_algorithm_argument(tmp_path):
    path = _yaml(tmp_path, "checkpoint_freq: 1234\nlearning_rate: 1.0e-3")
    c = TrainConfig.build("sac", hyperparams_path=path, out="x")
    assert c.checkpoint_freq == 1234 and "checkpoint_freq" not in c.hyperparams
    assert c.algo_kwargs() == {"learning_rate": 1e-3}
    assert TrainConfig.build("sac", hyperparams_path=path, checkpoint_freq=99, out="x").checkpoint_freq == 99
    c = TrainConfig.build("sac", hp={"checkpoint_freq": 500}, out="x")
    assert c.checkpoint_freq == 500 and "checkpoint_freq" not in c.algo_kwargs()


def test_defaults_of_build_and_of_the_command_line_are_the_fields(tmp_path, monkeypatch):
    import dataclasses

    from needle_gym.rl import config as config_module
    from needle_gym.rl.config import field_default
    from needle_gym.rl.parsers import train_parser

    fields = {f.name: f.default for f in dataclasses.fields(TrainConfig) if f.default is not dataclasses.MISSING}
    names = ("n_envs", "n_timesteps", "eval_freq", "n_eval_envs", "checkpoint_freq", "policy", "seed",
             "eval_seed", "threads", "verbose", "history_stride", "history_reduce")
    assert all(field_default(n) == fields[n] for n in names)
    c = TrainConfig.build("sac", hyperparams_path=_yaml(tmp_path, "learning_rate: 1.0e-3"), out="x")
    assert {n: getattr(c, n) for n in names} == {n: fields[n] for n in names}
    # the command line leaves every one of them to build (None), so a YAML value is not overridden by a copy
    args = train_parser().parse_args([])
    for opt in ("seed", "n_timesteps", "eval_freq", "n_eval_envs", "eval_seed", "checkpoint_freq", "threads",
                "verbose"):
        assert getattr(args, opt) is None, opt
    assert args.algo == fields["algo"].lower() and args.env == fields["env_id"] and args.scenario is None
    assert TrainConfig.build("sac", out="x").scenario == fields["scenario"]  # None: the env's default
    # a changed field default reaches build (nothing repeats it)
    monkeypatch.setitem(config_module._FIELD_DEFAULTS, "n_envs", 3)
    assert TrainConfig.build("sac", hyperparams_path=_yaml(tmp_path, "learning_rate: 1.0e-3"), out="x").n_envs == 3


def test_observation_choices_are_the_observation_modules():
    from needle_gym.controllers.observation import OBS_MODES
    from needle_gym.rl.parsers import train_parser

    obs = next(a for a in train_parser()._actions if a.dest == "obs")
    assert tuple(obs.choices) == OBS_MODES
    for mode in OBS_MODES:
        assert TrainConfig.build("sac", obs=mode, out="x").obs_mode == mode


def test_train_script_does_nothing_on_import():
    import runpy

    script = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "scripts", "train_rl.py")
    ns = runpy.run_path(script, run_name="not_main")  # no training, no SystemExit
    assert callable(ns["train_main"])


def test_an_env_kwargs_override_keeps_the_entrys_action_repeat_and_history():
    """--hp env_kwargs={...} replaces the env's settings (the zoo's env_kwargs), not the entry's env_wrapper (action
    repeat, history), which in the zoo's file is a key of its own: a silent action repeat of 1 trained 10x shorter
    decisions."""
    from needle_gym.rl.config import TrainConfig

    base = TrainConfig.build("sac", "curvature-unknown")
    env = {"obs_mode": "estimate", "filter": "robust-ukf", "estimate_curvature": True}
    c = TrainConfig.build("sac", "curvature-unknown", hp={"env_kwargs": env})
    assert (c.action_repeat, c.history) == (base.action_repeat, base.history) == (10, 1)
    assert c.env_kwargs == {**env, "scenario": "curvature-unknown"}
    assert TrainConfig.build("sac", hp={"env_kwargs": {**env, "action_repeat": 4}}).action_repeat == 4
