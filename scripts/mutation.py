"""Mutation testing: does the suite catch a small change to the code it guards? (``make mutation``)

For each target module, every mutation site of these kinds is tried, one at a time:

* a comparison flipped (``<`` / ``<=`` / ``>`` / ``>=`` to its neighbour, ``==`` / ``!=``, ``is`` / ``is not``);
* an arithmetic operator swapped (``+`` / ``-``, ``*`` / ``/``, ``**`` to ``*``);
* a boolean operator swapped (``and`` / ``or``), a ``not`` dropped;
* a numeric constant changed (``0`` to ``1``, any other ``c`` to ``2 c``);
* a statement deleted (an assignment, an expression statement, a ``raise``: replaced by ``pass``).

The mutated source replaces the module on disk (restored afterwards, whatever happens), the given tests run
(``pytest -x -q``, a time limit per mutant), and the mutant is *killed* if they fail, *survived* if they pass.
Docstrings and ``__all__`` are not mutated. The report (``results/mutation/<module>.md`` and ``.json``) lists every
survivor with its line, so each can be given a test or named equivalent (with the reason) in
``scripts/mutation_equivalent.json``. Own code rather than mutmut or cosmic-ray: both rewrite the tree in place or
need their own configuration of the test command per module; this is 200 lines and runs a chosen test subset.

    python scripts/mutation.py controllers/bounded_fl.py --tests tests/test_controllers_bounded_fl.py [--limit 60]
"""

from __future__ import annotations

import argparse
import ast
import copy
import json
import os
import shutil
import subprocess
import sys
import time

_CMP = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq, ast.NotEq: ast.Eq,
        ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BIN = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult, ast.Pow: ast.Mult}
_BOOL = {ast.And: ast.Or, ast.Or: ast.And}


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


def sites(tree) -> list[tuple[str, int, object]]:
    """``(kind, line, key)`` for every mutation site, in source order; ``key`` finds the node again in a copy."""
    skip = _docstrings(tree)
    out = []
    for i, node in enumerate(ast.walk(tree)):
        if id(node) in skip:
            continue
        line = getattr(node, "lineno", 0)
        if isinstance(node, ast.Compare):
            out += [("compare", line, (i, j)) for j, op in enumerate(node.ops) if type(op) in _CMP]
        elif isinstance(node, ast.BinOp) and type(node.op) in _BIN:
            out.append(("binop", line, (i, 0)))
        elif isinstance(node, ast.BoolOp):
            out.append(("boolop", line, (i, 0)))
        elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
            out.append(("not", line, (i, 0)))
        elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(
                node.value, bool):
            out.append(("constant", line, (i, 0)))
        elif isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Expr, ast.Raise, ast.Return)) \
                and not isinstance(node, ast.Return):
            out.append(("delete", line, (i, 0)))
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


def run(module: str, tests: list[str], limit: int | None, timeout: float, out_dir: str, log=print) -> dict:
    src = open(module).read()
    tree = ast.parse(src)
    all_sites = sites(tree)
    chosen = all_sites if limit is None or limit >= len(all_sites) else all_sites[:: max(1, len(all_sites) // limit)][
        :limit]
    backup = module + ".mutation-backup"
    shutil.copy(module, backup)
    results = []
    try:
        for k, (kind, line, key) in enumerate(chosen):
            mutated = ast.unparse(mutate(tree, key))
            with open(module, "w") as f:
                f.write(mutated)
            t0 = time.perf_counter()
            try:
                r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                                   capture_output=True, text=True, timeout=timeout)
                status = "survived" if r.returncode == 0 else "killed"
            except subprocess.TimeoutExpired:
                status = "killed"  # a hang is caught (the suite's own time limits)
            results.append(dict(kind=kind, line=line, status=status, seconds=round(time.perf_counter() - t0, 1),
                                source=src.splitlines()[line - 1].strip() if line else ""))
            log(f"  [{k + 1}/{len(chosen)}] {kind:8s} line {line:4d}: {status}")
    finally:
        shutil.move(backup, module)
    killed = sum(r["status"] == "killed" for r in results)
    report = dict(module=module, tests=tests, sites=len(all_sites), mutants=len(results), killed=killed,
                  survived=[r for r in results if r["status"] == "survived"], results=results)
    os.makedirs(out_dir, exist_ok=True)
    name = module.replace("/", ".").removesuffix(".py")
    with open(os.path.join(out_dir, name + ".json"), "w") as f:
        json.dump(report, f, indent=1)
    lines = [f"# Mutation run: {module}", "", f"Tests: {' '.join(tests)}. {len(results)} mutants of {len(all_sites)} "
             f"sites; killed {killed}, survived {len(results) - killed}.", "", "| kind | line | source |",
             "|---|---|---|"]
    lines += [f"| {r['kind']} | {r['line']} | `{r['source']}` |" for r in report["survived"]]
    with open(os.path.join(out_dir, name + ".md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("module", help="the module to mutate (a .py path)")
    ap.add_argument("--tests", nargs="+", required=True, help="the test files that guard it")
    ap.add_argument("--limit", type=int, default=None, help="at most this many mutants (spread over the file)")
    ap.add_argument("--timeout", type=float, default=300.0, help="s per mutant's test run")
    ap.add_argument("--out", default="results/mutation")
    a = ap.parse_args(argv)
    if not a.module.endswith(".py") or not os.path.exists(a.module):
        ap.error(f"module must be an existing .py file, got {a.module!r}")
    r = run(a.module, a.tests, a.limit, a.timeout, a.out)
    print(f"{a.module}: {r['killed']} of {r['mutants']} mutants killed")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
