"""Every count and every scenario value is bounded, with the same rule for a dict as for keywords (no bools for
numbers, start draws that stay in the safe region); each message names the argument and what is allowed."""

import gymnasium as gym
import pytest

import needle_gym  # noqa: F401
from needle_gym.plant.scenarios import get_scenario, scenario_from_arg


@pytest.mark.parametrize("d, match", [
    ({"name": "paper-table3", "kappa": True}, "kappa must be a finite curvature in"),
    ({"name": "nominal", "kappa": 1e308}, "kappa must be a finite curvature in"),
    ({"name": "nominal", "horizon": True}, "horizon must be a time"),
    ({"name": "nominal", "horizon": 1e9}, "horizon must be a time"),
    ({"name": "nominal", "noise": {"dropout_prob": True}}, "dropout_prob must be a real number"),
    ({"name": "nominal", "noise": {"bias": 1e300}}, "bias must be a finite offset"),
    ({"name": "nominal", "start": [True, 0.0, 0.0]}, "start must be 3 finite numbers"),
])
def test_a_scenario_dict_refuses_what_keywords_refuse(d, match):
    with pytest.raises(ValueError, match=match):
        scenario_from_arg(d)
    with pytest.raises(ValueError, match=match.split()[0]):
        gym.make("NeedleSteering-v0", scenario=d)


@pytest.mark.parametrize("std", [(0.0, 1e300, 0.0), (1e200, 0.0, 0.0), (2.1, 0.0, 0.0)])
def test_a_start_spread_whose_draws_can_leave_the_safe_region_is_refused(std):
    with pytest.raises(ValueError, match="start_std must lie in the safe region"):
        gym.make("NeedleSteering-v0", scenario=get_scenario("wide-start").with_(start_std=std))
    gym.make("NeedleSteering-v0", scenario=get_scenario("wide-start").with_(start_std=(1.9, 0.0, 0.0)))  # 6 sd in


def test_counts_are_bounded_so_that_every_call_returns():
    from needle_gym.rl.vec_env import make_sb3_vec_env

    with pytest.raises(ValueError, match="vb_iterations must be an int in 1..1000"):
        gym.make("NeedleSteering-v0", filter="robust-ukf", filter_options={"vb_iterations": 10**9})
    for name in ("action_repeat", "history", "history_stride"):
        with pytest.raises(ValueError, match=f"{name} must be an integer in 1..100000"):
            make_sb3_vec_env(2, **{name: 10**9})


@pytest.mark.parametrize("opts, name", [({"Q": "abc"}, "Q"), ({"Q": [[1, 2], [3]]}, "Q"),
                                        ({"x0_offset": "abc"}, "x0_offset"), ({"P0": [[1, "a"]]}, "P0")])
def test_filter_option_arrays_are_named(opts, name):
    for aug in (False, True):
        with pytest.raises(ValueError, match=f"filter option {name} must be an array of numbers"):
            gym.make("NeedleSteering-v0", filter="ukf", filter_options=opts, estimate_curvature=aug)


@pytest.mark.parametrize("preset", ["ukf", "svd-ukf", "asvd-ukf"])
@pytest.mark.parametrize("which", ["P0", "Q"])
def test_an_indefinite_covariance_is_refused_by_every_preset(preset, which):
    import numpy as np

    from needle_gym.estimation.model import needle_models

    fx, hx = needle_models()
    bad = np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])  # diagonal > 0, eigenvalue -1
    args = {"P0": np.eye(3), "Q": 1e-6 * np.eye(3)}
    args[which] = bad * (1e-6 if which == "Q" else 1.0)
    with pytest.raises(ValueError, match=f"{which} must be positive semidefinite"):
        needle_gym.filters.make_filter(preset, fx, hx, np.zeros((1, 3)), args["P0"], args["Q"], 0.02 * np.eye(1))
