"""The curvature-mismatch sweep (needle_gym.studies.sweeps): declarative rows, the true curvature r k with the
filter and controller told k, cells that agree with the closed-loop study, resumable result files, the CLI."""

import json
import os

import numpy as np
import pytest

from needle_gym import cli
from needle_gym.controllers import FeedbackLinearization
from needle_gym.plant.scenarios import get_scenario
from needle_gym.studies.closed_loop import closed_loop_cell
from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout
from needle_gym.studies.sweeps import (
    Row,
    loop_cell,
    loop_rows,
    mismatch_scenario,
    offline_cell,
    offline_rows,
    recommended_loop_rows,
    run_curvature_sweep,
)


def _same(a, b):
    """Every value of ``b`` equal in ``a`` (NaN equals NaN)."""
    return all(a[k] == v or (v != v and a[k] != a[k]) for k, v in b.items())


def test_row_turns_into_rollout_kwargs_and_validates():
    assert Row("u", "ukf").rollout_kwargs() == {"filter": "ukf"}  # no curvature kwargs unless asked for
    r = Row("ce", "ukf", filter_options={"Q_scale": 2.0}, estimate_curvature=True, curvature_feedback=True)
    assert r.rollout_kwargs() == {"filter": "ukf", "filter_options": {"Q_scale": 2.0}, "estimate_curvature": True,
                                  "curvature_feedback": True}
    assert r.offline_kwargs() == {"estimate_curvature": True} and hash(r) == hash(Row(**r.settings()))
    assert isinstance(r.make_controller(), FeedbackLinearization)
    with pytest.raises(ValueError, match="filter must be None or one of"):
        Row("x", "kalman")
    with pytest.raises(ValueError, match="controller must be one of"):
        Row("x", "ukf", controller="lqg")
    with pytest.raises(ValueError, match="curvature_feedback=True with a filter needs estimate_curvature=True"):
        Row("x", "ukf", curvature_feedback=True)
    oracle = Row("o", None, curvature_feedback=True)  # without a filter: the true k'
    assert oracle.rollout_kwargs() == {"filter": None, "curvature_feedback": True}
    with pytest.raises(ValueError, match="need a filter"):
        Row("x", None, estimate_curvature=True)


def test_rows_of_the_sweep():
    assert [r.name for r in offline_rows(["ukf", "ekf"], False)] == ["ukf", "ekf"]
    assert len(offline_rows(["ukf", "ekf"], True)) == 4
    loop = loop_rows(["ukf"], True)
    assert [r.name for r in loop] == ["oracle (true state) + FL", "oracle (true state, true k') + CE-FL",
                                      "oracle (true state, true k') + CE-BFL", "recommended", "ukf + FL",
                                      "ukf +k' + FL", "ukf +k' + CE-FL"]
    assert loop[0].filter is None and not loop[0].curvature_feedback
    assert loop[1].filter is None and loop[1].curvature_feedback  # the oracle fed the true k'
    assert loop[2].filter is None and loop[2].curvature_feedback and loop[2].controller == "bounded-fl"
    assert loop[3].controller == "recommended" and loop[3].curvature_feedback and loop[3].estimate_curvature
    assert loop[3].options == {"Q_scale": 0.1, "start_prior": "scenario"}  # the stack, whatever the filters
    assert loop[6].curvature_feedback and not loop[5].curvature_feedback
    rec = loop_rows(["ukf", "robust-ukf"], True)  # the recommended filter also under the bounded FL (CE-BFL)
    assert [r.name for r in rec][-2:] == ["robust-ukf +k' + CE-BFL", "robust-ukf +k' Q x 0.01 + CE-BFL"]
    assert len(rec) == 12 and rec[-1].options == {"Q_scale": 0.01} and rec[-2].options is None
    assert all(r.controller == "bounded-fl" and r.curvature_feedback and r.estimate_curvature for r in rec[-2:])
    off = offline_rows(["ukf", "robust-ukf"], True)  # and its consistent curvature state offline
    assert [r.name for r in off][-1] == "robust-ukf +k' Q x 0.01" and off[-1].options == {"Q_scale": 0.01}


def test_loop_cell_uses_the_controller_tuned_for_its_scenario():
    from needle_gym.studies.tuning import tuned_controller

    row = Row("robust-ukf +k' + CE-BFL", "robust-ukf", estimate_curvature=True, curvature_feedback=True,
              controller="bounded-fl")
    kw = dict(estimate_curvature=True, curvature_feedback=True, max_time=4.0)
    s = loop_cell(row, "wide-start", 3, 0, max_time=4.0)
    a, _ = closed_loop_cell(tuned_controller("wide-start", "bounded"), "wide-start", "robust-ukf", 3, 0, **kw)
    b, _ = closed_loop_cell(tuned_controller("paper-table3", "bounded"), "wide-start", "robust-ukf", 3, 0, **kw)
    assert s["track_rmse"] == a["track_rmse"] != b["track_rmse"]  # wide-start's gains, not paper-table3's


@pytest.mark.parametrize("ratio", [0.4, 2.4])
def test_mismatch_scenario_scales_the_true_curvature_only(ratio):
    sc = mismatch_scenario(ratio)
    base = get_scenario("paper-table3")
    assert sc.kappa == base.kappa and sc.noise == base.noise  # the filter and FL are told the nominal k
    ro = oracle_rollout(sc, 3, 0, max_time=2.0)
    np.testing.assert_array_equal(ro.curvature, ratio * base.kappa)
    b = oracle_rollout("paper-table3", 3, 0, max_time=2.0)
    np.testing.assert_allclose(ro.measurement - ro.state[:, :, 0], b.measurement - b.state[:, :, 0], rtol=0,
                               atol=1e-12)  # the same noise draws
    with pytest.raises(ValueError, match="ratio must be"):
        mismatch_scenario(0.0)


def test_cells_agree_with_the_two_studies():
    sc = mismatch_scenario(0.7)
    ro = oracle_rollout(sc, 4, 0, max_time=12.0)
    s = offline_cell(ro, Row("asvd-ukf", "asvd-ukf"))
    ref, est = estimation_cell(ro, "asvd-ukf")
    assert _same(s, ref)
    g = np.degrees(np.mean(np.abs(est[:, 120:, 2] - ro.state[:, 120:, 2]), axis=1))  # t >= 6 s: the second half
    assert s["gamma_abs_deg"] == pytest.approx(g.mean(), rel=1e-12)
    assert "curvature_within_5pct" not in s  # no curvature state
    s = loop_cell(Row("ukf + FL", "ukf"), sc, 4, 0, max_time=30.0)
    ref, ro = closed_loop_cell(FeedbackLinearization(), sc, "ukf", 4, 0, max_time=30.0)
    assert _same(s, ref)
    final = np.mean(np.abs(ro.state[:, 401:, 0] - ro.x_ref[:, 401:]), axis=1)  # the last 10 s: t in (20 s, 30 s]
    assert s["final_last10"] == pytest.approx(final.mean(), rel=1e-12)


def test_sweep_writes_its_tables_and_resumes(tmp_path):
    out = str(tmp_path / "sw")
    kw = dict(n_runs=3, ratios=(0.4, 2.4), filter_names=["ukf", "aukf"], scenarios=(), max_time=2.0,
              log=lambda *a: None)
    r = run_curvature_sweep(out, **kw)
    assert {"sweep_offline.md", "sweep_offline.csv", "sweep_loop.md", "sweep_loop.csv", "run.json"} <= set(
        os.listdir(out))
    n_off, n_loop = 4, 10  # loop: the three oracles, the stack, 2 filters x (FL, +k' FL, +k' CE-FL)
    assert len(r["offline"]) == 2 * n_off and len(r["loop"]) == 2 * n_loop
    assert [x["variant"] for x in r["loop"]][::n_loop] == ["k'/k = 0.4", "k'/k = 2.4"]
    again = run_curvature_sweep(out, **kw)
    assert again["cells_computed"] == 0 and again["cells_reused"] == r["cells_computed"]
    assert json.load(open(os.path.join(out, "run.json")))["cells_reused"] == r["cells_computed"]
    md = open(os.path.join(out, "sweep_loop.md")).read()
    assert "final abs err, last 10 s" in md and "NEES in 95% band" in md


def test_sweep_command(tmp_path, capsys):
    out = str(tmp_path / "cli")
    assert cli.main(["sweep-curvature", "--runs", "2", "--ratios", "0.4", "--filters", "ukf", "--offline-only",
                     "--scenarios", "--max-time", "1", "--out", out]) == 0
    assert "sweep_offline.md" in capsys.readouterr().out and not os.path.exists(os.path.join(out, "sweep_loop.md"))
    assert cli.main(["sweep-curvature", "--filters", "kalman", "--out", out]) == 2
    with pytest.raises(SystemExit):
        cli.main(["sweep-curvature", "--ratios", "-1"])


def test_curvature_rows_run_and_report_the_curvature_estimate():
    sc = mismatch_scenario(0.4)
    ro = oracle_rollout(sc, 3, 0, max_time=8.0)
    s = offline_cell(ro, Row("ukf +k'", "ukf", estimate_curvature=True))
    assert 0.0 <= s["curvature_within_5pct"] <= 1.0 and s["nees_mean"] > 0
    s = loop_cell(Row("ce", "ukf", estimate_curvature=True, curvature_feedback=True), sc, 3, 0, max_time=8.0)
    assert 0.0 <= s["curvature_within_5pct"] <= 1.0 and s["failed"] == 0


def test_closed_loop_study_takes_row_records(tmp_path):
    from needle_gym.studies.closed_loop import run_closed_loop_study

    row = Row("ukf, Q x 10", "ukf", filter_options={"Q_scale": 10.0})
    r = run_closed_loop_study(str(tmp_path / "cl"), n_runs=2, max_time=6.0, scenarios=("paper-table3",),
                              extra_rows={row.name: row}, figures=False, log=lambda *a: None)
    got = [x for x in r["rows"] if x["row"] == row.name][0]
    ref, _ = closed_loop_cell(FeedbackLinearization(), "paper-table3", "ukf", 2, 0, max_time=6.0,
                              filter_options={"Q_scale": 10.0})
    plain = [x for x in r["rows"] if x["row"] == "ukf + FL"][0]
    assert _same(got, ref) and got["est_rmse"] != plain["est_rmse"]


def test_x_error_after_30_s():
    ro = oracle_rollout("noise-jump", 3, 0, max_time=40.0)
    s = offline_cell(ro, Row("ukf", "ukf"))
    _, est = estimation_cell(ro, "ukf")
    x = np.mean(np.abs(est[:, 600:, 0] - ro.state[:, 600:, 0]), axis=1)  # t >= 30 s: steps 600..800
    assert s["x_err_after30"] == pytest.approx(x.mean(), rel=1e-12)
    s = loop_cell(Row("ukf + FL", "ukf"), "noise-jump", 3, 0, max_time=40.0)
    _, ro = closed_loop_cell(FeedbackLinearization(), "noise-jump", "ukf", 3, 0, max_time=40.0)
    x = np.mean(np.abs(ro.estimate[:, 600:, 0] - ro.state[:, 600:, 0]), axis=1)
    assert s["x_err_after30"] == pytest.approx(x.mean(), rel=1e-12)


def test_recommended_filter_on_every_scenario_first_and_the_budget(tmp_path):
    from needle_gym import list_scenarios

    assert [r.name for r in recommended_loop_rows()] == [
        "oracle (true state) + FL", "oracle (true state, true k') + CE-FL", "oracle (true state, true k') + CE-BFL",
        "recommended", "robust-ukf + FL", "robust-ukf +k' + FL", "robust-ukf +k' + CE-FL", "robust-ukf +k' + CE-BFL",
        "robust-ukf +k' Q x 0.01 + CE-BFL"]
    out, lines = str(tmp_path / "rec"), []
    kw = dict(n_runs=2, ratios=(0.4,), filter_names=["ekf", "robust-ukf"], scenarios=("nominal",), max_time=1.0)
    r = run_curvature_sweep(out, log=lines.append, **kw)
    others = [s for s in list_scenarios() if s != "nominal"]
    assert r["recommended_scenarios"] == others and r["cut"] == []
    assert [x["variant"] for x in r["offline"]] == ["k'/k = 0.4"] * 5 + ["nominal"] * 5
    loop = [(x["variant"], x["row"]) for x in r["loop"]]
    assert len(loop) == 2 * 12 + 9 * len(others) and ("breathing", "robust-ukf +k' + CE-BFL") in loop
    assert ("breathing", "recommended") in loop
    assert ("breathing", "ekf + FL") not in loop
    # the order of computation: the recommended filter and FL on the true state first, ekf +k' + FL last
    done = [x.split()[0:1] + [x] for x in lines if x.startswith("  ")]
    first_ekf = min(i for i, (_, x) in enumerate(done) if "ekf" in x.replace("ukf", ""))
    first_rows = ("robust-ukf", "oracle", "recommended")
    assert first_ekf > 0 and all(any(w in x for w in first_rows) for _, x in done[:first_ekf])
    assert "ekf +k' + FL" in done[-1][1]
    # a budget cuts the cells not computed yet, never the computed ones
    cut = run_curvature_sweep(str(tmp_path / "cut"), budget=1e-9, log=lambda *a: None, **kw)
    assert cut["offline"] == [] and cut["loop"] == [] and len(cut["cut"]) == len(r["offline"]) + len(r["loop"])
    again = run_curvature_sweep(out, budget=1e-9, log=lambda *a: None, **kw)
    assert again["cut"] == [] and again["cells_reused"] == r["cells_computed"]
    assert not run_curvature_sweep(str(tmp_path / "n"), all_scenarios=False, log=lambda *a: None,
                                   **kw)["recommended_scenarios"]
    with pytest.raises(ValueError, match="scenarios must be among"):
        run_curvature_sweep(out, scenarios=("atlantis",), log=lambda *a: None)
