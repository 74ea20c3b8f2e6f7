"""Edge properties of the controllers that the mutation run (scripts/mutation.py) found unguarded: the
observation layout refuses an unknown mode by name."""

import pytest

from needle_gym.controllers.observation import observation_names


@pytest.mark.parametrize("mode", ["pixels", "", None])
def test_an_unknown_observation_mode_is_named(mode):
    with pytest.raises(ValueError, match="obs_mode"):
        observation_names(mode)


def test_a_policy_names_its_history_reduction_unless_it_is_the_last_frame():
    import os

    from needle_gym.controllers.policy import PolicyController
    from needle_gym.rl.shipped import POLICIES_DIR

    geo = PolicyController.load(os.path.join(POLICIES_DIR, "sac_measurement_paper-table3"))
    last = PolicyController.load(os.path.join(POLICIES_DIR, "sac_state_paper-table3"))
    assert "history_reduce='geometric'" in repr(geo) and "history_reduce" not in repr(last)
