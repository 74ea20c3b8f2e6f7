"""The floor under a 3-D controller fed the estimate (needle_gym.studies.target3d_floor): the cell's per-run
terminal errors are those of the env's last period, checked by stepping the env here; the RL verdict says when
its bar lies below the floor."""

import math

import numpy as np
import pytest

from needle_gym.studies.target3d import ROWS, controller_of, run_cell
from needle_gym.studies.target3d_floor import estimation_floor, read_floor, write_floor

ROW = "aim-and-spin + arc planner, curvature state"


def test_the_terminal_error_is_the_estimates_at_the_runs_last_period():
    from needle_gym.target3d.vector import NeedleTarget3DVectorEnv

    n, seed = 4, 123  # whole runs: they end at different periods, each then runs its next episode
    metrics, _ = run_cell(ROW, "obstacles", "model", n, seed, per_run=True)
    per = metrics["per_run"]
    env = NeedleTarget3DVectorEnv(n, scenario="obstacles", **ROWS[ROW].env_kwargs())
    _, info = env.reset(seed=seed)
    act = controller_of(ROWS[ROW], env, None, None, None)
    done, last_xy, last_nees, err = np.zeros(n, bool), np.zeros(n), np.zeros(n), np.zeros(n)
    while not done.all():
        _, _, term, trunc, info = env.step(act(info))
        for i in np.flatnonzero((term | trunc) & ~done):  # this run's last period, before its autoreset
            d = info["estimate"][i, :2] - info["state"][i, :2]
            last_xy[i], last_nees[i] = math.hypot(*d), float(np.sum((d / info["estimate_sd"][i, :2]) ** 2))
            err[i] = info["targeting_error"][i]
        done |= term | trunc
    np.testing.assert_allclose(per["terminal_error_xy"], last_xy, rtol=1e-12, atol=0)
    np.testing.assert_allclose(per["terminal_nees_xy"], last_nees, rtol=1e-12, atol=0)
    assert np.all(last_xy > 0) and np.all(last_xy < 1.0)  # mm: the filter tracks the tip
    assert len(set(err)) == n  # each run reached the depth, at its own period
    # the per-run arrays are the runs' own, and the figures are theirs
    assert np.array_equal(per["targeting_error"], err) and metrics["targeting_error_mean_mm"] == err.mean()


def test_the_floor_table_reads_back_its_lowest_floor_per_scenario(tmp_path):
    rows = estimation_floor(rows=(ROW, "aim-and-spin + RRT, curvature state"), scenarios=("obstacles",), n_runs=2,
                            log=lambda *a: None)
    assert [r["controller"] for r in rows] == [ROW, "aim-and-spin + RRT, curvature state"]
    write_floor(rows, str(tmp_path))
    low = min(rows, key=lambda r: (r["floor_ci95_mm"], r["floor_mm"]))  # the tightest measured
    assert read_floor(str(tmp_path / "floor.csv")) == {"obstacles": pytest.approx((low["floor_mm"],
                                                                                 low["floor_ci95_mm"]))}
    assert "floor (mm)" in (tmp_path / "floor.md").read_text()
    assert read_floor(str(tmp_path / "absent.csv")) == {}
    with pytest.raises(ValueError, match="fed the estimate"):
        estimation_floor(rows=("oracle: planner on the true state",), n_runs=2)


@pytest.mark.parametrize("error, floor, reach", [(0.0235, (0.0240, 0.0007), "no controller fed this estimate"),
                                                 (0.0235, (0.0218, 0.0007), "would have to sit on the floor"),
                                                 (0.0281, (0.0218, 0.0007), "within reach"), (0.0281, None, None)])
def test_the_verdict_weighs_its_bar_against_the_floor(error, floor, reach):
    from needle_gym.rl.report3d import verdict

    seeds = {"rows": [{"test": {"runs": 1000}}] * 3, "test_success_rate_mean": 0.1, "test_success_rate_sd": 0.05,
             "test_targeting_error_mean_mm_mean": 4.0}
    model = [dict(controller="RRT", success_rate=1.0, obstacle_hits=0, targeting_error_mean_mm=error)]
    v = verdict("p", seeds, model, floor)
    assert "does NOT beat" in v and "targeting error" in v
    assert (reach in v) if reach else ("floor" not in v)
    if floor:
        assert f"{0.9 * error:.4f} mm" in v and f"{floor[0]:.4f} +- {floor[1]:.4f} mm" in v
    low = [dict(model[0], success_rate=0.95)]  # the bar is success 104.5 %
    assert "out of reach (above 100 %)" in verdict("p", seeds, low)
