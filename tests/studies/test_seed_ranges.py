"""Which seeds a study accepts: the baselines table runs on the test seeds only, both ends included; the measurement
scripts' command line (needle_gym.studies.script_args) names its seed range and output folder."""

import pytest

from needle_gym.seeds import TEST_SEEDS, VALIDATION_SEEDS
from needle_gym.studies.baselines import run_baselines
from needle_gym.studies.script_args import parse_seeded_args


def test_baselines_take_the_last_test_seeds_and_refuse_one_past_them(tmp_path):
    quiet = dict(builtin=False, extra_rows={}, log=lambda *a: None)  # no rows: only the seed check and the files
    run_baselines(str(tmp_path / "a"), n_runs=5, seed=TEST_SEEDS.stop - 5, **quiet)  # seeds ..4999: all test seeds
    with pytest.raises(ValueError, match="test seeds"):
        run_baselines(str(tmp_path / "b"), n_runs=5, seed=TEST_SEEDS.stop - 4, **quiet)  # ..5000: a validation seed
    with pytest.raises(ValueError, match="test seeds"):
        run_baselines(str(tmp_path / "c"), n_runs=5, seed=TEST_SEEDS.stop - 2, **quiet)


def test_seeded_args_name_the_output_folder_and_the_seed_range():
    a, seeds = parse_seeded_args(["--out", "elsewhere", "--seeds", "test", "--runs", "3"], description="d",
                                 out="results/x")
    assert (a.out, a.runs, seeds) == ("elsewhere", 3, TEST_SEEDS)
    a, seeds = parse_seeded_args([], description="d", out="results/x")
    assert (a.out, seeds) == ("results/x", VALIDATION_SEEDS)
