"""The README is for users: short, no lab notebook, and its findings and figures are the results pages' own.

Its findings block is what :func:`needle_gym.studies.report.headlines` reads from the committed pages in
``docs/results/`` (written by ``needle-gym report`` from the studies' files), its pictures are the demo's files
that ``report`` copies, and its command table lists every subcommand."""

import pathlib
import re

import pytest

from needle_gym.cli.main import PASSTHROUGH, SUBCOMMANDS
from needle_gym.studies.report import END, FIGURES, START, headlines, readme_block

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BODY = README.split("## Citation and licence")[0]  # the citation may name its year and journal issue


def test_the_readme_is_short():
    assert len(README.splitlines()) <= 200


@pytest.mark.parametrize("pattern,what", [
    (r"\b(19|20)\d\d-\d\d-\d\d\b", "a date"),
    (r"\b[0-9a-f]{7,40}\b", "a commit hash"),
    (r"(?i)\bissues? \d+|#\d+\b", "an issue number"),
    (r"(?i)\bon (a|the same|this) (slower |faster )?machine\b|\bre-?run (the same|on)\b", "a machine comparison"),
])
def test_no_lab_notebook_in_the_readme(pattern, what):
    hits = [m.group(0) for m in re.finditer(pattern, BODY)]
    assert not hits, f"{what} in README.md: {hits}"


def test_the_findings_are_read_from_the_results_pages():
    assert readme_block(README, headlines(str(ROOT / "docs" / "results"))) == README, (
        "README.md's findings differ from the results pages: run `needle-gym report`")
    block = README.split(START)[1].split(END)[0].strip().splitlines()
    assert len(block) == 5


def test_the_pictures_are_the_demo_files_report_copies():
    shown = re.findall(r'src="docs/figures/([^"]+)"', README)
    assert sorted(shown) == sorted(FIGURES)
    for name in shown:
        png = ROOT / "docs" / "figures" / name
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 300_000


def test_the_command_table_lists_every_subcommand():
    table = README.split("## Command line")[1].split("\n## ")[0]
    listed = set(re.findall(r"`needle-gym ([a-z0-9-]+)", table)) | set(re.findall(r", `([a-z0-9-]+)`", table))
    assert set(SUBCOMMANDS) | set(PASSTHROUGH) <= listed, set(SUBCOMMANDS) | set(PASSTHROUGH) - listed
