"""The policy file format (needle_gym.controllers.policy_file): paths, both schemas, writing the effective settings, the
evaluation block, and the layering (no needle_gym, no SB3 at import)."""

import dataclasses
import glob
import json
import os
import subprocess
import sys

import pytest

from needle_gym.controllers.policy_file import (
    FORMAT,
    SUFFIXES,
    PolicyFile,
    git_commit,
    policy_paths,
    read_policy,
    write_evaluation,
    write_policy,
)

POLICIES = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))), "controllers",
                        "policies")


def test_policy_paths_from_any_file_or_the_stem():
    want = ("a/model.zip", "a/model.vecnormalize.pkl", "a/model.json")
    assert SUFFIXES == (".zip", ".vecnormalize.pkl", ".json")
    for p in ("a/model", "a/model.zip", "a/model.json", "a/model.vecnormalize.pkl"):
        assert policy_paths(p) == want
    from needle_gym.controllers.policy import policy_paths as again  # the controller's name is the same function

    assert again is policy_paths


#: the policy shipped before its retraining, its record upgraded from needle-gym-policy/1 (tests/data)
LEGACY = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "data", "legacy_policy")


@pytest.mark.parametrize("stem", sorted(os.path.join(d, f[:-5]) for d in (POLICIES, LEGACY) for f in os.listdir(d)
                                        if f.endswith(".json")), ids=os.path.basename)
def test_every_shipped_policy_reads_in_both_schemas(stem):
    """The shipped records are needle-gym-policy/2 (written by the trainer, or upgraded by
    needle_gym.rl.records); an upgraded one's old /1 record reads as the same settings."""
    from needle_gym.rl.records import downgrade_for_check

    rec = read_policy(stem + ".zip")
    with open(stem + ".json") as f:
        raw = json.load(f)
    assert rec.format == raw["format"] == FORMAT and rec.meta == raw
    old = PolicyFile.from_meta(downgrade_for_check(raw)) if "provenance" in raw else None
    assert old is not None or not stem.startswith(LEGACY)  # the legacy record exercises the /1 branch
    assert old is None or (old.format == "needle-gym-policy/1" and dataclasses.replace(old, format=FORMAT) == rec)
    assert rec.algo == raw["algo"] and rec.env_kwargs == raw["env_kwargs"]
    assert rec.action_repeat == raw["action_repeat"] and rec.history == raw["history"]
    assert rec.history_stride == raw.get("history_stride", 1)
    assert rec.history_reduce == raw.get("history_reduce", "last")
    assert rec.obs_names == tuple(raw["obs_names"])


def test_the_measurement_policy_keeps_its_frames():
    rec = read_policy(os.path.join(POLICIES, "sac_measurement_paper-table3"))
    assert (rec.history, rec.history_stride, rec.history_reduce) == (8, 10, "geometric")


@pytest.fixture(autouse=True)
def _no_network(monkeypatch):
    """The fake model below has no network: the record's ``network`` entry is stubbed (the data format itself is
    tested on real models in test_policy_data_format.py)."""
    import needle_gym.controllers.policy_data as pd

    monkeypatch.setattr(pd, "save_network", lambda stem, model, stats: {"file": "stub", "policy": "MlpPolicy",
                                                                         "policy_kwargs": {}, "normalization": None})


class _FakeModel:
    def __init__(self):
        self.saved = []

    def save(self, path, exclude=None):
        self.saved.append((path, tuple(exclude)))
        with open(path, "wb") as f:
            f.write(b"model")


def _write(stem, **over):
    kw = dict(algo="SAC", env_id="NeedleSteering-v0", env_kwargs={"obs_mode": "state", "scenario": "paper-table3"},
              action_repeat=10, history=3, history_stride=2, history_reduce="mean",
              obs_names=["x", "beta", "gamma", "x_ref", "x_ref_rate", "a_prev"], normalize=None, training_reward=None,
              config={"algo": "SAC", "n_envs": 4}, training={"decisions": 5})
    kw.update(over)
    model = _FakeModel()
    return model, write_policy(stem, model, None, **kw)


def test_write_then_read_gives_the_same_record(tmp_path):
    stem = str(tmp_path / "run" / "model")
    model, meta = _write(stem)
    assert model.saved == [(stem + ".zip", ("replay_buffer", "ep_info_buffer", "ep_success_buffer"))]
    assert not os.path.exists(stem + ".vecnormalize.pkl")  # no VecNormalize: no statistics file
    with open(stem + ".json") as f:
        assert json.load(f) == meta
    assert meta["format"] == FORMAT and meta["config"] == {"algo": "SAC", "n_envs": 4}
    assert meta["evaluation"] is None and "selection" not in meta
    rec = read_policy(stem)
    assert rec == PolicyFile(algo="SAC", env_kwargs=meta["env_kwargs"], action_repeat=10, history=3,
                             history_stride=2, history_reduce="mean", obs_names=tuple(meta["obs_names"]))
    # the commit of the code, as git reports it here (None outside a repository)
    assert meta["git_commit"] == git_commit()
    _, meta = _write(stem, commit="abc", selection={"timesteps": 3})
    assert meta["git_commit"] == "abc" and meta["selection"] == {"timesteps": 3}


def test_git_commit_outside_a_repository_is_none(tmp_path):
    assert git_commit(str(tmp_path)) is None
    here = git_commit()
    assert here is None or (len(here) == 40 and int(here, 16) >= 0)


def test_evaluation_block_and_unknown_formats(tmp_path):
    stem = str(tmp_path / "model")
    _write(stem)
    meta = write_evaluation(stem + ".json", {"ratio_rmse": 0.9})
    assert read_policy(stem).meta["evaluation"] == {"ratio_rmse": 0.9} == meta["evaluation"]
    meta["format"] = "needle-gym-policy/99"
    with open(stem + ".json", "w") as f:
        json.dump(meta, f)
    with pytest.raises(ValueError, match="needle-gym-policy/99"):
        read_policy(stem)
    with pytest.raises(ValueError, match="needle-gym-policy/99"):
        write_evaluation(stem, {})
    with pytest.raises(ValueError, match="no saved policy"):
        read_policy(str(tmp_path / "missing"))
    with pytest.raises(ValueError, match="history_reduce"):
        PolicyFile.from_meta({"history_reduce": "max"})


def test_importing_it_imports_nothing_of_needle_gym_outside_controllers_nor_sb3():
    code = ("import sys, needle_gym.controllers.policy_file, needle_gym.controllers.policy; "
            "bad = [m for m in sys.modules if m in ('stable_baselines3', 'torch') or m.startswith('needle_gym.') "
            "and not m.startswith('needle_gym.controllers')]; sys.exit(str(bad) if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": os.path.dirname(POLICIES)})
    assert out.returncode == 0, out.stdout + out.stderr


def test_objects_json_cannot_hold_are_refused_by_key(tmp_path):
    stem = str(tmp_path / "model")
    with pytest.raises(TypeError, match=r"'config\.learning_rate'.*function"):
        _write(stem, config={"algo": "SAC", "learning_rate": lambda p: 3e-4 * p})
    with pytest.raises(TypeError, match=r"'training\.sizes\[1\]'"):
        _write(stem, training={"sizes": [1, object()]})
    import numpy as np

    _write(stem, config={"gamma": np.float32(0.5), "net": (64, 64), "mask": np.array([1, 2])})
    with open(stem + ".json") as f:
        assert json.load(f)["config"] == {"gamma": 0.5, "net": [64, 64], "mask": [1, 2]}


def test_obs_mode_is_the_files_or_the_envs_default():
    from needle_gym.controllers.policy_file import DEFAULT_OBS_MODE

    assert DEFAULT_OBS_MODE == "estimate"
    assert PolicyFile.from_meta({"env_kwargs": {}}).obs_mode == DEFAULT_OBS_MODE
    assert not PolicyFile.from_meta({"env_kwargs": {}}).include_cov
    rec = PolicyFile.from_meta({"env_kwargs": {"obs_mode": "measurement", "include_cov": True}})
    assert rec.obs_mode == "measurement" and rec.include_cov
    for stem in sorted(f[:-5] for f in os.listdir(POLICIES) if f.endswith(".json")):
        rec = read_policy(os.path.join(POLICIES, stem))
        assert rec.obs_mode == rec.env_kwargs["obs_mode"]  # every shipped file names its own
    with pytest.raises(ValueError, match="obs_mode"):
        PolicyFile.from_meta({"env_kwargs": {"obs_mode": "pixels"}}).obs_mode  # noqa: B018


def test_readers_find_a_shipped_policy_by_name_and_writers_do_not(tmp_path, monkeypatch):
    from needle_gym.controllers.policy_file import SHIPPED_DIR, find_policy, shipped_names

    names = shipped_names()
    assert "sac_estimate_paper-table3" in names and len(names) == len(glob.glob(os.path.join(POLICIES, "*.json")))
    monkeypatch.chdir(tmp_path)
    for given in ("sac_estimate_paper-table3", "sac_estimate_paper-table3.zip", "sac_estimate_paper-table3.json"):
        assert find_policy(given) == os.path.join(SHIPPED_DIR, "sac_estimate_paper-table3")
    assert read_policy("sac_state_paper-table3").obs_mode == "state"
    (tmp_path / "sac_state_paper-table3.json").write_text("{}")  # a file of the caller's own wins over the name
    assert find_policy("sac_state_paper-table3") == "sac_state_paper-table3"
    for bad in ("no_such_policy", os.path.join("sub", "sac_estimate_paper-table3")):
        with pytest.raises(ValueError, match=r"path='.*' .*not a shipped policy's name; shipped: .*sac_estimate"):
            find_policy(bad)
    with pytest.raises(ValueError, match="path must be a file path or a shipped policy's name, got path=3"):
        find_policy(3)
