"""What an env's ``EnvSpec`` records: its real episode length and its kwargs in JSON-able form."""

from __future__ import annotations

import dataclasses

from needle_gym.plant.scenarios import Scenario, scenario_to_dict

__all__ = ["complete_spec"]


def complete_spec(spec, max_episode_steps: int):
    """``spec`` (set by ``gym.make`` / ``make_vec``) with ``max_episode_steps`` filled in when it is None (the
    env truncates there itself, so ``spec.max_episode_steps`` tells the truth without a ``TimeLimit``) and a
    :class:`~needle_gym.plant.scenarios.Scenario` kwarg stored as
    :func:`~needle_gym.plant.scenarios.scenario_to_dict`, so that ``spec.to_json()`` / ``EnvSpec.from_json()`` and
    ``gym.make`` of the result rebuild the same env."""
    if spec is None:
        return None
    kwargs = dict(spec.kwargs)
    if isinstance(kwargs.get("scenario"), Scenario):
        kwargs["scenario"] = scenario_to_dict(kwargs["scenario"])
    steps = spec.max_episode_steps if spec.max_episode_steps is not None else int(max_episode_steps)
    return dataclasses.replace(spec, kwargs=kwargs, max_episode_steps=steps)
