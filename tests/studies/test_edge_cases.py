"""Edge properties of the studies that the mutation run (scripts/mutation.py) found unguarded, each against a
value written out here: the baselines' seed range, the sweep's curvature ratio, the store's cell key, the
rollout's lateral coordinate."""

import hashlib
import json

import numpy as np
import pytest

from needle_gym.envs.vector import NeedleSteeringVectorEnv
from needle_gym.seeds import TEST_SEEDS
from needle_gym.studies.baselines import run_baselines
from needle_gym.studies.rollout import rollout
from needle_gym.studies.store import CellStore
from needle_gym.studies.sweeps import mismatch_scenario


@pytest.mark.parametrize("seed, n_runs", [(TEST_SEEDS.stop - 3, 5), (-1, 2)])
def test_the_baselines_refuse_seeds_that_leave_the_test_range(tmp_path, seed, n_runs):
    with pytest.raises(ValueError, match="the baselines run on test seeds"):
        run_baselines(str(tmp_path), n_runs=n_runs, seed=seed)


@pytest.mark.parametrize("ratio", [0.0, -0.4, float("nan"), float("inf")])
def test_a_curvature_ratio_must_be_a_finite_positive_number(ratio):
    with pytest.raises(ValueError, match="ratio must be a finite k'/k > 0"):
        mismatch_scenario(ratio)


def test_a_cell_key_is_the_start_of_the_sha256_of_its_sorted_json():
    settings = {"b": 2, "a": [1, 2.5], "name": "x"}
    want = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]
    assert CellStore.key(settings) == want


def test_the_rollout_records_the_lateral_coordinate_and_the_depth():
    ro = rollout(lambda s, t: np.full(len(s), 0.05), scenario="paper-table3", n_runs=2, seed=3, max_time=1.0)
    env = NeedleSteeringVectorEnv(2, scenario="paper-table3", max_time=1.0, obs_mode="state")
    _, info = env.reset(seed=3)
    lateral, depth = [info["full_state"][:, 1].copy()], [info["full_state"][:, 2].copy()]
    for _ in range(ro.u.shape[1]):
        _, _, _, _, info = env.step(np.full((2, 1), 0.05 / env.u_max, dtype=np.float32))
        lateral.append(info["full_state"][:, 1].copy())
        depth.append(info["full_state"][:, 2].copy())
    np.testing.assert_array_equal(ro.lateral, np.array(lateral).T)
    np.testing.assert_array_equal(ro.depth, np.array(depth).T)


def test_per_run_errors_refuse_a_flat_error_array():
    from needle_gym.studies.metrics import per_run_errors

    with pytest.raises(ValueError, match=r"err must have shape \(runs, steps\)"):
        per_run_errors(np.zeros(5))


def test_an_error_exactly_on_the_band_counts_as_settled():
    from needle_gym.studies.metrics import settling_time

    err = np.array([[0.5, 0.2, 0.1, 0.1], [0.5, 0.3, 0.3, 0.1]])  # band 0.3: run 1 ends on the band twice
    np.testing.assert_array_equal(settling_time(err, 0.5, 0.3), [0.5, 0.5])


@pytest.mark.parametrize("T1, dt, seconds, want", [(2001, 0.05, 50.0, (1001, 2001)), (401, 0.05, 50.0, (200, 401)),
                                                   (3, 0.05, 50.0, (1, 3))])
def test_the_metric_window_is_the_last_seconds_at_most_the_second_half(T1, dt, seconds, want):
    from needle_gym.studies.sweeps import _window

    w = _window(T1, dt, seconds)
    assert (w.start, w.stop) == want


@pytest.mark.parametrize("T1, dt, t0, want", [(2001, 0.05, 30.0, (600, 2001)), (401, 0.05, 30.0, (200, 401)),
                                               (2, 0.05, 30.0, (1, 2))])
def test_the_after_window_starts_at_t0_or_the_second_half(T1, dt, t0, want):
    from needle_gym.studies.sweeps import _after

    a = _after(T1, dt, t0)
    assert (a.start, a.stop) == want


def test_two_validation_seeds_are_enough_and_one_is_not():
    from needle_gym.seeds import VALIDATION_SEEDS
    from needle_gym.studies.tuning import validation_seeds

    assert validation_seeds(2) == range(VALIDATION_SEEDS.start, VALIDATION_SEEDS.start + 2)
    with pytest.raises(ValueError, match="n_runs must be an int in 2"):
        validation_seeds(1)


def test_the_open_loop_drive_applies_no_rotation_and_fl_does():
    from needle_gym.studies.estimation_study import oracle_rollout

    open_loop = oracle_rollout("paper-table3", 2, 0, drive="open-loop", max_time=1.0)
    fl = oracle_rollout("paper-table3", 2, 0, drive="fl", max_time=1.0)
    assert np.all(open_loop.u == 0.0) and np.any(fl.u != 0.0)


def test_a_closed_serial_executor_forgets_its_results():
    from needle_gym.studies.executor import Job, SerialExecutor

    calls = []
    job = Job(lambda: calls.append(1) or len(calls))
    ex = SerialExecutor()
    assert ex.get(job) == 1 and ex.get(job) == 1  # computed once while open
    ex.close()
    assert ex.get(job) == 2  # computed again after close


def test_the_curvature_estimate_of_a_four_state_filter_is_exp_of_its_last_state():
    from types import SimpleNamespace

    from needle_gym.studies.sweeps import _curvature_estimate

    est = np.zeros((2, 3, 4))
    est[..., 3] = np.log(1 / 122.0)
    np.testing.assert_allclose(_curvature_estimate(est, SimpleNamespace()), np.full((2, 3), 1 / 122.0))
    assert _curvature_estimate(np.zeros((2, 3, 3)), SimpleNamespace()) is None


def test_the_curvature_check_of_a_short_episode_is_its_last_step():
    from types import SimpleNamespace

    from needle_gym.studies.sweeps import _estimate_metrics

    T1, k = 5, 1 / 122.0
    ro = SimpleNamespace(state=np.zeros((2, T1, 3)), dt=0.05, curvature=np.full((2, T1 - 1), k))
    est = np.zeros((2, T1, 4))
    est[..., 3] = np.log(k)
    est[1, -1, 3] = np.log(1.5 * k)  # run 1 is 50 % off at the last step only
    per_run, out = _estimate_metrics(est, ro, np.zeros(2, dtype=bool))
    np.testing.assert_allclose(per_run["curvature_rel_err"], [0.0, 0.5], atol=1e-12)
    assert out["curvature_within_5pct"] == 0.5
