"""The 3-D task's shipped policies: loadable by name, their records written by code, their figures reproduced.

Per shipped ``NeedleTarget3D-v0`` policy: the record holds the effective settings, a commit, the seeds (training,
selection, test: disjoint), every training seed's selection and test figures with the mean and sd, and the
shipped seed is the best on the selection seeds. The regression check runs it on the first 32 of its 1,000 test
seeds and asks the success rate and the mean targeting error to lie inside the recorded figure's interval, widened
for the smaller sample as ``tests/rl/test_shipped_records.py`` does (sd s from the recorded interval, the mean of
n of N runs drawn without replacement off by s sqrt(1/n - 1/N), 3.29 of those).
"""

import glob
import json
import math
import os

import background
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from needle_gym.controllers.policy_file import SHIPPED_DIR, shipped_names  # noqa: E402
from needle_gym.rl.config import TARGET3D_ID  # noqa: E402
from needle_gym.rl.evaluate3d import outcome_key  # noqa: E402
from needle_gym.seeds import SELECTION_SEEDS, TEST_SEEDS, training_seed  # noqa: E402
from needle_gym.studies.target3d import DEFAULT_SEED  # noqa: E402

NAMES = sorted(os.path.basename(p)[:-5] for p in glob.glob(os.path.join(SHIPPED_DIR, "*.json"))
               if json.load(open(p)).get("env_id") == TARGET3D_ID)
N_RUNS, Z = 32, 3.29

#: the evaluations, in a process of their own started in the background (tests/support/background.py): every
#: shipped policy by name on the first N_RUNS test seeds, and the first one once more without its normalisation
background.register_code("shipped3d", """
from needle_gym.controllers.policy import PolicyController
from needle_gym.rl.evaluate3d import evaluate_policy3d
from needle_gym.studies.target3d import DEFAULT_SEED
RESULT = {name: evaluate_policy3d(PolicyController.load(name), n_runs=ARGS["n_runs"], seed=DEFAULT_SEED)
          for name in ARGS["names"]}
pol = PolicyController.load("ppo_estimate_target3d-obstacles")
pol.obs_mean = None
RESULT["no normalisation"] = evaluate_policy3d(pol, n_runs=ARGS["n_runs"], seed=DEFAULT_SEED)
""", {"names": NAMES, "n_runs": N_RUNS}, module=__file__)


@pytest.fixture(scope="module")
def evaluated():
    return background.code_result("shipped3d")


def _meta(name):
    with open(os.path.join(SHIPPED_DIR, name + ".json")) as f:
        return json.load(f)


def _tol(sd: float, big: int, n: int) -> float:
    return Z * sd * math.sqrt(max(1.0 / n - 1.0 / big, 0.0)) + 1e-9


def test_the_3d_policies_are_shipped():
    assert {"ppo_estimate_target3d-obstacles", "ppo_estimate_target3d-curvature-unknown"} <= set(NAMES)
    assert set(NAMES) <= set(shipped_names())


@pytest.mark.parametrize("name", NAMES)
def test_record_is_written_by_code(name):
    meta = _meta(name)
    cfg, ev, ts = meta["config"], meta["evaluation"], meta["training_seeds"]
    assert cfg["env_id"] == meta["env_id"] == TARGET3D_ID and cfg["env_kwargs"] == meta["env_kwargs"]
    assert meta["git_commit"] and ev["git_commit"] and ts["written_by"] == "needle_gym.rl.report3d.select_seed3d"
    assert ev["seeds"] == f"{DEFAULT_SEED}..{DEFAULT_SEED + 999}" and ev["n_runs"] == 1000 and ev["test_seeds"]
    rows = ts["rows"]
    assert len(rows) == 3 and len({r["seed"] for r in rows}) == 3
    best = min(rows, key=lambda r: outcome_key(r["selection"]))
    assert ts["chosen_seed"] == best["seed"] == cfg["seed"] == meta["training"]["seed"]
    assert best["test"]["success_rate"] == ev["success_rate"]
    assert ts["test_success_rate_mean"] == pytest.approx(np.mean([r["test"]["success_rate"] for r in rows]))
    # disjoint seeds: training (each seed's range), the callback's and the choice's selection runs, the tests
    first_sel, last_sel = (int(s) for s in ts["selection_seeds"].split(".."))
    assert first_sel in SELECTION_SEEDS and last_sel in SELECTION_SEEDS and first_sel >= cfg["eval_seed"] + 64
    assert cfg["eval_seed"] in SELECTION_SEEDS and all(training_seed(r["seed"]) not in TEST_SEEDS for r in rows)
    assert all(r["env_steps"] > 0 and r["wall_s"] > 0 for r in rows)
    # small enough for the wheel: an SAC zip holds, beside the actor, two critics, their target copies and three
    # optimisers' states (1.3 MB for 128 x 128 networks on the 3-D measurement history)
    for ext in (".json", ".weights.npz", ".zip", ".vecnormalize.pkl"):
        assert os.path.getsize(os.path.join(SHIPPED_DIR, name + ext)) < 1_500_000


@pytest.mark.background
@pytest.mark.parametrize("name", NAMES)
def test_figures_reproduce_on_32_test_seeds(name, evaluated):
    ev = _meta(name)["evaluation"]
    got = evaluated[name]  # loaded by name (data only) and run in the background process
    p, n = ev["success_rate"], ev["n_runs"]
    tol = _tol(math.sqrt(p * (1 - p)), n, N_RUNS)
    assert abs(got["success_rate"] - p) <= tol, f"{name}: success {got['success_rate']}, recorded {p} +- {tol}"
    if got["reached"] and ev["reached"] > 1:
        sd = ev["targeting_error_ci95_mm"] * math.sqrt(ev["reached"]) / 1.96
        tol = _tol(sd, ev["reached"], got["reached"])
        want = ev["targeting_error_mean_mm"]
        assert abs(got["targeting_error_mean_mm"] - want) <= tol, f"{name}: error {got['targeting_error_mean_mm']}"


@pytest.mark.background
def test_a_lost_normalisation_falls_outside(evaluated):
    """The check has teeth: the same policy without its observation statistics misses its recorded figures."""
    name = "ppo_estimate_target3d-obstacles"
    ev = _meta(name)["evaluation"]
    got = evaluated["no normalisation"]
    p = ev["success_rate"]
    off_success = abs(got["success_rate"] - p) > _tol(math.sqrt(p * (1 - p)), ev["n_runs"], N_RUNS)
    sd = ev["targeting_error_ci95_mm"] * math.sqrt(ev["reached"]) / 1.96
    err = got["targeting_error_mean_mm"]
    off_error = not got["reached"] or abs(err - ev["targeting_error_mean_mm"]) > _tol(sd, ev["reached"],
                                                                                        got["reached"])
    assert off_success or off_error
