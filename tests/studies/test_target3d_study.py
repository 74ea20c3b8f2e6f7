"""needle-gym target3d: the table's columns, its rows on the same seeds, resuming, and the seed ranges."""

import csv

import pytest

from needle_gym.studies.target3d import run_cell, run_target3d_study


def test_study_writes_every_column_and_resumes(tmp_path):
    rows = ["straight (no steering)", "oracle: planner on the true state"]
    r = run_target3d_study(str(tmp_path), n_runs=3, scenarios=["obstacles"], ratios=(2.0,), rows=rows,
                           max_time=8.0, figures=False, log=lambda *_: None)
    with open(tmp_path / "target3d.csv") as f:
        table = list(csv.DictReader(f))
    # 2 rows on the scenario's own model; the ratio sweep only for the swept rows (none of these)
    assert [(t["controller"], t["curvature_ratio"]) for t in table] == [(rows[0], "model"), (rows[1], "model")]
    for col in ("controller", "scenario", "curvature_ratio", "runs", "success_rate", "obstacle_hits",
                "targeting_error_mean_mm", "targeting_error_p95_mm", "path_length_mm", "estimation_error_mm"):
        assert col in table[0]
    assert "Test seeds 2000..2002" in (tmp_path / "target3d.md").read_text()  # DEFAULT_SEED
    again = run_target3d_study(str(tmp_path), n_runs=3, scenarios=["obstacles"], ratios=(2.0,), rows=rows,
                               max_time=8.0, figures=False, log=lambda *_: None)
    assert again["cells_reused"] == 2 and again["rows"] == r["rows"]


def test_cell_counts_what_the_episodes_did():
    """40 s of insertion (40 mm) never reaches the 90 mm targets: no success, no error; the straight path does not
    reach the obstacles either (at >= 36 mm, radius <= 2 mm: it may touch the first at 34 mm)."""
    m, paths = run_cell("straight (no steering)", "obstacles", "model", 4, 0, max_time=30.0, keep_paths=2)
    assert m["success_rate"] == 0.0 and m["obstacle_hits"] == 0 and m["runs"] == 4
    assert m["path_length_mm"] == pytest.approx(30.0, abs=0.1)  # 1 mm/s for 30 s, heading within 1 deg of +z
    assert len(paths) == 2 and paths[0]["path"].shape == (301, 3)


def test_study_refuses_seeds_outside_the_test_range(tmp_path):
    with pytest.raises(ValueError, match="test seeds"):
        run_target3d_study(str(tmp_path), n_runs=10, seed=4995)
    with pytest.raises(ValueError, match="test seeds"):
        run_target3d_study(str(tmp_path), n_runs=2, seed=5000)  # a validation seed
    with pytest.raises(ValueError, match="rows must be among"):
        run_target3d_study(str(tmp_path), n_runs=2, rows=["mpc"])
