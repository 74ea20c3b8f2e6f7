"""Edge properties of the controllers that the mutation run (scripts/mutation.py) found unguarded: the
observation layout refuses an unknown mode by name."""

import pytest

from needle_gym.controllers.observation import observation_names


@pytest.mark.parametrize("mode", ["pixels", "", None])
def test_an_unknown_observation_mode_is_named(mode):
    with pytest.raises(ValueError, match="obs_mode"):
        observation_names(mode)
