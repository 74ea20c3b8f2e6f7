"""needle-gym target3d: the table's columns, its rows on the same seeds, resuming, and the seed ranges."""

import csv

import numpy as np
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


RRT_ROW = "aim-and-spin + RRT, curvature state"


def test_the_rows_before_the_rrt_keep_their_keys():
    """The repr of a row is a key of its stored cells: adding the RRT row changed none of the others'."""
    from needle_gym.studies.target3d import ROWS

    assert repr(ROWS["aim-and-spin + arc planner, curvature state"]) == \
        "Row3D(law='aim', planner=True, obs='estimate', curvature_state=True)"
    assert repr(ROWS["straight (no steering)"]) == "Row3D(law='straight', planner=False, obs='state', " \
        "curvature_state=False)"
    assert repr(ROWS[RRT_ROW]) == "Row3D(law='aim', planner='rrt', obs='estimate', curvature_state=True)"


def test_the_rrt_row_steers_past_the_obstacles_and_a_run_is_the_same_in_any_batch():
    """The RRT row on 3 runs of 'obstacles' (the estimate with the curvature state): no hit, every target
    reached; run 2 of the batch follows the path of the same seed run alone (the planner's generators come from
    the episode, not the batch), to rounding: the filter's batched estimate differs between batch sizes in the last
    bits (4e-16 mm after 8 s here; the planner alone is batch-independent bit for bit: tests/controllers)."""
    m, paths = run_cell(RRT_ROW, "obstacles", "model", 3, 40, keep_paths=3)
    assert m["success_rate"] == 1.0 and m["obstacle_hits"] == 0 and m["decision_ms"] > 0
    _, alone = run_cell(RRT_ROW, "obstacles", "model", 1, 42, max_time=40.0, keep_paths=1)
    np.testing.assert_allclose(alone[0]["path"], paths[2]["path"][:401], rtol=0, atol=1e-9)


def test_options_reach_their_controller_and_only_it():
    import needle_gym.controllers.rrt3d as rrt3d

    with pytest.raises(ValueError, match="iterations must be an integer"):
        run_cell(RRT_ROW, "obstacles", "model", 2, 40, max_time=1.0, planner_options=dict(iterations=0))
    with pytest.raises(ValueError, match="angles must be an integer"):
        run_cell("aim-and-spin + arc planner", "obstacles", "model", 2, 40, max_time=1.0,
                 planner_options=dict(angles=0))
    with pytest.raises(ValueError, match="planner_options are a planner's settings"):
        run_cell("aim-and-spin, obstacle-blind", "obstacles", "model", 2, 40, max_time=1.0,
                 planner_options=dict(step=5.0))
    with pytest.raises(ValueError, match="lookahead must be a distance"):
        run_cell("aim-and-spin, obstacle-blind", "obstacles", "model", 2, 40, max_time=1.0,
                 law_options=dict(lookahead=-1.0))
    with pytest.raises(ValueError, match="mpc_options are the MPC's settings"):
        run_cell("aim-and-spin, obstacle-blind", "obstacles", "model", 2, 40, max_time=1.0,
                 mpc_options=dict(margin=1.0))
    assert set(rrt3d.RRT_DEFAULTS) == {"iterations", "step", "goal_bias", "margin", "replan_every"}


@pytest.mark.parametrize("name", ["law", "arc", "rrt", "mpc"])
def test_the_defaults_are_the_packaged_tuning_on_validation_seeds(name):
    """Each controller's defaults equal its tuning record's chosen values, the record's validation figures are
    those of the chosen evaluation, and every seed it ran is a validation seed (the test seeds never)."""
    import re
    from dataclasses import fields

    from needle_gym.controllers.aim_and_spin import AimAndSpin, ArcPlanner
    from needle_gym.controllers.mpc3d import TargetMPC
    from needle_gym.controllers.rrt3d import RRTPlanner
    from needle_gym.seeds import VALIDATION_SEEDS
    from needle_gym.studies.target3d_tuning import TARGETS, load_record

    t, rec = TARGETS[name], load_record(name)
    cls = dict(law=AimAndSpin, arc=ArcPlanner, rrt=RRTPlanner, mpc=TargetMPC)[name]
    assert rec["chosen"] == {f.name: f.default for f in fields(cls) if f.name in t.grid}
    assert rec["row"] == t.row and rec["scenarios"] == list(t.scenarios)
    assert all(rec["chosen"][k] in v for k, v in t.grid.items())
    lo, hi = map(int, re.search(r"validation seeds (\d+)\.\.(\d+)", rec["seeds"]).groups())
    assert lo in VALIDATION_SEEDS and hi in VALIDATION_SEEDS
    same = [e for e in rec["evaluations"] if e["settings"] == rec["chosen"]]
    assert len(same) == 1 and {sc: same[0][sc] for sc in t.scenarios} == rec["validation"]
    assert all(e[sc]["runs"] == hi - lo + 1 for e in rec["evaluations"] for sc in t.scenarios)


def test_the_search_keeps_the_incumbent_on_a_tie_and_takes_a_better_value(monkeypatch):
    """The coordinate search on a made-up objective: a setting whose values all score the same stays at its start,
    one with a strictly better value moves to it."""
    import needle_gym.studies.target3d_tuning as T

    def fake(t, opts, n_runs, seed):
        err = 0.1 + 0.01 * abs(opts["k_gamma"] - 8.0)
        m = dict(runs=n_runs, success_rate=1.0, obstacle_hits=0, targeting_error_mean_mm=err, decision_ms=0.001)
        return {sc: m for sc in t.scenarios}

    monkeypatch.setattr(T, "_evaluate", fake)
    rec = T.tune("law", n_runs=3, path=None, log=lambda *_: None)
    assert rec["chosen"] == {"lookahead": 1.0, "gain": 1.2, "k_gamma": 8.0}
    assert len(rec["evaluations"]) == 1 + 3 + 2 + 2
    assert rec["defaults"]["law"] == {"lookahead": 3.0, "gain": 1.5, "k_gamma": 8.0}  # what the row ran with
    assert isinstance(rec["git_commit"], str) and isinstance(rec["uncommitted_changes"], bool)


def test_the_tuning_refuses_test_seeds():
    from needle_gym.studies.target3d_tuning import tune

    with pytest.raises(ValueError, match="reserved range"):
        tune("rrt", n_runs=2, seed=4999, path=None)
    with pytest.raises(ValueError, match="validation seeds"):
        tune("rrt", n_runs=2, seed=5499, path=None)
    with pytest.raises(ValueError, match="no 3-D tuning named 'pid'"):
        tune("pid", n_runs=2, path=None)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="n_runs must be None"):
            tune("law", n_runs=bad, path=None)


def test_a_cells_key_holds_the_settings_every_tuning_sets():
    """Each tuning's settings are in the stored cells' keys of its row and of every row that uses its controller,
    so a new tuning recomputes those cells (and the others keep theirs)."""
    from needle_gym.studies.target3d import ROWS, _cells, controller_settings
    from needle_gym.studies.target3d_tuning import TARGETS

    for t in TARGETS.values():
        spec = ROWS[t.row]
        section = {"planner": "rrt" if spec.planner == "rrt" else "arc"}.get(t.options, t.options)
        users = [r for r, s in ROWS.items() if section in controller_settings(s)]
        assert t.row in users
        for r in users:
            assert set(t.grid) <= set(controller_settings(ROWS[r])[section]), (t, r)
    cells = _cells(["obstacles"], [], list(ROWS), 4, 2000, None, 0)
    assert all(c.settings.get("law") for c in cells if ROWS[c.settings["row"]].law != "straight")


def test_a_cell_is_the_same_with_or_without_figures():
    """The figures' paths are handed back, not stored: a study with figures reuses the cells of one without."""
    from needle_gym.studies.target3d import ROWS, _cells

    a = _cells(["obstacles"], [0.5], list(ROWS), 4, 2000, None, 0)
    b = _cells(["obstacles"], [0.5], list(ROWS), 4, 2000, None, 8)
    assert [c.settings for c in a] == [c.settings for c in b]
    assert all(c.job.args[-1] == 8 for c in b)
