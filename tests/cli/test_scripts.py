"""The two bound scripts of issue 10 (scripts/noise_jump_bound.py, scripts/curvature_crb.py): the filter told the
true variance switches R exactly at the jump, the tables are written whole, and bad arguments are named."""

import importlib.util
import pathlib

import numpy as np
import pytest

from needle_gym.plant.scenarios import get_scenario
from needle_gym.studies.estimation_study import oracle_rollout

SCRIPTS = pathlib.Path(__file__).resolve().parents[2] / "scripts"


def _load(name):
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_told_variance_switches_r_at_the_jump_and_not_before():
    nj = _load("noise_jump_bound")
    ro = oracle_rollout(get_scenario("noise-jump"), 3, 5000, max_time=40.0)
    plain = nj.x_errors(ro, "ukf")
    told = nj.x_errors(ro, "ukf", told_jump=(30.0, 25.0))
    k = int(round(30.0 / ro.dt))  # the first frame at t >= 30 s
    np.testing.assert_array_equal(told[:, :k], plain[:, :k])  # the same filter up to the jump
    assert np.all(told[:, k] != plain[:, k])  # R x 25 from that frame's update on
    assert told[:, k:].mean() < plain[:, k:].mean()  # told the truth, it smooths the noisier frames more


def test_scripts_write_their_tables_and_name_bad_arguments(tmp_path, capsys):
    nj, crb = _load("noise_jump_bound"), _load("curvature_crb")
    assert nj.main(["--runs", "2", "--out", str(tmp_path / "nj")]) == 0
    text = (tmp_path / "nj" / "bound.md").read_text()
    assert "ukf +k' told the true variance" in text and "validation seeds 5000..5001" in text
    for bad, words in ((["--runs", "0"], "--runs"), (["--options", "[1]"], "--options"),
                       (["--options", "{x"], "--options")):
        with pytest.raises(SystemExit):
            nj.main(bad + ["--out", str(tmp_path / "bad")])
        assert words in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
    with pytest.raises(SystemExit):
        crb.main(["--ratios", "-1", "--out", str(tmp_path / "bad")])
    assert "--ratios" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        crb.main(["--runs", "501", "--out", str(tmp_path / "bad")])
    assert "--runs" in capsys.readouterr().err and not (tmp_path / "bad").exists()


def test_the_old_train_script_warns_and_runs_needle_gym_train():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, str(SCRIPTS / "train_rl.py"), "--help"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "FutureWarning" in out.stderr and "needle-gym train" in out.stderr
    assert "--algo" in out.stdout
