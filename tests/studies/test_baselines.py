"""The baselines table (needle_gym/studies/baselines.py): test seeds only, the same runs for every row, the files."""

import csv

import pytest

from needle_gym.controllers import OpenLoop
from needle_gym.studies.baselines import run_baselines
from needle_gym.studies.evaluate import evaluate_controller
from needle_gym.studies.settings import get_setting


@pytest.fixture(scope="module")
def table_dir(tmp_path_factory):
    """One store for the tables of this module on ``u_max = 0.01`` (2 runs): a table that another test already
    computed the built-in rows of takes them from the store (the MPC row costs seconds)."""
    return tmp_path_factory.mktemp("baselines")


def test_rows_files_and_resume(table_dir):
    tmp_path = table_dir
    extra = {"open loop": lambda s: OpenLoop()}
    r = run_baselines(str(tmp_path), n_runs=2, settings=["u_max = 0.01"], extra_rows=extra, log=lambda *_: None)
    names = [row["controller"] for row in r["rows"]]
    assert names == ["recommended", "FL, default (-0.1 x3)", "FL, tuned", "bounded FL, tuned", "MPC", "open loop"]
    # an independent evaluation of the extra row on test seeds 0..1 gives the table's number: same seeds, same feed
    s = get_setting("u_max = 0.01")
    ref = evaluate_controller(OpenLoop(), n_runs=2, seed=0, **s.env())
    assert r["rows"][5]["rmse_mm"] == ref["rmse_mm"] and r["rows"][5]["terminated"] == ref["terminated"]
    assert "n_moves=60" in r["rows"][4]["design"]  # MPC with the setting's validated horizon
    assert r["rows"][1]["design"].startswith("FeedbackLinearization(") and "u_max=0.01" in r["rows"][1]["design"]
    # the stack runs its own filter at the setting's u_max, with the gain set tuned there
    from needle_gym.stack import recommended

    env_kwargs, ctrl = recommended(0.01)
    own = evaluate_controller(ctrl, n_runs=2, seed=0, **{**s.env(), **env_kwargs})
    assert r["rows"][0]["rmse_mm"] == own["rmse_mm"] and "uses_curvature=True" in r["rows"][0]["design"]
    md = (tmp_path / "baselines.md").read_text()
    assert "test seeds 0..1" in md and "open loop" in md
    with open(tmp_path / "baselines.csv") as f:
        assert len(list(csv.DictReader(f))) == 6
    again = run_baselines(str(tmp_path), n_runs=2, settings=["u_max = 0.01"], extra_rows=extra, log=lambda *_: None)
    assert [x["rmse_mm"] for x in again["rows"]] == [x["rmse_mm"] for x in r["rows"]]


@pytest.mark.parametrize("seed, n", [(5000, 10), (4995, 10), (-1, 3)])
def test_only_test_seeds(tmp_path, seed, n):
    with pytest.raises(ValueError, match="test seeds"):
        run_baselines(str(tmp_path), n_runs=n, seed=seed, settings=["paper-table3"])


def test_policy_rows_apply_only_at_their_u_max(tmp_path, table_dir):
    """A shipped policy is a row only on the settings of the u_max it was trained with; the table skips it
    elsewhere (a None from the row's callable), and on its own settings it runs like any controller."""
    pytest.importorskip("stable_baselines3")
    from needle_gym.rl.shipped import baseline_rows

    rows = baseline_rows()
    slow, fast = rows["RL: sac_estimate_umax0.01_paper-table3"], rows["RL: sac_estimate_paper-table3"]
    assert slow(get_setting("paper-table3")) is None and slow(get_setting("u_max = 0.01")).u_max == 0.01
    assert fast(get_setting("u_max = 0.01")) is None and fast(get_setting("x0 = -6 mm")).u_max == 0.5
    r = run_baselines(str(table_dir), n_runs=2, settings=["u_max = 0.01"], log=lambda *_: None,
                      extra_rows={k: rows[k] for k in ("RL: sac_estimate_umax0.01_paper-table3",
                                                       "RL: sac_estimate_paper-table3")})
    names = [row["controller"] for row in r["rows"]]
    assert "RL: sac_estimate_umax0.01_paper-table3" in names and "RL: sac_estimate_paper-table3" not in names
    # the policy rows alone (builtin=False, the CLI's --only-policies) are the same cells as in the full table
    alone = run_baselines(str(tmp_path / "alone"), n_runs=2, settings=["u_max = 0.01"], log=lambda *_: None,
                          builtin=False, extra_rows={"RL: sac_estimate_umax0.01_paper-table3": slow})
    assert [row["controller"] for row in alone["rows"]] == ["RL: sac_estimate_umax0.01_paper-table3"]
    full = next(row for row in r["rows"] if row["controller"] == "RL: sac_estimate_umax0.01_paper-table3")
    assert alone["rows"][0]["rmse_mm"] == full["rmse_mm"]
