"""The observation space's bounds per component (needle_gym.controllers.observation.BOUNDS), against what each
component is: lengths (mm) and rates (mm/s) within +/-1000 mm, symmetric; the measurement flag in [0, 1]; the
previous action within the action space of the env that took it."""

import pytest

from needle_gym.controllers.observation import observation_bounds, observation_names

LENGTHS = ("y", "x", "x_hat", "x_ref", "x_ref_rate")


@pytest.mark.parametrize("mode", ["estimate", "measurement", "state"])
def test_each_component_is_bounded_by_what_it_is(mode):
    names = observation_names(mode)
    low, high = observation_bounds(names)
    bounds = dict(zip(names, zip(low.tolist(), high.tolist())))
    for n in LENGTHS:
        if n in bounds:
            assert bounds[n] == (-1000.0, 1000.0), n
    if mode == "measurement":
        assert bounds["y_fresh"] == (0.0, 1.0)  # a flag: 0 (no new frame) or 1
    assert bounds["a_prev"] == (-1.0, 1.0)  # the normalised action


def test_the_previous_action_is_bounded_as_the_env_bounds_its_actions():
    from needle_gym.envs.single import NeedleSteeringEnv

    env = NeedleSteeringEnv(obs_mode="state")
    try:
        obs, _ = env.reset(seed=0)
        a, space = env.action_space, env.observation_space
        k = observation_names("state").index("a_prev")
        assert (space.low[k], space.high[k]) == (a.low[0], a.high[0])
        assert space.contains(obs)
    finally:
        env.close()
