"""The stack's table and its tuning (needle_gym.studies.stack_table, stack_tuning) around their cells: the table's
RMSE reference read from the baselines file, the executor closed; the grids the shipped gain sets were tuned on,
the cells at u_max = 0.01, the tuning's log."""

import csv
import itertools
import json

import pytest

from needle_gym.stack import RECORD
from needle_gym.studies import stack_table, stack_tuning
from needle_gym.studies.executor import SerialExecutor
from needle_gym.studies.stack_tuning import REFINE, U_MAX_GRIDS, stack_cells


def test_the_table_takes_each_settings_tuned_rmse_from_the_baselines_and_closes_its_executor(monkeypatch, tmp_path):
    closed = []

    class Spy(SerialExecutor):
        def close(self):
            closed.append(True)
            super().close()

    monkeypatch.setattr(stack_table, "resolve_executor", lambda executor, address: (Spy(), True))
    monkeypatch.setattr(stack_table, "stack_cell", lambda name, n, seed, max_time=None: dict(
        runs=n, final=0.02, rmse=1.5, failed=0, k5=1.0, nees=4.0, nees_lo=3.0, nees_hi=5.0))
    base = tmp_path / "baselines"
    base.mkdir()
    settings = sorted({c.setting for c in stack_cells() if c.setting})
    with open(base / "baselines.csv", "w", newline="") as f:
        w = csv.DictWriter(f, ["setting", "controller", "rmse_mm"])
        w.writeheader()
        for i, s in enumerate(settings):
            w.writerow(dict(setting=s, controller="FL, tuned", rmse_mm=2.0 + i))
            w.writerow(dict(setting=s, controller="MPC", rmse_mm=3.0 + i))
            w.writerow(dict(setting=s, controller="open loop", rmse_mm=0.5))  # not a tuned row: not the reference
    r = stack_table.run_stack_table(str(tmp_path / "stack"), n_runs=2, sweep_dir=str(tmp_path / "none"),
                                    baselines_dir=str(base), log=lambda *a: None)
    assert closed == [True]
    for row in r["rows"]:
        c = next(c for c in stack_cells() if c.name == row["cell"])
        if c.setting:
            assert (row["base_row"], row["base_rmse"]) == ("FL, tuned", 2.0 + settings.index(c.setting))
            assert row["rmse_ratio"] == 1.5 / row["base_rmse"]
        else:
            assert row["base_row"] == "-" and row["base_rmse"] != row["base_rmse"]  # NaN


def _sets():
    with open(RECORD) as f:
        return {s["u_max"]: s for s in json.load(f)["sets"]}


@pytest.mark.parametrize("u_max", sorted(U_MAX_GRIDS))
def test_each_shipped_gain_set_was_tuned_on_its_grid_and_refined_on_its_best(u_max):
    """The record's grid is the product of the grid of its u_max, in order; its refined candidates are the
    REFINE best of that grid."""
    entry = _sets()[u_max]
    spec = U_MAX_GRIDS[u_max]
    assert [e["gains"] for e in entry["grid"]] == [dict(zip(spec, v)) for v in itertools.product(*spec.values())]
    best = sorted(entry["grid"], key=lambda e: e["objective"])
    assert [e["gains"] for e in entry["refined"]] == [e["gains"] for e in best[:REFINE]]
    assert len(entry["refined"]) == REFINE


def test_at_u_max_0_01_every_cell_saturates_there_and_paper_table3_is_its_rmse_reference():
    cells = stack_tuning._at_u_max(stack_cells(), 0.01)
    assert {c.env_kwargs["u_max"] for c in cells} == {0.01}
    assert [(c.name, c.setting) for c in cells if c.setting] == [("paper-table3", "u_max = 0.01")]
    assert stack_tuning._at_u_max(stack_cells(), 0.5) == stack_cells()


def test_the_tuning_logs_its_search(monkeypatch, tmp_path):
    def evaluate(cands, cells, n_runs, seed, workers):
        return [[dict(cell=c.name, final=0.01 * (k + 1), rmse=1.0, failed=0) for c in cells]
                for k in range(len(cands))]

    monkeypatch.setattr(stack_tuning, "_evaluate_all", evaluate)
    lines = []
    rec = stack_tuning.run_stack_tuning(3, 4, u_max=0.01, workers=1, record=str(tmp_path / "r.json"),
                                        table=str(tmp_path / "r.md"), log=lines.append)
    n_cells = len([c for c in stack_cells() if c.target is not None])
    assert lines[0] == f"stack tuning: 32 candidates x {n_cells} cells on validation seeds 5000.."
    assert rec["sets"][0]["chosen"] == dict(pole=0.03, rho=0.7, schedule=0.0, Q_scale=0.1)  # the least final error
    # the search evaluates the candidates of the shipped gain set's search and refines as many of them
    shipped = _sets()[0.01]
    assert [e["gains"] for e in rec["sets"][0]["grid"]] == [e["gains"] for e in shipped["grid"]]
    assert len(rec["sets"][0]["refined"]) == len(shipped["refined"])
