"""The shipped policies as closed-loop study rows: loadable, runnable by the study's rollout exactly as trained."""

import os

import background
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.rl.shipped import POLICIES_DIR, closed_loop_rows  # noqa: E402
from needle_gym.studies.rollout import rollout  # noqa: E402

EST = "RL (SAC) on asvd-ukf estimate"
STATE = "RL (SAC) on true state"
MEAS = "RL (SAC) on measurements"


#: the two comparisons with FL, in a process of their own started in the background (tests/support/background.py)
background.register_code("shipped2d-limits", """
from needle_gym.rl.limits import compare_saturation, compare_start_states
RESULT = {"starts": compare_start_states(24, starts_mm=(-5.0,), seed=0),  # the default rows add paper-table3's
          "saturation": compare_saturation(32, seed=0)}
""", None, module=__file__)


@pytest.fixture(scope="module")
def rows():
    return closed_loop_rows()


def test_rows_and_their_settings(rows):
    assert {EST, STATE} <= set(rows)
    ctrl, filt, kw = rows[EST]
    assert filt == "asvd-ukf" and kw == {} and not ctrl.uses_observations
    assert ctrl.obs_mode == "estimate" and ctrl.trained_env_kwargs["filter"] == "asvd-ukf"
    assert ctrl.action_repeat == 10
    # the caller's choices never come from the policy (rollout passes scenario / reference itself)
    for c, _, _ in rows.values():
        assert not {"scenario", "reference"} & set(c.env_kwargs)
    assert rows[STATE][1] is None and rows[STATE][0].obs_mode == "state"
    meas = rows[MEAS][0]  # observation policy: the study feeds it env observations through act(obs)
    assert rows[MEAS][1] is None and meas.uses_observations and meas.env_kwargs == {"obs_mode": "measurement"}
    assert meas.history_reduce == "geometric" and meas.history == 8
    for stem in ("sac_estimate_paper-table3", "sac_state_paper-table3", "sac_estimate_wide-start",
                 "sac_estimate_umax0.01_paper-table3", "sac_measurement_paper-table3"):
        size = sum(os.path.getsize(os.path.join(POLICIES_DIR, stem + ext)) for ext in (".zip", ".vecnormalize.pkl"))
        assert size < 500_000


def test_estimate_policy_in_the_study_rollout(rows):
    ctrl = rows[EST][0]
    ro = rollout(ctrl, scenario="paper-table3", n_runs=8, filter="asvd-ukf", max_time=5.0)
    assert ro.estimate is not None and ro.u.shape == (8, 100)
    assert not ro.terminated.any() and np.all(np.isfinite(ro.estimate))
    # the action is held for 10 periods (action repeat inside the adapter), and it is not all zero
    u = ro.u.reshape(8, 10, 10)
    np.testing.assert_array_equal(u, np.repeat(u[:, :, :1], 10, axis=2))
    assert np.abs(ro.u).max() > 0


@pytest.mark.parametrize("name", [EST, MEAS])
def test_rollout_acts_like_the_training_env(rows, name):
    """The study's rollout with the adapter = the model acting in its own training env (NeedleSB3VecEnv with
    action repeat 10, history / stride, the filter's or the raw observations, the saved normalisation) on the
    same seeds."""
    from needle_gym.rl.vec_env import make_sb3_vec_env

    ctrl, filt, _ = rows[name]
    n = 4
    ro = rollout(ctrl, scenario="paper-table3", n_runs=n, seed=5, filter=filt, max_time=5.0)
    venv = make_sb3_vec_env(n, action_repeat=ctrl.action_repeat, history=ctrl.history,
                           history_stride=ctrl.history_stride, history_reduce=ctrl.history_reduce,
                           **{**ctrl.trained_env_kwargs, "max_time": 5.0})
    venv.seed(5)
    obs = venv.reset()
    u_env = []
    for i in range(10):
        a, _ = ctrl.model.predict(ctrl.normalize(obs), deterministic=True)
        a = np.clip(a.reshape(n), -1, 1)
        u_env.append(a * ctrl.u_max)
        obs, _, done, _ = venv.step(a[:, None].astype(np.float32))
        assert done.all() == (i == 9)  # 5 s = 10 decisions, then the time limit
    np.testing.assert_allclose(ro.u[:, ::10], np.stack(u_env, axis=1), rtol=1e-5, atol=1e-7)


def test_state_policy_in_the_study_rollout(rows):
    ro = rollout(rows[STATE][0], scenario="paper-table3", n_runs=8, filter=None, max_time=5.0)
    assert ro.estimate is None and not ro.terminated.any()


@pytest.mark.background
def test_wide_start_policy_beats_fl_where_fl_reaches_its_singularity():
    """From x0 = -5 mm FL's outer loop asks for more curvature than the needle has and drives gamma to the
    80 deg limit in a share of the runs; the policy trained on wide-start (fed the same ASVD-UKF) does not
    (``compare_start_states(24, starts_mm=(-5.0,), seed=0)``, run in the background)."""
    rows = background.code_result("shipped2d-limits")["starts"]
    assert [r["controller"] for r in rows[:3]] == ["FL + asvd-ukf", "RL (SAC, trained on wide-start) + asvd-ukf",
                                                   "RL (SAC, trained on paper-table3) + asvd-ukf"]
    assert len(rows) == 6 and rows[3]["start"] == "x0 = -5 mm" and rows[3]["controller"] == "FL + asvd-ukf"
    fl, rl = rows[3:5]
    assert fl["controller"].startswith("FL") and rl["controller"].startswith("RL")
    assert fl["terminated"] >= 3 and rl["terminated"] == 0
    assert rl["rmse_mm"] < 0.6 * fl["rmse_mm"]
    assert rl["run_rmse_mean_mm"] < fl["run_rmse_mean_mm"]


@pytest.mark.background
def test_umax_policy_trained_on_the_estimate_beats_saturated_fl():
    """At u_max = 0.01 rad/s FL saturates; the policy trained there on the ASVD-UKF estimate (2 s holds), fed the
    same filter, tracks better on the same seeds (``compare_saturation(32, seed=0)``, run in the background)."""
    fl, rl = background.code_result("shipped2d-limits")["saturation"]
    assert fl["controller"].startswith("FL") and rl["controller"].startswith("RL")
    assert rl["terminated"] == fl["terminated"] == 0
    assert rl["rmse_mm"] < 0.85 * fl["rmse_mm"] and rl["final_abs_err_mm"] < fl["final_abs_err_mm"]


def test_saved_statistics_are_read_once_for_every_reader():
    import pickle

    from needle_gym.controllers.policy import PolicyController
    from needle_gym.controllers.policy_file import policy_paths, read_normalization

    stem = os.path.join(POLICIES_DIR, "sac_measurement_paper-table3")
    with open(policy_paths(stem)[1], "rb") as f:
        vn = pickle.load(f)
    norm = read_normalization(stem + ".json")
    assert norm.norm_obs is True and (norm.clip_obs, norm.epsilon) == (float(vn.clip_obs), float(vn.epsilon))
    assert np.array_equal(norm.obs_rms.mean, vn.obs_rms.mean) and np.array_equal(norm.obs_rms.var, vn.obs_rms.var)
    ctrl = PolicyController.load(stem)
    assert np.array_equal(ctrl.obs_mean, vn.obs_rms.mean)
    assert np.array_equal(ctrl.obs_sd, np.sqrt(vn.obs_rms.var + vn.epsilon)) and ctrl.clip_obs == vn.clip_obs
    assert read_normalization(os.path.join(POLICIES_DIR, "no_such_policy")) is None


def test_a_file_without_obs_mode_acts_on_the_envs_default(tmp_path):
    import json
    import shutil

    from needle_gym.controllers.policy import PolicyController
    from needle_gym.controllers.policy_file import policy_paths
    from needle_gym.envs.single import NeedleSteeringEnv
    from needle_gym.rl.evaluate import evaluate_policy_vs_fl

    src = os.path.join(POLICIES_DIR, "sac_estimate_paper-table3")
    dst = str(tmp_path / "old")
    for a, b in zip(policy_paths(src), policy_paths(dst)):
        shutil.copy(a, b)
    shutil.copy(src + ".weights.npz", dst + ".weights.npz")
    with open(dst + ".json") as f:
        meta = json.load(f)
    assert meta["env_kwargs"].pop("obs_mode") == "estimate" == NeedleSteeringEnv().obs_mode
    with open(dst + ".json", "w") as f:
        json.dump(meta, f)
    ctrl = PolicyController.load(dst, obs_mode="estimate")
    assert ctrl.obs_mode == "estimate" and not ctrl.uses_observations
    a, b = (evaluate_policy_vs_fl(p, n_runs=2, max_time=5.0) for p in (src, dst))
    assert a["fl_obs"] == b["fl_obs"] == "estimate" and b["env_kwargs"]["obs_mode"] == "estimate"
    assert a["policy"]["rmse_mm"] == b["policy"]["rmse_mm"] and a["fl"]["rmse_mm"] == b["fl"]["rmse_mm"]


def test_a_retrained_policy_is_another_study_cell():
    """The studies' cell stores key a cell by ``repr(controller)``: a policy with the same settings but other
    weights (retrained) or other normalisation statistics must not get the old policy's cached results."""
    import torch

    from needle_gym.controllers.policy import PolicyController
    from needle_gym.studies.store import CellStore

    stem = os.path.join(POLICIES_DIR, "sac_state_paper-table3")
    a, b = PolicyController.load(stem), PolicyController.load(stem)
    assert repr(a) == repr(b) and "weights=" in repr(a)  # the same files: the same cell (resume works)
    other = PolicyController.load(stem)
    with torch.no_grad():
        next(iter(other.model.policy.parameters())).view(-1)[0] += 1e-6
    renorm = PolicyController.load(stem)
    renorm.obs_mean = renorm.obs_mean + 1e-9
    for c in (other, renorm):
        assert repr(c) != repr(a)
        assert CellStore.key(dict(controller=repr(c))) != CellStore.key(dict(controller=repr(a)))
