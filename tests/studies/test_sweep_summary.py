"""summary.md (needle_gym.studies.sweep_summary): written from the sweep's cells, '-' where the sweep has none."""

import json

import pytest

from needle_gym import cli
from needle_gym.studies.store import write_csv
from needle_gym.studies.sweep_summary import write_summary


def _sweep(tmp_path):
    off = [dict(variant="noise-jump", row="ukf", mean_abs=0.999, x_err_after30=0.123),
           dict(variant="noise-jump", row="robust-ukf", mean_abs=1.0, x_err_after30=1.0)]
    loop = [dict(variant="k'/k = 0.4", row="ukf + FL", final_last10=0.35, failed=3),
            dict(variant="k'/k = 0.4", row="recommended", final_last10=0.012, failed=0),
            dict(variant="paper-table3", row="oracle (true state) + FL", final_last10=0.01, failed=34)]
    d = tmp_path / "sw"
    d.mkdir()
    write_csv(str(d / "sweep_offline.csv"), off)
    write_csv(str(d / "sweep_loop.csv"), loop)
    (d / "run.json").write_text(json.dumps(dict(n_runs=1000, seed=0, cut=[])))
    return str(d)


def test_each_situation_row_is_written_from_its_cells(tmp_path):
    d = _sweep(tmp_path)
    text = write_summary(d)
    assert open(f"{d}/summary.md").read() == text
    rows = {r.split(" | ")[0][2:]: r for r in text.splitlines() if r.startswith("| ")}
    assert rows["noise-jump (x error after 30 s)"].split(" | ")[1] == "0.123 / - / 1 / -"
    k04 = rows["true k' = 0.4 k (radius 305 mm)"].split(" | ")
    assert k04[2] == "0.35 (3 failed) / - / - / -" and k04[5] == "0.012"
    assert rows["paper-table3 (curvature ±5 %)"].endswith("| 34 |")
    assert rows["wide-start (x0 ~ N(-3, 1.5²) mm)"].split(" | ")[1:] == ["- / - / - / -"] * 2 + ["-"] * 3 + ["- |"]


def test_summary_only_names_a_directory_without_a_sweep(tmp_path, capsys):
    assert cli.main(["sweep-curvature", "--summary-only", "--out", _sweep(tmp_path)]) == 0
    assert cli.main(["sweep-curvature", "--summary-only", "--out", str(tmp_path / "none")]) == 2
    assert "none" in capsys.readouterr().err
    with pytest.raises(ValueError, match="directory"):
        write_summary(str(tmp_path / "none"))
