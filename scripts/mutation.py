"""Mutation testing: does the suite catch a small change to the code it guards? (``make mutation``)

Every mutation site of these kinds is tried, one at a time:

* a comparison flipped (``<`` / ``<=`` / ``>`` / ``>=`` to its neighbour, ``==`` / ``!=``, ``is`` / ``is not``);
* an arithmetic operator swapped (``+`` / ``-``, ``*`` / ``/``, ``**`` to ``*``);
* a boolean operator swapped (``and`` / ``or``), a ``not`` dropped;
* a numeric constant changed (``0`` to ``1``, any other ``c`` to ``2 c``);
* a statement deleted (an assignment, an expression statement, a ``raise``: replaced by ``pass``).

Docstrings and ``__all__`` are not mutated. Two phases:

``map``
    runs the suite once (Ray tests deselected) under coverage.py, one coverage context per test, and writes which
    tests execute each line and how long each test takes (``results/mutation/coverage.json``).
``run PATH ...``
    for each mutant of each module under the paths: the tests that execute its lines, fastest first (at most
    ``--max-tests`` of them), run with
    ``pytest -x`` in a process forked from one that has already imported the third-party libraries, with the
    mutated module served from memory by an import hook (the tree on disk is never changed, so runs can go in
    parallel, ``--jobs``). A mutant is *killed* if a test fails or the time limit is hit, *survived* if they pass,
    *uncovered* (a survivor) if no test in this process executes its lines. Results append to
    ``<out>/<module>.jsonl`` as they come, so an interrupted run resumes where it stopped.
``report``
    the table per package: mutants, killed, named equivalent (``scripts/mutation_equivalent.json``, matched on the
    module, the kind and the source line, with the reason) and the share of the others killed; every survivor that
    is neither killed nor named is listed with its line.

Own code rather than mutmut or cosmic-ray: both copy or rewrite the tree and drive the test command themselves;
this serves the mutant from memory to a forked pytest, and picks each mutant's tests from the coverage map.
A limit: code executed only in a subprocess (the CLI tests, Ray workers) is not seen by the map, and a subprocess
does not import the mutant, so its mutants show as uncovered. A line the map has no entry for at all (inside a
multi-line statement, e.g. a row of a constant table, for which Python reports no line event) takes the tests of
the statement around it.

    python scripts/mutation.py map
    python scripts/mutation.py run filters controllers needle_gym/studies --jobs 2 [--fraction 0.3 --seed 0]
    python scripts/mutation.py report --page docs/results/mutation.md
"""

from __future__ import annotations

import argparse
import ast
import copy
import functools
import json
import os
import random
import signal
import sys
import time

_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
        ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult}
_BOOL = {ast.And: ast.Or, ast.Or: ast.And}
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EQUIVALENT = os.path.join(ROOT, "scripts", "mutation_equivalent.json")
PACKAGES = ("filters", "controllers", "needle_gym/studies")
IMPORT_TIME = "<import>"  # the coverage context of lines run while modules are imported, before any test
IMPORT_TIME_TESTS = 200
PRELOAD = ("numpy", "scipy.linalg", "scipy.stats", "scipy.optimize", "control", "gymnasium", "torch",
           "stable_baselines3", "hypothesis", "pytest", "yaml", "matplotlib")


def _docstrings(tree) -> set[int]:
    ids = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(
                    first.value.value, str):
                ids.add(id(first))
                ids.add(id(first.value))
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            for sub in ast.walk(node):
                ids.add(id(sub))
    return ids


def sites(tree) -> list[tuple[str, int, int, tuple[int, int]]]:
    """``(kind, first line, last line, key)`` for every mutation site, in source order; ``key`` finds the node
    again in a copy."""
    skip = _docstrings(tree)
    out = []
    for i, node in enumerate(ast.walk(tree)):
        if id(node) in skip:
            continue
        a, b = getattr(node, "lineno", 0), getattr(node, "end_lineno", 0) or getattr(node, "lineno", 0)
        if isinstance(node, ast.Compare):
            out += [("compare", a, b, (i, j)) for j, op in enumerate(node.ops) if type(op) in _CMP]
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN:
            out.append(("binop", a, b, (i, 0)))
        elif isinstance(node, ast.BoolOp):
            out.append(("boolop", a, b, (i, 0)))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            out.append(("not", a, b, (i, 0)))
        elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
                node.value, bool):
            out.append(("constant", a, b, (i, 0)))
        elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr, ast.Raise)):
            out.append(("delete", a, b, (i, 0)))
    return out


def mutate(tree, key) -> ast.Module:
    """A copy of ``tree`` with the site ``key`` mutated."""
    t = copy.deepcopy(tree)
    i, j = key
    node = list(ast.walk(t))[i]
    if isinstance(node, ast.Compare):
        node.ops[j] = _CMP[type(node.ops[j])]()
    elif isinstance(node, ast.BinOp):
        node.op = _BIN[type(node.op)]()
    elif isinstance(node, ast.BoolOp):
        node.op = _BOOL[type(node.op)]()
    elif isinstance(node, ast.UnaryOp):
        _replace(t, node, node.operand)
    elif isinstance(node, ast.Constant):
        node.value = 1 if node.value == 0 else node.value * 2
    else:
        _replace(t, node, ast.Pass())
    return ast.fix_missing_locations(t)


def _replace(tree, old, new) -> None:
    for parent in ast.walk(tree):
        for field, value in ast.iter_fields(parent):
            if value is old:
                setattr(parent, field, new)
                return
            if isinstance(value, list) and any(v is old for v in value):
                value[[k for k, v in enumerate(value) if v is old][0]] = new
                return


@functools.cache
def _package_dirs() -> dict[str, str]:
    """``[tool.setuptools.package-dir]`` of pyproject.toml (read once)."""
    import tomllib

    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        return tomllib.load(f).get("tool", {}).get("setuptools", {}).get("package-dir", {})


def module_name(path: str) -> str:
    """The import name of a source file, through ``[tool.setuptools.package-dir]`` of pyproject.toml if any."""
    dirs = _package_dirs()
    rel = os.path.relpath(os.path.abspath(path), ROOT).removesuffix(".py").replace(os.sep, "/")
    for name, folder in sorted(dirs.items(), key=lambda kv: -len(kv[1])):
        if folder and (rel == folder or rel.startswith(folder + "/")):
            rel = name.replace(".", "/") + rel[len(folder):]
            break
    return rel.removesuffix("/__init__").replace("/", ".")


def modules_under(paths) -> list[str]:
    out = []
    for p in paths:
        if p.endswith(".py"):
            out.append(p)
            continue
        for d, _, files in sorted(os.walk(p)):
            out += sorted(os.path.join(d, f) for f in files if f.endswith(".py"))
    return [os.path.relpath(os.path.abspath(m), ROOT) for m in out]


# --- phase 1: which tests execute which lines -------------------------------------------------------------------
def coverage_map(out: str, pytest_args: list[str]) -> int:
    import coverage
    import pytest

    cov = coverage.Coverage(data_file=None, source=[os.path.join(ROOT, p) for p in PACKAGES], branch=False)
    durations: dict[str, float] = {}
    failed: set[str] = set()

    class Contexts:
        @pytest.hookimpl(hookwrapper=True)
        def pytest_runtest_protocol(self, item, nextitem):
            cov.switch_context(item.nodeid)
            t0 = time.perf_counter()
            yield
            durations[item.nodeid] = round(time.perf_counter() - t0, 4)

        def pytest_runtest_logreport(self, report):
            if report.failed:
                failed.add(report.nodeid)

    cov.start()
    pytest.main(["-q", "-p", "no:cacheprovider", "-m", "not ray", *pytest_args], plugins=[Contexts()])
    cov.stop()
    data = cov.get_data()
    lines = {}
    for f in data.measured_files():
        rel = os.path.relpath(f, ROOT)
        by_line = data.contexts_by_lineno(f)
        lines[rel] = {str(n): sorted(c if c else IMPORT_TIME for c in ctx if c not in failed)
                      for n, ctx in by_line.items()}
    _write_json(out, dict(durations=durations, lines=lines, failed=sorted(failed)))
    print(f"coverage map of {len(durations)} tests over {len(lines)} files: {out}")
    if failed:  # a test that fails unmutated would "kill" every mutant: left out of the map, and said
        print(f"left out of the map, failing without a mutant: {sorted(failed)}", file=sys.stderr)
    return 0


# --- phase 2: run the mutants -----------------------------------------------------------------------------------
class _Served:
    """A meta-path hook that serves one module's (mutated) source from memory."""

    def __init__(self, name: str, path: str, source: str):
        self.name, self.path, self.source = name, path, source

    def find_spec(self, fullname, path=None, target=None):
        import importlib.util

        if fullname != self.name:
            return None
        pkg = [os.path.dirname(self.path)] if self.path.endswith("__init__.py") else None
        return importlib.util.spec_from_file_location(fullname, self.path, loader=self,
                                                      submodule_search_locations=pkg)

    def create_module(self, spec):
        return None

    def exec_module(self, module):
        exec(compile(self.source, self.path, "exec"), module.__dict__)


def _child(name: str, path: str, source: str, tests: list[str]) -> None:
    os.setpgid(0, 0)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    os.dup2(devnull, 2)
    code = 3
    try:
        import pytest

        sys.meta_path.insert(0, _Served(name, path, source))
        code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", "-W", "ignore", *tests]))
    finally:
        os._exit(code)


def tests_added_since(rev: str) -> set[str]:
    """The test files added since git revision ``rev`` in the tree being measured: committed since, or not yet
    committed (untracked); renames are not additions."""
    import subprocess

    git = functools.partial(subprocess.run, capture_output=True, text=True, cwd=ROOT, check=True)
    out = git(["git", "diff", "--diff-filter=A", "-M", "--name-only", rev, "--", "tests"]).stdout
    out += " " + git(["git", "ls-files", "--others", "--exclude-standard", "--", "tests"]).stdout
    return {line for line in out.split() if line.endswith(".py")}


def _tests_for(cmap, module, a, b, first: set[str] = frozenset()) -> list[str]:
    """The tests that execute lines ``a..b`` of ``module``, fastest first. A line run only at import time (a
    module constant, a ``def`` line's defaults) is guarded by every test that executes the module: the fastest
    ``IMPORT_TIME_TESTS`` of them."""
    by_line = cmap["lines"].get(module, {})
    tests = set()
    for n in range(a, b + 1):
        tests.update(by_line.get(str(n), ()))
    fastest = lambda names: sorted(names, key=lambda t: (t.split("::")[0] not in first,  # noqa: E731
                                                         cmap["durations"].get(t, 0.0), t))
    if IMPORT_TIME in tests:
        tests.discard(IMPORT_TIME)
        every = cmap.setdefault("_every", {})  # every test of a module, computed once per module
        if module not in every:
            every[module] = set().union(*by_line.values()) - {IMPORT_TIME}
        tests.update(fastest(every[module] - tests)[:IMPORT_TIME_TESTS])
    return fastest(tests)


def _statement(tree, line: int) -> tuple[int, int]:
    """The first and last line of the innermost statement that spans ``line``. Python reports no line event for
    some lines inside a multi-line statement (the rows of a constant table, folded into one constant): a mutant
    there is run by the tests of that statement."""
    spans = [(n.lineno, n.end_lineno or n.lineno) for n in ast.walk(tree)
             if isinstance(n, ast.stmt) and n.lineno <= line <= (n.end_lineno or n.lineno)]
    return min(spans, key=lambda s: s[1] - s[0], default=(line, line))


def _mutants(module: str, fraction: float, seed: int):
    src = open(os.path.join(ROOT, module)).read()
    tree = ast.parse(src)
    every = sites(tree)
    chosen = list(range(len(every)))
    if fraction < 1.0 and every:
        chosen = sorted(random.Random(f"{seed}:{module}").sample(chosen, max(1, round(fraction * len(every)))))
    lines = src.splitlines()
    for k in chosen:
        kind, a, b, key = every[k]
        yield dict(module=module, site=k, kind=kind, line=a, source=lines[a - 1].strip() if a else ""), \
            (a, b, key, tree)


def run(paths, cmap_file: str, out_dir: str, jobs: int, fraction: float, seed: int, max_tests: int | None = None,
        rerun: str | None = None, prefer_since: str | None = None, log=print) -> None:
    """Run the mutants (see the module docstring); ``rerun``: an earlier run's folder, whose survivors are tried
    again on this tree (every site of the same module, kind and source line); ``prefer_since``: a git revision,
    the tests of files added since it go first in each mutant's selection (before the cap ``max_tests``)."""
    for lib in PRELOAD:  # imported once here, before any fork; none of the package's own modules is
        try:
            __import__(lib)
        except ImportError:
            pass
    with open(cmap_file) as f:
        cmap = json.load(f)
    first = tests_added_since(prefer_since) if prefer_since else frozenset()
    os.makedirs(out_dir, exist_ok=True)
    queue = []
    for module in modules_under(paths):
        name = module.replace("/", ".").removesuffix(".py") + ".jsonl"
        log_file = os.path.join(out_dir, name)
        done = set()
        if os.path.exists(log_file):
            with open(log_file) as f:
                done = {json.loads(line)["site"] for line in f if line.strip()}
        wanted = None if rerun is None else {(r["kind"], r["source"]) for r in _records(os.path.join(rerun, name))
                                             if r["status"] != "killed"}
        for rec, (a, b, key, tree) in _mutants(module, 1.0 if rerun else fraction, seed):
            if rec["site"] not in done and (wanted is None or (rec["kind"], rec["source"]) in wanted):
                queue.append((log_file, rec, a, b, key, tree))
    random.Random(seed).shuffle(queue)  # an interrupted run is then a uniform sample of every module's mutants
    log(f"{len(queue)} mutants to run, {jobs} at a time")
    running: dict[int, tuple] = {}
    n_done = 0
    while queue or running:
        while queue and len(running) < jobs:
            log_file, rec, a, b, key, tree = queue.pop(0)
            by_line = cmap["lines"].get(rec["module"], {})
            if not any(str(n) in by_line for n in range(a, b + 1)):  # lines the map never saw (see _statement)
                a, b = _statement(tree, a)
            tests = _tests_for(cmap, rec["module"], a, b, first)[:max_tests]
            if not tests:
                _append(log_file, dict(rec, status="uncovered", seconds=0.0, tests=0))
                n_done += 1
                continue
            source = ast.unparse(mutate(tree, key))
            budget = 30.0 + 4.0 * sum(cmap["durations"].get(t, 1.0) for t in tests)
            pid = os.fork()
            if pid == 0:
                _child(module_name(rec["module"]), os.path.join(ROOT, rec["module"]), source, tests)
            running[pid] = (log_file, rec, time.perf_counter(), budget, len(tests))
        finished = []
        for pid, (log_file, rec, t0, budget, n_tests) in running.items():
            got, status = os.waitpid(pid, os.WNOHANG)
            elapsed = time.perf_counter() - t0
            if got == 0 and elapsed < budget:
                continue
            if got == 0:
                os.killpg(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                result = "killed"  # a hang is caught by the suite's time limits
            else:
                code = os.waitstatus_to_exitcode(status)
                result = "survived" if code == 0 else "killed"
            _append(log_file, dict(rec, status=result, seconds=round(elapsed, 2), tests=n_tests))
            finished.append(pid)
            n_done += 1
            log(f"  [{n_done}] {rec['module']}:{rec['line']} {rec['kind']}: {result} ({elapsed:.1f} s)")
        for pid in finished:
            del running[pid]
        if running:
            time.sleep(0.02)


def _records(path: str) -> list[dict]:
    """The records of a run's ``.jsonl``, the last one per site (an empty list without the file)."""
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return list({r["site"]: r for r in map(json.loads, filter(str.strip, f))}.values())


def _append(path: str, rec: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(rec) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _write_json(path: str, obj) -> None:
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f)
    os.replace(tmp, path)


# --- phase 3: the report ----------------------------------------------------------------------------------------
def _equivalents() -> dict[tuple[str, str, str], str]:
    with open(EQUIVALENT) as f:
        rows = json.load(f)["equivalent"]
    return {(r["module"], r["kind"], r["source"]): r["reason"] for r in rows}


def report(out_dir: str, page: str | None, rerun: str | None = None, about: str | None = None) -> int:
    """The table per package; with ``rerun`` (a later run of the survivors on a newer tree) a survivor counts as
    killed when every mutant of its module, kind and source line there was killed."""
    import glob

    eq = _equivalents()
    rows, open_rows, later = {}, [], 0
    for log_file in sorted(glob.glob(os.path.join(out_dir, "*.jsonl"))):
        again: dict = {}
        for r in _records(os.path.join(rerun, os.path.basename(log_file))) if rerun else []:
            again.setdefault((r["kind"], r["source"]), []).append(r["status"] == "killed")
        for r in _records(log_file):
            if r["status"] != "killed" and all(again.get((r["kind"], r["source"]), [False])):
                r = dict(r, status="killed")
                later += 1
            pkg = next((p for p in sorted(PACKAGES, key=len, reverse=True) if r["module"].startswith(p + "/")),
                       os.path.dirname(r["module"]))
            c = rows.setdefault(pkg, dict(mutants=0, killed=0, equivalent=0, survived=0))
            c["mutants"] += 1
            if r["status"] == "killed":
                c["killed"] += 1
            elif (r["module"], r["kind"], r["source"]) in eq:
                c["equivalent"] += 1
            else:
                c["survived"] += 1
                open_rows.append(r)
    lines = ["| package | sites | mutants run | killed | equivalent (named) | survived | killed of the "
             "non-equivalent |", "|---|---|---|---|---|---|---|"]
    ok = True
    for pkg, c in sorted(rows.items()):
        n_sites = sum(len(sites(ast.parse(open(os.path.join(ROOT, m)).read()))) for m in modules_under([pkg]))
        share = c["killed"] / max(1, c["mutants"] - c["equivalent"])
        ok &= share >= 0.95
        lines.append(f"| `{pkg}` | {n_sites} | {c['mutants']} | {c['killed']} | {c['equivalent']} | "
                     f"{c['survived']} | {100 * share:.1f} % |")
    lines += ["", f"Survivors neither killed nor named equivalent: {len(open_rows)}."]
    if rerun:
        lines.append(f"Killed when tried again on the newer tree ({rerun}: its tests, with those added since): "
                     f"{later}, counted as killed above.")
    lines.append("")
    if open_rows:
        lines += ["| module | line | kind | status | source |", "|---|---|---|---|---|"]
        lines += [f"| `{r['module']}` | {r['line']} | {r['kind']} | {r['status']} | `{r['source'][:90]}` |"
                  for r in sorted(open_rows, key=lambda r: (r["module"], r["line"], r["kind"]))]
    text = "\n".join(lines) + "\n"
    print(text)
    if page:
        from needle_gym.studies.store import provenance

        head = ["# Mutation testing (`scripts/mutation.py`)", "", provenance(), "",
                "Written by `python scripts/mutation.py report`. Equivalent mutants, each with its reason: "
                "`scripts/mutation_equivalent.json`.", ""] + ([about, ""] if about else [])
        tmp = f"{page}.tmp{os.getpid()}"
        with open(tmp, "w") as f:
            f.write("\n".join(head) + "\n" + text)
        os.replace(tmp, page)
    return 0 if ok else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="phase", required=True)
    m = sub.add_parser("map", help="which tests execute which lines")
    m.add_argument("--out", default="results/mutation/coverage.json")
    m.add_argument("pytest_args", nargs="*")
    r = sub.add_parser("run", help="run the mutants of the modules under PATHs")
    r.add_argument("paths", nargs="*", default=list(PACKAGES))
    r.add_argument("--map", default="results/mutation/coverage.json")
    r.add_argument("--out", default="results/mutation")
    r.add_argument("--jobs", type=int, default=1)
    r.add_argument("--fraction", type=float, default=1.0, help="a random share of each module's mutants")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--rerun", default=None, help="try the survivors of this earlier run's folder again")
    r.add_argument("--prefer-since", default=None, metavar="REV",
                   help="the tests of files added since git revision REV first in each selection")
    r.add_argument("--max-tests", type=int, default=None,
                   help="run at most the fastest N of a mutant's covering tests (a survivor then may be a miss)")
    p = sub.add_parser("report", help="the table per package")
    p.add_argument("--out", default="results/mutation")
    p.add_argument("--page", default=None, help="also write it as a results page")
    p.add_argument("--rerun", default=None, help="a later run of the survivors (run --rerun) to count in")
    p.add_argument("--about", default=None, help="a paragraph on the runs (sample, limits) for the page")
    a = ap.parse_args(argv)
    if a.phase == "map":
        return coverage_map(a.out, a.pytest_args)
    if a.phase == "report":
        return report(a.out, a.page, a.rerun, a.about)
    if not 1 <= a.jobs <= 64:
        ap.error(f"--jobs must be an integer in [1, 64], got {a.jobs}")
    if not 0.0 < a.fraction <= 1.0:
        ap.error(f"--fraction must be in (0, 1], got {a.fraction}")
    for path in a.paths:
        if not os.path.exists(path):
            ap.error(f"path {path!r} does not exist (give .py files or folders)")
    if a.max_tests is not None and a.max_tests < 1:
        ap.error(f"--max-tests must be an integer >= 1, got {a.max_tests}")
    run(a.paths, a.map, a.out, a.jobs, a.fraction, a.seed, a.max_tests, a.rerun, a.prefer_since)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
