"""The acceptance summary of issue 10 (needle_gym.studies.acceptance): it reads the sweep's result files and
decides met / not met at the boundary of each target."""

import json

import pytest

from needle_gym import cli
from needle_gym.studies.acceptance import acceptance_criteria, read_sweep, write_acceptance
from needle_gym.studies.consistency import chi2_band
from needle_gym.studies.store import write_csv

R, RK = "robust-ukf", "robust-ukf +k'"
LOOP = ("oracle (true state) + FL", "ukf + FL", "asvd-ukf + FL", "robust-ukf + FL", "robust-ukf +k' + FL",
        "robust-ukf +k' + CE-FL", "robust-ukf +k' + CE-BFL")
LO, HI = (float(x) for x in chi2_band(1000, 4))


def _off(variant, row, **kw):
    base = dict(variant=variant, row=row, runs=1000, failed=0, mean_abs=1.0, x_err_after30=1.0, gamma_abs_deg=0.5,
                nees_mean=4.0, nees_in_band=0.9)
    return dict(base, **kw)


def _loop(variant, row, **kw):
    base = dict(variant=variant, row=row, runs=1000, failed=0, est_mean_abs=1.0, x_err_after30=1.0,
                final_last10=0.03, gamma_abs_deg=0.5, curvature_within_5pct=0.9)
    return dict(base, **kw)


def _sweep(tmp_path, off=None, loop=None, ratios=(0.4, 2.4)):
    """A synthetic sweep: every criterion exactly at its boundary (met) unless ``off``/``loop`` override a cell
    ``{(variant, row): {column: value}}`` (a loop row not in ``LOOP`` is added on those cells only)."""
    off, loop = off or {}, loop or {}
    variants = ["paper-table3", "nominal", "curvature-unknown", "noise-jump", "outliers-dropouts"]
    o = []
    for v in variants:
        for row in ("ukf", R, RK):
            kw = dict(mean_abs=1.05, x_err_after30=0.7) if row == RK else {}
            if v == "outliers-dropouts" and row == RK:
                kw["mean_abs"] = 0.7
            if v == "curvature-unknown" and row == RK:
                kw.update(curvature_within_5pct=0.9, gamma_abs_deg=1.0)
            o.append(_off(v, row, **dict(kw, **off.get((v, row), {}))))
    o += [_off(v, row, **kw) for (v, row), kw in off.items() if row not in ("ukf", R, RK)]  # a row of its own
    lp = []
    for v in [f"k'/k = {r:g}" for r in ratios] + variants + ["breathing"]:
        for row in LOOP if v != "breathing" else LOOP[:1] + LOOP[3:]:
            lp.append(_loop(v, row, **loop.get((v, row), {})))
    lp += [_loop(v, row, **kw) for (v, row), kw in loop.items() if row not in LOOP]  # a row of its own
    d = tmp_path / "sw"
    d.mkdir()
    write_csv(str(d / "sweep_offline.csv"), o)
    write_csv(str(d / "sweep_loop.csv"), lp)
    (d / "run.json").write_text(json.dumps(dict(n_runs=1000, seed=0, ratios=list(ratios), scenarios=variants,
                                                recommended_scenarios=["breathing"], cut=[])))
    return str(d)


def _verdicts(d):
    return [c.met for c in acceptance_criteria(*read_sweep(d))]


def test_every_criterion_met_at_its_boundary(tmp_path):
    d = _sweep(tmp_path)
    crit = acceptance_criteria(*read_sweep(d))
    assert all(c.met is True for c in crit), [c.what for c in crit if c.met is not True]
    text = write_acceptance(d)
    assert open(f"{d}/acceptance.md").read() == text
    assert "paper-table3: robust-ukf +k' mean |x err| / UKF's = 1.05" in text and "(target <= 1.05): **met**" in text
    assert f"95 % band [{LO:.3f}, {HI:.3f}]" in text and "inside; fraction of steps in band 0.9" in text
    assert "in 90 % of runs" in text and "k'/k = 0.4: 0.03 mm, 2.4: 0.03 mm" in text
    assert "not met" not in text and "not measured" not in text


@pytest.mark.parametrize("off, loop, index", [
    ({("paper-table3", RK): dict(mean_abs=1.0501)}, {}, 0),  # just over 1.05 x the UKF's
    ({("nominal", RK): dict(nees_mean=HI + 1e-6)}, {}, 3),  # the mean NEES just above the band
    ({("nominal", RK): dict(nees_mean=LO - 1e-6)}, {}, 3),  # ... just below it
    ({("curvature-unknown", RK): dict(curvature_within_5pct=0.899)}, {}, 4),
    ({("curvature-unknown", RK): dict(gamma_abs_deg=1.001)}, {}, 5),
    ({}, {("k'/k = 2.4", "robust-ukf +k' + CE-FL"): dict(final_last10=0.0301)}, 6),  # one ratio over 0.03 mm
    ({("noise-jump", RK): dict(x_err_after30=0.7001)}, {}, 7),
    ({}, {("outliers-dropouts", "robust-ukf + FL"): dict(failed=1)}, 8),
    ({("outliers-dropouts", RK): dict(mean_abs=0.7001)}, {}, 9),
])
def test_a_figure_just_past_its_target_is_not_met(tmp_path, off, loop, index):
    v = _verdicts(_sweep(tmp_path, off, loop))
    assert v[index] is False and all(x is True for i, x in enumerate(v) if i != index and i < 10)


NAN = float("nan")


@pytest.mark.parametrize("off, loop, index", [
    ({("paper-table3", RK): dict(failed=1000, mean_abs=NAN, nees_mean=NAN)}, {}, 0),
    ({("paper-table3", RK): dict(failed=1000, mean_abs=NAN, nees_mean=NAN)}, {}, 1),
    ({("curvature-unknown", RK): dict(failed=1000, curvature_within_5pct=NAN, gamma_abs_deg=NAN)}, {}, 4),
    ({("curvature-unknown", RK): dict(failed=1000, curvature_within_5pct=NAN, gamma_abs_deg=NAN)}, {}, 5),
    ({}, {("k'/k = 0.4", "robust-ukf +k' + CE-FL"): dict(failed=1000, final_last10=NAN)}, 6),
    ({("noise-jump", RK): dict(failed=1000, x_err_after30=NAN)}, {}, 7),
])
def test_a_row_whose_runs_all_failed_is_not_met_rather_than_not_measured(tmp_path, off, loop, index):
    # every run failed: its error metrics are NaN (no run to score), and the cell was measured
    c = acceptance_criteria(*read_sweep(_sweep(tmp_path, off, loop)))[index]
    assert c.met is False and "not met" in c.line(), c.line()


def test_failures_per_scenario_and_missing_rows(tmp_path):
    d = _sweep(tmp_path, loop={("breathing", "robust-ukf +k' + CE-FL"): dict(failed=2)})
    crit = acceptance_criteria(*read_sweep(d))
    line = [c for c in crit if c.what.startswith("breathing:")][0]
    assert line.met is False and "robust-ukf +k' + CE-FL: 2 (FL on the true state: 0)" in line.what
    assert line.what.startswith("breathing: robust-ukf failures in the loop robust-ukf + FL: 0, ")
    assert crit[-2].met is False and "failures on breathing" in crit[-2].what
    assert crit[-1].met is True and "CE-BFL" in crit[-1].what  # the bounded-FL row has its own line
    d2 = tmp_path / "partial"
    d2.mkdir()
    write_csv(str(d2 / "sweep_offline.csv"), [_off("paper-table3", "ukf")])  # no robust-ukf row, no loop file
    crit = acceptance_criteria(*read_sweep(str(d2)))
    off, loop, meta = read_sweep(str(d2))
    assert loop == {} and meta == {} and off[("paper-table3", "ukf")]["mean_abs"] == 1.0
    assert crit[0].met is None and "not measured" in crit[0].line() and crit[-1].met is None
    with pytest.raises(ValueError, match="directory must hold"):
        write_acceptance(str(tmp_path / "nothing"))


def test_the_bounded_fl_row_is_reported_beside_the_fl_rows_not_instead(tmp_path):
    bfl = "robust-ukf +k' + CE-BFL"
    d = _sweep(tmp_path, loop={("k'/k = 0.4", bfl): dict(failed=3, final_last10=0.5)})
    crit = acceptance_criteria(*read_sweep(d))
    assert [c.met for c in crit[:-1]] == [True] * (len(crit) - 1)  # it decides none of the lines
    assert crit[-1].met is False and "k'/k = 0.4: 3" in crit[-1].what and "of 8 variants" in crit[-1].what
    assert "with CE-BFL: 0.4: 0.5 mm, 2.4: 0.03 mm" in crit[6].what
    assert "in the loop with CE-FL 90 %; with CE-BFL 90 %)" in crit[4].what and "with CE-BFL 0.5 deg)" in crit[5].what
    d3 = tmp_path / "bfl_learns"
    d3.mkdir()
    d3 = _sweep(d3, off={("curvature-unknown", RK): dict(curvature_within_5pct=0.5)},
                loop={("curvature-unknown", bfl): dict(curvature_within_5pct=0.99)})
    crit = acceptance_criteria(*read_sweep(d3))
    assert crit[4].met is False and "with CE-BFL 99 %" in crit[4].what  # decided offline, the loop's beside
    d2 = tmp_path / "fl_fails"
    d2.mkdir()
    d2 = _sweep(d2, loop={("k'/k = 0.4", "robust-ukf +k' + CE-FL"): dict(failed=1)})
    crit = acceptance_criteria(*read_sweep(d2))
    assert crit[-2].met is False and crit[-1].met is True  # and the FL rows' failures are not excused by it


def test_acceptance_only_flag(tmp_path, capsys):
    d = _sweep(tmp_path)
    assert cli.main(["sweep-curvature", "--acceptance-only", "--out", d]) == 0
    assert "**met**" in capsys.readouterr().out
    assert cli.main(["sweep-curvature", "--acceptance-only", "--out", str(tmp_path / "none")]) == 2
    assert cli.main(["sweep-curvature", "--scenarios", "atlantis", "--out", d]) == 2


def test_the_true_curvature_oracle_is_reported_beside_the_ce_fl_rows(tmp_path):
    """The row of FL fed the true state and the true k' (what certainty equivalence reaches with perfect
    information) shows in the CE-FL line and the failure lines, and decides none of them."""
    oracle = "oracle (true state, true k') + CE-FL"
    loop = {("k'/k = 0.4", oracle): dict(final_last10=0.007, failed=0),
            ("k'/k = 2.4", oracle): dict(final_last10=0.5, failed=4),
            ("paper-table3", oracle): dict(failed=5),
            ("k'/k = 0.4", "oracle (true state, true k') + CE-BFL"): dict(final_last10=0.1)}
    (tmp_path / "new").mkdir()
    d = _sweep(tmp_path / "new", loop=loop)
    crit = acceptance_criteria(*read_sweep(d))
    assert all(c.met is True for c in crit)  # 4 failures and 0.5 mm of the oracle excuse or fail nothing
    assert "perfect information): 0.4: 0.007 mm (0 failed), 2.4: 0.5 mm (4 failed)" in crit[6].what
    assert "; CE-BFL fed them: 0.4: 0.1 mm, 2.4: - mm" in crit[6].what  # (a missing cell: -)
    line = [c for c in crit if c.what.startswith("paper-table3: robust-ukf failures")][0]
    assert "(FL on the true state: 0; fed the true k' too: 5)" in line.what
    # without the row (an older sweep) the lines read as before
    (tmp_path / "old").mkdir()
    d0 = _sweep(tmp_path / "old")
    assert "perfect information" not in acceptance_criteria(*read_sweep(d0))[6].what


def test_the_consistent_curvature_state_is_reported_beside(tmp_path):
    """The rows of the recommended filter with Q x 0.01 (its curvature state made consistent) add figures to the
    NEES and k_hat lines and a failure line of their own, and decide none of the issue's lines."""
    c, cb = "robust-ukf +k' Q x 0.01", "robust-ukf +k' Q x 0.01 + CE-BFL"
    off = {("nominal", c): dict(nees_mean=4.0, nees_in_band=0.94), ("paper-table3", c): dict(nees_mean=9.0)}
    loop = {("curvature-unknown", cb): dict(curvature_within_5pct=0.93), ("k'/k = 0.4", cb): dict(failed=2)}
    crit = acceptance_criteria(*read_sweep(_sweep(tmp_path, off, loop)))
    assert [c_.met for c_ in crit[:-1]] == [True] * (len(crit) - 1)
    assert "; robust-ukf +k' Q x 0.01: 4, inside, fraction 0.94" in crit[3].what
    assert "; robust-ukf +k' Q x 0.01: 9, outside" in crit[1].what
    assert "with Q x 0.01 and CE-BFL 93 %)" in crit[4].what
    assert crit[-1].what.startswith(cb) and crit[-1].met is False and "k'/k = 0.4: 2" in crit[-1].what


def test_the_readme_table_is_written_from_the_same_cells(tmp_path):
    """summary.md (needle_gym.studies.sweep_summary): each situation's row from its cells, the noise jump's x error
    after 30 s, failures counted beside the error, '-' where the sweep has no cell."""
    off = {("noise-jump", "ukf"): dict(x_err_after30=0.123, mean_abs=0.999)}
    loop = {("k'/k = 0.4", "ukf + FL"): dict(final_last10=0.35, failed=3),
            ("k'/k = 0.4", "asvd-ukf + FL"): dict(failed=1),
            ("paper-table3", "oracle (true state) + FL"): dict(failed=34)}
    d = _sweep(tmp_path, off, loop)
    write_acceptance(d)
    rows = {r.split(" | ")[0][2:]: r for r in open(f"{d}/summary.md").read().splitlines() if r.startswith("| ")}
    assert rows["noise-jump (x error after 30 s)"].split(" | ")[1] == "0.123 / - / 1 / 0.7"
    assert rows["true k' = 0.4 k (radius 305 mm)"].split(" | ")[2] == "0.35 (3 failed) / 0.03 (1 failed) / 0.03 / 0.03"
    assert rows["paper-table3 (curvature ±5 %)"].endswith("| 34 |")
    assert rows["wide-start (x0 ~ N(-3, 1.5²) mm)"].split(" | ")[1:] == ["- / - / - / -"] * 2 + ["-"] * 2 + ["- |"]
