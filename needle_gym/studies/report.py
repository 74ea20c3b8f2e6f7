"""``needle-gym report``: the results pages (``docs/results/``), the README's figures (``docs/figures/``) and the
README's headline findings, all from what the studies wrote in ``results/``; nothing is typed in.

Each page is the study's own Markdown, headed by the provenance line of the run that wrote it (its ``run.json``,
:func:`needle_gym.studies.store.write_run_record`, or the page's own first line where the study writes one). A
page whose results are not in ``results/`` is left as it is (so one study re-run rewrites one page). The figures are
byte copies of the demo's PNGs. :func:`headlines` reads the five headline numbers back from the pages, and
``report`` writes them into the README between :data:`START` and :data:`END` (``tests/test_readme.py`` checks that
the README's block is what the committed pages give).
"""

from __future__ import annotations

import filecmp
import json
import os
import re
import shutil

from needle_gym.stack import RECORD
from needle_gym.studies.store import PROVENANCE_RE, atomic_write

__all__ = ["PAGES", "FIGURES", "DOC_FIGURES", "START", "END", "BENCH_HEAD", "write_report", "headlines", "read_tables",
           "readme_block", "bench_line"]

#: page -> (title, the study's files under results/, the folder of its run.json, the command that writes them)
PAGES = {
    "paper.md": ("The paper's tables", ["paper/table1.md", "paper/table2.md", "paper/table3.md", "paper/table4.md",
                                        "paper/sensitivity.md"], "paper", "needle-gym reproduce"),
    "closed_loop.md": ("The closed-loop study", ["closed_loop/closed_loop.md"], "closed_loop",
                       "needle-gym closed-loop"),
    "baselines.md": ("The model-based baselines and the policies", ["baselines/baselines.md"], None,
                     "needle-gym baselines"),
    "stack.md": ("The recommended stack on every condition", ["stack/stack.md"], None, "needle-gym stack"),
    # the packaged record of the stack's gains (an absolute path: not under results/)
    "recommended_gains.md": ("The recommended stack's gains", [os.path.splitext(RECORD)[0] + ".md"], None,
                             "needle-gym tune-stack"),
    # the packaged record of the MPC's weights for IPOPT (an absolute path, as above)
    "mpc_tuning.md": ("The MPC's weights for IPOPT", [os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                                   "mpc_tuning.md")], None,
                      "python -m needle_gym.studies.mpc_tuning"),
    "sweep_summary.md": (None, ["curvature_sweep/summary.md"], None, "needle-gym sweep-curvature"),
    "benchmarks.md": ("Speed", ["bench/bench.json"], None, "needle-gym bench --json results/bench/bench.json"),
    "target3d.md": ("The 3-D targeting study", ["target3d/target3d.md"], None, "needle-gym target3d"),
    "target3d_floor.md": (None, ["target3d/floor.md"], None, "python -m needle_gym.studies.target3d_floor"),
    "rl3d.md": (None, ["rl3d/table.md"], None, "python -m needle_gym.rl.report3d table"),
    "rl_curvature.md": (None, ["rl/table2d.md"], None, "python -m needle_gym.rl.table2d"),
}
#: the README's figures (docs/figures/NAME) -> the demo's file under results/
FIGURES = {
    "states.png": "paper/fig6_asvd-ukf_states.png",
    "tracking.png": "closed_loop/tracking_vs_depth_paper-table3.png",
    "path.png": "closed_loop/needle_path_3d.png",
}
#: the docs' other figures (docs/figures/NAME) -> the study's file under results/
DOC_FIGURES = {
    "target3d_paths.png": "target3d/target3d_paths.png",
    "target3d_mismatch.png": "target3d/target3d_mismatch.png",
}
START, END = "<!-- headlines: written by needle-gym report -->", "<!-- end of headlines -->"


#: the head of the benchmark table (``needle-gym bench`` prints it, the benchmarks page shows it)
BENCH_HEAD = ("| section | figure | value | unit | ratio | target | met |", "|---|---|---:|---|---:|---|---|")


def bench_line(row: dict) -> str:
    """One row of ``needle-gym bench`` (``section``, ``name``, ``value``, ``unit``; ``ratio``, ``target``, ``ok`` if
    it has them) as a line of the benchmark table."""
    ratio = f"{row['ratio']:.3g}" if "ratio" in row else ""
    met = {True: "yes", False: "NO"}.get(row.get("ok"), "-")
    return (f"| {row['section']} | {row['name']} | {row['value']:,.4g} | {row['unit']} | {ratio} | "
            f"{row.get('target', '-')} | {met} |")


def _read_provenance(path: str) -> dict:
    """The JSON record at ``path`` (a study's run.json, the bench's rows), which must name its provenance."""
    with open(path) as f:
        data = json.load(f)
    if not data.get("provenance"):
        raise ValueError(f"{path} has no provenance (written before 0.4.0): run what wrote it again (a study "
                         "resumes)")
    return data


def _bench_page(path: str, command: str) -> str:
    data = _read_provenance(path)
    lines = [data["provenance"], "", f"Written by `{command}`; medians of {data.get('repeats', 'several')} runs.", "",
             *BENCH_HEAD, *(bench_line(r) for r in data["rows"])]
    return "\n".join(lines) + "\n"


def _under_title(body: str) -> str:
    """The study's headings moved so that its highest is a second level (``##``), under the page's title."""
    levels = [len(m.group(1)) for m in re.finditer(r"^(#+) ", body, re.M)]
    if not levels:
        return body
    shift = min(levels) - 2
    return re.sub(r"^(#+) ", lambda m: "#" * max(len(m.group(1)) - shift, 2) + " ", body, flags=re.M)


def _page(results: str, title, sources, run_dir, command) -> str | None:
    paths = [os.path.join(results, s) for s in sources]
    if not all(os.path.exists(p) for p in paths):
        return None
    if paths[0].endswith(".json"):
        return f"# {title}\n\n" + _bench_page(paths[0], command)
    body = "\n\n".join(open(p).read().strip() for p in paths) + "\n"
    if title:
        body = _under_title(body)
    if run_dir is None:  # the study's file names its provenance and command itself
        return (f"# {title}\n\n" if title else "") + body
    prov = _read_provenance(os.path.join(results, run_dir, "run.json"))["provenance"]
    return f"# {title}\n\n{prov}\n\nWritten by `{command}`.\n\n" + body


def write_report(results: str = "results", docs: str = "docs", readme: str | None = "README.md") -> list[str]:
    """Write every page whose results exist, copy the figures that exist, and rewrite the README's headline
    block from the pages; returns the files written. ``ValueError`` names a results folder without provenance."""
    for name in (results, docs):
        if not os.path.isdir(name):
            raise ValueError(f"no folder {name!r} (results: what the studies wrote; docs: the documentation)")
    written = []
    pages = {name: _page(results, *spec) for name, spec in PAGES.items()}  # every page built before one is written
    for name, text in pages.items():
        if text is not None and not _same_numbers(os.path.join(docs, "results", name), text):
            atomic_write(os.path.join(docs, "results", name), text)
            written.append(os.path.join(docs, "results", name))
    for name, src in {**FIGURES, **DOC_FIGURES}.items():
        src = os.path.join(results, src)
        dst = os.path.join(docs, "figures", name)
        if os.path.exists(src) and not (os.path.exists(dst) and filecmp.cmp(src, dst, shallow=False)):
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            shutil.copyfile(src, dst)
            written.append(dst)
    if readme is not None:
        with open(readme) as f:
            text = f.read()
        new = readme_block(text, headlines(os.path.join(docs, "results")))
        if new != text:
            atomic_write(readme, new)
            written.append(readme)
    return written


def _same_numbers(path: str, text: str) -> bool:
    """Whether the page at ``path`` says what ``text`` says but for its provenance line (then it stays: a re-run of
    the same numbers, or an older copy of them, is no news)."""
    if not os.path.exists(path):
        return False
    with open(path) as f:
        old = f.read()
    return PROVENANCE_RE.sub("", old) == PROVENANCE_RE.sub("", text)


def read_tables(text: str) -> dict[str, list[dict]]:
    """The Markdown tables of a page by the heading above each (``""`` before any heading): rows as
    ``{column: cell}``."""
    tables, heading, rows, cols = {}, "", None, None
    for line in text.splitlines() + [""]:
        if line.startswith("#"):
            heading = line.lstrip("#").strip()
        if line.startswith("|") and rows is None:
            cols, rows = [c.strip() for c in line.strip().strip("|").split(" | ")], []
        elif line.startswith("|---") or line.startswith("|:"):
            continue
        elif line.startswith("|"):
            rows.append(dict(zip(cols, (c.strip() for c in line.strip().strip("|").split(" | ")))))
        elif rows is not None:
            tables.setdefault(heading, rows)
            rows = None
    return tables


def _runs(text: str, pattern: str) -> int:
    """The number of runs a page's ``text`` states (``pattern``: a regex whose group is the number)."""
    m = re.search(pattern, text)
    if m is None:
        raise ValueError(f"no {pattern!r} in the page")
    return int(m.group(1))


def _table(text: str, heading: str) -> list[dict]:
    for h, rows in read_tables(text).items():
        if h.startswith(heading):
            return rows
    raise ValueError(f"no table under a heading starting {heading!r}")


def _row(rows: list[dict], first: str, value: str) -> dict:
    for r in rows:
        if r[first] == value:
            return r
    raise ValueError(f"no row {value!r} in column {first!r}")


def headlines(pages: str = os.path.join("docs", "results")) -> list[str]:
    """The README's five findings, each read from its page in ``pages`` (each page read once)."""
    text = {}
    for name in ("paper.md", "stack.md", "closed_loop.md", "baselines.md", "benchmarks.md"):
        with open(os.path.join(pages, name)) as f:
            text[name] = f.read()
    t3 = _table(text["paper.md"], "Estimation errors of three filters (curvature ±5 %, noise ±5 %)")
    mean = {f: _row(t3, "", f)["mean abs (mm)"] for f in ("UKF", "AUKF", "ASVD-UKF")}
    n3 = _runs(text["paper.md"], r"Estimation errors of three filters.*\n\n(\d+) runs per row")
    n_stack = _runs(text["stack.md"], r"(\d+) test runs per cell")
    stack = _table(text["stack.md"], "The recommended stack beside")
    failed = sum(int(r["failed runs"]) for r in stack)
    targeted = [r for r in stack if r["final <= target"] != "-"]  # u_max = 0.01: reported, no target
    worst = max(float(r["stack: final abs e, last 10 s (mm)"]) for r in targeted)
    met = sum(r["final <= target"] == "yes" for r in targeted)
    loop = _table(text["closed_loop.md"], "outliers-dropouts")
    asvd, rec = (_row(loop, "row", r)["failure rate"] for r in ("asvd-ukf + FL", "recommended"))
    base = _table(text["baselines.md"], "")
    settings = sorted({r["setting"] for r in base})

    def best(setting, rl):
        return min(float(r["tracking RMSE (mm)"]) for r in base if r["setting"] == setting
                   and r["controller"].startswith("RL") == rl and r["controller"] != "recommended")

    with_rl = [s for s in settings if any(r["setting"] == s and r["controller"].startswith("RL") for r in base)]
    rl_wins = [s for s in with_rl if best(s, True) < best(s, False)]
    bench = _table(text["benchmarks.md"], "")
    vec = next(r for r in bench if r["figure"].startswith("native vector env, 1024 envs, obs_mode=estimate"))
    return [
        f"- **The paper's Table 3 order does not reproduce**: mean x error UKF {mean['UKF']} < AUKF {mean['AUKF']} < "
        f"ASVD-UKF {mean['ASVD-UKF']} mm over {n3:,} runs, the reverse of the paper's "
        "([the paper's tables](docs/results/paper.md), [why](REPRODUCTION.md)).",
        f"- **The recommended stack fails no run**: {failed} failed runs in {len(stack)} conditions of {n_stack:,} "
        f"test runs each; final error at most {worst:g} mm, within its target in {met} of the {len(targeted)} "
        "conditions that have one ([stack](docs/results/stack.md)).",
        f"- **The paper's adaptive factor is unsafe with outliers**: in the loop on outliers-dropouts, "
        f"ASVD-UKF + FL fails {float(asvd):.0%} of runs, the recommended stack {float(rec):.0%} "
        "([closed loop](docs/results/closed_loop.md)).",
        f"- **RL rarely beats tuned model-based control here**: a shipped policy (its training seed chosen on "
        f"selection seeds) beats the best tuned model-based baseline on {len(rl_wins)} of the {len(with_rl)} "
        "settings with a policy ([baselines](docs/results/baselines.md); every training seed: [RL](docs/rl.md)).",
        f"- **One batch for many needles**: 1,024 envs with their filters step at {float(vec['value']):,.0f} "
        f"{vec['unit']}, "
        f"{vec['ratio']}x Gymnasium's `SyncVectorEnv` of the same envs ([benchmarks](docs/results/benchmarks.md)).",
    ]


def readme_block(text: str, lines: list[str]) -> str:
    """``text`` with the lines between :data:`START` and :data:`END` replaced by ``lines``."""
    pattern = re.compile(re.escape(START) + r"\n.*?" + re.escape(END), re.S)
    if not pattern.search(text):
        raise ValueError(f"the README has no headline block ({START!r} ... {END!r})")
    return pattern.sub(lambda m: START + "\n" + "\n".join(lines) + "\n" + END, text)
