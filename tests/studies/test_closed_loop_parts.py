"""The closed-loop study's parts (needle_gym.studies.closed_loop) on a hand-made rollout: a cell's estimation and
tracking errors, what the figures draw of a row, the study's defaults."""

from types import SimpleNamespace

import numpy as np

from needle_gym.seeds import TEST_SEEDS
from needle_gym.studies import closed_loop


def _rollout(rng, runs=4, steps=6):
    """A rollout's arrays with every state, run and step different (x, beta, gamma far apart)."""
    state = rng.normal(size=(runs, steps + 1, 3)) + np.array([0.0, 10.0, 20.0])
    return SimpleNamespace(
        state=state, x_ref=rng.normal(size=(runs, steps + 1)), u=rng.normal(size=(runs, steps)),
        estimate=state + rng.normal(scale=0.3, size=state.shape) + np.array([0.0, 5.0, -5.0]),
        terminated=np.array([False, True, False, False]), filter_failed=np.array([False, False, True, False]),
        dt=0.5, nees=None, nis=None, depth=rng.normal(size=(runs, steps + 1)).cumsum(axis=1),
        lateral=rng.normal(size=(runs, steps + 1)), t=np.arange(steps + 1) * 0.5)


def test_a_cell_summarises_the_x_errors_of_the_runs_that_did_not_fail(monkeypatch):
    ro = _rollout(np.random.default_rng(0))
    monkeypatch.setattr(closed_loop, "rollout", lambda *a, **k: ro)
    s, got = closed_loop.closed_loop_cell(object(), "nominal", "ukf", 4, 0)
    assert got is ro
    ok = [0, 3]  # run 1 terminated, run 2's filter failed
    est_rmse = [np.sqrt(np.mean((ro.estimate[r, 1:, 0] - ro.state[r, 1:, 0]) ** 2)) for r in ok]
    est_abs = [np.mean(np.abs(ro.estimate[r, 1:, 0] - ro.state[r, 1:, 0])) for r in ok]
    track = [np.sqrt(np.mean((ro.state[r, 1:, 0] - ro.x_ref[r, 1:]) ** 2)) for r in ok]
    assert s["est_rmse"] == np.mean(est_rmse)
    assert s["est_mean_abs"] == np.mean(est_abs)
    assert s["track_rmse"] == np.mean(track)
    assert (s["runs"], s["failed"], s["terminated"], s["diverged"]) == (4, 2, 1, 1)


def test_what_the_figures_draw_of_a_row_is_x_of_the_kept_runs_and_run_0s_path():
    ro = _rollout(np.random.default_rng(1))
    d = closed_loop._figure_data(ro)
    ok = [0, 3]
    depth, rms = d["curve"]
    np.testing.assert_array_equal(depth, ro.depth[ok].mean(axis=0))
    np.testing.assert_array_equal(rms, np.sqrt(((ro.state[ok, :, 0] - ro.x_ref[ok]) ** 2).mean(axis=0)))
    x, y, z = d["path"]
    np.testing.assert_array_equal(x, ro.state[0, :, 0])
    np.testing.assert_array_equal(y, ro.lateral[0])
    np.testing.assert_array_equal(z, ro.depth[0])
    assert d["nees"] is None and d["t"] is ro.t


def test_the_study_runs_by_default_on_the_first_200_test_seeds(tmp_path):
    """The closed-loop page's runs: seeds 0..199 of the test seeds (the baselines' and the sweep's first ones),
    as its run record says (no scenario here: the record and the empty tables only)."""
    import json

    r = closed_loop.run_closed_loop_study(str(tmp_path), scenarios=(), figures=False, log=lambda *a: None)
    with open(tmp_path / "run.json") as f:
        record = json.load(f)
    assert (r["n_runs"], r["seed"]) == (record["n_runs"], record["seed"]) == (200, TEST_SEEDS.start)
