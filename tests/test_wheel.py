"""The built wheel installs under ``needle_gym/`` only: its file list, read from the wheel itself; and, installed
(not editable) into a venv of its own, it runs from another folder.

So it installs beside the PyPI distributions named ``filters`` and ``controllers`` without touching their files,
it carries every data file of the package's folders (the shipped policies, the tuned-gain records, the RL YAML
files), and a closed-loop study with the shipped policies and a policy loaded by name work from the wheel alone."""

import json
import pathlib
import shutil
import subprocess
import sys
import zipfile

import background
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.background  # every test here waits for the wheel's background job


def _build_install_and_run(folder):
    """The background job (tests/support/background.py): build the wheel from a copy of the sources, install it
    (not editable) into a venv of its own, run the console script and a Python session from another folder.
    Returns every process for the tests to check; stops at the first that failed."""
    src = folder / "src" / "needle-gym"  # a copy: setuptools writes build/ beside the sources
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", "results", "build", "tests", "docs",
                                                             "*.egg-info", "__pycache__", ".*cache", ".hypothesis"))
    out = {"folder": folder}
    out["build"] = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                                   "-w", str(folder / "wheel"), str(src)], capture_output=True, text=True)
    if out["build"].returncode != 0:
        return out
    (out["wheel"],) = (folder / "wheel").glob("needle_gym-*.whl")
    out["py"], out["install"] = _venv_with_wheel(out["wheel"], folder / "venv")
    if out["install"].returncode != 0:
        return out
    work = folder / "elsewhere"
    work.mkdir()
    cli = folder / "venv" / "bin" / "needle-gym"  # the console script, on the paper study (a few seconds)
    out["cli"] = subprocess.run([cli, "reproduce", "--runs", "2", "--sweep-runs", "2", "--max-time", "1",
                                 "--no-figures", "--quiet"], cwd=work, capture_output=True, text=True)
    code = ("import needle_gym, needle_gym.controllers.policy as p; print(needle_gym.__file__); "
            "c = p.PolicyController.load('sac_estimate_paper-table3'); print(c.trained_env_kwargs['obs_mode']); "
            "from needle_gym.rl.shipped import closed_loop_rows; "
            "from needle_gym.studies.closed_loop import run_closed_loop_study as s; "
            "s('out', n_runs=2, scenarios=('paper-table3',), extra_rows=closed_loop_rows(), max_time=1.0, "
            "figures=False, log=lambda *a: None)")
    out["api"] = subprocess.run([out["py"], "-c", code], cwd=work, capture_output=True, text=True)
    return out


background.register("wheel", _build_install_and_run, module=__file__)


@pytest.fixture(scope="module")
def built():
    """The background job's processes (built while the other tests ran)."""
    return background.result("wheel")


@pytest.fixture(scope="module")
def wheel(built):
    assert built["build"].returncode == 0, built["build"].stdout + built["build"].stderr
    return built["wheel"]


@pytest.fixture(scope="module")
def wheel_names(wheel):
    with zipfile.ZipFile(wheel) as z:
        return z.namelist()


def test_every_file_of_the_wheel_is_under_needle_gym(wheel_names):
    outside = [n for n in wheel_names if not n.startswith(("needle_gym/", "needle_gym-"))]
    assert not outside, f"files outside needle_gym/: {outside}"
    assert not [n for n in wheel_names if n.startswith(("filters/", "controllers/"))]
    dist_info = {n.split("/")[0] for n in wheel_names if n.startswith("needle_gym-")}
    assert len(dist_info) == 1 and dist_info.pop().endswith(".dist-info")


def test_the_wheel_holds_the_filters_the_controllers_and_the_run_time_data(wheel_names):
    names = set(wheel_names)
    assert {"needle_gym/filters/__init__.py", "needle_gym/filters/sigma_point_filter.py",
            "needle_gym/controllers/__init__.py", "needle_gym/controllers/needle.py",
            "needle_gym/plant/kinematics.py", "needle_gym/envs/single.py", "needle_gym/cli/__main__.py"} <= names
    assert {"needle_gym/recommended_gains.json", "needle_gym/studies/tuned_gains.json",
            "needle_gym/rl/hyperparams/sac.yml"} <= names


def test_every_data_file_of_the_package_folders_is_in_the_wheel(wheel_names):
    """Whatever git tracks in the package folders that is not Python (policies, JSON, YAML, Markdown records)
    installs with the wheel, at the path the package reads it from."""
    homes = {"needle_gym": "needle_gym", "filters": "needle_gym/filters", "controllers": "needle_gym/controllers"}
    tracked = subprocess.run(["git", "ls-files", *homes], cwd=ROOT, capture_output=True, text=True)
    if tracked.returncode != 0:
        pytest.skip("not a git checkout")
    data = [f for f in tracked.stdout.split() if not f.endswith(".py")]
    assert any(f.startswith("controllers/policies/") for f in data)
    missing = [f for f in data if homes[f.split("/")[0]] + f[len(f.split("/")[0]):] not in set(wheel_names)]
    assert not missing, f"package data left out of the wheel (pyproject.toml package-data): {missing}"


def _venv_with_wheel(wheel, where):
    """``(python, pip's process)``: a venv at ``where`` with the wheel installed (not editable) and the test venv's
    other packages visible through a .pth line (so nothing is downloaded; the test venv's editable needle-gym is
    not: a .pth named by a .pth line is not read)."""
    import sysconfig

    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(where)], check=True)
    py = where / "bin" / "python"
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], check=True,
                          capture_output=True, text=True).stdout.strip()
    pathlib.Path(site, "test-venv-deps.pth").write_text(sysconfig.get_path("purelib") + "\n")
    return py, subprocess.run([py, "-m", "pip", "install", "-q", "--no-deps", "--ignore-installed", "--no-index",
                               str(wheel)], capture_output=True, text=True)


def test_the_installed_wheel_runs_a_closed_loop_study_and_loads_a_policy_by_name(built, wheel):
    assert built["install"].returncode == 0, built["install"].stdout + built["install"].stderr
    folder, work = built["folder"], built["folder"] / "elsewhere"
    r = built["cli"]
    assert r.returncode == 0, r.stdout + r.stderr
    run = json.loads((work / "results" / "paper" / "run.json").read_text())
    assert run["provenance"].startswith("needle-gym ") and "(installed, no git commit)" in run["provenance"]
    r = built["api"]
    assert r.returncode == 0, r.stdout + r.stderr
    where, mode = r.stdout.split()
    assert where.startswith(str(folder / "venv")) and mode == "estimate"
    table = (work / "out" / "closed_loop.md").read_text()
    assert "RL (SAC) on asvd-ukf estimate" in table and "RL (SAC) on measurements" in table
