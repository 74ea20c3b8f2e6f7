"""The Monte Carlo engine: a batched rollout is N single-env episodes; offline filtering equals the in-loop one."""

import os

import gymnasium as gym
import numpy as np
import pytest

import needle_gym  # noqa: F401
from needle_gym.controllers import FeedbackLinearization
from needle_gym.studies.closed_loop import closed_loop_cell
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout
from needle_gym.studies.rollout import filter_offline, rollout


def test_rollout_equals_single_env_episodes():
    fl = FeedbackLinearization()
    ro = rollout(fl, scenario="paper-table1-5pct", n_runs=3, seed=11, max_time=10.0)
    for i in range(3):
        env = gym.make("NeedleSteering-v0", scenario="paper-table1-5pct", obs_mode="state", max_time=10.0)
        obs, info = env.reset(seed=11 + i)
        xs = [info["state"]]
        for _ in range(200):
            u = fl(info["state"][None], info["t"])[0]
            obs, r, term, trunc, info = env.step(np.array([u / 0.5], np.float32))
            xs.append(info["state"])
        np.testing.assert_allclose(np.array(xs), ro.state[i], rtol=0, atol=1e-12)


def test_head_equals_a_smaller_rollout():
    fl = FeedbackLinearization()
    big = rollout(fl, scenario="outliers-dropouts", n_runs=5, seed=3, max_time=3.0)
    small = rollout(fl, scenario="outliers-dropouts", n_runs=2, seed=3, max_time=3.0)
    np.testing.assert_array_equal(big.head(2).state, small.state)
    np.testing.assert_array_equal(big.head(2).measurement, small.measurement)


@pytest.mark.parametrize("filt", ["ukf", "asvd-ukf"])
def test_offline_filter_reproduces_the_in_loop_estimate(filt):
    ro = rollout(FeedbackLinearization(), scenario="outliers-dropouts", n_runs=4, seed=0, filter=filt, max_time=5.0)
    est, var, diverged = filter_offline(ro, filt)
    np.testing.assert_allclose(est, ro.estimate, rtol=0, atol=1e-12)
    np.testing.assert_allclose(var, ro.estimate_var, rtol=0, atol=1e-12)
    assert not diverged.any()


def test_estimation_cell_metrics_match_a_direct_computation():
    ro = oracle_rollout("paper-table3", 6, 0, max_time=5.0)
    summary, est = estimation_cell(ro, "ukf")
    e = est[:, 1:, 0] - ro.state[:, 1:, 0]
    assert summary["mean_abs"] == pytest.approx(np.mean(np.abs(e)), rel=1e-12)
    assert summary["max"] == pytest.approx(np.mean(np.max(np.abs(e), axis=1)), rel=1e-12)
    assert summary["rmse"] == pytest.approx(np.mean(np.sqrt(np.mean(e**2, axis=1))), rel=1e-12)
    assert summary["runs"] == 6 and summary["failed"] == 0


def test_closed_loop_cell_counts_failures():
    from needle_gym.controllers import OpenLoop

    s, ro = closed_loop_cell(OpenLoop(0.5), "nominal", None, 3, 0, max_time=10.0)
    assert s["failure_rate"] == 1.0 and s["terminated"] == 3  # spinning the bevel drives gamma past 80 deg
    s, ro = closed_loop_cell(FeedbackLinearization(), "nominal", "ukf", 3, 0, max_time=10.0)
    assert s["failed"] == 0 and 0 < s["track_rmse"] < 3.0
    # over 60 s FL on the UKF tracks like FL on the true state (1.41 mm) and far from no control (u = 0: 2.28 mm,
    # final |e| 4.75 mm): a loop that ignored its estimate, or a cell that scored the wrong rows, would miss this
    oracle, _ = closed_loop_cell(FeedbackLinearization(), "nominal", None, 3, 0, max_time=60.0)
    s, _ = closed_loop_cell(FeedbackLinearization(), "nominal", "ukf", 3, 0, max_time=60.0)
    assert abs(s["track_rmse"] / oracle["track_rmse"] - 1.0) < 0.01 and s["track_final"] < 0.2


def test_a_run_whose_filter_failed_in_the_loop_counts_as_failed():
    """A filter row that fails is marked diverged and frozen: its estimate stays finite and the controller goes on
    with it. The study counts such a run as failed, as offline (MODEL.md O16), and leaves it out of the errors."""

    def breaks_past(limit):  # a user's filter whose measurement model is NaN for x > limit: its update fails there
        def factory(fx, hx, x0, P0, Q, R, **opts):
            def hx_bad(x):
                z = hx(x)
                return np.where(x[..., :1] > limit, np.nan, z)
            return needle_gym.filters.make_filter("ukf", fx, hx_bad, x0, P0, Q, R, on_failure="mark", **opts)
        return factory

    kw = dict(max_time=20.0)
    ok, _ = closed_loop_cell(FeedbackLinearization(), "nominal", breaks_past(np.inf), 3, 0, **kw)
    s, ro = closed_loop_cell(FeedbackLinearization(), "nominal", breaks_past(-2.0), 3, 0, **kw)
    assert ok["failed"] == 0 and not ro.terminated.any() and np.all(np.isfinite(ro.estimate))  # x starts at -3
    assert np.ptp(ro.estimate[:, -20:, 0], axis=1).max() == 0.0  # frozen where it reached -2 mm
    assert s["failed"] == s["diverged"] == 3 and s["terminated"] == 0
    assert ro.filter_failed.all() and np.isnan(s["est_mean_abs"])  # no run left to score


def test_paper_study_writes_every_table_and_figure_and_resumes(tmp_path):
    from needle_gym.studies.paper import run_paper_study

    out = str(tmp_path / "paper")
    r = run_paper_study(out, n_runs=3, sweep_runs=2, max_time=1.0, log=lambda *a: None)
    files = set(os.listdir(out))
    assert {"table1.md", "table2.md", "table3.md", "table4.md", "tables.csv", "sensitivity.md"} <= files
    assert len([f for f in files if f.startswith("fig") and f.endswith(".png")]) >= 7
    assert r["cells_reused"] == 0 and not [f for f in files if ".tmp" in f]
    again = run_paper_study(out, n_runs=3, sweep_runs=2, max_time=1.0, figures=False, log=lambda *a: None)
    assert again["cells_computed"] == 0 and again["cells_reused"] == r["cells_computed"]
    assert again["rows"] == r["rows"]


def test_closed_loop_study_writes_its_tables_and_figures(tmp_path):
    from needle_gym.studies.closed_loop import run_closed_loop_study

    out = str(tmp_path / "cl")
    r = run_closed_loop_study(out, n_runs=2, max_time=1.0, scenarios=("paper-table3", "tissue-layers"),
                              log=lambda *a: None)
    files = set(os.listdir(out))
    assert {"closed_loop.md", "closed_loop.csv", "needle_path_3d.png", "tracking_vs_depth_paper-table3.png"} <= files
    from needle_gym.studies.closed_loop import TUNED_ROWS, curvature_rows

    # oracle, 5 filters (+ the certainty-equivalence rows, + the tuned FL and bounded FL on the ASVD-UKF)
    assert len(r["rows"]) == 2 * (6 + len(curvature_rows()) + len(TUNED_ROWS) + 1)  # + the stack


def test_rollout_records_nan_for_dropped_frames():
    """info["measurement"] holds the last frame on a drop (equal-comparable infos); the record keeps NaN there."""
    fl = FeedbackLinearization()
    ro = rollout(fl, scenario="outliers-dropouts", n_runs=2, seed=5, max_time=3.0)
    env = gym.make("NeedleSteering-v0", scenario="outliers-dropouts", obs_mode="state", max_time=3.0)
    _, info = env.reset(seed=6)  # run 1
    fresh, ys = [info["measurement_fresh"]], [info["measurement"]]
    for _ in range(60):
        u = fl(info["state"][None], info["t"])[0]
        *_, info = env.step(np.array([u / 0.5], np.float32))
        fresh.append(info["measurement_fresh"])
        ys.append(info["measurement"])
    fresh = np.array(fresh)
    assert 0 < (~fresh).sum() < 20
    np.testing.assert_array_equal(np.isnan(ro.measurement[1]), ~fresh)
    np.testing.assert_array_equal(ro.measurement[1][fresh], np.array(ys)[fresh])


def test_a_cut_episode_is_refused_and_a_short_one_is_scored_over_its_length():
    # rollout and evaluate_controller record one whole episode per run: max_episode_steps would autoreset and
    # splice a second episode into the record
    from needle_gym.controllers import OpenLoop
    from needle_gym.studies.evaluate import evaluate_controller

    for run in (lambda **kw: rollout(OpenLoop(0.0), n_runs=2, **kw),
                lambda **kw: evaluate_controller(OpenLoop(0.0), n_runs=2, **kw)):
        with pytest.raises(ValueError, match="max_episode_steps would cut it.*max_time.*max_episode_steps=50"):
            run(max_episode_steps=50)
    # an episode shorter than the 10 s window: the final error is the mean |e| over all of it
    ro = rollout(OpenLoop(0.0), scenario="nominal", n_runs=3, seed=4, max_time=1.0)
    ev = evaluate_controller(OpenLoop(0.0), scenario="nominal", n_runs=3, seed=4, max_time=1.0, obs_mode="state")
    e = ro.state[:, 1:, 0] - ro.x_ref[:, 1:]
    assert ev["steps"] == 20 and ev["final_abs_err_mm"] == pytest.approx(np.mean(np.abs(e)), rel=1e-12)
