"""rl-baselines3-zoo as a client: the shipped hyperparameter files train with ``python -m rl_zoo3.train`` and
replay with ``rl_zoo3.enjoy``, every episode length counted in decisions; the project's trainer reads the same
files into the same effective settings as the old nested layout."""

import math
import os
import re
import subprocess
import sys

import background
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("rl_zoo3")

import gymnasium as gym  # noqa: E402
import yaml  # noqa: E402
from stable_baselines3.common.monitor import Monitor  # noqa: E402

import needle_gym  # noqa: E402, F401
from needle_gym.rl.config import (  # noqa: E402
    ENV_WRAPPER,
    HYPERPARAMS_DIR,
    REWARD_WRAPPER,
    TRAINER_KEY,
    TrainConfig,
    load_hyperparams,
)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _shipped(algo):
    with open(os.path.join(HYPERPARAMS_DIR, f"{algo}.yml")) as f:
        return yaml.safe_load(f)


def _wrapper_kwargs(algo):
    (entry,) = _shipped(algo)["NeedleSteering-v0"]["env_wrapper"]
    return entry[ENV_WRAPPER]


def test_the_zoo_names_resolve_to_the_wrappers_and_the_entries_are_flat():
    from rl_zoo3.utils import get_wrapper_class

    from needle_gym.rl import wrappers

    for algo in ("sac", "ppo"):
        entry = _shipped(algo)["NeedleSteering-v0"]
        # the zoo reads these keys itself or passes them to the constructor: nothing nested, n_timesteps an int
        assert not any(k in entry for k in ("default", "paper-table3", "reward", "eval_freq", "n_eval_envs"))
        assert int(entry["n_timesteps"]) == entry["n_timesteps"] > 0
        assert get_wrapper_class(entry) is not None and get_wrapper_class(entry, "vec_env_wrapper") is not None
        assert [next(iter(e)) for e in entry["vec_env_wrapper"]] == [REWARD_WRAPPER]
    mod, name = ENV_WRAPPER.rsplit(".", 1)
    assert mod == wrappers.__name__ and getattr(wrappers, name) is wrappers.repeat_and_history
    mod, name = REWARD_WRAPPER.rsplit(".", 1)
    assert mod == wrappers.__name__ and getattr(wrappers, name) is wrappers.TrainingReward


def test_the_yaml_env_kwargs_are_the_env_defaults_that_the_zoo_eval_env_gets():
    """rl-zoo 2.x builds its eval env with the CLI's --env-kwargs or, without them, the env's defaults (not the
    YAML's env_kwargs): a YAML setting that is not a default would train and evaluate different envs."""
    import inspect

    from rl_zoo3.exp_manager import ExperimentManager

    from needle_gym.envs.settings import DEFAULT_FILTER, ENV_KWARGS, _configure

    src = inspect.getsource(ExperimentManager.__init__)
    assert "self.eval_env_kwargs: dict[str, Any] = eval_env_kwargs or self.env_kwargs" in src  # the zoo's rule
    defaults = {k: p.default for k, p in inspect.signature(_configure).parameters.items() if k in ENV_KWARGS}
    defaults["filter"] = DEFAULT_FILTER  # filter=None: this preset in estimate mode
    for algo in ("sac", "ppo"):
        kw = _shipped(algo)["NeedleSteering-v0"]["env_kwargs"]
        assert kw and all(defaults[k] == v for k, v in kw.items()), (algo, kw)


# the effective settings of the old nested files (default + paper-table3: {}), typed from those files (git show
# 603502a:needle_gym/rl/hyperparams/sac.yml / ppo.yml), not produced by the code under test
OLD = {
    "sac": dict(n_envs=8, n_timesteps=200_000, eval_freq=10_000, n_eval_envs=16, hyperparams=dict(
        learning_rate=3.0e-4, buffer_size=200_000, learning_starts=2000, batch_size=256, gamma=0.99, tau=0.01,
        train_freq=1, gradient_steps=2, ent_coef="auto", policy_kwargs={"net_arch": [64, 64]})),
    "ppo": dict(n_envs=16, n_timesteps=500_000, eval_freq=20_000, n_eval_envs=16, hyperparams=dict(
        n_steps=256, batch_size=256, n_epochs=10, gamma=0.99, gae_lambda=0.95, learning_rate=3.0e-4,
        clip_range=0.2, ent_coef=0.0, max_grad_norm=0.5, policy_kwargs={"net_arch": [64, 64], "log_std_init": -1.0})),
}


@pytest.mark.parametrize("algo", ["sac", "ppo"])
@pytest.mark.parametrize("obs, scenario, history", [
    (None, "paper-table3", 1), ("state", "paper-table3", 1), ("measurement", "paper-table3", 10),
    (None, "outliers-dropouts", 1),
])
def test_the_trainer_reads_the_zoo_files_into_the_old_effective_settings(algo, obs, scenario, history):
    c = TrainConfig.build(algo, scenario, obs=obs, out="x")
    old = OLD[algo]
    assert {k: getattr(c, k) for k in old} == old
    mode = obs or "estimate"
    assert c.env_kwargs == {"obs_mode": mode, "scenario": scenario, **({"filter": "asvd-ukf"} if mode == "estimate"
                                                                         else {})}
    assert (c.action_repeat, c.history, c.history_stride, c.history_reduce) == (10, history, 1, "last")
    assert c.normalize == {"norm_obs": True, "norm_reward": False, "clip_obs": 10.0, "gamma": 0.99}
    assert c.reward == {"scale": 0.01, "floor": -100.0} and c.policy == "MlpPolicy"


def _write(tmp_path, entry, trainer=None):
    data = {"NeedleSteering-v0": entry, **({TRAINER_KEY: {"NeedleSteering-v0": trainer}} if trainer else {})}
    path = tmp_path / "hp.yml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize("entry, match", [
    ({"default": {"n_envs": 2}}, "must hold flat keys"),
    ({"env_wrapper": ["gymnasium.wrappers.TimeAwareObservation"]}, "applies only"),
    ({"env_wrapper": [{ENV_WRAPPER: {"action_repeat": 2, "stack": 3}}]}, "applies only"),
    ({"vec_env_wrapper": "stable_baselines3.common.vec_env.VecFrameStack"}, "applies only"),
    ({"callback": "rl_zoo3.callbacks.RawStatisticsCallback"}, "does not apply"),
    ({"frame_stack": 4}, "does not apply"),
])
def test_the_trainer_refuses_what_it_would_not_apply(tmp_path, entry, match):
    with pytest.raises(ValueError, match=match):
        load_hyperparams("sac", path=_write(tmp_path, {"n_timesteps": 100, **entry}))
    with pytest.raises(ValueError, match="unknown keys"):
        load_hyperparams("sac", path=_write(tmp_path, {"n_timesteps": 100}, trainer={"learning_rate": 1e-3}))


def test_repeat_and_history_goes_inside_the_monitor_so_it_counts_decisions():
    k = _wrapper_kwargs("sac")["action_repeat"]
    env = Monitor(gym.make("NeedleSteering-v0", max_time=2.0, obs_mode="measurement"))
    steps = env.unwrapped.config.max_steps
    from needle_gym.rl.wrappers import repeat_and_history

    out = repeat_and_history(env, **_wrapper_kwargs("sac"))
    h = _wrapper_kwargs("sac")["measurement_history"]
    assert out.observation_space.shape == (h * gym.make("NeedleSteering-v0", obs_mode="measurement")
                                           .observation_space.shape[0],)
    out.reset(seed=1)
    n, done = 0, False
    while not done:
        _, _, te, tr, info = out.step(np.zeros(1, dtype=np.float32))
        n, done = n + 1, te or tr
    assert tr and not te and n == math.ceil(steps / k)
    assert info["episode"]["l"] == n and info["periods"] == k  # a Monitor inside would say `steps`
    assert isinstance(out, Monitor)  # the zoo's Monitor, now around the decisions
    with pytest.raises(ValueError, match="action_repeat must be an integer"):
        repeat_and_history(gym.make("NeedleSteering-v0"), action_repeat=0)


def _zoo(args, cwd):
    env = {**os.environ, "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", *args, "--gym-packages", "needle_gym"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def _check(proc) -> str:
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def _train_and_enjoy(folder):
    """The background job (tests/support/background.py): ``rl_zoo3.train --conf-file needle_gym/rl/hyperparams/
    sac.yml`` (a few decisions on 2 s episodes), then ``rl_zoo3.enjoy`` of what it trained, in ``folder``."""
    conf = os.path.join(HYPERPARAMS_DIR, "sac.yml")
    train = _zoo(["rl_zoo3.train", "--algo", "sac", "--env", "NeedleSteering-v0", "--conf-file", conf, "-f", "logs",
                  "-n", "40", "--seed", "0", "--num-threads", "1", "--eval-freq", "20", "--eval-episodes", "1",
                  "--n-eval-envs", "1", "--env-kwargs", "max_time:2.0",
                  "--hyperparams", "n_envs:1", "learning_starts:20", "batch_size:16"], folder)
    if train.returncode != 0:
        return folder, train, None
    steps = 40  # 2 s episodes of 0.05 s; enjoy plays three episodes of decisions (the test checks the count)
    decisions = math.ceil(steps / _wrapper_kwargs("sac")["action_repeat"])
    enjoy = _zoo(["rl_zoo3.enjoy", "--algo", "sac", "--env", "NeedleSteering-v0", "-f", "logs", "--exp-id", "1",
                  "--no-render", "--deterministic", "-n", str(3 * decisions), "--num-threads", "1"], folder)
    return folder, train, enjoy


background.register("zoo", _train_and_enjoy, module=__file__)


@pytest.mark.background
def test_zoo_train_and_enjoy_on_the_shipped_file():
    """``rl_zoo3.train`` on the shipped YAML, then ``rl_zoo3.enjoy`` (run in the background, :func:`_train_and_enjoy`):
    the training log, the zoo's eval and enjoy all see episodes of max_steps / k decisions."""
    tmp_path, train, enjoy = background.result("zoo")
    _check(train)
    run = tmp_path / "logs" / "sac" / "NeedleSteering-v0_1"
    k = _wrapper_kwargs("sac")["action_repeat"]
    steps = gym.make("NeedleSteering-v0", max_time=2.0).unwrapped.config.max_steps
    assert steps == 40  # the job's enjoy length assumed it
    decisions = math.ceil(steps / k)
    assert decisions < steps
    lengths = np.loadtxt(run / "0.monitor.csv", delimiter=",", skiprows=2, usecols=1, ndmin=1)
    assert len(lengths) == 40 // decisions and set(lengths) == {decisions}
    assert set(np.load(run / "evaluations.npz")["ep_lengths"].ravel()) == {decisions}

    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from needle_gym.rl.wrappers import repeat_and_history

    model = SAC.load(run / "NeedleSteering-v0.zip", device="cpu")
    inner = DummyVecEnv([lambda: repeat_and_history(gym.make("NeedleSteering-v0"), **_wrapper_kwargs("sac"))])
    venv = VecNormalize.load(str(run / "NeedleSteering-v0" / "vecnormalize.pkl"), inner)
    assert model.observation_space == venv.observation_space and model.num_timesteps == 40
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (1, 1) and np.all(np.abs(action) <= venv.action_space.high)

    text = _check(enjoy)
    played = [int(m) for m in re.findall(r"Episode Length (\d+)", text)]
    assert played == [decisions] * 3, text[-2000:]
