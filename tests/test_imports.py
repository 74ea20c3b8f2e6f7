"""The import graph of the package, read from the source (``ast``: every import, also those inside functions and
under ``TYPE_CHECKING``), against the layering of its subpackages.

Layers, lowest first; a module imports only its own subpackage and those its layer lists (:data:`ALLOWED`):

* ``needle_gym.filters`` and ``needle_gym.controllers``: nothing else of the package (the filters know nothing
  of needles, the controllers nothing of filters);
* ``needle_gym.plant``: the controllers' needle coordinates and bounds (their one home);
* ``needle_gym.estimation``: the plant, the filters, the controllers;
* ``needle_gym.envs``: the plant and the estimation; ``needle_gym.target3d`` (the 3-D task): also the envs;
* ``needle_gym.stack`` (the recommended stack) and ``needle_gym.seeds``: what they compose;
* ``needle_gym.studies``: everything below; ``needle_gym.rl``: also the studies; ``needle_gym.bench``: also rl;
  ``needle_gym.cli``: all.

Also: no module-level import cycle (lazy imports included), no private name imported from another module, and
no import of the repository folders' own names (``filters``, ``controllers``): they install as
``needle_gym.filters`` and ``needle_gym.controllers`` (pyproject.toml ``package-dir``).
"""

import ast
import pathlib
import re
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = {"needle_gym.filters", "needle_gym.controllers"}
PLANT = BASE | {"needle_gym.plant"}
ESTIMATION = PLANT | {"needle_gym.estimation"}
ENVS = ESTIMATION | {"needle_gym.envs"}
#: the 3-D task: the envs' layer (it reuses the plant's models, the filters, the 2-D env's input checks)
TASKS = ENVS | {"needle_gym.target3d"}
#: ``import needle_gym`` (the root: the registration and ``__version__``, no import of its own): from the studies up
STUDIES = TASKS | {"needle_gym", "needle_gym.seeds", "needle_gym.stack", "needle_gym.studies"}
#: subpackage (or top-level module) -> the subpackages its modules may import besides their own
ALLOWED = {
    "needle_gym.filters": set(),
    "needle_gym.controllers": set(),
    "needle_gym.plant": {"needle_gym.controllers"},
    "needle_gym.estimation": PLANT,
    "needle_gym.envs": ESTIMATION,
    "needle_gym.target3d": ENVS,
    "needle_gym.seeds": set(),
    "needle_gym.stack": ENVS,
    "needle_gym.studies": STUDIES,
    "needle_gym.rl": STUDIES | {"needle_gym.rl"},
    "needle_gym.bench": STUDIES | {"needle_gym.rl"},
    "needle_gym.cli": STUDIES | {"needle_gym.rl", "needle_gym.bench"},
    "needle_gym": set(),  # the root __init__: its public names are read lazily (PEP 562)
}


def package_dirs() -> dict[str, str]:
    """``{import name: folder}`` of pyproject.toml's ``[tool.setuptools.package-dir]``, plus the root package."""
    text = (ROOT / "pyproject.toml").read_text()
    table = re.search(r"^\[tool\.setuptools\.package-dir\]\n(.*?)(?=^\[)", text, re.M | re.S).group(1)
    dirs = dict(re.findall(r'^"([\w.]+)"\s*=\s*"([\w/]+)"', table, re.M))
    return {"needle_gym": "needle_gym", **dirs}


def module_files(root: pathlib.Path = ROOT) -> dict[str, tuple[pathlib.Path, bool]]:
    """``{module name: (file, is a package __init__)}`` of every module the wheel installs."""
    out = {}
    for name, folder in package_dirs().items():
        for path in sorted((root / folder).rglob("*.py")):
            parts = list(path.relative_to(root / folder).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            parts = parts[:-1] if is_package else parts
            out[".".join([name, *parts])] = (path, is_package)
    return out


def imported_names(path: pathlib.Path, name: str, is_package: bool) -> list[tuple[str, str | None, int]]:
    """``(module, imported name or None, line)`` of every import in ``path`` (relative imports resolved)."""
    package = name if is_package else name.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(alias.name, None, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module
            out += [(module, alias.name, node.lineno) for alias in node.names]
    return out


def import_graph(modules=None) -> dict[str, set[str]]:
    """``{module: the package's modules it imports}``: ``from pkg import sub`` is an edge to ``pkg.sub`` when
    that is a module, else to ``pkg``."""
    modules = module_files() if modules is None else modules
    graph = {}
    for name, (path, is_package) in modules.items():
        edges = set()
        for module, item, _ in imported_names(path, name, is_package):
            if item and f"{module}.{item}" in modules:
                edges.add(f"{module}.{item}")
            elif module in modules:
                edges.add(module)
        graph[name] = edges - {name}
    return graph


def layer(module: str) -> str:
    """The subpackage (or top-level module) of ``ALLOWED`` that ``module`` belongs to: the longest prefix."""
    return max((k for k in ALLOWED if module == k or module.startswith(k + ".")), key=len)


def back_arrows(graph) -> list[str]:
    return sorted(f"{a} -> {b}" for a, edges in graph.items() for b in edges
                  if layer(b) != layer(a) and layer(b) not in ALLOWED[layer(a)])


def cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []
    sys.setrecursionlimit(max(10_000, sys.getrecursionlimit()))

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_source_file_is_a_module_of_the_wheel():
    modules = module_files()
    assert "needle_gym.filters.sigma_point_filter" in modules and "needle_gym.controllers.needle" in modules
    assert "needle_gym.plant.kinematics" in modules and "needle_gym.envs.single" in modules
    every = {p for p, _ in modules.values()}
    for folder in ("filters", "controllers", "needle_gym"):
        assert set((ROOT / folder).rglob("*.py")) <= every


def test_the_walker_sees_lazy_relative_and_from_imports(tmp_path):
    src = tmp_path / "pkg" / "sub"
    src.mkdir(parents=True)
    (src / "mod.py").write_text("from . import sibling\nfrom ..other import thing\n\ndef f():\n"
                                "    import needle_gym.envs.single\n    from needle_gym.controllers import needle\n")
    found = {(m, i) for m, i, _ in imported_names(src / "mod.py", "pkg.sub.mod", False)}
    assert {("pkg.sub", "sibling"), ("pkg.other", "thing"), ("needle_gym.envs.single", None),
            ("needle_gym.controllers", "needle")} <= found
    modules = {n: (src / "mod.py", False) for n in ("pkg.sub.mod",)}
    modules.update({n: (tmp_path / "x.py", False) for n in ("pkg.sub.sibling", "pkg.other", "needle_gym.envs.single",
                                                          "needle_gym.controllers.needle")})
    (tmp_path / "x.py").write_text("")
    assert import_graph(modules)["pkg.sub.mod"] == {"pkg.sub.sibling", "pkg.other", "needle_gym.envs.single",
                                                   "needle_gym.controllers.needle"}


def test_a_planted_cycle_and_a_planted_back_arrow_are_found():
    graph = {k: set(v) for k, v in import_graph().items()}
    assert not cycles(graph) and not back_arrows(graph)
    graph["needle_gym.plant.kinematics"].add("needle_gym.envs.single")  # plant -> envs: a back-arrow
    assert back_arrows(graph) == ["needle_gym.plant.kinematics -> needle_gym.envs.single"]
    graph["needle_gym.filters.linalg"].add("needle_gym.filters.sigma_point_filter")  # closes a loop in filters
    assert any("needle_gym.filters.linalg" in c and "needle_gym.filters.sigma_point_filter" in c
               for c in cycles(graph))


def test_no_import_cycle_between_modules():
    found = cycles(import_graph())
    assert not found, f"import cycles (lazy imports included): {found}"


def test_each_subpackage_imports_only_its_layer():
    bad = back_arrows(import_graph())
    assert not bad, f"imports against the layering (see this module's docstring): {bad}"


def test_no_private_name_is_imported_from_another_module():
    bad = []
    for name, (path, is_package) in module_files().items():
        for module, item, line in imported_names(path, name, is_package):
            if module.startswith("needle_gym") and item and item.startswith("_") and not item.startswith("__"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: from {module} import {item}")
    assert not bad, bad


@pytest.mark.parametrize("folder", ["needle_gym", "filters", "controllers", "tests", "scripts"])
def test_nothing_imports_the_folders_by_their_own_names(folder):
    bad = []
    for path in sorted((ROOT / folder).rglob("*.py")):
        for module, _, line in imported_names(path, "x.y", False):
            if module.split(".")[0] in ("filters", "controllers"):
                bad.append(f"{path.relative_to(ROOT)}:{line}: {module}")
    assert not bad, f"import needle_gym.filters / needle_gym.controllers instead: {bad}"


def test_an_envs_first_step_imports_no_control_design_nor_optimizer():
    """Start-up (issue 26): stepping the env needs neither python-control (it pulls SciPy's signal and stats and
    matplotlib, about 1 s) nor SciPy's optimize (0.3-0.5 s): they are imported where a gain is designed or an MPC
    solves, not by ``import needle_gym.controllers``."""
    import subprocess
    import sys

    code = ("import sys, numpy as np, gymnasium as gym, needle_gym\n"
            "env = gym.make('NeedleSteering-v0', obs_mode='measurement')\n"
            "env.reset(seed=0); env.step(np.zeros(1, np.float32))\n"
            "print(sorted(m for m in ('control', 'scipy.optimize', 'scipy.signal', 'matplotlib.pyplot') "
            "if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"
