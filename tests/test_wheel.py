"""The built wheel installs under ``needle_gym/`` only (issue 24): its file list, read from the wheel itself.

So it installs beside the PyPI distributions named ``filters`` and ``controllers`` without touching their files,
and it carries what the package reads at run time (the tuned-gain records, the RL YAML files)."""

import pathlib
import shutil
import subprocess
import sys
import zipfile

import pytest


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    root = pathlib.Path(__file__).resolve().parents[1]
    src = tmp_path_factory.mktemp("src") / "needle-gym"  # a copy: setuptools writes build/ beside the sources
    shutil.copytree(root, src, ignore=shutil.ignore_patterns(".git", ".venv", "results", "build", "tests", "docs",
                                                              "*.egg-info", "__pycache__", ".*cache", ".hypothesis"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                        str(out), str(src)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    (wheel,) = out.glob("needle_gym-*.whl")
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
