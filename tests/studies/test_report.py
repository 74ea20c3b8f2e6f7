"""``needle-gym report``: each page is the study's own file headed by its run's provenance; figures are byte
copies; the README's block is rewritten from the pages; a run without provenance, or a missing folder, is refused
with the path named, and nothing is half written."""

import json
import os

import pytest

from needle_gym.cli.main import main
from needle_gym.studies.report import END, FIGURES, START, read_tables, write_report
from needle_gym.studies.store import provenance, write_run_record


def _results(tmp_path, with_provenance=True):
    res = tmp_path / "results"
    (res / "paper").mkdir(parents=True)
    for i in (1, 2, 3, 4):
        (res / "paper" / f"table{i}.md").write_text(f"### Table {i}\n\n| | a |\n|---|---|\n| UKF | {i} |\n")
    (res / "paper" / "sensitivity.md").write_text("### Sensitivity\n")
    if with_provenance:
        write_run_record(str(res / "paper"), n_runs=3)
    else:
        (res / "paper" / "run.json").write_text(json.dumps({"n_runs": 3}))
    src = res / FIGURES["states.png"]
    src.write_bytes(b"\x89PNG\r\n\x1a\nnot really a figure")
    (tmp_path / "docs" / "results").mkdir(parents=True)
    return res


def test_a_page_is_the_studys_files_under_its_runs_provenance(tmp_path):
    res = _results(tmp_path)
    written = write_report(str(res), str(tmp_path / "docs"), readme=None)
    page = (tmp_path / "docs" / "results" / "paper.md").read_text()
    assert page.startswith("# The paper's tables\n\n" + provenance().strip() + "\n\nWritten by `needle-gym reproduce`")
    for i in (1, 2, 3, 4):  # each table whole, its heading under the page's title
        assert (res / "paper" / f"table{i}.md").read_text().strip().replace("### ", "## ") in page
    assert read_tables(page)["Table 3"] == [{"": "UKF", "a": "3"}]
    fig = tmp_path / "docs" / "figures" / "states.png"
    assert fig.read_bytes() == (res / FIGURES["states.png"]).read_bytes() and str(fig) in written
    assert not (tmp_path / "docs" / "results" / "closed_loop.md").exists()  # no results: no page


def test_a_run_without_provenance_is_refused_and_nothing_is_written(tmp_path):
    res = _results(tmp_path, with_provenance=False)
    with pytest.raises(ValueError, match=r"paper.run\.json has no provenance"):
        write_report(str(res), str(tmp_path / "docs"), readme=None)
    assert os.listdir(tmp_path / "docs" / "results") == []
    assert main(["report", "--results", str(res), "--docs", str(tmp_path / "docs"), "--readme", ""]) == 2
    assert main(["report", "--results", str(tmp_path / "nowhere"), "--docs", str(tmp_path / "docs")]) == 2


def test_the_readme_block_is_replaced_and_a_readme_without_one_refused(tmp_path, monkeypatch):
    import needle_gym.studies.report as report

    monkeypatch.setattr(report, "headlines", lambda pages: ["- one", "- two"])
    res = _results(tmp_path)
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{START}\n- old\n{END}\n\nrest\n")
    write_report(str(res), str(tmp_path / "docs"), readme=str(readme))
    assert readme.read_text() == f"# x\n\n{START}\n- one\n- two\n{END}\n\nrest\n"
    readme.write_text("# x\n")
    with pytest.raises(ValueError, match="the README has no headline block"):
        write_report(str(res), str(tmp_path / "docs"), readme=str(readme))


def test_a_page_with_the_same_numbers_is_kept_and_new_numbers_replace_it(tmp_path):
    res = _results(tmp_path)
    page = tmp_path / "docs" / "results" / "paper.md"
    write_report(str(res), str(tmp_path / "docs"), readme=None)
    other_run = "Commit abc, x86_64 with 2 cores, Python 3.11.7, 2026-01-01."
    older = page.read_text().replace(provenance().strip(), other_run)
    page.write_text(older)
    write_report(str(res), str(tmp_path / "docs"), readme=None)
    assert page.read_text() == older  # the same tables under another run's line: no news
    (res / "paper" / "table3.md").write_text("### Table 3\n\n| | a |\n|---|---|\n| UKF | 30 |\n")
    write_report(str(res), str(tmp_path / "docs"), readme=None)
    assert "| UKF | 30 |" in page.read_text() and provenance().strip() in page.read_text()
