"""The layering of the three packages, read from the source (``ast``: every import, also those inside functions).

``filters`` imports neither ``needle_gym`` nor ``controllers``; ``controllers`` never imports ``needle_gym``;
``needle_gym`` may import both. So the package-level import graph has no cycle.
"""

import ast
import pathlib
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("filters", "controllers", "needle_gym")
#: what each package must never import (directly, lazily inside a function, or under TYPE_CHECKING)
FORBIDDEN = {"filters": {"needle_gym", "controllers"}, "controllers": {"needle_gym"}, "needle_gym": set()}


def _module_name(path: pathlib.Path) -> tuple[str, bool]:
    """Dotted name of the module at ``path`` and whether it is a package ``__init__``."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    is_package = parts[-1] == "__init__"
    if is_package:
        parts = parts[:-1]
    return ".".join(parts), is_package


def imported_modules(path: pathlib.Path) -> set[str]:
    """Absolute names of every module that ``path`` imports (relative imports resolved)."""
    name, is_package = _module_name(path)
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # `from pkg import submodule`
    return found


def package_imports() -> dict[str, dict[str, set[str]]]:
    """``{package: {module file: set of imported top-level names}}`` for the three packages."""
    out = {}
    for pkg in PACKAGES:
        files = sorted((ROOT / pkg).rglob("*.py"))
        assert files, f"no source files under {pkg}/"
        out[pkg] = {str(f.relative_to(ROOT)): {m.split(".")[0] for m in imported_modules(f)} for f in files}
    return out


def test_the_walker_sees_lazy_and_relative_imports(tmp_path, monkeypatch):
    src = tmp_path / "pkg" / "sub"
    src.mkdir(parents=True)
    (src / "mod.py").write_text(
        "from . import sibling\nfrom ..other import thing\n\ndef f():\n    import needle_gym.env\n"
        "    from controllers.needle import to_z\n"
    )
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    found = imported_modules(src / "mod.py")
    assert {"pkg.sub", "pkg.sub.sibling", "pkg.other", "needle_gym.env", "controllers.needle"} <= found


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_imports_only_what_its_layer_allows(pkg):
    bad = {f: sorted(names & FORBIDDEN[pkg]) for f, names in package_imports()[pkg].items() if names & FORBIDDEN[pkg]}
    assert not bad, f"{pkg} must not import {sorted(FORBIDDEN[pkg])}; found: {bad}"


def test_no_package_level_import_cycle():
    graph = {pkg: set().union(*mods.values()) & set(PACKAGES) - {pkg} for pkg, mods in package_imports().items()}
    assert "controllers" in graph["needle_gym"] and "filters" in graph["needle_gym"]  # the walk sees imports

    def reaches(a, b, seen=()):
        return b in graph[a] or any(reaches(c, b, seen + (a,)) for c in graph[a] if c not in seen)

    cycles = [(a, b) for a in PACKAGES for b in graph[a] if reaches(b, a)]
    assert not cycles, f"package-level import cycles: {cycles} (graph {graph})"
