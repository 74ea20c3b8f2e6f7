"""Sizes a newcomer can read (issue 24): no module over 400 lines; no function over 60 lines of code (its
docstring not counted) except the two written-out kernels that measured speed targets need:

* ``needle_gym.filters.jacobi.jacobi_eigh`` — the batched cyclic Jacobi eigen-solver of the SVD square root
  (``needle-gym bench``, filters: 10 000 ASVD-UKFs at most 1/50 of FilterPy's time per filter-step);
* ``needle_gym.estimation.model.needle_models`` — the needle model's ``fx``/``hx`` written out per state
  component (filters: one ASVD-UKF at least 2x faster than FilterPy)."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = ("needle_gym", "filters", "controllers")
KERNELS = {("filters/jacobi.py", "jacobi_eigh"), ("needle_gym/estimation/model.py", "needle_models")}


def sources():
    return sorted(p for folder in FOLDERS for p in (ROOT / folder).rglob("*.py"))


def code_lines(node) -> int:
    n = node.end_lineno - node.lineno + 1
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        n -= first.end_lineno - first.lineno + 1
    return n


def test_no_module_is_over_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in sources() if (n := len(p.read_text().splitlines())) > 400}
    assert not long, long


def test_no_function_is_over_60_lines_but_the_named_kernels():
    long, seen = [], set()
    for p in sources():
        rel = str(p.relative_to(ROOT))
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and code_lines(node) > 60:
                if (rel, node.name) in KERNELS:
                    seen.add((rel, node.name))
                else:
                    long.append(f"{rel}:{node.lineno} {node.name} ({code_lines(node)} lines)")
    assert not long, long
    assert seen == KERNELS  # the exemptions name real, still long kernels
