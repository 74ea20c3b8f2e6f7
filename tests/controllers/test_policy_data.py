"""Policies load without pickle (needle_gym.controllers.policy_data): every shipped policy's data-only copy acts bit for
bit
as its SB3 .zip on 32 test seeds; the pickle formats need trusted=True; a crafted pickle runs nothing on the
default load; records are checked on load; a record that names normalisation refuses to load without it."""

import glob
import json
import os
import pickle
import shutil

import background
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.controllers.policy import PolicyController  # noqa: E402
from needle_gym.rl.shipped import POLICIES_DIR  # noqa: E402

#: the 2-D env's shipped policies (the 3-D task's data copies: tests/rl/test_shipped3d.py)
SHIPPED = sorted(os.path.splitext(p)[0] for p in glob.glob(os.path.join(POLICIES_DIR, "*.json"))
                 if json.load(open(p)).get("env_id", "NeedleSteering-v0") == "NeedleSteering-v0")


def _copy(stem, tmp_path, with_zip=True):
    dst = str(tmp_path / os.path.basename(stem))
    for ext in (".json", ".weights.npz") + ((".zip", ".vecnormalize.pkl") if with_zip else ()):
        shutil.copy(stem + ext, dst + ext)
    return dst


#: both loads of every policy acting on 32 test seeds, in a process of their own started in the background
#: (tests/support/background.py): per stem the reprs and the rollouts' actions and states of the data copy and of
#: the zip; and ``evaluate_controller``'s figures of both loads of one policy
background.register_code("policy-data", """
from needle_gym.controllers.policy import PolicyController
from needle_gym.studies.evaluate import evaluate_controller
from needle_gym.studies.rollout import rollout

RESULT = {}
for stem in ARGS["stems"]:
    data, zipped = PolicyController.load(stem), PolicyController.load(stem, trusted=True)
    feed = {} if data.uses_observations else {"filter": "asvd-ukf"} if data.obs_mode == "estimate" else {}
    a, b = (rollout(p, scenario="paper-table3", n_runs=32, seed=0, max_time=20.0, **feed, **data.env_kwargs)
            for p in (data, zipped))
    RESULT[stem] = {"repr": (repr(data), repr(zipped)), "u": (a.u, b.u), "state": (a.state, b.state)}
kw = dict(n_runs=32, seed=0, scenario="paper-table3", obs_mode="estimate", filter="asvd-ukf")
RESULT["evaluate"] = [evaluate_controller(PolicyController.load(ARGS["evaluated"], trusted=t), **kw)
                      for t in (False, True)]
""", {"stems": SHIPPED, "evaluated": [s for s in SHIPPED if s.endswith("sac_estimate_paper-table3")][0]},
    module=__file__)


@pytest.mark.background
@pytest.mark.parametrize("stem", SHIPPED, ids=os.path.basename)
def test_the_data_copy_acts_bit_for_bit_as_the_zip_on_32_test_seeds(stem):
    got = background.code_result("policy-data")[stem]
    assert got["repr"][0] == got["repr"][1]  # the same weights digest: the same study cells
    np.testing.assert_array_equal(*got["u"])
    np.testing.assert_array_equal(*got["state"])


class _Payload:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


def test_a_crafted_pickle_runs_nothing_on_the_default_load(tmp_path):
    stem = _copy(SHIPPED[0], tmp_path)
    marker = tmp_path / "marker"
    with open(stem + ".vecnormalize.pkl", "wb") as f:
        pickle.dump(_Payload(str(marker)), f)
    ctrl = PolicyController.load(stem)
    assert not marker.exists() and ctrl.obs_mean is not None
    with pytest.raises((AttributeError, ValueError)):  # the explicit opt-in does run it (documented), then fails
        PolicyController.load(stem, trusted=True)
    assert marker.exists()


def test_without_its_data_copy_a_policy_needs_trusted(tmp_path):
    stem = _copy(SHIPPED[0], tmp_path)
    meta = json.load(open(stem + ".json"))
    del meta["network"]
    json.dump(meta, open(stem + ".json", "w"))
    with pytest.raises(ValueError, match="trusted=True"):
        PolicyController.load(stem)
    assert PolicyController.load(stem, trusted=True).obs_mean is not None
    with pytest.raises(ValueError, match="trusted"):
        PolicyController.load(stem, trusted="yes")


def test_a_missing_normalisation_the_record_names_is_an_error(tmp_path):
    stem = _copy(SHIPPED[0], tmp_path)
    os.remove(stem + ".vecnormalize.pkl")
    with pytest.raises(ValueError, match="vecnormalize.pkl is missing"):
        PolicyController.load(stem, trusted=True)
    z = dict(np.load(stem + ".weights.npz"))
    del z["obs_mean"], z["obs_var"]
    np.savez(stem + ".weights.npz", **z)
    with pytest.raises(ValueError, match="obs_mean"):
        PolicyController.load(stem)


@pytest.mark.parametrize("key, value, match", [
    ("action_repeat", 0, "action_repeat must be an integer in 1.."), ("action_repeat", True, "action_repeat"),
    ("action_repeat", 10**9, "action_repeat"), ("history", 2.5, "history"), ("history_stride", -1, "stride"),
    ("env_kwargs", {"obs_mode": "estimate", "u_max": -0.5}, "u_max"), ("env_kwargs", [1], "env_kwargs"),
])
def test_a_bad_record_is_refused_on_load(tmp_path, key, value, match):
    stem = _copy(SHIPPED[0], tmp_path, with_zip=False)
    meta = json.load(open(stem + ".json"))
    meta[key] = value
    json.dump(meta, open(stem + ".json", "w"))
    with pytest.raises(ValueError, match=match):
        PolicyController.load(stem)


def test_a_truncated_record_or_weights_file_is_named(tmp_path):
    stem = _copy(SHIPPED[0], tmp_path, with_zip=False)
    open(stem + ".weights.npz", "wb").write(b"PK\x03\x04")
    with pytest.raises(ValueError, match="weights.npz"):
        PolicyController.load(stem)
    open(stem + ".json", "w").write('{"format": ')
    with pytest.raises(ValueError, match=r"\.json"):
        PolicyController.load(stem)


@pytest.mark.background
def test_evaluate_controller_figures_equal_on_32_test_seeds():
    a, b = background.code_result("policy-data")["evaluate"]
    assert {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}


def test_a_pickled_policy_of_an_sb3_contrib_algorithm_loads_through_sb3_contrib(tmp_path):
    """An algorithm stable-baselines3 itself does not have (TRPO, of sb3-contrib) is looked up there."""
    contrib = pytest.importorskip("sb3_contrib")
    import gymnasium as gym

    stem = _copy(SHIPPED[0], tmp_path)
    meta = json.load(open(stem + ".json"))
    del meta["network"]
    meta["algo"] = "TRPO"
    json.dump(meta, open(stem + ".json", "w"))
    env = gym.make("NeedleSteering-v0", obs_mode=meta["env_kwargs"]["obs_mode"], max_time=1.0)
    assert env.observation_space.shape == (len(meta["obs_names"]),)
    model = contrib.TRPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=64, device="cpu")
    model.save(stem + ".zip")
    ctrl = PolicyController.load(stem, trusted=True)
    assert type(ctrl.model) is contrib.TRPO
    obs = np.zeros((1, ctrl.obs_dim), dtype=np.float32)
    x = (obs - ctrl.obs_mean) / ctrl.obs_sd  # the record's normalisation, by hand
    clip = meta["normalize"]["clip_obs"]
    want = model.predict(np.clip(x, -clip, clip).astype(np.float32), deterministic=True)[0].ravel()[0]
    assert ctrl.act(obs)[0] == pytest.approx(float(np.clip(want, -1, 1)), rel=1e-5, abs=1e-7)
