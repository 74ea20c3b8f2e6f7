"""Hypothesis fuzzing of what comes in as data (issue: "no failure passes silently"): scenario dicts, filter options
and policy records. Each case either raises ``ValueError`` / ``TypeError`` naming what it refuses, or builds and
steps with finite observations inside the observation space; every case runs under a time limit (a hang fails)."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import needle_gym  # noqa: F401

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.function_scoped_fixture])
LIMIT_S = 20
NUMBERS = st.sampled_from([True, False, 0, -1, 0.5, 2.0, 1e300, -1e300, 1e-300, math.nan, math.inf, 10**9, "0.5",
                           None, [0.5], {"a": 1}])


class _Timeout(Exception):
    pass


def _within_limit(fn):
    def alarm(*_):
        raise _Timeout(f"a case took over {LIMIT_S} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(LIMIT_S)
    try:
        return fn()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _run(make, steps=3):
    def go():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a FilterDivergedWarning is a documented outcome
            try:
                env = make()
            except (ValueError, TypeError) as err:
                assert str(err)
                return "refused"
            obs, _ = env.reset(seed=0)
            for _ in range(steps):
                assert np.all(np.isfinite(obs)) and env.observation_space.contains(obs), obs
                obs, r, term, trunc, _ = env.step(np.zeros(env.action_space.shape, np.float32))
                assert math.isfinite(float(r))
                if term or trunc:
                    break
            return "ran"

    return _within_limit(go)


SCENARIO_KEYS = ["kappa", "horizon", "start", "start_std"]
NOISE_KEYS = ["variance", "variance_deviation", "outlier_prob", "outlier_magnitude", "dropout_prob", "bias",
              "breathing_amplitude", "breathing_period", "variance_jump_time", "variance_jump_factor"]


@FUZZ
@given(base=st.sampled_from(["nominal", "paper-table3", "outliers-dropouts", "wide-start"]),
       top=st.dictionaries(st.sampled_from(SCENARIO_KEYS), NUMBERS | st.lists(NUMBERS, min_size=3, max_size=3),
                           max_size=2),
       noise=st.dictionaries(st.sampled_from(NOISE_KEYS), NUMBERS, max_size=2),
       obs_mode=st.sampled_from(["estimate", "measurement", "state"]))
def test_scenario_dicts_are_refused_by_name_or_give_finite_observations(base, top, noise, obs_mode):
    d = {"name": base, **top}
    if noise:
        d["noise"] = noise
    _run(lambda: gym.make("NeedleSteering-v0", scenario=d, obs_mode=obs_mode, max_time=1.0))


OPTIONS = {"Q_scale": NUMBERS, "P0_scale": NUMBERS, "x0_offset": NUMBERS | st.lists(NUMBERS, min_size=3, max_size=4),
           "start_prior": st.sampled_from(["design", "scenario", "x", 0, None]), "vb_iterations": NUMBERS,
           "log_kappa_sd0": NUMBERS, "log_kappa_q": NUMBERS, "rho": NUMBERS, "huber_k": NUMBERS,
           "Q": st.sampled_from(["abc", [[1, 2], [3]], np.eye(3) * -1, np.eye(3) * 1e-6, np.eye(4) * 1e-6])}


@FUZZ
@given(opts=st.dictionaries(st.sampled_from(list(OPTIONS)), st.none(), max_size=3).flatmap(
           lambda keys: st.fixed_dictionaries({k: OPTIONS[k] for k in keys})),
       preset=st.sampled_from(["ukf", "svd-ukf", "asvd-ukf", "robust-ukf", "ekf"]), aug=st.booleans())
def test_filter_options_are_refused_by_name_or_give_finite_observations(opts, preset, aug):
    _run(lambda: gym.make("NeedleSteering-v0", filter=preset, filter_options=opts, estimate_curvature=aug,
                          max_time=1.0))


RECORD_KEYS = {"action_repeat": NUMBERS, "history": NUMBERS, "history_stride": NUMBERS,
               "history_reduce": st.sampled_from(["last", "mean", "x", 3]), "format": st.sampled_from(["x", 2]),
               "env_kwargs": st.sampled_from([[1], "x", {"obs_mode": "estimate", "u_max": -0.5},
                                              {"obs_mode": "estimate", "u_max": math.inf},
                                              {"obs_mode": "nope"}]),
               "network": st.sampled_from([None, "x", {"policy": "Nope", "policy_kwargs": {}},
                                           {"policy": "MlpPolicy", "policy_kwargs": {"net_arch": [3]}},
                                           {"policy": "MlpPolicy", "policy_kwargs": {"activation_fn": "os.system"}}])}


@pytest.fixture(scope="module")
def shipped_stem():
    pytest.importorskip("stable_baselines3")
    from needle_gym.rl.shipped import POLICIES_DIR

    return os.path.join(POLICIES_DIR, "sac_estimate_paper-table3")


@FUZZ
@given(changes=st.dictionaries(st.sampled_from(list(RECORD_KEYS)), st.none(), min_size=1, max_size=2).flatmap(
    lambda keys: st.fixed_dictionaries({k: RECORD_KEYS[k] for k in keys})))
def test_policy_records_are_refused_by_name_or_load(shipped_stem, tmp_path_factory, changes):
    from needle_gym.controllers.policy import PolicyController

    d = tmp_path_factory.mktemp("p")
    stem = str(d / "p")
    shutil.copy(shipped_stem + ".weights.npz", stem + ".weights.npz")
    meta = json.load(open(shipped_stem + ".json"))
    meta["network"] = dict(meta["network"], file="p.weights.npz")
    meta.update(changes)
    with open(stem + ".json", "w") as f:
        json.dump(meta, f)

    def go():
        try:
            ctrl = PolicyController.load(stem)
        except (ValueError, TypeError) as err:
            assert str(err)
            return
        ctrl.reset(2)
        u = ctrl(np.array([[-3.0, 0.07, 0.26]] * 2), 0.0)
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= ctrl.u_max)

    _within_limit(go)
