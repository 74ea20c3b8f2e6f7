"""Count the checks of the test suite at git revisions, and list those of the first revision that the last one no
longer has (a refactor's "every assertion kept"): ``assert`` statements, ``pytest.raises`` / ``pytest.warns`` and
``np.testing`` calls, read with ``ast``. Text is compared after dropping the ``needle_gym.`` prefix, so a check
that only follows a module move is not listed.

    python scripts/count_test_checks.py f185509 HEAD
"""

import argparse
import ast
import subprocess
from collections import Counter


def checks(rev: str) -> tuple[Counter, int]:
    files = subprocess.run(["git", "ls-tree", "-r", "--name-only", rev, "tests"], capture_output=True, text=True,
                           check=True).stdout.split()
    found, tests = Counter(), 0
    for f in (f for f in files if f.endswith(".py")):
        src = subprocess.run(["git", "show", f"{rev}:{f}"], capture_output=True, text=True, check=True).stdout
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, ast.FunctionDef) and node.name.startswith("test_"):
                tests += 1
            call = isinstance(node, ast.Call) and ast.unparse(node.func)
            if isinstance(node, ast.Assert) or (call and (call.endswith(("raises", "warns"))
                                                          or call.startswith("np.testing."))):
                found[ast.unparse(node).replace("needle_gym.", "")] += 1
    return found, tests


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("revisions", nargs="+", help="git revisions, oldest first")
    a = ap.parse_args(argv)
    counts = [checks(r) for r in a.revisions]
    for rev, (c, tests) in zip(a.revisions, counts):
        print(f"{rev}: {sum(c.values())} checks in {tests} test functions")
    gone = counts[0][0] - counts[-1][0]
    print(f"checks of {a.revisions[0]} not in {a.revisions[-1]} (same text): {sum(gone.values())}")
    for text, k in sorted(gone.items()):
        print(f"  {k} x {text[:200]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
