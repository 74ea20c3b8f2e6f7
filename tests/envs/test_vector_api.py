"""The native vector env as a drop-in for ``SyncVectorEnv`` (issue 13, items 2-4 and 8): what ``make_vec`` passes,
the spec and its JSON round trip, seeds, rendering one frame per env, stepping a finished episode, equal infos.

Partly adapted from Farama-Foundation/Gymnasium at commit 95a790e199c1ea7befa2fca03ac9fc42001c908d (v1.4.0; see
test_gymnasium_generic.py): test_make_vec_takes_max_episode_steps_and_reports_it after
``tests/envs/registration/test_make_vec.py::test_make_vec_with_spec``; test_spec_survives_json_and_make after
``tests/envs/registration/test_env_spec.py::test_env_spec_to_from_json``; test_render_returns_one_frame_per_env_and_
records_video after ``tests/wrappers/vector/test_record_video.py``; test_vector_env_without_autoreset_refuses_
finished_envs after ``tests/vector/test_autoreset_mode.py::test_autoreset_disabled``; test_environments_match_on_
every_scenario runs ``gymnasium.utils.env_match.check_environments_match``. The others are ours."""

import json
import os

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_match import check_environments_match
from gymnasium.vector import AutoresetMode

import needle_gym
from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.plant.curvature import ConstantOffset

ZERO2 = np.zeros((2, 1), np.float32)


def test_make_vec_takes_max_episode_steps_and_reports_it():
    venv = gym.make_vec("NeedleSteering-v0", num_envs=2, max_episode_steps=30, obs_mode="state")
    assert isinstance(venv.unwrapped, NeedleSteeringVectorEnv)
    assert venv.spec.max_episode_steps == 30
    venv.reset(seed=0)
    trunc = [venv.step(ZERO2)[3] for _ in range(30)]
    assert not np.any(trunc[:29]) and trunc[29].all()
    # without it: the env's own length (max_time / dt), also on the single env (no TimeLimit needed)
    assert gym.make_vec("NeedleSteering-v0", num_envs=2).spec.max_episode_steps == 2000
    assert gym.make("NeedleSteering-v0").spec.max_episode_steps == 2000
    assert gym.make("NeedleSteering-v0", max_time=10.0, dt=0.1).spec.max_episode_steps == 100
    assert gym.make("NeedleSteering-v0", max_episode_steps=7).spec.max_episode_steps == 7
    with pytest.raises(ValueError, match="max_episode_steps"):
        NeedleSteeringVectorEnv(2, max_episode_steps=0)


def test_seed_lists_seed_each_env():
    venv = gym.make_vec("NeedleSteering-v0", num_envs=2, scenario="wide-start", obs_mode="state")
    o, _ = venv.reset(seed=[5, 9])
    for i, s in enumerate([5, 9]):
        np.testing.assert_array_equal(o[i], gym.make("NeedleSteering-v0", scenario="wide-start",
                                                     obs_mode="state").reset(seed=s)[0])
    np.testing.assert_array_equal(venv.reset(seed=5)[0], venv.reset(seed=[5, 6])[0])
    for bad in ([5], [5, "a"], [5, -1], 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            venv.reset(seed=bad)


@pytest.mark.parametrize("vector", [False, True])
def test_spec_survives_json_and_make(vector):
    sc = needle_gym.get_scenario("tissue-layers").with_(name="mine", horizon=20.0)
    kw = dict(scenario=sc, obs_mode="measurement", reference="step")
    env = gym.make_vec("NeedleSteering-v0", num_envs=2, **kw) if vector else gym.make("NeedleSteering-v0", **kw)
    spec = EnvSpec.from_json(env.spec.to_json())
    assert spec.kwargs["scenario"] == json.loads(json.dumps(spec.kwargs["scenario"]))  # plain JSON
    assert needle_gym.get_scenario(spec.kwargs["scenario"]) == sc
    again = gym.make_vec(spec) if vector else gym.make(spec)
    assert again.spec.max_episode_steps == env.spec.max_episode_steps == 400
    assert again.unwrapped.scenario == sc
    a, b = env.reset(seed=3)[0], again.reset(seed=3)[0]
    np.testing.assert_array_equal(a, b)
    act = env.action_space.sample()
    np.testing.assert_array_equal(env.step(act)[0], again.step(act)[0])
    if not vector:
        assert spec == gym.make(spec).spec


def test_scenario_dicts_are_checked():
    d = needle_gym.plant.scenarios.scenario_to_dict(needle_gym.get_scenario("paper-table3"))
    with pytest.raises(ValueError, match="unknown keys"):
        needle_gym.get_scenario({**d, "colour": 1})
    assert d["curvature"] == {"type": "ConstantOffset", "percent": 5.0}
    with pytest.raises(ValueError, match="model"):  # untagged and not named after a preset: ConstantOffset or PerStep?
        needle_gym.get_scenario({**d, "name": "mine", "curvature": {"percent": 5.0}})
    # named after a preset, an untagged curvature is that preset's model (the plain EnvSpec JSON of a Scenario)
    assert needle_gym.get_scenario({**d, "curvature": {"percent": 3.0}}).curvature == ConstantOffset(3.0)
    with pytest.raises(ValueError, match="horizon"):
        needle_gym.get_scenario({**d, "horizon": -1.0})


def test_single_env_refuses_to_step_a_finished_episode():
    env = gym.make("NeedleSteering-v0", obs_mode="state", max_time=0.5).unwrapped
    env.reset(seed=0)
    for _ in range(10):
        *_, trunc, _ = env.step(np.zeros(1, np.float32))
    assert trunc
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1, np.float32))
    env.reset()
    env.step(np.zeros(1, np.float32))
    # termination too: full rotation drives gamma past the limit
    env.reset(options={"start_state": [0.0, 0.0, 1.35]})
    term = False
    while not term:
        _, _, term, trunc, _ = env.step(np.ones(1, np.float32))
        assert not trunc
    t_end = env._t
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.ones(1, np.float32))
    assert env._t == t_end  # the physics did not run on


def test_vector_env_without_autoreset_refuses_finished_envs():
    venv = NeedleSteeringVectorEnv(2, obs_mode="state", max_episode_steps=3, autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    for _ in range(3):
        out = venv.step(ZERO2)
    assert out[3].all()
    with pytest.raises(RuntimeError, match="reset_mask"):
        venv.step(ZERO2)
    o, info = venv.reset(options={"reset_mask": np.array([True, False])})
    assert info["t"].tolist() == [0.0, 0.15000000000000002]
    with pytest.raises(RuntimeError, match=r"\[1\]"):
        venv.step(ZERO2)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": [1, 0]})


@pytest.mark.parametrize("scenario", needle_gym.list_scenarios())
def test_environments_match_on_every_scenario(scenario):
    """Gymnasium's own equality check: two envs of one seed give equal infos, dropped frames included."""
    make = lambda: gym.make("NeedleSteering-v0", scenario=scenario, obs_mode="measurement", max_time=2.0)  # noqa: E731
    check_environments_match(make(), make(), num_steps=60, seed=4)


def test_dropped_frames_stay_visible():
    env = gym.make("NeedleSteering-v0", scenario="outliers-dropouts", obs_mode="measurement").unwrapped
    _, info = env.reset(seed=0)
    fresh = [info["measurement_fresh"]]
    for _ in range(100):
        obs, *_, info = env.step(np.zeros(1, np.float32))
        assert info["measurement_fresh"] == (obs[1] == 1.0)  # the observation's flag
        assert info["measurement"] == pytest.approx(obs[0], abs=1e-5)  # the held frame: finite, as observed
        fresh.append(info["measurement_fresh"])
    assert fresh[0] and 3 < fresh.count(False) < 25  # 10 % dropped


def test_render_returns_one_frame_per_env_and_records_video(tmp_path):
    kw = dict(scenario="nominal", obs_mode="state", render_mode="rgb_array", max_episode_steps=5)
    venv = gym.make_vec("NeedleSteering-v0", num_envs=3, **kw)
    sync = gym.make_vec("NeedleSteering-v0", num_envs=3, vectorization_mode="sync", **kw)
    venv.reset(seed=1)
    sync.reset(seed=1)
    for _ in range(3):
        venv.step(np.full((3, 1), 0.5, np.float32))
        sync.step(np.full((3, 1), 0.5, np.float32))
    frames, want = venv.render(), sync.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for f, w in zip(frames, want):
        np.testing.assert_array_equal(f, w)
    only = NeedleSteeringVectorEnv(3, scenario="nominal", render_mode="rgb_array", render_envs=[2])
    only.reset(seed=1)
    assert len(only.render()) == 1
    pytest.importorskip("moviepy")
    rec = gym.wrappers.vector.RecordVideo(venv, str(tmp_path), episode_trigger=lambda e: True)
    rec.reset(seed=0)
    for _ in range(12):
        rec.step(np.zeros((3, 1), np.float32))
    rec.close()
    assert any(name.endswith(".mp4") for name in os.listdir(tmp_path))


@pytest.mark.parametrize("scalar", [True, False], ids=["float-path", "array-path"])
def test_start_state_is_measured_like_the_single_env(scalar):
    """The first frame is taken of the given start state (x = 2 mm), as the single env takes it."""
    kw = dict(scenario="outliers-dropouts", obs_mode="measurement")
    venv = NeedleSteeringVectorEnv(2, **kw)
    venv._scalar = scalar
    start = [[2.0, 0.01, 0.02], [-1.0, 0.0, 0.1]]
    ov, iv = venv.reset(seed=8, options={"start_state": start})
    for i in range(2):
        o, info = gym.make("NeedleSteering-v0", **kw).reset(seed=8 + i, options={"start_state": start[i]})
        np.testing.assert_array_equal(o, ov[i])
        assert info["measurement"] == iv["measurement"][i] and info["state"].tolist() == start[i]
