"""The paper study's parts (needle_gym.studies.paper): the paper's printed values beside our rows, the literal rho,
the table rows and sweep rows built from the cells' results, what Figs. 2-8 draw, an estimate the store lacks."""

import os
import re
from types import SimpleNamespace

import numpy as np
import pytest

from needle_gym.filters.sigma_points import PAPER_RHO
from needle_gym.studies import paper
from needle_gym.studies.consistency import CONSISTENCY_KEYS

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

#: Tables 1-4 of Lou, Zhang & Liang (2022) as printed, per row (max, mean, "均方误差"), in the paper's row order,
#: transcribed from the paper's text (every value found there); the means (and Table 3's max) are also checked
#: below against REPRODUCTION.md's own quotes of the paper.
PRINTED = {
    "table1": [(0.0617, 0.0538, 0.0017), (0.1892, 0.1008, 0.0051), (0.2245, 0.1242, 0.0207)],
    "table2": [(0.1144, 0.0946, 0.0051), (0.1697, 0.1422, 0.0125), (0.2053, 0.1738, 0.0206)],
    "table3": [(0.1582, 0.0576, 0.0017), (0.2300, 0.1199, 0.0087), (0.3915, 0.3335, 0.0872)],
    "table4": [(0.0647, 0.0548, 0.0017), (0.0376, 0.0268, 0.0005)],
}


def test_the_paper_columns_are_the_printed_values(tmp_path):
    assert {t: [row[3] for row in rows] for t, (_, rows) in paper.TABLES.items()} == PRINTED
    # the rows the study writes carry them beside ours
    _, rows_def, n_table = paper._paper_cells(lambda *a: None, 3, 0, 2, False, 1.0)
    rows, _ = paper._write_tables(str(tmp_path), rows_def, [_summary(0.0)] * n_table, 3, 2, lambda *a: None)
    written = {}
    for row in rows:
        written.setdefault(row["table"], []).append((row["paper_max"], row["paper_mean"], row["paper_msq"]))
    assert written == PRINTED
    # and the means (and Table 3's max) that REPRODUCTION.md quotes from the paper, read from its text
    with open(os.path.join(ROOT, "REPRODUCTION.md"), encoding="utf-8") as f:
        quoted = re.findall(r"^\* Paper: (.*)$", f.read(), flags=re.M)
    num = lambda s: [float(v) for v in re.findall(r"\d+\.\d+", s)]  # noqa: E731
    means = {t: [row[3][1] for row in rows] for t, (_, rows) in paper.TABLES.items()}
    assert num(quoted[0]) == means["table1"] and num(quoted[1]) == means["table2"]
    asvd, aukf, ukf, *maxima = num(quoted[2])
    assert [asvd, aukf, ukf] == means["table3"]
    assert maxima == [round(row[3][0], 3) for row in paper.TABLES["table3"][1]]
    svd, plain = num(quoted[3])
    assert [plain, svd] == means["table4"]


def test_the_literal_reading_is_the_papers_rho_everywhere():
    assert paper.LITERAL_RHO == {"spread": "literal", "rho": PAPER_RHO}
    assert ("rho: literal reading (1.22 in place of sqrt(n+lambda))", None, paper.LITERAL_RHO) in paper.SENSITIVITY
    cells, rows_def, n_table = paper._paper_cells(lambda *a: None, 3, 0, 2, False, 1.0)
    assert n_table == 2 * len(rows_def)
    for plain, literal in zip(cells[0:n_table:2], cells[1:n_table:2]):
        assert "options" not in plain.settings and literal.settings["options"] == {"spread": "literal", "rho": 1.22}


def _summary(value, failed=0):
    s = dict(max=value, mean_abs=value + 0.1, mean_abs_lo=value, mean_abs_hi=value + 0.2, rmse=value + 0.3,
             mse=value + 0.4, failed=failed)
    s.update({k: value + 1.0 + i for i, k in enumerate(CONSISTENCY_KEYS)})
    return s


def test_each_table_row_takes_its_cell_and_the_literal_rho_cell_after_it(tmp_path):
    _, rows_def, n_table = paper._paper_cells(lambda *a: None, 3, 0, 2, False, 1.0)
    results = [_summary(float(i)) for i in range(n_table)]
    rows, md = paper._write_tables(str(tmp_path), rows_def, results, 3, 2, lambda *a: None)
    assert len(rows) == len(rows_def) == 11
    for k, row in enumerate(rows):
        assert (row["max"], row["mean_abs"], row["mse"]) == (2.0 * k, 2.0 * k + 0.1, 2.0 * k + 0.4)
        assert (row["literal_max"], row["literal_mean_abs"], row["literal_mse"]) == (2.0 * k + 1, 2.0 * k + 1.1,
                                                                                      2.0 * k + 1.4)
        assert (row["paper_max"], row["paper_mean"], row["paper_msq"]) == rows_def[k][4]
    assert sorted(md) == ["table1", "table2", "table3", "table4"]
    assert (tmp_path / "tables.csv").read_text().count("\n") == 12  # the header and the 11 rows


def test_the_sweep_has_one_row_per_variant_with_the_order_of_its_three_filters():
    results = []
    for k in range(len(paper.SENSITIVITY)):  # ASVD-UKF, AUKF, UKF per variant; the paper's order in even variants
        means = (0.1, 0.2, 0.3) if k % 2 == 0 else (0.3, 0.2, 0.1)
        results += [_summary(m - 0.1, failed=k) for m in means]
    rows = paper._sensitivity(results, lambda *a: None)
    assert [r["variant"] for r in rows] == [s[0] for s in paper.SENSITIVITY]
    assert [r["paper_order_holds"] for r in rows] == [k % 2 == 0 for k in range(len(rows))]
    assert rows[1]["asvd-ukf_mean_abs"] == pytest.approx(0.3) and rows[1]["ukf_failed"] == 1


def test_figs_2_to_8_draw_x_of_the_rollouts_and_the_estimates(monkeypatch, tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(5) * 0.5
    ros = {sc: SimpleNamespace(t=t, state=rng.normal(size=(3, 5, 3))) for sc, _ in paper.FIGURE_ESTIMATES}
    ests = {key: rng.normal(size=(3, 5, 3)) for key in paper.FIGURE_ESTIMATES}
    drawn = []
    for name in ("estimate_figure", "states_figure", "error_figure"):
        monkeypatch.setattr(paper, name, lambda path, *a, _n=name: drawn.append((_n, os.path.basename(path), a))
                            or path)
    figs = paper._figures(str(tmp_path), ros.__getitem__, ests)
    names = [d[1] for d in drawn]
    assert names == ["fig2_ukf_curvature.png", "fig3_ukf_noise.png", "fig4_ukf_states.png", "fig5_aukf_states.png",
                     "fig6_asvd-ukf_states.png", "fig7_errors.png", "fig8_ukf_svdukf.png"]
    assert [os.path.basename(f) for f in figs] == names
    x = lambda a: a[:, :, 0]  # noqa: E731
    _, _, (t2, curves, title) = drawn[0]
    assert t2 is t and title.startswith("Fig. 2")
    np.testing.assert_array_equal(curves["UKF, ±2 %"][0], x(ests[("paper-table1-2pct", "ukf")]))
    np.testing.assert_array_equal(curves["UKF, ±2 %"][1], x(ros["paper-table1-2pct"].state))
    for (_, _, (_, truth3, est3, title)), filt, num in zip(drawn[2:5], ["ukf", "aukf", "asvd-ukf"], [4, 5, 6]):
        assert truth3 is ros["paper-table3"].state and est3 is ests[("paper-table3", filt)]
        assert title.startswith(f"Fig. {num}: ")
    _, _, (_, errors, _) = drawn[5]
    assert list(errors) == ["UKF", "AUKF", "ASVD-UKF"]
    np.testing.assert_array_equal(errors["AUKF"], x(ests[("paper-table3", "aukf")]) - x(ros["paper-table3"].state))
    _, _, (_, curves, _) = drawn[6]
    np.testing.assert_array_equal(curves["SVD-UKF"][1], x(ros["paper-table4"].state))


def test_an_estimate_no_table_cell_holds_is_computed_for_the_figures(monkeypatch, tmp_path):
    """A figure's estimate that no table cell kept (here: one of a filter no table row runs) is computed and
    reaches the figures: the same as the estimate of that filter on that rollout."""
    from needle_gym.studies.estimation_study import estimation_cell, oracle_rollout

    monkeypatch.setattr(paper, "TABLES", {"table1": ("t", [("0%", "nominal", "ukf", (1.0, 1.0, 1.0))])})
    monkeypatch.setattr(paper, "SENSITIVITY", [])
    monkeypatch.setattr(paper, "FIGURE_ESTIMATES", frozenset({("nominal", "ukf"), ("nominal", "ekf")}))
    seen = {}
    monkeypatch.setattr(paper, "_figures", lambda out, get, estimates: seen.update(estimates) or [])
    paper.run_paper_study(str(tmp_path), n_runs=2, sweep_runs=2, max_time=0.5, log=lambda *a: None)
    assert sorted(seen) == [("nominal", "ekf"), ("nominal", "ukf")]
    ro = oracle_rollout("nominal", 2, 0, max_time=0.5)
    np.testing.assert_array_equal(seen[("nominal", "ekf")], estimation_cell(ro, "ekf")[1])
    np.testing.assert_array_equal(seen[("nominal", "ukf")], estimation_cell(ro, "ukf")[1])
